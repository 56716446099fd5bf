# Every target bootstraps its own virtual environment: nothing depends on what is installed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: all test lint demo compare bench soak clean venv
all: test

# -c constraints.txt: the versions the tests ran against (also for the machine install, README).
# setuptools first: the editable install builds without isolation (no second download of it).
$(STAMP): pyproject.toml setup.py constraints.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt setuptools
	$(BIN)/python -m pip install --quiet --no-build-isolation -c constraints.txt -e '.[test,plots,viz,dev]'
	@touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

# ruff (rules in pyproject.toml, [tool.ruff]) over the whole tree, then mypy over daemon/, hal/ and
# plant_emulator/ ([tool.mypy]); either one's findings fail the target (docs/development.md).
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

# The main job: emulator, daemon and a stand-in vision computer as three processes (daemon/demo/run.py),
# with the live view (hydrotrack viz) beside them: it prints the operator page and Foxglove URLs.
# The [plots] extra (matplotlib) is in the venv's install above: demo and compare draw their PNGs.
# DEMO_ARGS="--linger-s 60" keeps it all up a minute after the last fish, to look at.
demo: $(STAMP)
	$(BIN)/python -m daemon.demo.run --out demo-out $(DEMO_ARGS)

# The paper's experiment (PD vs acceleration feedback on one quintic move), table and plots.
compare: $(STAMP)
	$(BIN)/hydrotrack experiment compare --out demo-out/compare

bench: $(STAMP)
	$(BIN)/python -m bench

# Ten minutes of daemon + emulator in real time with a move every second (RSS, faults, timing).
soak: $(STAMP)
	$(BIN)/python -m bench soak --seconds 600

clean:
	rm -rf $(VENV) demo-out commissioning-out .pytest_cache .hypothesis .mypy_cache .ruff_cache
