"""The command line as people expect it: usage errors are exit 2 with no traceback, every option
has help, --version, completion, one exit-code table, the config lookup order, install-service."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from daemon import config_locate, exit_codes
from daemon.cli import build_parser, main

REPO = Path(__file__).resolve().parents[2]
HT = [sys.executable, "-m", "daemon.cli"]
EMU = [sys.executable, "-m", "plant_emulator"]


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("HYDROTRACK")}
    env["PYTHONPATH"] = str(REPO)
    return env


# Each one a mistake a person makes; each must be exit 2 (usage) with a message and no traceback.
BAD = [
    (HT, []),
    (HT, ["nosuchcommand"]),
    (HT, ["--nosuchoption"]),
    (HT, ["check-config"]),
    (HT, ["check-config", "/nonexistent/h.toml"]),
    (HT, ["tune", "--config", "/nonexistent/h.toml"]),
    (HT, ["run", "--duration-s", "soon"]),
    (HT, ["run", "--log-level", "loud"]),
    (HT, ["run", "--set", "loop.nosuch=1", "--duration-s", "0.1"]),
    (HT, ["experiment"]),
    (HT, ["experiment", "quasistatic", "--set", "periode=3", "--no-out"]),
    (HT, ["experiment", "compare", "--json", "--out"]),
    (HT, ["target"]),
    (HT, ["target", "0.1", "0.1", "--via", "socket", "--wait"]),
    (HT, ["status", "--via", "pigeon"]),
    (HT, ["controller", "pid"]),
    (HT, ["ctl", "move", "x0.1"]),
    (HT, ["ctl", "frobnicate"]),
    (HT, ["ctl", "--config", ".", "status"]),  # a directory for a config (the cwd: tmp_path)
    (HT, ["latency-test", "--seconds", "x"]),
    (HT, ["completion", "fish"]),
    (HT, ["install-service", "--executable", "relative/hydrotrack", "--prefix", "/nonexistent-never-written"]),
    (EMU, ["--nosuchoption"]),
    (EMU, ["--port", "many"]),
    (EMU, ["fault"]),
    (EMU, ["fault", "melt"]),
    (EMU, ["params", "--plant-set", "friction.colomb_N=1"]),
    (EMU, ["--print-params", "--plant-set", "friction.coulomb_N=-1"]),
    (EMU, ["bench"]),
    (EMU, ["fault", "--face", "can", "--port", "1", "emcy", "--code", "zz"]),
    (EMU, ["serve", "--face", "can", "--interface", "socketcand", "--port", "x"]),
    (EMU, ["serve", "--face", "vcan"]),
    (EMU, ["status", "--face"]),
]


@pytest.mark.parametrize("cmd, argv", BAD, ids=[" ".join([("ht" if c is HT else "emu"), *a]) for c, a in BAD])
def test_a_usage_error_is_exit_2_with_a_reason_and_no_traceback(cmd, argv, tmp_path):
    r = subprocess.run([*cmd, *argv], cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=60,
                       stdin=subprocess.DEVNULL)
    assert r.returncode == exit_codes.USAGE, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr
    assert r.stderr.strip(), "a usage error says why"


@pytest.mark.parametrize("cmd, argv", [
    (HT, ["status", "--via", "socket", "--socket", "{tmp}/none.sock"]),
    (HT, ["enable", "--via", "socket", "--socket", "{tmp}/none.sock"]),
    (HT, ["ctl", "--socket", "{tmp}/none.sock", "status"]),
    (EMU, ["status", "--port", "9", "--timeout-s", "0.2"]),
    (EMU, ["status", "--face", "can", "--port", "9", "--timeout-s", "0.2"]),
], ids=["status-socket", "enable-socket", "ctl", "emulator-status", "emulator-can-status"])
def test_nobody_listening_is_exit_3_on_every_transport(cmd, argv, tmp_path):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    r = subprocess.run([*cmd, *argv], cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == exit_codes.UNREACHABLE, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and r.stderr.strip()


def test_the_emulator_uses_the_same_exit_codes():
    from plant_emulator import cli_args

    assert (cli_args.EXIT_OK, cli_args.EXIT_FAILED, cli_args.EXIT_USAGE, cli_args.EXIT_UNREACHABLE) == (
        exit_codes.OK, exit_codes.FAILED, exit_codes.USAGE, exit_codes.UNREACHABLE)


def test_the_readme_has_the_exit_code_table():
    readme = (REPO / "README.md").read_text()
    for e in exit_codes.Exit:
        assert f"| {int(e)} | `{e.name.lower()}` |" in readme


@pytest.mark.parametrize("cmd, name", [(HT, "hydrotrack"), (EMU, "hydrotrack-emulator")])
def test_version(cmd, name, tmp_path):
    r = subprocess.run([*cmd, "--version"], cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith(f"{name} ")
    from importlib.metadata import version

    assert r.stdout.split()[1] == version("hydrotrack")


@pytest.mark.parametrize("shell", ["bash", "zsh"])
def test_completion_scripts_know_the_commands(shell, capsys):
    assert main(["completion", shell]) == 0
    out = capsys.readouterr().out
    for word in ("check-config", "experiment", "install-service", "--via", "quasistatic"):
        assert word in out
    if shell == "bash" and shutil.which("bash"):  # and bash can read it
        r = subprocess.run(["bash", "-n"], input=out, capture_output=True, text=True, timeout=30)
        assert r.returncode == 0, r.stderr


def test_emulator_completion_and_subcommands_in_its_help():
    r = subprocess.run([*EMU, "completion", "bash"], env=_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "fault" in r.stdout
    h = subprocess.run([*EMU, "--help"], env=_env(), capture_output=True, text=True, timeout=60).stdout
    for sub in ("serve", "fault", "clear", "status", "params", "bench"):
        assert f"\n    {sub} " in h, sub


def test_emulator_params_and_the_old_print_params_agree(capsys):
    from plant_emulator.cli import main as emu_main

    assert emu_main(["params", "--plant-set", "friction.coulomb_N=180"]) == 0
    new = json.loads(capsys.readouterr().out)
    assert emu_main(["--print-params", "--plant-set", "friction.coulomb_N=180"]) == 0
    assert json.loads(capsys.readouterr().out) == new and new["friction"]["coulomb_N"] == 180


def _parsers(p: argparse.ArgumentParser, path: str = "hydrotrack"):
    yield path, p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _parsers(sp, f"{path} {name}")


def _emulator_parsers():
    from plant_emulator import cli as ecli
    from plant_emulator.can_face import server as can_server
    from plant_emulator.udp_face import server

    yield "hydrotrack-emulator", ecli.build_parser()
    yield "hydrotrack-emulator params", ecli.build_params_parser()
    yield "hydrotrack-emulator bench", ecli.build_bench_parser()
    yield "hydrotrack-emulator serve", server.build_serve_parser()
    yield "hydrotrack-emulator fault", server.build_fault_parser()
    yield "hydrotrack-emulator serve --face can", can_server.build_serve_parser()
    yield "hydrotrack-emulator fault --face can", can_server.build_fault_parser()


def test_every_option_of_every_command_has_help():
    missing = []
    for path, p in [*_parsers(build_parser()), *_emulator_parsers()]:
        for a in p._actions:
            if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            if not (a.help and a.help.strip()) and a.help != argparse.SUPPRESS:
                missing.append(f"{path} {'/'.join(a.option_strings) or a.dest}")
    assert not missing, missing


def test_run_and_every_experiment_have_a_description_and_an_example():
    parsers = dict(_parsers(build_parser()))
    names = ["hydrotrack run"] + [n for n in parsers if n.startswith("hydrotrack experiment ")]
    assert len(names) == 7
    for n in names:
        p = parsers[n]
        assert p.description and len(p.description) > 40, n
        assert p.epilog and "example" in p.epilog and n in p.epilog.replace("  ", " "), n
        help_text = p.format_help()
        assert "example" in help_text and "\n  hydrotrack" in help_text  # the example keeps its line


def test_options_with_a_quantity_name_their_unit():
    """An option that takes seconds, hertz, metres, ... says so in its name and its help."""
    units = {"_s": ", s", "_hz": "Hz", "_us": "µs", "_ms": "ms", "_ma": "mA", "_pa": "Pa", "_nm": "nm"}
    bad = []
    for path, p in [*_parsers(build_parser()), *_emulator_parsers()]:
        for a in p._actions:
            for opt in a.option_strings:
                stem = opt.lstrip("-").replace("-", "_").lower()
                for suffix, word in units.items():
                    if stem.endswith("_per_s"):
                        suffix, word = "_per_s", "/s"
                    if stem.endswith(suffix) and word not in (a.help or ""):
                        bad.append(f"{path} {opt}: {a.help!r}")
    assert not bad, bad


# -- the config lookup ---------------------------------------------------------------------------------

def test_config_lookup_order(tmp_path, monkeypatch):
    monkeypatch.delenv("HYDROTRACK_CONFIG", raising=False)
    monkeypatch.delenv("HYDROTRACK_CONFIG_DIR", raising=False)
    etc = tmp_path / "etc.toml"
    monkeypatch.setattr(config_locate, "ETC_CONFIG", etc)
    packaged = config_locate.locate_config()
    assert packaged.origin == "packaged default" and packaged.path == config_locate.packaged_config_path()
    assert packaged.path.is_file()
    etc.write_text('machine = "from_etc"\n')
    assert config_locate.locate_config() == config_locate.LocatedConfig(etc, "/etc")
    env = tmp_path / "env.toml"
    monkeypatch.setenv("HYDROTRACK_CONFIG", str(env))
    assert config_locate.locate_config() == config_locate.LocatedConfig(env, "$HYDROTRACK_CONFIG")
    assert config_locate.locate_config("x.toml") == config_locate.LocatedConfig(Path("x.toml"), "--config")
    # a named file that is missing is an error, never a silent fall-through to another file
    from daemon.config import ConfigError, load_config

    with pytest.raises(ConfigError, match="no such file"):
        load_config()
    monkeypatch.delenv("HYDROTRACK_CONFIG")
    assert load_config().machine == "from_etc"


def test_no_module_reads_config_by_a_source_tree_path():
    offenders = []
    for py in [*REPO.glob("daemon/**/*.py"), *REPO.glob("hal/**/*.py"), *REPO.glob("plant_emulator/**/*.py")]:
        text = py.read_text()
        if 'parents[1] / "config"' in text or 'parents[2] / "config"' in text:
            if py.name not in ("config_locate.py", "params.py"):  # their bare-checkout fallbacks
                offenders.append(str(py.relative_to(REPO)))
    assert not offenders, offenders


# -- install-service -------------------------------------------------------------------------------------

def test_install_service_writes_the_files_and_never_overwrites_a_config(tmp_path, capsys):
    exe = tmp_path / "venv/bin/hydrotrack"
    assert main(["install-service", "--prefix", str(tmp_path), "--executable", str(exe)]) == 0
    unit = (tmp_path / "etc/systemd/system/hydrotrack.service").read_text()
    assert f"\nExecStart={exe} run --config /etc/hydrotrack/hydrotrack.toml\n" in unit
    assert "\nEnvironment=PYTHONFAULTHANDLER=1\n" in unit
    cfg = tmp_path / "etc/hydrotrack/hydrotrack.toml"
    assert cfg.read_text() == (config_locate.data_dir() / "hardware.example.toml").read_text()
    assert main(["check-config", str(cfg)]) == 0
    cfg.write_text('machine = "mine"\n')
    capsys.readouterr()
    assert main(["install-service", "--prefix", str(tmp_path), "--executable", str(exe)]) == 0
    assert cfg.read_text() == 'machine = "mine"\n' and "kept" in capsys.readouterr().out


@pytest.mark.skipif(not (shutil.which("systemd-sysusers") and shutil.which("systemd-tmpfiles")),
                    reason="needs systemd-sysusers and systemd-tmpfiles")
def test_sysusers_and_tmpfiles_make_the_user_and_the_directories(tmp_path):
    """Applied to a throwaway root (--root), never to this machine."""
    assert main(["install-service", "--prefix", str(tmp_path), "--executable", "/opt/h/bin/hydrotrack"]) == 0
    r = subprocess.run(["systemd-sysusers", f"--root={tmp_path}"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert any(line.startswith("hydrotrack:") for line in (tmp_path / "etc/passwd").read_text().splitlines())
    r = subprocess.run(["systemd-tmpfiles", f"--root={tmp_path}", "--create",
                        str(tmp_path / "etc/tmpfiles.d/hydrotrack.conf")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for d in ("run/hydrotrack", "var/lib/hydrotrack"):
        st = (tmp_path / d).stat()
        assert (tmp_path / d).is_dir() and oct(st.st_mode & 0o777) == "0o750", d


# -- the [plots] extra -------------------------------------------------------------------------------------

def test_without_matplotlib_the_experiment_writes_its_data_and_says_how_to_get_plots(tmp_path, monkeypatch,
                                                                                      capsys):
    import daemon.extras

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib raises ImportError
    monkeypatch.setattr(daemon.extras, "_warned", set())
    short = tmp_path / "short.toml"
    short.write_text("[experiments.compare]\ndistance_m = 0.01\nduration_s = 0.2\n"
                     "hold_before_s = 0.05\nhold_after_s = 0.2\n")
    assert main(["experiment", "compare", "--config", str(short), "--json", "--out", str(tmp_path / "o")]) == 0
    cap = capsys.readouterr()
    json.loads(cap.out)
    names = {p.name for p in (tmp_path / "o").iterdir()}
    assert {"compare_pd.csv", "compare_afc.csv"} <= names and not any(n.endswith(".png") for n in names)
    assert "pip install 'hydrotrack[plots]'" in cap.err and "Traceback" not in cap.err


def test_watch_table_fits_the_terminal_and_shows_faults():
    from rich.console import Console

    from daemon.net.cli import watch_table

    row = {"state_name": "FAULT", "position_m": 0.1, "desired_position_m": 0.1005, "velocity_m_per_s": 0.0,
           "current_A": 0.001, "p_head_Pa": 5e6, "p_rod_Pa": 6e6, "force_N": 12.0}
    tel = {"t_s": 1.5, "tick": 1500, "axes": {"x": row, "y": {**row, "state_name": "ENABLED"}}}
    status = {"state": "FAULT", "faults": [{"axis": "x", "code": "sensor_stale", "message": "no sample for 20 ms"}]}
    for width in (60, 140):
        console = Console(width=width, record=True, force_terminal=True, color_system="truecolor")
        console.print(watch_table("hydrotrack/line1", tel, status))
        text = console.export_text(clear=False)
        assert all(len(line) <= width for line in text.splitlines()), text
        assert "sensor_stale" in text and "no sample for 20 ms" in text
        assert "\x1b[" in console.export_text(styles=True)  # in colour
    assert "100.000" in text and "FAULT" in text


def test_a_command_needing_a_missing_extra_is_a_usage_error_with_the_pip_command(monkeypatch, capsys):
    import daemon.cli
    from daemon.extras import require

    def needs_plots(args):
        require("hydrotrack_no_such_module", "plots", "drawing a recording")
        return 0

    monkeypatch.setattr(daemon.cli, "cmd_tune", needs_plots)
    assert main(["tune"]) == exit_codes.USAGE
    err = capsys.readouterr().err
    assert "hydrotrack tune: hydrotrack_no_such_module is not installed (drawing a recording)" in err
    assert "pip install 'hydrotrack[plots]'" in err


# -- one command family, two ways to the daemon ------------------------------------------------------------

def test_the_daemon_verbs_work_via_the_control_socket(tmp_path, capsys):
    from daemon.config import default_config_path
    from daemon.runtime.process import daemon_process

    sock = tmp_path / "ctl.sock"
    via = ["--via", "socket", "--socket", str(sock)]
    with daemon_process(default_config_path(), sock, extra=["--set", "zenoh.enabled=false"]) as d:
        capsys.readouterr()
        assert main(["status", *via, "--json"]) == exit_codes.OK
        st = json.loads(capsys.readouterr().out)
        assert st["config_file"] == str(default_config_path()) and set(st["axes"]) == {"x", "y"}
        assert main(["enable", *via, "--json"]) == exit_codes.OK
        assert json.loads(capsys.readouterr().out)["ok"] is True
        assert main(["gains", *via]) == exit_codes.OK and '"k1_mA_per_m"' in capsys.readouterr().out
        assert main(["target", "0.15", "0.12", *via, "--id", "s1"]) == exit_codes.OK
        assert "target s1 accepted" in capsys.readouterr().out
        d.wait_log("in_position", 30.0)
        assert main(["target", "0.5", "0.12", *via, "--id", "s2"]) == exit_codes.FAILED  # outside the soft limits
        assert "target s2 rejected" in capsys.readouterr().err
        assert main(["enable", *via, "--axis", "q"]) == exit_codes.FAILED
        assert main(["controller", "afc", *via]) == exit_codes.OK
        assert main(["status", *via]) == exit_codes.OK
        assert f"config: {default_config_path()}" in capsys.readouterr().out
