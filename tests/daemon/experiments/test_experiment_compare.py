"""The paper's experiment on the embedded plant: the laws stable, figures reproducible, the comparison fair."""

import json

import numpy as np
import pytest

from daemon.cli import main
from daemon.config import load_config
from daemon.control.controllers import ControllerKind
from daemon.experiments.compare import compare, law_gains, run_one, summary
from daemon.experiments.compare_moves import PAPER_IDEAL_RMS_M, demanding_plan, ideal_response_rms_m
from daemon.experiments.gain_search import _evaluate


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def runs(cfg):
    return compare(cfg, "embedded")


@pytest.mark.parametrize("law", ["pd", "afc"])
def test_both_controllers_track_and_settle(runs, cfg, law):
    rec, m = runs[law].recording, runs[law].metrics
    e = cfg.experiments.compare
    target = e.start_m + e.distance_m
    tail = rec["t"] >= rec["t"][-1] - 0.2
    # Stable: at rest on the target within a few sensor counts, valve current not saturating.
    assert np.max(np.abs(rec["x"][tail] - target)) < 0.2e-3
    assert np.max(np.abs(rec["true_v"][tail])) < 5e-3
    assert m.peak_current_A < 0.9 * cfg.axes["x"].valve.rated_current_mA * 1e-3
    assert m.rms_position_m < 0.2e-3 and 0.0 <= m.lag_s <= e.max_lag_s
    assert 0.0 <= m.time_to_in_position_s < e.hold_after_s


def test_the_pd_is_given_the_same_feedforward_as_the_afc(cfg):
    """Fair comparison: the equal-effort PD gets the controller section's feed-forward and the AFC's
    own a_d term (K3 a_d) as acceleration feed-forward; the Table II PD differs only in K1, K2."""
    _, afc = law_gains(cfg, "afc")
    _, pd = law_gains(cfg, "pd")
    _, t2 = law_gains(cfg, "pd_table2")
    assert pd.k3_A_per_m_per_s2 == 0.0
    assert pd.accel_ff_A_per_m_per_s2 == pytest.approx(afc.accel_ff_A_per_m_per_s2 + afc.k3_A_per_m_per_s2)
    for g in (pd, t2):
        assert g.velocity_ff_A_per_m_per_s == afc.velocity_ff_A_per_m_per_s
        assert g.friction_ff_A_per_N == afc.friction_ff_A_per_N
        assert (g.threshold_current_A, g.deadband_error_band_m) == (afc.threshold_current_A, afc.deadband_error_band_m)
    assert (t2.k1_A_per_m, t2.k2_A_per_m_per_s) == pytest.approx((10.0, 0.110))
    assert t2.accel_ff_A_per_m_per_s2 == pd.accel_ff_A_per_m_per_s2


def test_the_demanding_move_is_as_demanding_as_the_papers(cfg):
    """Its ideal eq. 32 response has the paper's 0.047 mm by eq. 33, within the axis's limits."""
    plan = demanding_plan(cfg)
    assert ideal_response_rms_m(cfg, plan) == pytest.approx(PAPER_IDEAL_RMS_M, rel=0.02)
    lim = cfg.axes[cfg.experiments.compare.axis].limits
    assert 1.875 * abs(plan.target_m - plan.start_m) / plan.duration_s <= lim.velocity_m_per_s
    assert plan.target_m < plan.start_m and abs(plan.target_m - plan.start_m) >= 0.1  # a long move, retracting
    # the measure itself: a slower move is less demanding
    from dataclasses import replace

    assert ideal_response_rms_m(cfg, replace(plan, duration_s=2 * plan.duration_s)) < 0.6 * PAPER_IDEAL_RMS_M

def test_same_seed_gives_identical_runs_and_another_seed_differs(cfg):
    a = run_one(cfg, ControllerKind.AFC, "embedded")
    b = run_one(cfg, ControllerKind.AFC, "embedded")
    assert np.array_equal(a.recording["x"], b.recording["x"])
    assert np.array_equal(a.recording["current"], b.recording["current"])
    other = cfg.model_copy(update={"experiments": cfg.experiments.model_copy(
        update={"compare": cfg.experiments.compare.model_copy(update={"seed": 99})})})
    c = run_one(other, ControllerKind.AFC, "embedded")
    assert not np.array_equal(a.recording["p_head"], c.recording["p_head"])


def test_json_output_matches_the_metrics(runs, capsys, tmp_path):
    s = summary(runs)
    assert main(["experiment", "compare", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"move", "pd", "afc", "pd_table2", "ratio_pos", "ratio_vel", "ratio_pos_table2",
                        "ratio_vel_table2"}
    assert out["ratio_pos"] == pytest.approx(s["ratio_pos"])
    assert out["pd"]["rms_position_m"] == pytest.approx(runs["pd"].metrics.rms_position_m)
    assert out["ratio_pos"] == pytest.approx(out["pd"]["rms_position_m"] / out["afc"]["rms_position_m"])
    assert out["ratio_pos_table2"] == pytest.approx(out["pd_table2"]["rms_position_m"] / out["afc"]["rms_position_m"])
    assert out["afc"]["rms_position_counts"] == pytest.approx(out["afc"]["rms_position_m"] / 25e-6)
    names = {p.name for p in tmp_path.iterdir()}
    assert {"compare_pd.csv", "compare_afc.csv", "compare_pd.mcap", "compare_afc.mcap", "fig16_tracking_pd.png",
            "fig18_position_error.png"} <= names
    header = (tmp_path / "compare_pd.csv").read_text().splitlines()[0]
    assert header.startswith("tick,t_s,x.desired_position_m,x.desired_velocity_m_per_s")
    # the MCAP beside it holds the same record under the same names (daemon/recording/channels.py)
    from daemon.recording.reader import load, mcap_summary

    m, c = load(tmp_path / "compare_pd.mcap"), load(tmp_path / "compare_pd.csv")
    n = len(c.axes["x"]["t_s"])
    assert n == runs["pd"].recording.n and mcap_summary(tmp_path / "compare_pd.mcap")["channels"][0][
        "messages"] == n
    for f in ("t_s", "position_m", "desired_position_m", "current_A", "true_position_m", "friction_N"):
        np.testing.assert_allclose(m.axes["x"][f], c.axes["x"][f], rtol=1e-8, atol=1e-15, err_msg=f)
    assert np.array_equal(m.axes["x"]["row"], np.arange(n))


def test_gain_search_disqualifies_a_limit_cycling_pd(cfg):
    """A PD five times stiffer than the design rings on this plant (|z| > 1); the designed PD settles.
    (On the plant before issue 14's recalibration the Table II PD was the ringing one; it is certified now.)"""
    stiff = _evaluate((cfg, ControllerKind.PD, "embedded", (), (5.0e4, 33.33, 0.0), 0.25e-3, 0.15))
    designed = _evaluate((cfg, ControllerKind.PD, "embedded", (), (11300.0, 33.33, 0.0), 0.25e-3, 0.15))
    paper = _evaluate((cfg, ControllerKind.PD, "embedded", (), (1.0e4, 110.0, 0.0), 0.25e-3, 0.15))
    assert not stiff.settled and stiff.hold_ripple_m > 1e-3 and stiff.score == float("inf")
    assert designed.settled and designed.score < 0.1e-3
    assert paper.settled and paper.score < 0.2e-3
