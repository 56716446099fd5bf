"""The motion-plausibility check and reset's evidence, on synthetic samples and the lockstep plant.

``AxisSafety.check_motion`` is fed samples a device could deliver (frozen, stalled, moving, stale),
so each branch of the check and its stated thresholds are pinned down exactly; the lockstep plant
then shows the fault in the loop (same-tick safe output) and the false-trip margin of normal
moves, both controllers, heavier payloads and the near-limit move.
"""

from __future__ import annotations

import time

import pytest

from daemon.config import load_config
from daemon.control.controllers import ControllerKind
from daemon.runtime import faults as F
from daemon.runtime.api import TargetRequest
from daemon.runtime.daemon import Daemon
from daemon.runtime.faults import FaultCode, fault_message
from daemon.runtime.mailbox import Command, CommandKind
from daemon.runtime.safety import AxisSafety
from daemon.runtime.states import AxisState
from hal import AxisCalibration, SensorSample
from tests.daemon.runtime.test_runtime_loop import Tampering, enabled
from tests.support.config_refusal import assert_refused

pytestmark = pytest.mark.timeout(120)

RES_M = 25e-6
MISMATCH = int(FaultCode.POSITION_MOTION_MISMATCH)


@pytest.fixture
def cfg():
    return load_config()


class Feed:
    """Synthetic samples at 1 kHz into one ``AxisSafety``'s motion check."""

    def __init__(self, cfg, x_m: float = 0.15) -> None:
        self.safety = AxisSafety(cfg.axes["x"], AxisCalibration(), cfg.sample_period_s)
        self.s = SensorSample("x", 0, 0.0, round(x_m / RES_M), 0, 0, x_m, 3.2e6, 3.8e6, True, True, True)
        self.safety.check_motion(self.s, 0.0)  # the reference sample

    def step(self, current_A: float, *, dx_m: float = 0.0, p_head_Pa: float | None = None,
             p_rod_Pa: float | None = None, new: bool = True) -> int:
        s = self.s
        if new:
            s.seq += 1
            s.t_s += 0.001
        s.position_m += dx_m
        if p_head_Pa is not None:
            s.p_head_Pa = p_head_Pa
        if p_rod_Pa is not None:
            s.p_rod_Pa = p_rod_Pa
        return self.safety.check_motion(s, current_A)

    def until_fault(self, current_A: float, n: int, **kw) -> int:
        """Samples until the fault (its 1-based index), or 0 if none within ``n``."""
        for k in range(1, n + 1):
            if self.step(current_A, **kw):
                return k
        return 0


@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_frozen_position_with_flow_faults_at_the_derived_sample(cfg, sign):
    f = Feed(cfg)
    sf = cfg.axes["x"].safety
    i_A = sign * (sf.motion_current_mA + 10.0) * 1e-3  # 10 mA beyond the motion threshold
    # Each sample adds Kv_min * 10 mA * 1 ms = 40 um: 0.2 mm after 5 samples, so the 10 ms floor
    # decides: the 10th sample (whose travel counts 9 periods: the current of the reference
    # sample's tick acted during the first interval).
    per_sample_m = sf.motion_flow_gain_m_per_s_per_A * 10e-3 * 1e-3
    assert per_sample_m * 6 > sf.frozen_travel_counts * RES_M
    k = f.until_fault(i_A, 100)
    assert k == round(sf.frozen_time_s / 1e-3)
    assert f.safety.a == F.MISMATCH_FROZEN
    assert f.safety.b == pytest.approx(sign * per_sample_m * (k - 1))
    msg = fault_message(MISMATCH, f.safety.a, f.safety.b)
    assert "not one sensor count" in msg and f"{sign * per_sample_m * (k - 1) * 1e3:+.3f} mm" in msg


def test_small_flow_takes_the_travel_not_the_time(cfg):
    f = Feed(cfg)
    sf = cfg.axes["x"].safety
    # 1 mA beyond the threshold: 4 um per sample, 0.2 mm after 50 samples (51 with the reference's).
    k = f.until_fault((sf.motion_current_mA + 1.0) * 1e-3, 200)
    expected = sf.frozen_travel_counts * RES_M / (sf.motion_flow_gain_m_per_s_per_A * 1e-3 * 1e-3)
    assert k == pytest.approx(expected + 1, abs=1)


def test_no_fault_below_the_motion_threshold_or_with_counts_moving(cfg):
    sf = cfg.axes["x"].safety
    f = Feed(cfg)
    assert f.until_fault(0.99 * sf.motion_current_mA * 1e-3, 5000) == 0  # a hold's currents, seconds long
    f = Feed(cfg)
    # 20 mA with the sensor moving one count every 5 samples (5 mm/s, slower than the flow gives):
    # the travel restarts with each count, the time floor is never reached.
    for k in range(2000):
        assert f.step(0.020, dx_m=RES_M if k % 5 == 0 else 0.0) == 0
    assert f.safety.peak_trip_ratio < 1.0


