"""check-config refuses what would crash ``run`` or switch supervision off (issue 10, defect 5), and
checks the HAL backend's own options with the code start-up runs (issue 12, item 3).

Every refusal is ``field.path: reason`` lines, exit 2, no traceback. The property test generates
bad and good values for the config's numbers: a config that validates must start on the embedded
plant, take an enable and a small move, never write a non-finite or out-of-range current, and
keep its supervision armed (a frozen sensor is still caught as stale in time)."""

from __future__ import annotations

import copy
import math
import re
import time
import tomllib

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import hal
from daemon.app import check_config
from daemon.cli import main
from daemon.config import (
    AxisConfig,
    ConfigError,
    DaemonConfig,
    LoopConfig,
    default_config_path,
    load_config,
    parse_config,
    validate_hal,
)
from daemon.net.config import TargetPolicy
from daemon.runtime.api import TargetRequest
from daemon.runtime.daemon import Daemon, DaemonError
from daemon.runtime.faults import FaultCode
from daemon.runtime.states import AxisState

pytestmark = pytest.mark.timeout(120)

DEFAULT = str(default_config_path())
_LINE = re.compile(r"^  [A-Za-z0-9_.()\[\]-]+: \S.*$")


def _check(capsys, *sets: str) -> tuple[int, list[str]]:
    argv = ["check-config", DEFAULT]
    for s in sets:
        argv += ["--set", s]
    rc = main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.splitlines()
    if rc == 2:
        assert lines[0].endswith(": INVALID")
        for line in lines[1:]:
            assert _LINE.match(line), line  # every error is "field.path: reason"
    return rc, lines[1:]


# -- the reproductions of defect 5 ------------------------------------------------------------------
@pytest.mark.parametrize("sets, path", [
    (["axis_defaults.pd.k1_mA_per_m=inf"], "axes.x.pd.k1_mA_per_m"),
    (["axis_defaults.controller.threshold_current_mA=inf"], "axes.x.controller.threshold_current_mA"),
    (['machine="**"'], "machine"),
    (["targets.soft_limit_margin_m=0.2"], "targets.soft_limit_margin_m"),
    (["loop.telemetry_rows=1e9"], "loop.telemetry_rows"),
    (["hal.backend=emulator", "hal.options.port=abc"], "hal.options.port"),
    (["axis_defaults.safety.stale_timeout_s=inf"], "axes.x.safety.stale_timeout_s"),
    (["axis_defaults.safety.following_error_m=1e9"], "axes.x.safety.following_error_m"),
    (["axis_defaults.safety.max_speed_m_per_s=inf"], "axes.x.safety.max_speed_m_per_s"),
    (["axis_defaults.safety.pressure_min_Pa=nan"], "axes.x.safety.pressure_min_Pa"),
    (["axis_defaults.safety.soft_limit_margin_m=1e9"], "axes.x.safety.soft_limit_margin_m"),
    (["axis_defaults.safety.pressure_min_Pa=20e6", "axis_defaults.safety.pressure_max_Pa=-1e6"],
     "axes.x.safety.pressure_max_Pa"),
    # inside each field's own range, refused by the checks between fields
    (["axis_defaults.safety.pressure_min_Pa=13e6"], "axes.x.safety.pressure_min_Pa"),
    (["axis_defaults.safety.soft_limit_margin_m=0.05"], "axes.x.safety.soft_limit_margin_m"),
    (["targets.soft_limit_margin_m=0.1", "axis_defaults.limits.soft_min_m=0.1",
      "axis_defaults.limits.soft_max_m=0.2"], "targets.soft_limit_margin_m"),
    (["loop.telemetry_rows=1000000"], "loop.telemetry_rows"),
    (["axis_defaults.safety.max_speed_m_per_s=0.2"], "axes.x.safety.max_speed_m_per_s"),
    (["axis_defaults.controller.threshold_current_mA=30"], "axes.x.controller.threshold_current_mA"),
    (["axis_defaults.safety.stale_timeout_s=0.001"], "axes.x.safety.stale_timeout_s"),
    (["axis_defaults.limits.soft_max_m=0.35"], "axes.x.limits.soft_max_m"),
    (["loop.busy_wait_s=0.002"], "loop.busy_wait_s"),
    (["axis_defaults.safety.following_error_m=0.03", "axis_defaults.limits.soft_min_m=0.1",
      "axis_defaults.limits.soft_max_m=0.12"], "axes.x.safety.following_error_m"),
    (['machine="line 1"'], "machine"),
    (['machine="a/b"'], "machine"),
    (["hal.backend=nope"], "hal.backend"),
])
def test_check_config_refuses_with_the_field_path(capsys, sets, path):
    rc, lines = _check(capsys, *sets)
    assert rc == 2
    assert any(line.startswith(f"  {path}: ") for line in lines), lines


