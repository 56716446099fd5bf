"""The hold's current budget (issue 14: <= 1 mA and <= 2 counts peak to peak, final error <= 2 counts):
the at-rest push and the AFC's acceleration term against the one-count flicker of the reading.

A target between two sensor counts leaves the reading of a resting rod flickering by one count. Before:
the at-rest push i_th*(|e| - dz)/dz followed the flicker (up to 2 mA per count), and the AFC's K3 term
read the static-friction force as acceleration on every flicker (v_hat = k_v*q = 10 mm/s, lam 0.5): in
the ten-minute real-time runs 1-2.4 % of the holds missed the 1 mA budget, here 36 (AFC) and 13 (PD)
of 344 judged windows in lockstep.
"""

from __future__ import annotations

import numpy as np
import pytest

from daemon.config import load_config
from daemon.control.axis import AxisControl
from daemon.control.certificate import plant_params_for
from daemon.control.controllers import ControllerKind, TrackingController
from daemon.control.gains import control_gains
from hal import SensorSample
from plant_emulator.embedded import fill_sample
from plant_emulator.model import AxisPlant

DT = 1e-3
Q = 25e-6  # one sensor count


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_a_one_count_flicker_at_rest_does_not_switch_the_push(cfg):
    """Rod brought within the deadzone, then the reading flickers between 0.6 and 1.6 counts short: the
    current moves by K1*q only (0.2 mA), not by the push (0.6 i_th = 1.2 mA). A rod resting beyond two
    counts is still pushed."""
    g = control_gains(cfg.axes["x"], ControllerKind.AFC, DT)
    c = TrackingController(g)
    x_d = 0.1
    c.compute(x_d, 0.01, 0.0, x_d - 3 * Q, 0.01, 0.0)  # a move: armed
    c.compute(x_d, 0.0, 0.0, x_d - 0.6 * Q, 0.0, 0.0)  # at rest within the deadzone
    cur = [c.compute(x_d, 0.0, 0.0, x_d - (0.6 + (k % 2)) * Q, 0.0, 0.0) for k in range(20)]
    assert max(cur) - min(cur) == pytest.approx(g.k1_A_per_m * Q, rel=1e-9)
    assert c.deadband_term_A == 0.0
    i = c.compute(x_d, 0.0, 0.0, x_d - 2.2 * Q, 0.0, 0.0)  # pushed off by more than two counts
    assert c.deadband_term_A == pytest.approx(g.threshold_current_A) and i > g.threshold_current_A


def test_the_afc_holds_as_the_pd_while_the_reference_rests(cfg):
    """v_d = 0: no K3 term whatever acc_hat says (desired-velocity mode of i_c); moving, eq. 36 as before."""
    g = control_gains(cfg.axes["x"], ControllerKind.AFC, DT)
    c = TrackingController(g)
    c.compute(0.1, 0.0, 0.0, 0.1, 0.01, 10.0)
    assert c.accel_term_A == 0.0
    c.compute(0.1, 0.05, 1.0, 0.1, 0.05, 10.0)
    assert c.accel_term_A == pytest.approx(g.k3_A_per_m_per_s2 * (1.0 - 10.0))


def _holds(cfg, kind, targets):
    """Each target from mid-stroke on the nonlinear plant in lockstep (the daemon's axis step); per
    0.1 s window from 0.16 s after the move's end (the fish run's holds are >= 0.26 s), the current's
    peak to peak (mA) and the error at the window's end (counts)."""
    pp = plant_params_for(cfg)
    out = []
    for j, x1 in enumerate(targets):
        ctl = AxisControl("x", cfg.axes["x"], DT, kind, in_position_tolerance_m=cfg.targets.in_position_tolerance_m)
        plant = AxisPlant(pp, seed=j, initial_position_m=0.15)
        s = SensorSample(axis="x")
        cur, err = [], []
        traj = None
        for k in range(1000):
            fill_sample(plant, s)  # seq k, the plant's time
            if k == 0:
                ctl.start(s, 0.0)
            if k == 200:
                traj = ctl.move_to(x1, k * DT)
            cur.append(ctl.step(s, k * DT))
            plant.step(cur[-1])
            err.append((x1 - ctl.position_m) / Q)
        c, e = np.array(cur), np.array(err)
        for w0 in np.arange(traj.t_end_s + 0.16, 0.9, 0.1):
            sl = slice(int(round(w0 / DT)), int(round(w0 / DT)) + 100)
            out.append(((c[sl].max() - c[sl].min()) * 1e3, abs(e[sl][-1])))
    return np.array(out)


@pytest.mark.parametrize("kind", [ControllerKind.AFC, ControllerKind.PD])
def test_holds_stay_within_the_current_budget(cfg, kind):
    rng = np.random.default_rng(3)
    targets = [round(0.15 + rng.choice([-1, 1]) * rng.uniform(2e-3, 30e-3), 6) for _ in range(40)]
    w = _holds(cfg, kind, targets)
    print(f"{kind.value}: {len(w)} windows, current p-p max {w[:, 0].max():.2f} mA, final error max "
          f"{w[:, 1].max():.2f} counts")
    assert w[:, 0].max() <= 1.0
    assert w[:, 1].max() <= 2.0 + 1e-6
