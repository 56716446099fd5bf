"""One tick for the service and the experiments; HAL capabilities declared, not probed.

- every experiment's ticks are the daemon's ``ControlLoop.tick`` (no other path writes to the backend);
- the loop's own features the experiments use: open-loop current mode, gain override, the fault
  channel, telemetry rows of the sample the tick used;
- the HAL contract's optional capabilities and their defaults; ``hal.open_backend`` starting (and
  stopping) the emulator for a run;
- experiments in real time against the emulator process, and refused where they need lockstep;
- no code in ``daemon/`` or ``bench/`` branches on a backend's name or probes a backend's attributes.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

import hal
from daemon.config import load_config
from daemon.control.axis import AxisControl
from daemon.control.controllers import ControllerKind
from daemon.experiments import compare as C
from daemon.experiments import observer_offline as OF
from daemon.experiments import quasistatic as QS
from daemon.experiments.session import ExperimentRefused, SineCurrent, experiment_options
from daemon.runtime.faults import FaultCode
from daemon.runtime.loop import ControlLoop
from daemon.runtime.mailbox import ApplyMove, Command, CommandKind
from daemon.runtime.states import AxisState
from daemon.runtime.telemetry import AXIS_FIELDS, HEAD_FIELDS
from daemon.timing.clock import LockstepClock
from hal import SensorSample, ValveCommand
from plant_emulator.embedded import EmbeddedBackend

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[3]
BACKEND_NAME = re.compile(r'"(embedded|emulator|can)"')
# a name compared, tested for membership or switched on
BRANCHING = re.compile(r'==|!=|\bif\b|\belif\b|\bcase\b|\bin\b\s*[(\[{]|frozenset|set\(')
PROBES = re.compile(r'getattr\((self\.|loop\.)?backend|subscribe_truth|status_bits|__getattr__|control\("status"\)'
                    r'|from hal import wire|\.plants\b|hal\.create\(')


@pytest.fixture(scope="module")
def cfg():
    return load_config(None)


def _sources():
    for top in ("daemon", "bench"):
        for p in sorted((ROOT / top).rglob("*.py")):
            for n, line in enumerate(p.read_text().splitlines(), 1):
                yield p.relative_to(ROOT), n, line


def test_no_backend_name_is_branched_on_outside_hal_and_the_emulator():
    """``grep -rnE '"(embedded|emulator|can)"' daemon/ bench/``: none used for branching."""
    hits = [f"{p}:{n}: {line.strip()}" for p, n, line in _sources()
            if BACKEND_NAME.search(line) and BRANCHING.search(line)]
    assert not hits, "backend names branched on (ask the backend's declared capabilities):\n" + "\n".join(hits)


def test_no_backend_is_probed_past_its_contract():
    hits = [f"{p}:{n}: {line.strip()}" for p, n, line in _sources() if PROBES.search(line)]
    assert not hits, "backends probed or opened past hal.open_backend:\n" + "\n".join(hits)


# -- the contract's optional capabilities --------------------------------------------------------------

class _Minimal(hal.HalBackend):
    name = "test-minimal"

    def open(self):
        self.is_open = True

    def read(self):
        return ()

    def write(self, commands):
        pass

    def safe(self):
        pass

    def close(self):
        self.is_open = False
        self._release()

    def calibration(self, axis):
        return hal.AxisCalibration()


def test_optional_capabilities_have_harmless_defaults():
    b = _Minimal(["x", "y"], {}, 1e-3)
    assert not b.lockstep and not b.takes_plant_options and not _Minimal.spawns_for({})
    assert tuple(b.truth()) == () and tuple(b.faults()) == ("", "") and tuple(b.plant_faults()) == ("", "")
    assert b.status() == {} and b.counters == {}
    assert b.reset_faults() is None
    with pytest.raises(hal.HalStateError, match="no lockstep stepping"):
        b.advance()
    closed = []
    b.own(lambda: closed.append(1))
    b.close()
    b.close()
    assert closed == [1]  # what the opener started is released once


def test_in_process_plant_declares_truth_and_stepping(cfg):
    b = hal.open_backend("embedded", list(cfg.axes), {"seed": 1}, cfg.sample_period_s)
    try:
        assert b.takes_plant_options and b.lockstep
        truth = b.truth()
        assert [t.axis for t in truth] == list(cfg.axes) and truth is b.truth()  # the same objects
        b.write([ValveCommand(a, 0.01) for a in cfg.axes])
        s = b.read()[0]
        assert truth[0].t_s == pytest.approx(s.t_s) and truth[0].current_A == 0.01
        assert abs(truth[0].position_m - s.position_m) <= 25e-6  # the same instant, one count apart
        b.advance()
        assert b.read()[0].t_s == pytest.approx(2 * cfg.sample_period_s)
    finally:
        b.close()


def test_open_backend_starts_and_owns_the_emulator_process(cfg, started_emulators):
    b = hal.open_backend("emulator", list(cfg.axes), {"spawn": {"seed": 3, "initial_position_m": 0.1}},
                         cfg.sample_period_s)
    try:
        assert len(started_emulators) == 1 and b.lockstep
        assert b.read()[0].position_m == pytest.approx(0.1, abs=25e-6)
        assert b.truth()[0].position_m == pytest.approx(0.1, abs=1e-9)
        assert tuple(b.plant_faults()) == ("", "") and b.status()["counters"]["watchdog_trips"] == 0
    finally:
        b.close()
    (p,) = started_emulators
    assert p.proc.poll() is not None
    with pytest.raises(ProcessLookupError):
        os.kill(p.pid, 0)


def test_open_backend_refuses_a_spawn_no_one_offers_and_bad_plant_options(cfg, started_emulators):
    with pytest.raises(hal.HalConfigError, match="cannot start an emulator"):
        hal.open_backend("embedded", list(cfg.axes), {"spawn": {}}, cfg.sample_period_s)
    with pytest.raises(hal.HalOpenError, match="unknown plant option"):
        hal.open_backend("emulator", list(cfg.axes), {"spawn": {"sed": 1}}, cfg.sample_period_s)
    assert not started_emulators


# -- the loop's features the experiments use -------------------------------------------------------------

def _loop(cfg, backend=None):
    b = backend or hal.open_backend("embedded", list(cfg.axes), {"seed": 1}, cfg.sample_period_s)
    clock = LockstepClock(cfg.sample_period_s)
    loop = ControlLoop(cfg, b, clock)

    def tick():
        loop.tick(clock.wait_next())

    tick()  # INIT -> DISABLED
    return loop, tick


def _command(loop, tick, kind, axis=-1, arg=None) -> Command:
    cmd = Command(kind, axis, arg)
    loop.post(cmd)
    tick()
    assert cmd.done
    return cmd


def test_telemetry_rows_carry_the_pressures_of_the_sample_the_tick_used(cfg):
    """A lockstep write() updates the samples in place to the next instant; the row must not mix them."""
    loop, tick = _loop(cfg)
    assert _command(loop, tick, CommandKind.ENABLE).ok
    loop.post(Command(CommandKind.OPEN_LOOP, 0, SineCurrent(loop.t_s, 0.004, 0.05)))  # pressures move
    base = len(HEAD_FIELDS)
    k_ph, k_pr = base + AXIS_FIELDS.index("p_head_Pa"), base + AXIS_FIELDS.index("p_rod_Pa")
    moved = 0
    for _ in range(50):
        s = loop.backend.read()[0]
        used, t_used = (s.p_head_Pa, s.p_rod_Pa), s.t_s
        tick()
        rows, _cursor, lost = loop.telemetry.read(loop.telemetry.written - 1)
        assert lost == 0
        assert (rows[-1, k_ph], rows[-1, k_pr]) == used
        # The sample the tick used was updated in place to the next instant, and on most ticks its
        # pressures moved (one count of quantisation may hold them): the row had a wrong value to take.
        now = loop.slots[0].sample
        assert now.t_s > t_used
        moved += (now.p_head_Pa, now.p_rod_Pa) != used
    assert moved >= 40  # 49 of 50 on the seeded plant


def test_open_loop_mode_drives_a_preset_current_and_hands_back_a_hold(cfg):
    ax = AxisControl("x", cfg.axes["x"], cfg.sample_period_s,
                     in_position_tolerance_m=cfg.targets.in_position_tolerance_m)
    s = SensorSample("x", seq=0, t_s=0.0, position_m=0.1, position_valid=True, p_head_valid=True, p_rod_valid=True)
    ax.start(s, 0.0)
    lim = ax.controller.gains.current_limit_A
    ax.open_loop = SineCurrent(0.0, 10 * lim, 4.0)  # far beyond the limit: clamped like the controller's output
    assert ax.step(s, 1.0) == lim and ax.error_m == 0.0
    assert ax.step(s, 3.0) == -lim

    loop, tick = _loop(cfg)
    r = _command(loop, tick, CommandKind.OPEN_LOOP, 0, SineCurrent(0.0, 1e-3, 1.0))
    assert not r.ok and "open loop starts from an enabled axis" in r.reason  # not enabled
    assert loop.slots[0].ctrl.open_loop is None and r.result == {"x": "unchanged"}
    assert _command(loop, tick, CommandKind.ENABLE).ok
    src = SineCurrent(loop.t_s + cfg.sample_period_s, 2e-3, 0.2)
    assert _command(loop, tick, CommandKind.OPEN_LOOP, 0, src).ok
    for _ in range(30):
        tick()
        assert loop.commands[0].current_A == pytest.approx(src.current_at(loop.t_s)) and loop.commands[0].enable
    ctrl = loop.slots[0].ctrl
    move = ApplyMove(0, (0,), (ctrl.plan(0.2, loop.t_s),), loop.t_s, ((0, loop.slots[0].gen),))
    loop.post(move)
    tick()
    assert move.done and not move.ok and "open loop" in move.reason  # no reference to take over
    assert _command(loop, tick, CommandKind.OPEN_LOOP, 0, None).ok
    slot = loop.slots[0]
    assert slot.ctrl.open_loop is None and slot.state == AxisState.ENABLED
    assert slot.ctrl.trajectory.position_m == pytest.approx(slot.ctrl.position_m, abs=1e-3)  # holds where it was


def test_gain_override_is_taken_at_rest_and_refused_while_moving(cfg):
    loop, tick = _loop(cfg)
    assert _command(loop, tick, CommandKind.ENABLE).ok
    ctrl = loop.slots[0].ctrl
    g = ctrl.controller.gains
    new = type(g)(g.kind, 2 * g.k1_A_per_m, g.k2_A_per_m_per_s, g.k3_A_per_m_per_s2, g.threshold_current_A,
                  g.deadband_error_band_m, g.current_limit_A)
    assert _command(loop, tick, CommandKind.GAINS, 0, new).ok and ctrl.controller.gains is new
    ctrl.follow(ctrl.plan(ctrl.position_m + 0.02, loop.t_s + cfg.sample_period_s))
    tick()
    assert loop.slots[0].state == AxisState.MOVING
    r = _command(loop, tick, CommandKind.GAINS, 0, g)
    assert not r.ok and "MOVING" in r.reason and ctrl.controller.gains is new


class _ReportsFault(EmbeddedBackend):
    name = "test-fault-channel"
    fault = ""

    def faults(self):
        return (self.fault, "")


def test_the_backend_fault_channel_latches_hal_device_in_the_same_tick(cfg):
    b = _ReportsFault(list(cfg.axes), {"seed": 1}, cfg.sample_period_s)
    b.open()
    loop, tick = _loop(cfg, b)
    assert _command(loop, tick, CommandKind.ENABLE).ok
    b.fault = "valve spool jammed"
    tick()
    slot = loop.slots[0]
    assert slot.state == AxisState.FAULT and slot.fault_code == FaultCode.HAL_DEVICE
    assert slot.fault_detail == "valve spool jammed"
    assert not any(c.enable for c in loop.commands)  # every valve safe in that tick
    b.close()


# -- the experiments on the loop ------------------------------------------------------------------------

def test_an_experiment_writes_only_through_the_loops_tick(cfg, monkeypatch):
    ticks, writes = [0], [0]
    tick, write = ControlLoop.tick, EmbeddedBackend.write

    def counting_tick(self, t_s):
        ticks[0] += 1
        tick(self, t_s)

    def counting_write(self, commands):
        writes[0] += 1
        write(self, commands)

    monkeypatch.setattr(ControlLoop, "tick", counting_tick)
    monkeypatch.setattr(EmbeddedBackend, "write", counting_write)
    run = C.run_one(cfg, ControllerKind.PD, "embedded")
    assert run.recording.n == int(round(C.MovePlan.from_experiment(cfg.experiments.compare).total_s
                                        / cfg.sample_period_s)) + 1
    assert writes[0] == ticks[0] > run.recording.n


def test_compare_runs_in_real_time_against_the_emulator_process(cfg, started_emulators):
    """--realtime: the emulator started in real time, the loop on its own thread, rows from the ring."""
    run = C.run_one(cfg, ControllerKind.PD, "emulator", realtime=True)
    (p,) = started_emulators
    assert p.proc.poll() is not None
    assert p.info.get("lockstep") is False or "--lockstep" not in p.args
    rec, e = run.recording, cfg.experiments.compare
    t = rec["t"]
    assert np.all(np.diff(t) > 0) and t[-1] - t[0] == pytest.approx(C.MovePlan.from_experiment(e).total_s, abs=0.01)
    assert abs(rec["x"][-1] - (e.start_m + e.distance_m)) < 0.5e-3  # got there and holds
    assert np.all(np.isnan(rec["true_v"]))  # no truth paired in real time: the off-line differentiator
    assert 0.0 < run.metrics.rms_position_m < 0.5e-3


def test_real_time_is_refused_where_the_backend_needs_lockstep(cfg):
    with pytest.raises(ExperimentRefused, match="--realtime: the 'embedded' backend runs in lockstep"):
        C.run_one(cfg, ControllerKind.PD, "embedded", realtime=True)
    with pytest.raises(ExperimentRefused, match="--realtime: the 'embedded' backend runs in lockstep"):
        OF.run(cfg, cfg.experiments.observer, "embedded", quiet=True, realtime=True)


def test_quasistatic_runs_open_loop_in_real_time_from_the_telemetry_ring(cfg, started_emulators):
    s = cfg.experiments.quasistatic.model_copy(update={"period_s": 2.0, "settle_s": 0.2})
    r = QS.run(cfg, s, "emulator", quiet=True, realtime=True)
    assert len(started_emulators) == 1 and started_emulators[0].proc.poll() is not None
    sig = r.signals
    assert r.guard is None and not r.has_truth
    n = round(2.0 / cfg.sample_period_s)
    assert sig.n == n and r.held_rows < 0.5 * n  # every deadline of the period; skipped ones held
    t, i = sig["t"], sig["current"]
    np.testing.assert_allclose(np.diff(t), cfg.sample_period_s)
    # the loop's open-loop mode followed the preset reference (up to the loop's wake jitter)
    amp_A = s.amplitude_mA * 1e-3
    assert np.corrcoef(i, amp_A * np.sin(2 * np.pi * t / s.period_s))[0, 1] > 0.99
    assert np.max(np.abs(i)) <= amp_A + 1e-12 and np.max(i) > 0.95 * amp_A and np.min(i) < -0.95 * amp_A
    assert np.ptp(sig["x"]) > 1e-3  # and the axis moved with it
    assert QS.analyse(r)["held_rows"] == r.held_rows


def test_an_axis_enabled_on_its_first_sample_is_judged_in_that_tick(cfg):
    """ENABLE before the first tick (a lockstep experiment's start): enabled on that sample, and the
    sensor checks judge it in the same tick, with no start-up grace."""
    b = hal.open_backend("embedded", list(cfg.axes), {"seed": 1}, cfg.sample_period_s)
    first = b.read()[0]
    clock = LockstepClock(cfg.sample_period_s, sim_time_s=lambda: first.t_s)  # the plant's time
    loop = ControlLoop(cfg, b, clock)
    loop.post(Command(CommandKind.ENABLE))
    loop.tick(clock.wait_next())
    assert loop.t_s == 0.0 and loop.states() == (AxisState.ENABLED,) * len(cfg.axes)
    assert all(c.enable for c in loop.commands)
    loop.tick(clock.wait_next())
    # each tick at the plant's time of the sample it read (the sample object now holds the next one)
    assert loop.t_s == pytest.approx(cfg.sample_period_s, abs=1e-15) and first.t_s == loop.t_s + cfg.sample_period_s
    b.close()

    bad = _ReportsFault(list(cfg.axes), {"seed": 1}, cfg.sample_period_s)
    bad.open()
    bad.fault = "valve spool jammed"
    clock = LockstepClock(cfg.sample_period_s)
    loop = ControlLoop(cfg, bad, clock)
    loop.post(Command(CommandKind.ENABLE))
    loop.tick(clock.wait_next())  # well inside the start-up time-out: no grace once enabling was asked for
    assert loop.slots[0].state == AxisState.FAULT and not any(c.enable for c in loop.commands)
    bad.close()


def test_the_cli_takes_realtime_and_says_why_it_cannot(capsys):
    from daemon.cli import main
    from daemon.exit_codes import FAILED  # refused: the table's "refused or failed"

    assert main(["experiment", "compare", "--realtime", "--json"]) == FAILED
    assert "--realtime: the 'embedded' backend runs in lockstep" in capsys.readouterr().err
    assert main(["experiment", "observer-offline", "--hal", "embedded", "--realtime", "--no-out", "--quiet"]) == FAILED
    assert "refused: --realtime: the 'embedded' backend runs in lockstep" in capsys.readouterr().err


def test_experiment_options_keep_a_configured_plant_set_string_whole():
    """``--plant-set`` adds to the configured overrides; one configured string is one override."""
    cfg = load_config(None, ['hal.options.plant_set="load.moving_mass_kg=40"'])
    opts = experiment_options(cfg, cfg.hal.backend, ["friction.coulomb_N=250"], 1, None)
    assert opts["plant_set"] == ["load.moving_mass_kg=40", "friction.coulomb_N=250"]
