"""``hydrotrack install-service [--prefix DIR]``: put this install on the machine as a service.

Writes, under ``prefix`` (``/`` on the machine, a staging directory in a test or a package build):

- ``etc/systemd/system/hydrotrack.service``: the packaged unit, its ExecStart pointed at this
  install's ``hydrotrack`` (the venv it was installed into, wherever that is);
- ``etc/sysusers.d/hydrotrack.conf``: the service user and group (``systemd-sysusers``);
- ``etc/tmpfiles.d/hydrotrack.conf``: /run/hydrotrack and /var/lib/hydrotrack (``systemd-tmpfiles``);
- ``etc/hydrotrack/hydrotrack.toml``: the packaged example, only if no config is there: an existing
  machine config is never overwritten; likewise ``etc/hydrotrack/zenoh.json5``, the Zenoh session
  file the hardware example names beside itself.

It writes files and prints the commands that follow; it runs none of them, so it needs no systemd
and, with ``--prefix``, no root.
"""

from __future__ import annotations

import re
import shutil
import sys
from pathlib import Path

from daemon.config_locate import data_dir
from daemon.exit_codes import FAILED, OK, USAGE

EXAMPLES = {"hardware": "hardware.example.toml", "embedded": "hydrotrack.toml"}
#: Files an example names beside itself (``daemon.config._RELATIVE_FILES``), installed with it.
COMPANIONS = {"hardware": ("zenoh.json5",), "embedded": ()}
UNIT = "hydrotrack.service"


def default_executable() -> Path:
    """The ``hydrotrack`` console script of the running Python's environment (the venv's bin/; not
    resolved: a venv's python is a symlink to the base interpreter, whose bin/ has no hydrotrack)."""
    return Path(sys.executable).absolute().parent / "hydrotrack"


def unit_text(executable: Path) -> str:
    """The packaged unit with ExecStart running ``executable`` (an absolute path, as systemd wants)."""
    text = (data_dir() / UNIT).read_text()
    new, n = re.subn(r"^ExecStart=\S+ ", f"ExecStart={executable} ", text, count=1, flags=re.M)
    if n != 1:
        raise ValueError(f"{data_dir() / UNIT}: no ExecStart= line to point at {executable}")
    return new


def install(prefix: Path, executable: Path | None = None, example: str = "hardware") -> int:
    exe = Path(executable) if executable is not None else default_executable()
    if not exe.is_absolute():
        print(f"hydrotrack install-service: --executable must be an absolute path, got {exe}", file=sys.stderr)
        return USAGE
    src = data_dir()
    files = {
        prefix / "etc/systemd/system" / UNIT: unit_text(exe),
        prefix / "etc/sysusers.d/hydrotrack.conf": (src / "sysusers.d/hydrotrack.conf").read_text(),
        prefix / "etc/tmpfiles.d/hydrotrack.conf": (src / "tmpfiles.d/hydrotrack.conf").read_text(),
    }
    config = prefix / "etc/hydrotrack/hydrotrack.toml"
    try:
        for path, text in files.items():
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f"wrote {path}")
        if config.exists():
            print(f"kept  {config} (an existing config is never overwritten)")
        else:
            config.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src / EXAMPLES[example], config)
            print(f"wrote {config} (from the packaged {EXAMPLES[example]}: fill in the bus, node ids and mechanics)")
        for name in COMPANIONS[example]:
            target = config.parent / name
            if target.exists():
                print(f"kept  {target} (never overwritten)")
            else:
                shutil.copyfile(src / name, target)
                print(f"wrote {target} (the Zenoh session: fill in the router and the TLS files)")
    except OSError as err:
        print(f"hydrotrack install-service: {err}", file=sys.stderr)
        return FAILED
    root = "" if prefix == Path("/") else f" (under {prefix}: copy the tree to the machine first)"
    print(f"\nthen{root}:\n"
          "  systemd-sysusers && systemd-tmpfiles --create\n"
          f"  {exe} check-config /etc/hydrotrack/hydrotrack.toml\n"
          "  systemctl daemon-reload && systemctl enable --now hydrotrack")
    return OK