def test_unknown_backend_lists_every_backend(capsys):
    rc, lines = _check(capsys, "hal.backend=nope")
    assert rc == 2 and "available: can, embedded, emulator" in lines[0]


def test_a_design_move_too_short_to_be_one_is_refused(capsys):
    # Found by the property test below: 1e-300 s validated and divided by zero in the gain design.
    rc, lines = _check(capsys, "axis_defaults.design.design_move_duration_s=1e-300")
    assert rc == 2 and any(line.startswith("  axes.x.design.design_move_duration_s: ") for line in lines), lines


def test_a_config_path_that_is_not_a_readable_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path)  # a directory
    assert info.value.errors == [("(file)", "Is a directory")]
    assert main(["check-config", str(tmp_path)]) == 2


def test_run_refuses_what_check_config_refuses(capsys):
    assert main(["run", "--set", "hal.backend=emulator", "--set", "hal.options.port=abc", "--duration-s", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "  hal.options.port: " in err and "Traceback" not in err
    assert main(["run", "--set", "axis_defaults.safety.stale_timeout_s=inf", "--duration-s", "0.1"]) == 2
    assert "  axes.x.safety.stale_timeout_s: Input should be a finite number" in capsys.readouterr().err


def test_shipped_configs_pass(tmp_path, capsys):
    assert _check(capsys)[0] == 0
    # The machine example names zenoh.json5 beside itself (packaged with it, installed with it).
    hw = str(default_config_path().parent / "hardware.example.toml")
    assert main(["check-config", hw]) == 0
    zconf = tmp_path / "zenoh.json5"
    zconf.write_text('{ mode: "client" }\n')
    assert main(["check-config", hw, "--set", f'zenoh.config_file="{zconf}"']) == 0
    # A relative path is taken beside the config that names it, not in the working directory.
    (tmp_path / "machine.toml").write_text('[zenoh]\nconfig_file = "zenoh.json5"\n')
    assert load_config(tmp_path / "machine.toml").zenoh.config_file == str(zconf)
    assert main(["check-config", hw, "--set", f'zenoh.config_file="{tmp_path}/missing.json5"']) == 2
    assert f"  zenoh.config_file: Zenoh config file {tmp_path}/missing.json5 does not exist" in capsys.readouterr().err


@pytest.mark.parametrize("sets, path", [
    (['zenoh.listen=["bogus"]'], "zenoh.listen"),
    (['zenoh.connect=["tcp/127.0.0.1:99999"]'], "zenoh.connect"),
    (['zenoh.daemon_id="ABC"'], "zenoh.daemon_id"),
    (["loop.cpus=[-1]"], "loop.cpus.0"),
    (["loop.helper_cpus=[0]"], "loop.helper_cpus"),  # with no loop.cpus to keep off
    (["loop.cpus=[1]", "loop.helper_cpus=[0, 1]"], "loop.helper_cpus"),  # sharing the loop's CPU
    (["loop.helper_cpus=[]"], "loop.helper_cpus"),
])
def test_zenoh_and_loop_settings_start_up_would_refuse(capsys, sets, path):
    rc, lines = _check(capsys, *sets)
    assert rc == 2 and any(line.startswith(f"  {path}: ") for line in lines), lines


# -- issue 12 item 3: the backends' own option checks, the same in check-config and at start-up ------
BAD_HAL_OPTIONS = [
    ("embedded", {"sede": 3}, "hal.options.sede"),
    ("embedded", {"seed": "x"}, "hal.options.seed"),
    ("embedded", {"plant_set": ["friction.colomb_N=3"]}, "hal.options.plant_set"),
    ("embedded", {"plant_set": ["friction.viscous_N_s_per_m=inf"]}, "hal.options.plant_set"),
    ("embedded", {"plant_config": "/nonexistent/plant.toml"}, "hal.options.plant_config"),
    ("embedded", {"initial_position_m": 2.0}, "hal.options.initial_position_m"),
    ("embedded", {"initial_position_m": {"z": 0.1}}, "hal.options.initial_position_m"),
    ("emulator", {"port": "abc"}, "hal.options.port"),
    ("emulator", {"port": 70000}, "hal.options.port"),
    ("emulator", {"timeout_ms": 0}, "hal.options.timeout_ms"),
    ("emulator", {"timeout_ms": math.inf}, "hal.options.timeout_ms"),
    ("emulator", {"bogus": 1}, "hal.options.bogus"),
    ("emulator", {"calibration": {"position_resolution_m": -1}}, "hal.options.calibration.position_resolution_m"),
    ("emulator", {"calibration": {"x": {"nope": 1}}}, "hal.options.calibration.x.nope"),
    ("can", {"interface": "virtual", "bitrate": 500_000}, "hal.options.bitrate"),  # bus load over 100 %
    ("can", {"interface": "virtual", "axes": {"x": {"valve": {"node_id": 0}}}}, "hal.options.axes.x.valve.node_id"),
    ("can", {"interface": "virtual", "axes": {"x": {"position": {"node_id": 1}}}},
     "hal.options.axes.x.position.node_id"),
    ("can", {"interface": "virtual", "bogus": 1}, "hal.options.bogus"),
    ("can", {"interface": "virtual", "axes": {"x": {"p_head": {"decimal_digits": 3}}}}, "hal.options.axes.x.p_head"),
    ("can", {"interface": "socketcand"}, "hal.options.host"),
    ("can", {"interface": "virtual", "lockstep": True}, "hal.options.lockstep_timeout_ms"),
    ("can", {"interface": "virtual", "activate_timeout_ms": 5}, "hal.options.activate_timeout_ms"),
    ("can", {"interface": "virtual", "port": "abc"}, "hal.options.port"),
    ("can", {"interface": "virtual", "pdo_timeout_ms": math.nan}, "hal.options.pdo_timeout_ms"),
]


@pytest.mark.parametrize("backend, options, path", BAD_HAL_OPTIONS)
def test_bad_hal_options_refused_at_start_up_and_by_check_config_with_the_same_path(tmp_path, capsys,
                                                                                    backend, options, path):
    cfg = parse_config({"hal": {"backend": backend, "options": options}})
    # Start-up (what `hydrotrack run` does after loading the config): the backend refuses.
    with pytest.raises(DaemonError) as exc:
        Daemon(cfg).open()
    assert f"{path}: " in str(exc.value)
    # check-config names the same field.
    assert any(p == path for p, _ in validate_hal(cfg)), validate_hal(cfg)
    with pytest.raises(ConfigError) as cexc:
        check_config(cfg, "t")
    assert any(p == path for p, _ in cexc.value.errors)


def test_check_config_cli_checks_hal_options_of_a_file(tmp_path, capsys):
    f = tmp_path / "can.toml"
    f.write_text('[hal]\nbackend = "can"\n[hal.options]\ninterface = "virtual"\nbitrate = 500000\n')
    assert main(["check-config", str(f)]) == 2
    err = capsys.readouterr().err
    assert "  hal.options.bitrate: this configuration needs" in err and "%" in err


# -- property test: whatever validates, starts and stays supervised ---------------------------------
def _numeric_leaves(model: type, prefix: str) -> list[tuple[str, float | int]]:
    out = []
    for name, f in model.model_fields.items():
        ann = f.annotation
        sub = getattr(ann, "model_fields", None)
        if sub is not None:
            out += _numeric_leaves(ann, f"{prefix}{name}.")
            continue
        default = f.default
        if isinstance(default, bool):
            continue
        if isinstance(default, (int, float)):
            out.append((f"{prefix}{name}", default))
        elif default is None and ("float" in str(ann) or "int" in str(ann)) and "list" not in str(ann):
            out.append((f"{prefix}{name}", 1.0))
    return out


_BASE = tomllib.loads(default_config_path().read_text())
_SKIP = {"loop.rt_priority", "loop.helper_priority"}  # real-time set-up: not used by a lockstep run
FIELDS = ([(f"axis_defaults.{p}", d) for p, d in _numeric_leaves(AxisConfig, "")]
          + [(f"loop.{p}", d) for p, d in _numeric_leaves(LoopConfig, "") if f"loop.{p}" not in _SKIP]
          + [(f"targets.{p}", d) for p, d in _numeric_leaves(TargetPolicy, "")]
          + [("sample_period_s", 0.001)])
_BAD = [0.0, -1.0, 1e9, -1e9, math.inf, -math.inf, math.nan, 1e-300]


@st.composite
def mutations(draw) -> dict[str, float | int]:
    picks = draw(st.lists(st.sampled_from(FIELDS), min_size=1, max_size=3, unique_by=lambda f: f[0]))
    out = {}
    for path, default in picks:
        ref = default if default else 1.0
        kind = draw(st.sampled_from(["bad", "near", "near", "near", "near", "far", "any"]))
        if kind == "bad":
            v = draw(st.sampled_from(_BAD))
        elif kind == "near":  # near the default: mostly good configs, so many examples run
            v = ref * draw(st.floats(0.5, 2.0))
        elif kind == "far":
            v = ref * draw(st.floats(0.01, 100.0))
        else:
            v = draw(st.floats(allow_nan=True, allow_infinity=True))
        if isinstance(default, int) and math.isfinite(v) and abs(v) < 1e12:
            v = int(v)
        out[path] = v
    return out


def _apply(data: dict, muts: dict) -> dict:
    data = copy.deepcopy(data)
    for path, v in muts.items():
        node = data
        *parents, leaf = path.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return data


class _Recorder:
    """Wraps the embedded backend: records every command written; can freeze axis 0's samples."""

    def __init__(self, inner):
        self.inner = inner
        self.nonfinite = 0
        self.max_abs_A = 0.0
        self.freeze_seq = None

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def read(self):
        samples = self.inner.read()
        if self.freeze_seq is not None:
            samples[0].seq = self.freeze_seq
        return samples

    def write(self, commands):
        for c in commands:
            if not math.isfinite(c.current_A):
                self.nonfinite += 1
            self.max_abs_A = max(self.max_abs_A, abs(c.current_A) if math.isfinite(c.current_A) else 0.0)
        self.inner.write(commands)


def _wait_loop_time(d: Daemon, t_s: float, wall_s: float = 10.0) -> None:
    deadline = time.monotonic() + wall_s
    while d.loop.t_s < t_s and d.loop_alive and time.monotonic() < deadline:
        time.sleep(0.001)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)
@given(mutations())
@example({"axis_defaults.limits.velocity_m_per_s": 1e-300})  # once validated, then overflowed in the planner
def test_any_config_that_validates_starts_and_stays_supervised(muts):
    try:
        cfg = check_config(parse_config(_apply(_BASE, muts)), "generated")
    except ConfigError as exc:
        assert exc.errors and all(isinstance(p, str) and p and isinstance(r, str) and r for p, r in exc.errors)
        return
    run_and_supervise(cfg)


#: What a frozen position sensor may legitimately trip first (all of them: safe output, same tick).
_FROZEN_SENSOR_FAULTS = {FaultCode.SENSOR_STALE, FaultCode.POSITION_MOTION_MISMATCH, FaultCode.FOLLOWING_ERROR,
                         FaultCode.VALVE_SATURATED}


def run_and_supervise(cfg: DaemonConfig) -> None:
    backend = hal.create(cfg.hal.backend, list(cfg.axes), cfg.hal.options, cfg.sample_period_s)
    rec = _Recorder(backend)
    d = Daemon(cfg, rec)  # the daemon's own start-up path, on the lockstep plant
    try:
        d.open()
    except DaemonError as err:
        assert str(err)  # a clean refusal is allowed; an exception of another type is not
        return
    try:
        for slot in d.loop.slots:  # every threshold the supervision compares with can be reached
            s, ax = slot.safety, cfg.axes[slot.name]
            for attr in ("stale_timeout_s", "max_speed_m_per_s", "x_min_m", "x_max_m", "following_error_m",
                         "p_min_Pa", "p_max_Pa", "p_sum_min_Pa", "saturation_time_s"):
                assert math.isfinite(getattr(s, attr)), attr
            assert 0.0 <= s.x_min_m < s.x_max_m <= ax.mechanics.stroke_m  # soft-limit fault inside the stroke
            assert s.following_error_m < ax.limits.soft_max_m - ax.limits.soft_min_m
            assert s.max_speed_m_per_s > ax.limits.velocity_m_per_s
            assert s.p_min_Pa < s.p_max_Pa and s.p_sum_min_Pa < 2 * s.p_max_Pa
            assert s.stale_timeout_s <= 1.0 and s.saturation_time_s <= 10.0
        d.start_loop()
        _wait_loop_time(d, 0.02)
        d.command("enable")
        x0 = d.loop.slots[0].ctrl.position_m
        lim = cfg.axes["x"].limits
        goal = min(max(x0 + 0.005, lim.soft_min_m + 0.01), lim.soft_max_m - 0.01)
        t0 = d.loop.t_s
        d.submit_target(TargetRequest("prop", {"x": goal}))  # accepted or refused: both are clean
        _wait_loop_time(d, t0 + 0.25)
        assert d.loop_error is None, repr(d.loop_error)
        assert d.loop_alive
        d.stop_loop()
        assert rec.nonfinite == 0
        limit_A = max(ax.valve.rated_current_mA for ax in cfg.axes.values()) * 1e-3
        assert rec.max_abs_A <= limit_A * (1 + 1e-9)
        # Supervision still armed: freeze axis 0's sensor; a fault within the stale time-out (+2
        # ticks). Stale is the check that must fire; an aggressive but valid gain set (K2 2750 with a
        # slow velocity filter, seed 9) may reach following_error a tick before it, which is the same
        # safe output: the fault must be one a frozen sensor explains.
        slot = d.loop.slots[0]
        if slot.state != AxisState.FAULT:
            rec.freeze_seq = rec.inner.read()[0].seq
            n = math.ceil(cfg.axes["x"].safety.stale_timeout_s / cfg.sample_period_s) + 2
            for _ in range(n):
                d.loop.tick(d.loop.clock.wait_next())
                if slot.state == AxisState.FAULT:
                    break
            assert slot.state == AxisState.FAULT and slot.fault_code in _FROZEN_SENSOR_FAULTS, slot.fault_code
    finally:
        d.close()


def test_property_helper_catches_a_config_with_supervision_off():
    """The checks of the property test bite: a config built past validation with an infinite
    stale time-out (what check-config used to approve) fails them."""
    cfg = load_config()
    ax = cfg.axes["x"].model_copy(update={"safety": cfg.axes["x"].safety.model_copy(
        update={"stale_timeout_s": math.inf})})
    bad = cfg.model_copy(update={"axes": {**cfg.axes, "x": ax}})
    with pytest.raises(AssertionError):
        run_and_supervise(bad)
