"""A real install: the wheel (not the editable checkout) in a throwaway venv, used from elsewhere.

The wheel is built without build isolation and installed with --no-deps (offline, fast); the
dependencies come from this test venv's site-packages through a .pth line, which adds the path but
does not run that directory's own .pth files, so the checkout's editable finder stays off and every
hydrotrack module and data file must come from the wheel. The test checks that they do.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float = 120.0) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert "Traceback" not in r.stderr, r.stderr
    return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("install")
    t0 = time.monotonic()
    # from a copy of the files git knows (tracked or new, not ignored): no stale build/ of the
    # checkout's can put a deleted module into the wheel, and the checkout gets no build/ either
    src = tmp / "src"
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                            capture_output=True)
    if listed.returncode == 0:
        for name in filter(None, listed.stdout.decode().split("\0")):
            if (REPO / name).is_file():
                (src / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(REPO / name, src / name)
    else:  # not a git checkout (an unpacked archive): the tree less what builds and runs leave behind
        shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
            ".venv", ".git", "build", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis", "demo-out",
            "commissioning-out", "out"))
    wheel_dir = tmp / "wheel"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(wheel_dir), str(src)], check=True, capture_output=True, timeout=300)
    (wheel,) = wheel_dir.glob("hydrotrack-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet", "--no-deps",
                    "--no-index", str(wheel)], check=True, capture_output=True, timeout=300)
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    (site / "_hydrotrack_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("HYDROTRACK", "PYTHONPATH", "JOURNAL_STREAM"))}
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    print(f"\nwheel built and installed in {time.monotonic() - t0:.1f} s")
    return venv, site, elsewhere, env


def test_the_wheel_carries_the_code_and_the_data(installed):
    venv, site, elsewhere, env = installed
    r = _run([str(venv / "bin/python"), "-c",
              "import daemon, plant_emulator, hal, daemon.config_locate as c, plant_emulator.params as p; "
              "print(daemon.__file__); print(c.data_dir()); print(p.default_plant_config_path())"], elsewhere, env)
    mod, data, plant = r.stdout.split()
    assert Path(mod).is_relative_to(site) and Path(data) == site / "hydrotrack_config"
    names = {p.name for p in (site / "hydrotrack_config").iterdir()}
    assert {"hydrotrack.toml", "plant.toml", "hardware.example.toml", "hydrotrack.service", "cia408_valve.eds",
            "cia406_position.eds", "cia404_pressure.eds", "zenoh-acl.example.json5"} <= names
    assert (site / "hydrotrack_config/sysusers.d/hydrotrack.conf").is_file()
    assert (site / "hydrotrack_config/tmpfiles.d/hydrotrack.conf").is_file()
    assert Path(plant) == site / "hydrotrack_config/plant.toml"


def test_every_command_works_from_another_directory(installed, tmp_path):
    venv, site, elsewhere, env = installed
    ht, emu = str(venv / "bin/hydrotrack"), str(venv / "bin/hydrotrack-emulator")
    assert _run([ht, "--version"], elsewhere, env).stdout.strip() == "hydrotrack 0.1.0"
    assert _run([emu, "--version"], elsewhere, env).stdout.strip() == "hydrotrack-emulator 0.1.0"

    packaged = Path(_run([ht, "config-path", "--packaged"], elsewhere, env).stdout.strip())
    assert packaged == site / "hydrotrack_config"
    out = _run([ht, "config-path"], elsewhere, env).stdout.strip()
    assert out == f"{packaged / 'hydrotrack.toml'} (packaged default)"
    for example in ("hydrotrack.toml", "hardware.example.toml"):
        r = _run([ht, "check-config", str(packaged / example)], elsewhere, env)
        assert r.returncode == 0 and ": OK" in r.stdout, r.stderr
    r = _run([ht, "install-service", "--prefix", str(tmp_path / "root")], elsewhere, env)
    assert r.returncode == 0, r.stderr
    unit = (tmp_path / "root/etc/systemd/system/hydrotrack.service").read_text()
    assert f"ExecStart={venv}/bin/hydrotrack run " in unit and "PYTHONFAULTHANDLER=1" in unit
    r = _run([ht, "check-config", str(tmp_path / "root/etc/hydrotrack/hydrotrack.toml")], elsewhere, env)
    assert r.returncode == 0 and "HAL can" in r.stdout

    r = _run([ht, "tune", "--json"], elsewhere, env)
    assert r.returncode == 0, r.stderr
    assert set(json.loads(r.stdout)) == {"x", "y"} and "designed" in json.loads(r.stdout)["x"]
    r = _run([emu, "--print-params"], elsewhere, env)
    assert r.returncode == 0 and "friction" in json.loads(r.stdout)

    # $HYDROTRACK_CONFIG picks the config: a shorter compare move keeps this quick
    short = tmp_path / "short.toml"
    short.write_text("[experiments.compare]\ndistance_m = 0.01\nduration_s = 0.2\n"
                     "hold_before_s = 0.05\nhold_after_s = 0.2\n")
    r = _run([ht, "experiment", "compare", "--json"], elsewhere, {**env, "HYDROTRACK_CONFIG": str(short)})
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["pd"]["rms_position_m"] > 0 and s["afc"]["rms_position_m"] > 0


def test_status_says_which_config_the_daemon_runs_on(installed, tmp_path):
    venv, site, elsewhere, env = installed
    ht = str(venv / "bin/hydrotrack")
    sock = tmp_path / "ctl.sock"
    # Its own lock directory: the machine-wide default would refuse this daemon while any other runs.
    locks = json.dumps(str(tmp_path / "locks"))
    proc = subprocess.Popen([ht, "run", "--socket", str(sock), "--set", "zenoh.enabled=false",
                             "--set", f"loop.lock_dir={locks}"], cwd=elsewhere,
                            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 90.0  # generous: start-up on a loaded 2-core machine
        r = None
        while time.monotonic() < deadline:
            r = _run([ht, "status", "--via", "socket", "--socket", str(sock), "--json"], elsewhere, env, 60.0)
            if r.returncode == 0 and json.loads(r.stdout).get("running"):
                break
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.2)
        assert r is not None and r.returncode == 0, r and r.stderr
        assert json.loads(r.stdout)["config_file"] == str(site / "hydrotrack_config/hydrotrack.toml")
        r = _run([ht, "status", "--via", "socket", "--socket", str(sock)], elsewhere, env, 60.0)
        assert f"config: {site / 'hydrotrack_config/hydrotrack.toml'}" in r.stdout
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate(timeout=5)
    starting = [json.loads(line) for line in err.splitlines() if '"starting"' in line]
    assert starting and starting[0]["config_from"] == "packaged default"
    assert starting[0]["config"] == str(site / "hydrotrack_config/hydrotrack.toml")
