"""The paper's experiment on the embedded plant: both controllers stable, figures reproducible."""

import json
import math

import numpy as np
import pytest

from daemon.cli import main
from daemon.config import load_config
from daemon.control.controllers import ControllerKind
from daemon.experiments.compare import compare, run_one, summary
from daemon.experiments.gain_search import _evaluate


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def runs(cfg):
    return compare(cfg, "embedded")


@pytest.mark.parametrize("kind", [ControllerKind.PD, ControllerKind.AFC])
def test_both_controllers_track_and_settle(runs, cfg, kind):
    rec, m = runs[kind].recording, runs[kind].metrics
    e = cfg.experiments.compare
    target = e.start_m + e.distance_m
    tail = rec["t"] >= rec["t"][-1] - 0.2
    # Stable: at rest on the target within a few sensor counts, valve current not saturating.
    assert np.max(np.abs(rec["x"][tail] - target)) < 0.2e-3
    assert np.max(np.abs(rec["true_v"][tail])) < 5e-3
    assert m.peak_current_A < 0.9 * cfg.axes["x"].valve.rated_current_mA * 1e-3
    assert m.rms_position_m < 0.2e-3 and 0.0 <= m.lag_s <= e.max_lag_s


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
    assert set(out) == {"pd", "afc", "ratio_pos", "ratio_vel"}
    assert out["ratio_pos"] == pytest.approx(s["ratio_pos"])
    assert out["pd"]["rms_position_m"] == pytest.approx(runs[ControllerKind.PD].metrics.rms_position_m)
    assert out["ratio_pos"] == pytest.approx(out["pd"]["rms_position_m"] / out["afc"]["rms_position_m"])
    names = {p.name for p in tmp_path.iterdir()}
    assert {"compare_pd.csv", "compare_afc.csv", "compare_pd.mcap", "compare_afc.mcap", "fig16_tracking_pd.png",
            "fig18_position_error.png"} <= names
    header = (tmp_path / "compare_pd.csv").read_text().splitlines()[0]
    assert header.startswith("tick,t_s,x.desired_position_m,x.desired_velocity_m_per_s")
    # the MCAP beside it holds the same record under the same names (daemon/recording/channels.py)
    from daemon.recording.reader import load, mcap_summary

    m, c = load(tmp_path / "compare_pd.mcap"), load(tmp_path / "compare_pd.csv")
    n = len(c.axes["x"]["t_s"])
    assert n == runs[ControllerKind.PD].recording.n and mcap_summary(tmp_path / "compare_pd.mcap")["channels"][0][
        "messages"] == n
    for f in ("t_s", "position_m", "desired_position_m", "current_A", "true_position_m", "friction_N"):
        np.testing.assert_allclose(m.axes["x"][f], c.axes["x"][f], rtol=1e-8, atol=1e-15, err_msg=f)
    assert np.array_equal(m.axes["x"]["row"], np.arange(n))


def test_gain_search_disqualifies_a_limit_cycling_pd(cfg):
    """A PD with K1 = 4e4 mA/m limit-cycles on this plant (through the ~20 Hz mode the 30 Hz valve spool
    and the oil make) and is disqualified; the paper's Table II PD and the searched PD settle."""
    ringing = _evaluate((cfg, ControllerKind.PD, "embedded", (), (4.0e4, 2.5, 0.0), 0.25e-3, 0.15))
    paper = _evaluate((cfg, ControllerKind.PD, "embedded", (), (1.0e4, 110.0, 0.0), 0.25e-3, 0.15))
    tuned = _evaluate((cfg, ControllerKind.PD, "embedded", (), (2.0e4, 2.5, 0.0), 0.25e-3, 0.15))
    assert not ringing.settled and ringing.hold_ripple_m > 1e-3 and ringing.score == math.inf
    assert paper.settled and math.isfinite(paper.score)
    assert tuned.settled and tuned.score < 0.1e-3
