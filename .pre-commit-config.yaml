# `pre-commit install` once (the dev extra brings pre-commit: `make venv` installs it); then every
# commit runs the same ruff and mypy as `make lint`, from the project's venv, with its pinned
# versions and pyproject.toml's settings. Local hooks: nothing is fetched at commit time.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (daemon, hal, plant_emulator)
        # The whole configured tree, not the staged files alone: a change in one module can break
        # the types of its callers.
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false
