"""Late samples in closed loop: the daemon's axis step (observer + law) on the nonlinear plant in
lockstep, with the stale ticks a real-time loop sees (no new sample this tick, then one two or more
periods after the previous).

In real time against the emulator process the AFC reached its 35.7 mA limit on the paper move and lost
its lockstep edge (docs/results.md): the observer read a late sample's extra travel as speed and the
friction estimate turned that into acc_hat swings of tens of m/s^2, through K3 into the current.
"""

from __future__ import annotations

import numpy as np
import pytest

from daemon.config import load_config
from daemon.control.axis import AxisControl
from daemon.control.certificate import plant_params_for
from daemon.experiments.compare import law_gains
from hal import SensorSample
from plant_emulator.model import AxisPlant

DT = 1e-3
START_M, TARGET_M, DURATION_S = 0.125, 0.175, 0.5  # the paper's move ([experiments.compare])
HOLD_S = 0.3


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def plant_params(cfg):
    return plant_params_for(cfg)


def run(cfg, plant_params, law: str, stale=lambda k: False):
    """The move; ``stale(k)``: tick k gets no new sample. Returns (current, true error) over the move
    and 0.1 s after it."""
    kind, gains = law_gains(cfg, law)
    ctl = AxisControl("x", cfg.axes["x"], DT, kind, in_position_tolerance_m=cfg.targets.in_position_tolerance_m)
    ctl.set_gains(gains)
    plant = AxisPlant(plant_params, seed=1, initial_position_m=START_M)
    cal = plant.calibration
    s = SensorSample(axis="x")

    def sample(k):
        m = plant.measure()
        s.seq, s.t_s = k, k * DT
        s.position_m = cal.position_m(m.position_counts)
        s.p_head_Pa, s.p_rod_Pa = cal.pressure_Pa(m.p_head_counts), cal.pressure_Pa(m.p_rod_counts)

    sample(0)
    ctl.start(s, 0.0)
    n0, nm = round(HOLD_S / DT), round(DURATION_S / DT)
    n = n0 + nm + 100
    cur, err = np.zeros(n), np.zeros(n)
    for k in range(n):
        if k == n0:
            ctl.move_to(TARGET_M, k * DT, DURATION_S)
        if k < 100 or not stale(k):
            sample(k)
        cur[k] = ctl.step(s, k * DT)
        plant.step(cur[k])
        err[k] = ctl.trajectory.position_m - plant.position_m
    return cur[n0:], err[n0:]


PATTERNS = {
    "every 10th": lambda k: k % 10 == 0,
    "every 7th": lambda k: k % 7 == 0,
    "bursts of 3 in 20": lambda k: k % 20 < 3,
}


@pytest.mark.parametrize("law", ["afc", "pd"])
@pytest.mark.parametrize("pattern", list(PATTERNS), ids=list(PATTERNS))
def test_current_and_error_stay_as_without_late_samples(cfg, plant_params, law, pattern):
    """Through stale ticks (then a sample two or more periods after the last) the law's current stays
    within 1.5 mA of its peak without them (before: the AFC at its 35.7 mA limit, 12-19 mA above the
    jitter-free run; the PD 5-10 mA) and the RMS following error (true rod) within 10 %."""
    cur0, err0 = run(cfg, plant_params, law)
    cur, err = run(cfg, plant_params, law, PATTERNS[pattern])
    peak0, peak = np.max(np.abs(cur0)), np.max(np.abs(cur))
    rms0, rms = np.sqrt(np.mean(err0 ** 2)), np.sqrt(np.mean(err ** 2))
    print(f"{law} {pattern}: peak {peak0 * 1e3:.2f} -> {peak * 1e3:.2f} mA, RMS error {rms0 * 1e6:.1f} -> "
          f"{rms * 1e6:.1f} um")
    assert peak < peak0 + 1.5e-3
    assert rms < 1.10 * rms0


def test_a_stale_tick_predicts_the_position_for_the_law(cfg):
    """On a tick without a new sample the law sees the last position advanced at the held v_hat over its
    age, so the position term does not read the sample's age as following error (K1*v*dt: 1.5 mA at
    0.18 m/s); the supervision still sees the measured position."""
    kind, gains = law_gains(cfg, "afc")
    ctl = AxisControl("x", cfg.axes["x"], DT, kind, in_position_tolerance_m=cfg.targets.in_position_tolerance_m)
    speed = 0.18
    s = SensorSample(axis="x", seq=0, t_s=0.0, position_m=0.1)
    ctl.start(s, 0.0)
    terms = []
    for k in range(1, 300):
        t = k * DT
        if k % 50 != 0:  # every 50th tick is stale
            s.seq, s.t_s, s.position_m = k, t, 0.1 + speed * t
        ctl.trajectory = _ramp(0.1, speed)
        ctl.step(s, t)
        terms.append((k, ctl.controller.position_term_A, ctl.error_m))
    steady = [p for k, p, _ in terms if k > 100 and k % 50 not in (0, 1)]
    for k, p, e in terms:
        if k > 100 and k % 50 == 0:
            assert p == pytest.approx(np.mean(steady), abs=2e-5)  # 20 uA: 2.5 um of K1 e
            assert e == pytest.approx(speed * DT, rel=1e-6)  # the measured error shows the stale sample


class _ramp:
    """A reference at constant speed (what the law needs of a trajectory: ``evaluate`` and its outputs)."""

    t_end_s = float("inf")

    def __init__(self, x0_m: float, speed_m_per_s: float) -> None:
        self.x0, self.v = x0_m, speed_m_per_s
        self.position_m = x0_m
        self.velocity_m_per_s = speed_m_per_s
        self.accel_m_per_s2 = 0.0

    def evaluate(self, t_s: float) -> None:
        self.position_m = self.x0 + self.v * t_s
