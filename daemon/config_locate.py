"""Where the configuration files are: the one lookup every command and module goes through.

The packaged data (default configs, the devices' EDS files, the systemd unit, sysusers.d and
tmpfiles.d files) is the top-level ``config/`` directory, shipped as the package
``hydrotrack_config`` (setup.py); ``importlib.resources`` finds it the same way in a checkout, an
editable install and a wheel, so nothing reads ``config/`` by a path relative to the source tree.
``$HYDROTRACK_CONFIG_DIR`` replaces the whole directory (a test, a second machine's files).

The daemon config the commands use, first match wins:

1. ``--config FILE`` on the command line;
2. ``$HYDROTRACK_CONFIG``;
3. ``/etc/hydrotrack/hydrotrack.toml`` (what ``hydrotrack install-service`` writes) if it exists;
4. the packaged default ``hydrotrack.toml`` (the embedded plant: runs anywhere, moves nothing).
"""

from __future__ import annotations

import importlib.resources
import os
from dataclasses import dataclass
from pathlib import Path

PACKAGE = "hydrotrack_config"
ENV_DIR = "HYDROTRACK_CONFIG_DIR"
ENV_FILE = "HYDROTRACK_CONFIG"
#: The machine's config; a module attribute so a test can point it elsewhere.
ETC_CONFIG = Path("/etc/hydrotrack/hydrotrack.toml")
DAEMON_CONFIG_NAME = "hydrotrack.toml"


def data_dir() -> Path:
    """The directory of the packaged configuration files (``$HYDROTRACK_CONFIG_DIR`` if set)."""
    env = os.environ.get(ENV_DIR)
    if env:
        return Path(env)
    try:
        # a regular package on the file system: files() is a real directory (wheels are never zipped here)
        return Path(str(importlib.resources.files(PACKAGE)))
    except ModuleNotFoundError:  # a bare checkout on PYTHONPATH, never installed
        return Path(__file__).resolve().parents[1] / "config"


def data_file(name: str) -> Path:
    """One packaged file by name, e.g. ``data_file("cia408_valve.eds")``."""
    return data_dir() / name


def packaged_config_path() -> Path:
    """The packaged default daemon config (embedded plant)."""
    return data_file(DAEMON_CONFIG_NAME)


@dataclass(frozen=True)
class LocatedConfig:
    path: Path
    #: how it was chosen: "--config", "$HYDROTRACK_CONFIG", "/etc" or "packaged default"
    origin: str

    def describe(self) -> str:
        return f"{self.path} ({self.origin})"


def locate_config(explicit: Path | str | None = None) -> LocatedConfig:
    """The daemon config to use, by the order in the module's docstring. A ``--config`` or
    ``$HYDROTRACK_CONFIG`` that names a missing file is returned as it is (the loader then says
    'no such file'): falling through to another file would run the machine on a config nobody chose."""
    if explicit is not None:
        return LocatedConfig(Path(explicit), "--config")
    env = os.environ.get(ENV_FILE)
    if env:
        return LocatedConfig(Path(env), f"${ENV_FILE}")
    if ETC_CONFIG.is_file():
        return LocatedConfig(ETC_CONFIG, "/etc")
    return LocatedConfig(packaged_config_path(), "packaged default")
