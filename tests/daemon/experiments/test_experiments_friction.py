"""The commissioning experiments on the embedded plant: they recover the plant's true friction.

The truth comes from the plant's own parameters (``config/plant.toml``, which the daemon never
reads) and, sample for sample, from the plant's ground truth that the backend exposes:

- breakaway force: the LuGre static force ``friction.static_N`` (drawn per stroke with a 4 % spread);
- Coulomb level and viscous slope: ``friction.coulomb_N``, ``friction.viscous_N_s_per_m``;
- threshold current: the spool's metering edge opens when the current, less the torque motor's
  play (``valve.hysteresis_fraction`` of the rated current), passes the overlap
  (``valve.lap_fraction`` of the spool stroke), i.e. at (lap + play) * rated current; on the
  falling side it closes again at (lap - play) * rated current.

The experiments run shortened (a 20 s quasi-static period instead of 100 s, two or three sinusoid
periods) with the same physics; the CLI defaults are the paper's settings.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import hal
from daemon.cli import main
from daemon.config import Hal, load_config
from daemon.control.gains import design, design_move_speeds
from daemon.experiments import convergence as CV
from daemon.experiments import near_limit as NL
from daemon.experiments import observer_offline as OF
from daemon.experiments import observer_online as ON
from daemon.experiments import quasistatic as QS
from daemon.experiments.outputs import summary_path, write_summary
from daemon.experiments.session import ExperimentAborted, ExperimentRefused
from plant_emulator.deadband import threshold_current_A
from plant_emulator.embedded import EmbeddedBackend
from plant_emulator.friction import steady_state_friction_N
from plant_emulator.params import load_plant_params

pytestmark = pytest.mark.timeout(120)

P = load_plant_params()
FS_N, FC_N, VISCOUS = P.friction.static_N, P.friction.coulomb_N, P.friction.viscous_N_s_per_m
PLAY_A = P.valve.hysteresis_fraction * P.valve.rated_current_A
# the breakaway force against the valve's null pressure gain, per direction (plant_emulator.deadband)
I_TH_TRUE_A = {s: threshold_current_A(P, FS_N, s) for s in (1, -1)}
# on the falling side the play holds the spool open until the current is two play widths below the
# current that holds the (near-static, these speeds are below the Stribeck velocity) friction
I_STOP_TRUE_A = {s: I_TH_TRUE_A[s] - 2.0 * PLAY_A for s in (1, -1)}


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def _with(cfg, table: str, **update):
    return getattr(cfg.experiments, table).model_copy(update=update)


@pytest.fixture(scope="module")
def qs(cfg):
    r = QS.run(cfg, _with(cfg, "quasistatic", period_s=20.0), "embedded", quiet=True)
    return r, QS.analyse(r)


@pytest.fixture(scope="module")
def offline(cfg):
    # Coulomb and viscous are fitted above 0.12 m/s, on a wider sinusoid (peak 0.245 m/s): with the plant's
    # Stribeck velocity of 0.05 m/s the static-friction excess and its slope have not died out at the
    # config's 0.05 m/s (77 N, -2.4 kN s/m); at 0.12 m/s they have (0.7 N, -30 N s/m). That sinusoid
    # is above the service's 0.20 m/s planning limit (which keeps current to spare for feedback on
    # every plant variant), within the plant's 0.27 m/s top speed: this run raises the limit to 0.25.
    fast = load_config(overrides=["axis_defaults.limits.velocity_m_per_s=0.25"])
    r = OF.run(fast, _with(fast, "observer", cycles=3, amplitude_m=0.078, coulomb_min_speed_m_per_s=0.12),
               "embedded", quiet=True)
    return r, OF.analyse(r)


@pytest.fixture(scope="module")
def conv(cfg):
    r = CV.run(cfg, _with(cfg, "convergence", cycles=3), "embedded", quiet=True)
    return r, CV.analyse(r)


# -- quasi-static (Figs. 7-9) ------------------------------------------------------------------------

def test_quasistatic_recovers_threshold_current_and_breakaway_per_direction(qs):
    r, s = qs
    assert s["complete"] and [d["sign"] for d in s["directions"]] == [1, -1]
    for d in s["directions"]:
        m, tr = d["measured"], d["truth"]
        assert m["moved"], d["direction"]
        # i_th within 20 % of the breakaway against the pressure gain, breakaway within 15 % of the LuGre
        # static force
        assert m["threshold_current_A"] == pytest.approx(I_TH_TRUE_A[d["sign"]], rel=0.20), d["direction"]
        assert m["breakaway_N"] == pytest.approx(FS_N, rel=0.15), d["direction"]
        # and close to what the plant really did in that stroke (same definitions on the true signals)
        assert m["threshold_current_A"] == pytest.approx(tr["threshold_current_A"], rel=0.03)
        assert m["breakaway_N"] == pytest.approx(tr["breakaway_N"], rel=0.03)
        assert m["breakaway_N"] == pytest.approx(tr["breakaway_raw_N"], rel=0.05)
        # the deadband: nothing moves below the threshold, and the motion stops at a lower current
        # (the valve's play keeps the spool open on the falling side): the current hysteresis of Fig. 7
        assert 0.0 < m["stop_current_A"] < m["threshold_current_A"]
        assert m["stop_current_A"] == pytest.approx(I_STOP_TRUE_A[d["sign"]], rel=0.20)
        assert m["stop_current_A"] == pytest.approx(tr["stop_current_A"], rel=0.05)
        # sliding at quasi-static speed: below breakaway, far above Coulomb (these speeds are under the
        # Stribeck velocity), and on the plant's steady-state Stribeck curve at that speed
        v = m["sliding_speed_m_per_s"]
        assert FC_N < m["sliding_friction_N"] < m["breakaway_N"]
        expect = steady_state_friction_N(v, FC_N, FS_N, P.friction.stribeck_velocity_m_per_s, VISCOUS)
        assert m["sliding_friction_N"] == pytest.approx(expect, rel=0.10)
        # the hysteresis between the accelerating and decelerating branches, as the truth has it
        assert m["friction_hysteresis_N"] == pytest.approx(tr["friction_hysteresis_N"], rel=0.2, abs=2.0)
    # ... visible in at least one direction: at these few mm/s the friction sits on the flat top of
    # the Stribeck curve (Stribeck velocity 0.05 m/s), where the bristle lag makes little hysteresis
    assert max(d["measured"]["friction_hysteresis_N"] for d in s["directions"]) > 2.0
    # below the threshold nothing moved: over the first half-cycle until i_th the axis stayed at rest
    sig = r.signals
    pre = sig["t"] < s["directions"][0]["measured"]["motion_start_s"]
    # (bar the contacts' pre-sliding and the creep as the force nears breakaway: under half the 0.5 mm of
    # gross motion; without a spool lap the force, and with it the pre-sliding, grows from 0 mA on)
    assert np.ptp(sig["x"][pre]) <= 0.5 * s["settings"]["motion_threshold_m"]
    # eq. 34's single i_th is the mean of the two directions
    th = s["threshold_current_by_direction_A"]
    assert s["threshold_current_A"] == pytest.approx(0.5 * (th["positive"] + th["negative"]))
    # Fig. 9: the inertial force is negligible against the applied force
    assert s["inertial_to_applied_force_rms_ratio"] < 0.01


def test_quasistatic_outputs_csv_plots_and_json(qs, tmp_path):
    r, s = qs
    paths = QS.write_outputs(r, s, tmp_path)
    names = {p.name for p in paths}
    assert {"quasistatic_x.csv", "quasistatic_x.mcap", "fig07_quasistatic_response_x.png",
            "fig08_friction_velocity_x.png", "fig09_inertial_force_x.png", "quasistatic_x_summary.json"} == names
    header = (tmp_path / "quasistatic_x.csv").read_text().splitlines()[0].split(",")
    # the channel table's names (daemon/recording/channels.py), as every recording's
    assert {"tick", "t_s", "x.current_A", "x.position_m", "x.p_head_Pa", "x.p_rod_Pa", "x.force_N",
            "x.true_friction_N", "x.v_offline_m_per_s", "x.f_friction_offline_N"} <= set(header)
    rows = (tmp_path / "quasistatic_x.csv").read_text().count("\n") - 1
    assert rows == r.signals.n
    for p in paths:
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    js = json.loads((tmp_path / "quasistatic_x_summary.json").read_text())
    assert js["threshold_current_A"] == pytest.approx(s["threshold_current_A"])
    assert js["experiment"] == "quasistatic" and "quasistatic_x.csv" in js["files"]


def test_quasistatic_half_cycle_that_only_creeps_is_analysed_not_a_crash():
    """A half-cycle whose gross motion is a slow creep, never faster than the onset velocity (seen with
    ``--plant-set friction.static_N=150`` on a 4 % lap plant): the analysis used to index an empty
    array (IndexError). It reports the motion as a creep, with no threshold, stop or breakaway."""
    n, dt = 2000, 1e-3
    t = np.arange(n) * dt
    cur = 2.5e-3 * np.sin(np.pi * t / (n * dt))
    v = np.full(n, 1e-4)  # 0.1 mm/s: below the 0.2 mm/s onset velocity throughout
    x = 0.15 + np.cumsum(v) * dt  # ... yet 0.2 mm in all, beyond a 0.1 mm gross-motion threshold
    f = np.full(n, 300.0)
    m = QS._direction(1, 0, n, t, cur, x, v, f, 0.1e-3, 2e-4, dt)
    assert m["moved"] is False and m["threshold_current_A"] is None
    assert "creep" in m["note"]
    assert m["creep_m"] == pytest.approx(x[-1] - x[0], rel=1e-9)


def test_quasistatic_guard_stops_the_run_before_the_allowed_excursion_is_left(cfg):
    s = _with(cfg, "quasistatic", period_s=20.0, max_excursion_m=0.004)
    r = QS.run(cfg, s, "embedded", quiet=True)
    summ = QS.analyse(r)
    assert not summ["complete"] and "guard" in summ["guard"]
    x = r.signals["x"]
    assert r.signals.n < int(s.period_s / cfg.sample_period_s)
    assert x.max() <= s.start_m + s.max_excursion_m + 25e-6  # stopped at the first sample beyond
    assert x.max() > s.start_m + s.max_excursion_m - 25e-6  # ... and not before it got there


# -- the observer experiments (Figs. 10-13) --------------------------------------------------------

def test_observer_offline_recovers_coulomb_and_viscous_friction(offline):
    _, s = offline
    for name in ("positive", "negative"):
        assert s["coulomb_by_direction_N"][name] == pytest.approx(FC_N, rel=0.15), name
        assert s["viscous_by_direction_N_s_per_m"][name] == pytest.approx(VISCOUS, rel=0.25), name
        # a constant-Coulomb observer absorbs the viscous part at the run's speeds: above F_c
        assert s["friedland_park_level_by_direction_N"][name] > s["coulomb_by_direction_N"][name]
        assert s["coulomb_relative_error"][name] == pytest.approx(0.0, abs=0.05)  # vs this run's truth
    e = s["rms_error_vs_true_friction_N"]
    assert all(math.isfinite(v) for v in e.values())
    # while sliding the estimate follows the friction within a few percent of it; the whole-run
    # figure includes the stick at the reversals that a Coulomb observer does not model
    assert e["friedland_park_estimate_sliding"] < 0.15 * FC_N < e["friedland_park_estimate"]
    # the paper's observations: a lag, and flat peaks (the axis dwells at each reversal)
    assert 0.0 < s["tracking_lag_s"] < 0.05 and s["dwell_at_reversals_s"] > 0.01


def test_convergence_matches_eq12_and_eq14(conv, cfg):
    r, s = conv
    p = r.observer
    assert s["reset_at_s"] == pytest.approx(cfg.experiments.convergence.reset_at_s, abs=1e-3)
    t_m, t_live = s["measured_time_to_fraction_s"], s["predicted_time_to_fraction_live_velocity_s"]
    assert t_m is not None and t_live is not None
    # eq. 12 with the velocity the observer saw describes the measured decay (Euler vs exp, 1 ms steps)
    assert t_m == pytest.approx(t_live, rel=0.10, abs=2e-3)
    # the desired velocity (eq. 21) is optimistic at a reversal: the axis dwells before it moves
    assert s["measured_over_predicted"] > 1.0
    # eq. 14, computed here from its definition over one period of the desired velocity
    one = (r.signals["t"] >= 0) & (r.signals["t"] < r.settings.period_s)
    pole = -p.friction_gain * p.friction_exponent / p.mass_kg * np.mean(
        np.abs(r.signals["v_d"][one]) ** (p.friction_exponent - 1))
    assert s["eq14_pole_rad_s"] == pytest.approx(pole, rel=1e-9)
    assert s["eq14_time_to_fraction_s"] == pytest.approx(math.log(1 / 0.0067) / -pole)
    # once converged the reset estimate is as good as the one never reset
    e = s["rms_error_vs_true_friction_N"]
    assert e["after_convergence"] == pytest.approx(e["reference_observer_same_span"], abs=1.0)


def test_observer_online_live_estimates_against_offline_and_truth(cfg):
    r = ON.run(cfg, _with(cfg, "observer", cycles=2), "embedded", quiet=True)
    s = ON.analyse(r)
    kv = r.observer.velocity_gain_rad_s
    # the first-order velocity filter lags by about 1/k_v
    assert abs(s["truth"]["velocity_lag_live_s"] - 1.0 / kv) <= 1.5e-3
    assert s["velocity_lag_live_vs_offline_s"] == pytest.approx(s["truth"]["velocity_lag_live_s"], abs=1e-3)
    t = s["truth"]
    assert t["rms_velocity_offline_m_per_s"] < t["rms_velocity_live_m_per_s"] < 0.05 * 0.05 * 2 * math.pi / 2.0
    assert t["rms_friction_live_sliding_N"] < 0.25 * FC_N
    assert math.isfinite(t["rms_acceleration_live_m_per_s2"])
    # the live Coulomb level agrees with the off-line observer's on the same run
    off = OF.analyse(r)
    for name in ("positive", "negative"):
        assert s["friction_level_live_by_direction_N"][name] == pytest.approx(
            off["friedland_park_level_by_direction_N"][name], rel=0.05)


def test_near_limit_lengthens_the_move_and_comes_within_the_distance_of_both_limits(cfg):
    s = cfg.experiments.near_limit
    lim = cfg.axes[s.axis].limits
    plan, info = NL.plan(cfg, s)
    d = lim.soft_max_m - lim.soft_min_m - 2 * s.approach_m
    need = max(1.875 * d / lim.velocity_m_per_s, math.sqrt(10 * math.sqrt(3) / 3 * d / lim.accel_m_per_s2))
    assert plan.duration_s == pytest.approx(max(need, cfg.experiments.compare.duration_s))
    assert plan.duration_s > cfg.experiments.compare.duration_s  # lengthened as the velocity limit requires
    runs, _, info = NL.run(cfg, s, "embedded", quiet=True)
    summ = NL.summary(cfg, s, "embedded", runs, info)
    for k in ("pd", "afc"):
        m = summ[k]
        assert not m["left_soft_limits"]
        assert 0.0 < m["closest_to_lower_soft_limit_m"] < s.approach_m + 0.3e-3
        assert 0.0 < m["closest_to_upper_soft_limit_m"] < s.approach_m + 0.3e-3
        assert m["rms_position_m"] < 1e-3
    assert summ["ratio_pos"] == pytest.approx(summ["pd"]["rms_position_m"] / summ["afc"]["rms_position_m"])


# -- refusals -------------------------------------------------------------------------------------

def test_refuses_a_requested_motion_that_would_leave_the_soft_limits(cfg):
    with pytest.raises(ExperimentRefused, match="leaves the soft limits"):
        QS.run(cfg, _with(cfg, "quasistatic", start_m=0.05), "embedded", quiet=True)
    with pytest.raises(ExperimentRefused, match="leaves the soft limits"):
        OF.run(cfg, _with(cfg, "observer", center_m=0.26), "embedded", quiet=True)
    with pytest.raises(ExperimentRefused, match="velocity limit"):
        OF.run(cfg, _with(cfg, "observer", amplitude_m=0.1, period_s=1.0), "embedded", quiet=True)
    with pytest.raises(ExperimentRefused, match="needs at least"):
        NL.plan(cfg, cfg.experiments.near_limit.model_copy(update={"duration_s": 0.5}))
    with pytest.raises(ExperimentRefused, match="leaves no travel"):
        NL.plan(cfg, cfg.experiments.near_limit.model_copy(update={"approach_m": 0.2}))
    with pytest.raises(ExperimentRefused, match="rated current"):
        QS.run(cfg, _with(cfg, "quasistatic", amplitude_mA=100.0), "embedded", quiet=True)


def test_refuses_to_start_outside_the_soft_limits(cfg, tmp_path, capsys):
    outside = cfg.model_copy(update={"hal": Hal(backend="embedded", options={"initial_position_m": 0.005})})
    with pytest.raises(ExperimentRefused, match=r"stands at 5\.00 mm, outside its soft limits"):
        CV.run(outside, outside.experiments.convergence, "embedded", quiet=True)
    p = tmp_path / "outside.toml"
    p.write_text('[hal]\nbackend = "embedded"\n[hal.options]\ninitial_position_m = 0.295\n')
    # exit_codes.FAILED: refused
    assert main(["experiment", "observer-online", "--config", str(p), "--quiet", "--no-out"]) == 1
    err = capsys.readouterr().err
    assert "refused" in err and "295.00 mm, outside its soft limits" in err


class _FaultyEmbedded(EmbeddedBackend):
    """The embedded plant with a device fault reported from the start or after some commands."""

    name = "test-faulty-embedded"

    def __init__(self, axes, options, sample_period_s):
        opts = dict(options)
        self.fault_after = opts.pop("fault_after_writes", 0)
        self.safe_calls_open = 0
        super().__init__(axes, opts, sample_period_s)
        self.writes = 0

    def open(self):
        super().open()
        self._mark()

    def write(self, commands):
        super().write(commands)
        self.writes += 1
        self.enabled = [c.enable for c in commands]
        self._mark()

    def _mark(self):
        if self.writes >= self.fault_after:
            self._samples[0].device_fault = "valve amplifier reports an internal error"

    def safe(self):
        if self.is_open:
            self.safe_calls_open += 1
            _FaultyEmbedded.last = self
        super().safe()


hal.register(_FaultyEmbedded.name, _FaultyEmbedded)


def test_refuses_a_faulted_axis_and_aborts_on_a_fault_during_the_run(cfg):
    faulted = cfg.model_copy(update={"hal": Hal(backend=_FaultyEmbedded.name, options={})})
    with pytest.raises(ExperimentRefused, match="faulted .*device fault reported by the HAL: valve amplifier"):
        QS.run(faulted, _with(faulted, "quasistatic", period_s=20.0), _FaultyEmbedded.name, quiet=True)
    later = cfg.model_copy(update={"hal": Hal(backend=_FaultyEmbedded.name, options={"fault_after_writes": 500})})
    with pytest.raises(ExperimentAborted, match="faulted during the experiment.*valves set safe"):
        OF.run(later, _with(later, "observer", cycles=2), _FaultyEmbedded.name, quiet=True)
    b = _FaultyEmbedded.last
    # safe output at once, before the close: the tick that reads the fault writes every valve disabled
    assert b.writes == 501 and b.enabled == [False, False] and b.safe_calls_open >= 1


# -- CLI and tune --from -----------------------------------------------------------------------------

def test_cli_writes_every_output_and_prints_the_summary_as_json(tmp_path, capsys):
    rc = main(["experiment", "observer-offline", "--set", "cycles=2", "--out", str(tmp_path), "--json", "--quiet"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["experiment"] == "observer-offline" and out["hal"] == "embedded"
    assert set(out["coulomb_by_direction_N"]) == {"positive", "negative"}
    saved = json.loads((tmp_path / "observer-offline_x_summary.json").read_text())
    assert saved["coulomb_by_direction_N"] == out["coulomb_by_direction_N"]
    assert {"observer-offline_x.csv", "fig10_coulomb_estimate_x.png", "fig11_friction_vs_velocity_x.png"} <= {
        p.name for p in tmp_path.iterdir()}
    assert main(["experiment", "quasistatic", "--set", "periode=3", "--no-out"]) == 2
    assert "no such field" in capsys.readouterr().err


def test_tune_from_proposes_threshold_current_and_friction_gain(qs, conv, cfg, tmp_path, capsys):
    write_summary(qs[1], tmp_path, "quasistatic", "x")
    write_summary(conv[1], tmp_path, "convergence", "x")
    assert main(["tune", "--from", str(tmp_path), "--json"]) == 0
    prop = json.loads(capsys.readouterr().out)
    assert set(prop) == {"x"}  # only the axis that has summaries
    x = prop["x"]
    assert x["threshold_current"]["proposed_mA"] == pytest.approx(qs[1]["threshold_current_A"] * 1e3)
    assert x["threshold_current"]["proposed_mA"] == pytest.approx(0.5 * (I_TH_TRUE_A[1] + I_TH_TRUE_A[-1]) * 1e3,
                                                                  rel=0.20)
    axis = cfg.axes["x"]
    ratio = conv[1]["measured_time_to_fraction_s"] / conv[1]["predicted_time_to_fraction_s"]
    speeds = design_move_speeds(axis, cfg.sample_period_s)
    cap = axis.mechanics.mass_kg / (1.5 * max(speeds) ** 0.5 * cfg.sample_period_s)  # Euler step gain 1
    expect = min(design(axis, cfg.sample_period_s).friction_gain * ratio, cap)
    assert x["friction_gain"]["proposed"] == pytest.approx(expect, rel=1e-9)
    assert main(["tune", "--from", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert f"threshold_current_mA = {qs[1]['threshold_current_A'] * 1e3:.3f}" in text
    assert "friction_gain = " in text
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["tune", "--from", str(empty)]) == 2
    assert "no quasistatic_<axis>_summary.json" in capsys.readouterr().err
    assert main(["tune", "--from", str(tmp_path / "missing")]) == 2
    assert "no such directory" in capsys.readouterr().err
    summary_path(tmp_path, "convergence", "y").write_text('{"experiment": "quasistatic", "axis": "y"}')
    assert main(["tune", "--from", str(tmp_path)]) == 2
    assert "not a convergence summary of axis y" in capsys.readouterr().err


EXPERIMENTS = ("quasistatic", "observer-offline", "convergence", "observer-online", "near-limit")


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_every_experiment_refuses_a_faulted_axis_or_one_outside_its_soft_limits(name, tmp_path, capsys):
    faulty = tmp_path / "faulty.toml"
    faulty.write_text(f'[hal]\nbackend = "{_FaultyEmbedded.name}"\n')
    assert main(["experiment", name, "--config", str(faulty), "--quiet", "--no-out"]) == 1  # exit_codes.FAILED: refused
    err = capsys.readouterr().err
    assert f"experiment {name}: refused: axis x is faulted" in err and "device fault" in err
    outside = tmp_path / "outside.toml"
    outside.write_text('[hal]\nbackend = "embedded"\n[hal.options]\ninitial_position_m = 0.004\n')
    # exit_codes.FAILED: refused
    assert main(["experiment", name, "--config", str(outside), "--quiet", "--no-out"]) == 1
    assert "4.00 mm, outside its soft limits [10.00, 290.00] mm" in capsys.readouterr().err


def test_session_aborts_with_the_valves_safe_when_the_axis_runs_past_a_soft_limit(cfg):
    """The net under every experiment: an axis driven beyond a soft limit by more than its supervision
    margin stops the run (here an open-loop current of 20 mA towards the upper limit)."""
    from daemon.experiments.session import experiment_session

    margin = cfg.axes["x"].safety.soft_limit_margin_m
    with experiment_session(cfg, "embedded", "x", start_m=0.28) as ses:
        ses.preflight()
        with pytest.raises(ExperimentAborted, match="outside the soft limits by more than the margin"):
            for _ in range(2000):
                ses.tick(open_loop_current_A=0.020)
        x = ses.sample().position_m
        assert cfg.axes["x"].limits.soft_max_m + margin < x < cfg.axes["x"].limits.soft_max_m + margin + 0.5e-3
        assert ses.backend.is_safe
