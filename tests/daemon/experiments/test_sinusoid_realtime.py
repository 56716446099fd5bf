"""The sinusoid experiments run in real time against the emulator process, from the telemetry row.

The convergence experiment is the strictest of the three: its reference observer runs off the rows
(the x, F_a and sample intervals the live observer used, read by pin name) and must agree with the
live one until the reset, which the reference makes inside the tick.
"""

from __future__ import annotations

import numpy as np
import pytest

from daemon.config import load_config
from daemon.experiments import convergence as CV
from daemon.experiments import observer_online as OO
from daemon.experiments.session import ExperimentRefused

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def cfg():
    return load_config(None)


def test_convergence_runs_in_real_time_from_the_telemetry_row(cfg, started_emulators):
    s = cfg.experiments.convergence.model_copy(update={"cycles": 1, "reset_at_s": 1.0, "settle_s": 0.2})
    r = CV.run(cfg, s, "emulator", quiet=True, realtime=True)
    (p,) = started_emulators
    assert p.proc.poll() is not None  # the emulator started for the run is stopped
    assert "--lockstep" not in p.args
    sig, dt, k = r.signals, cfg.sample_period_s, r.reset_index
    assert not r.has_truth and np.all(np.isnan(sig["true_x"]))  # no truth paired in real time
    assert sig.n == sig.capacity
    np.testing.assert_allclose(np.diff(sig["t"]), dt, atol=1e-9)  # every deadline, on the grid
    move = slice(r.move_start_index, r.move_end_index)
    # the reference pins x_d, v_d, a_d of each row are the sinusoid at that tick's (jittered) time:
    # a_d = w^2 (c - x_d) and (x_d - c)^2 + (v_d / w)^2 = A^2 hold whatever the time was
    w = 2 * np.pi / s.period_s
    inside = slice(r.move_start_index + 1, r.move_end_index - 1)  # at rest (a_d = 0) on either side
    xd, vd, ad = sig["x_d"][inside], sig["v_d"][inside], sig["a_d"][inside]
    np.testing.assert_allclose(ad, w * w * (s.center_m - xd), atol=1e-9)
    np.testing.assert_allclose(np.hypot(xd - s.center_m, vd / w), s.amplitude_m, atol=1e-9)
    assert np.ptp(xd) == pytest.approx(2 * s.amplitude_m, rel=1e-3)
    assert np.sqrt(np.mean((sig["x"][move] - sig["x_d"][move]) ** 2)) < 3e-3
    assert np.corrcoef(sig["x"][move], sig["x_d"][move])[0, 1] > 0.99
    # the reset happened in the tick at reset_at_s, to the reset value
    assert k is not None and sig["t"][k] == pytest.approx(s.reset_at_s, abs=1.5 * dt)
    assert sig["coulomb_param_hat"][k] == s.reset_value_N
    # the twin observer, fed from the rows, is the live one until the reset...
    before = slice(r.move_start_index, k)
    est = sig["coulomb_param_hat"][before]
    assert np.ptp(est) > 10.0  # a live estimate that moved (not a constant copied twice)
    np.testing.assert_allclose(sig["coulomb_param_ref"][before], est, atol=1e-6)
    # ... and the reset one converges back to it as eq. 12 predicts with the live velocity
    summary = CV.analyse(r)
    meas, pred_live = summary["measured_time_to_fraction_s"], summary["predicted_time_to_fraction_live_velocity_s"]
    assert meas is not None and pred_live is not None
    assert 0.0 < meas < 0.5 and 0.7 < meas / pred_live < 1.4
    assert abs(summary["estimate_before_reset_N"]) > 10.0


def test_observer_online_in_real_time_estimates_the_velocity(cfg, started_emulators):
    s = cfg.experiments.observer.model_copy(update={"cycles": 1, "settle_s": 0.2})
    r = OO.run(cfg, s, "emulator", quiet=True, realtime=True)
    assert len(started_emulators) == 1 and started_emulators[0].proc.poll() is not None
    sig = r.signals
    move = slice(r.move_start_index, r.move_end_index)
    # the live velocity estimate (the row's velocity pin) follows the reference velocity; by the median,
    # since a loop stalled by the machine's load spikes the estimate on the few ticks after it
    v_pk = s.amplitude_m * 2 * np.pi / s.period_s
    assert np.median(np.abs(sig["v_hat"][move] - sig["v_d"][move])) < 0.1 * v_pk
    assert np.max(sig["v_hat"][move]) > 0.5 * v_pk and np.min(sig["v_hat"][move]) < -0.5 * v_pk
    assert np.all((sig["static_weight"] >= 0.0) & (sig["static_weight"] <= 1.0))
    assert np.any(sig["static_weight"][move] == 0.0) and np.any(sig["static_weight"][move] > 0.0)
    summary = OO.analyse(r)
    assert not summary["has_truth"] and "truth" not in summary
    assert summary["velocity_lag_live_vs_offline_s"] <= 0.02


def test_real_time_on_a_lockstep_backend_is_refused(cfg):
    with pytest.raises(ExperimentRefused, match="--realtime: the 'embedded' backend runs in lockstep"):
        OO.run(cfg, cfg.experiments.observer, "embedded", quiet=True, realtime=True)
