"""``hydrotrack run`` refuses bad input before touching the HAL; ``ctl`` says when no daemon listens."""

from __future__ import annotations

import pytest

from daemon.cli import main
from daemon.config import ConfigError, load_config
from daemon.runtime.control_socket import move_request
from daemon.runtime.script import ScriptError, load_script


def test_run_with_an_invalid_override_stops_with_the_field_path(capsys):
    rc = main(["run", "--set", "loop.overrun_streak_limit=0", "--set", "axis_defaults.safety.stale_timeout_s=-1"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "loop.overrun_streak_limit" in err and "axes.x.safety.stale_timeout_s" in err


def test_overrides_parse_toml_values_and_bare_words():
    cfg = load_config(None, ["hal.backend=emulator", "hal.options.port=47123", "loop.auto_enable=true",
                             'machine="line7"'])
    assert (cfg.hal.backend, cfg.hal.options["port"], cfg.loop.auto_enable, cfg.machine) == \
        ("emulator", 47123, True, "line7")
    with pytest.raises(ConfigError) as exc:
        load_config(None, ["noequals"])
    assert exc.value.errors[0][0] == "noequals"


def test_ctl_without_a_daemon_is_a_clear_error(tmp_path, capsys):
    rc = main(["ctl", "--socket", str(tmp_path / "none.sock"), "status"])
    assert rc == 3  # exit_codes.UNREACHABLE, as over Zenoh
    assert "no daemon at" in capsys.readouterr().err


@pytest.mark.parametrize("req,why", [
    ({"positions_m": {}}, "non-empty"),
    ({"positions_m": {"z": 0.1}}, "unknown field 'z_m'"),
    ({"positions_m": {"x": float("nan")}}, "x_m is not finite"),
    ({"positions_m": {"x": True}}, "x_m must be a number, got boolean"),
    ({"positions_m": {"x": "0.1"}}, "x_m must be a number, got string"),
    ({"positions_m": {"x": 0.5}}, "outside the soft limits"),
    ({"positions_m": {"x": 0.2895}}, "outside the soft limits less the 1 mm margin"),  # the network's margin too
    ({"positions_m": {"x": 0.1}, "move_time_s": -1}, "must be > 0"),
])
def test_local_moves_are_validated_like_network_targets(req, why):
    r = move_request(load_config(), req)
    assert isinstance(r, str) and why in r


def test_scripts_are_validated(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[step]]\nt_s = 1.0\ncmd = "move"\n[[step]]\nt_s = 0.5\ncmd = "enable"\n')
    with pytest.raises(ScriptError, match="time order"):
        load_script(bad)
    bad.write_text('[[step]]\nt_s = 1.0\ncmd = "explode"\n')
    with pytest.raises(ScriptError, match=r"step\[0\].cmd"):
        load_script(bad)