def test_stalled_pressures_are_no_evidence_of_motion(cfg):
    """Draining chamber near tank: the rod may be stalled (load, obstacle): the frozen check counts
    nothing (and with the other chamber short of supply, it is no end-stop pattern either)."""
    f = Feed(cfg)
    assert f.until_fault(0.020, 2000, p_head_Pa=3.0e6, p_rod_Pa=0.5e6) == 0
    f = Feed(cfg)
    assert f.until_fault(-0.020, 2000, p_head_Pa=0.5e6, p_rod_Pa=3.0e6) == 0
    # The same currents with a free rod's pressures: the fault.
    assert Feed(cfg).until_fault(0.020, 100, p_head_Pa=3.0e6, p_rod_Pa=3.0e6) > 0


def test_stale_samples_accumulate_nothing_and_gaps_are_clipped(cfg):
    f = Feed(cfg)
    for _ in range(1000):  # the same sample again and again: no new evidence
        assert f.step(0.030, new=False) == 0
    assert f.safety.m_travel_m == 0.0
    f = Feed(cfg)
    f.s.t_s += 0.100  # a 100 ms gap before the next sample counts as one period of motion
    f.step(0.030)
    f.step(0.030)
    assert f.safety.m_still_s == pytest.approx(0.001 + 0.001)


@pytest.mark.parametrize("extended", [True, False])
def test_end_stop_pressure_pattern_mid_stroke_faults_after_its_time(cfg, extended):
    sf = cfg.axes["x"].safety
    f = Feed(cfg)
    hi, lo = 7.0e6, 0.05e6
    ph, pr = (hi, lo) if extended else (lo, hi)
    # No current: the frozen check has no evidence; only the pattern speaks.
    k = f.until_fault(0.0, 200, p_head_Pa=ph, p_rod_Pa=pr)
    assert k == round(sf.end_stop_pattern_time_s / 1e-3) + 1
    assert f.safety.a == (F.MISMATCH_END_STOP_EXTENDED if extended else F.MISMATCH_END_STOP_RETRACTED)
    assert f.safety.b == pytest.approx(0.15)
    assert ("extended" if extended else "retracted") in fault_message(MISMATCH, f.safety.a, f.safety.b)
    # At that end of the stroke the pattern is the end stop's: no fault.
    end_m = cfg.axes["x"].mechanics.stroke_m - 0.001 if extended else 0.001
    f = Feed(cfg, end_m)
    assert f.until_fault(0.0, 500, p_head_Pa=ph, p_rod_Pa=pr) == 0
    # The pattern towards the other end with the rod at this one is no end stop either.
    f = Feed(cfg, end_m)
    assert f.until_fault(0.0, 500, p_head_Pa=pr, p_rod_Pa=ph) > 0


def test_frozen_sensor_in_the_loop_faults_with_safe_output_in_the_same_tick(cfg):
    """The issue's reproduction on the lockstep plant: enabled at 0.15 m, x frozen, move to 0.148."""
    d, b = enabled(cfg, 100)
    held = {}

    def freeze(samples):
        s = samples[0]
        held.setdefault("x", (s.position_counts, s.position_m))
        s.position_counts, s.position_m = held["x"]

    b.on_read = freeze
    x0 = b.inner.plants[0].position_m
    d.start_loop()
    assert d.submit_target(TargetRequest("a", {"x": 0.148})).accepted
    deadline = time.monotonic() + 10.0
    while d.loop.slots[0].state != AxisState.FAULT:
        assert time.monotonic() < deadline, "no fault: the rod runs away undetected"
        time.sleep(0.001)
    time.sleep(0.2)  # simulated time runs on: the rod comes to rest with the valve safe
    d.close()
    slot = d.loop.slots[0]
    assert slot.fault_code == MISMATCH and slot.fault_a == F.MISMATCH_FROZEN
    w = b.written
    fault_tick = next(k for k in range(1, len(w)) if w[k - 1][0][1] and not w[k][0][1])
    assert all(not en for _, en in w[fault_tick]), w[fault_tick]  # both axes safe in that very tick
    assert all(not en for row in w[fault_tick:] for _, en in row)  # and from then on
    travel_m = abs(b.inner.plants[0].position_m - x0)
    assert 0.1e-3 < travel_m < F.MOTION_MISMATCH_TRAVEL_BOUND_M  # it did run (frozen), not far


