"""Packaging glue that pyproject.toml cannot express: the top-level ``config/`` directory (the
project's one copy of the default configs, the devices' EDS files and the systemd files) ships in
the wheel as the package ``hydrotrack_config``, found at run time with importlib.resources
(``daemon/config_locate.py``). Mapping the directory, rather than copying it into a package, keeps
one source of truth: an edit in ``config/`` is what an installed machine gets."""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["daemon*", "hal*", "plant_emulator*"]), "hydrotrack_config"],
    package_dir={"hydrotrack_config": "config"},
)