def _session(cfg, moves, kind: ControllerKind, plant_set=(), hold_s: float = 0.5):
    b = Tampering(list(cfg.axes), {"plant_set": list(plant_set)} if plant_set else {}, cfg.sample_period_s)
    d = Daemon(cfg, b)
    d.open()
    loop = d.loop
    for _ in range(2):
        loop.tick(loop.clock.wait_next())
    for sl in loop.slots:
        sl.ctrl.select(kind)
    loop.post(Command(CommandKind.ENABLE, -1))
    loop.tick(loop.clock.wait_next())
    d.start_loop()
    try:
        for tg in moves:
            r = d.submit_target(TargetRequest("m", tg))
            assert r.accepted, r
            t_end = loop.t_s + r.planned_duration_s + hold_s
            while loop.t_s < t_end and all(s.state != AxisState.FAULT for s in loop.slots):
                time.sleep(0.002)
        return [(sl.name, AxisState(sl.state), sl.fault_code, sl.safety) for sl in loop.slots]
    finally:
        d.close()


# Each axis to within 1 mm of one soft limit, across the whole stroke to the other, a 2.5 mm step
# back, with holds between (the near-limit move, both directions, a small step, rest).
MOVES = [{"x": 0.011, "y": 0.289}, {"x": 0.289, "y": 0.011}, {"x": 0.2865, "y": 0.0135}]


@pytest.mark.parametrize("kind,plant_set", [
    (ControllerKind.PD, ()),
    (ControllerKind.AFC, ("load.moving_mass_kg=60", "friction.coulomb_N=250")),
], ids=["pd", "afc-60kg-friction"])
def test_normal_moves_keep_a_margin_of_two_against_the_motion_check(cfg, kind, plant_set):
    """No fault, and each statistic stays under half its threshold (measured worst: 0.40 of the
    frozen check, 6 ms of the pattern's 50 ms, with AFC and a 60 kg payload; more cases, real time
    included, in ``python -m bench supervision``)."""
    for name, state, code, sf in _session(cfg, MOVES, kind, plant_set, hold_s=0.3):
        print(f"\n{kind.value} {plant_set} {name}: frozen check {sf.peak_trip_ratio:.2f} of its threshold "
              f"(travel alone {sf.peak_travel_ratio:.2f}), end-stop pattern {sf.peak_pattern_s * 1e3:.1f} ms")
        assert state != AxisState.FAULT and code == 0, (name, FaultCode(code).label)
        assert sf.peak_trip_ratio < 0.5
        assert sf.peak_pattern_s < 0.25 * cfg.axes[name].safety.end_stop_pattern_time_s


def test_reset_needs_fresh_samples_and_pressures_in_range_for_the_filter_time(cfg):
    sf = AxisSafety(cfg.axes["x"], AxisCalibration(), cfg.sample_period_s)
    s = SensorSample("x", 0, 0.0, 6000, 0, 0, 0.15, 3.2e6, 3.8e6, True, True, True)
    t = 0.0
    for _ in range(30):  # healthy
        s.seq += 1
        t += 0.001
        s.t_s = t
        assert sf.check_sensors(s, t) == 0
    # Supply lost (both chambers drain), observed while latched in FAULT.
    s.p_head_Pa, s.p_rod_Pa = 0.1e6, 0.2e6
    for _ in range(50):
        s.seq += 1
        t += 0.001
        sf.observe(s, t)
    assert sf.check_reset(s, t) == int(FaultCode.PRESSURE_RANGE) and sf.a == F.PRESSURE_SUPPLY_LOST
    # Back: refused until in range for pressure_fault_time_s of fresh samples, then accepted.
    s.p_head_Pa, s.p_rod_Pa = 3.2e6, 3.8e6
    refused = 0
    while True:
        s.seq += 1
        t += 0.001
        if not sf.check_reset(s, t):
            break
        assert sf.a == F.PRESSURE_SETTLING, fault_message(FaultCode.PRESSURE_RANGE, sf.a, sf.b)
        assert "fresh samples" in fault_message(FaultCode.PRESSURE_RANGE, sf.a, sf.b)
        refused += 1
    assert refused == round(cfg.axes["x"].safety.pressure_fault_time_s / 0.001)
    # A sample stuck in time (no new seq beyond the stale time-out): refused as stale.
    t += 2 * cfg.axes["x"].safety.stale_timeout_s
    assert sf.check_reset(s, t) == int(FaultCode.SENSOR_STALE)


@pytest.mark.parametrize("sets,path", [
    (["axis_defaults.safety.stall_drain_pressure_Pa=3e6"], "axes.x.safety.stall_drain_pressure_Pa"),
    (["axis_defaults.safety.motion_current_mA=40"], "axes.x.safety.motion_current_mA"),
    (["axis_defaults.safety.motion_flow_gain_m_per_s_per_A=1e-9"], "axes.x.safety.motion_flow_gain_m_per_s_per_A"),
    (["axis_defaults.safety.frozen_travel_counts=100000"], "axes.x.safety.frozen_travel_counts"),
    (["axis_defaults.safety.frozen_time_s=inf"], "axes.x.safety.frozen_time_s"),
    (["axis_defaults.safety.end_stop_pattern_time_s=nan"], "axes.x.safety.end_stop_pattern_time_s"),
])
def test_a_config_that_would_switch_the_motion_check_off_is_refused(sets, path):
    assert_refused(sets, path)
