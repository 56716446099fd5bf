"""The linear loop model against the nonlinear plant, and the stability certificate.

Cross-checks: the plant's linearisation reproduces the nonlinear plant's small-signal response (open
loop, at the stroke ends and mid-stroke, at several speeds), and the closed loop model's dominant pole
predicts the decay or growth per sample and the frequency that a lockstep run of the daemon's own
observer and control law on the lap- and play-free nonlinear plant shows.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg

from daemon.cli import main
from daemon.config import load_config
from daemon.control.certificate import certify_linear, linear_plants, plant_params_for
from daemon.control.controllers import ControllerKind, TrackingController
from daemon.control.gains import control_gains, observer_params
from daemon.control.loop_model import expm, frequency_grid, loop_model, margins, zoh
from daemon.control.observer import CombinedObserver
from daemon.experiments.gain_search import _evaluate
from daemon.experiments.limit_cycle import certify, hold_ripple
from plant_emulator.linear import linear_params, linearise, operating_point
from plant_emulator.model import AxisPlant
from plant_emulator.params import load_plant_params

DT = 1e-3


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def plant_params():
    return load_plant_params()


@pytest.fixture(scope="module")
def quiet_params(plant_params):
    """The linear model's plant as a simulation: no lap, play, variation, pressure noise; a fine
    position sensor (a 25 um quantiser is a deadband for sub-count signals)."""
    p = linear_params(plant_params)
    return p.model_copy(update={"sensors": p.sensors.model_copy(
        update={"pressure_noise_counts": 0.0, "position_resolution_m": 1e-9})})


def test_expm_matches_scipy():
    rng = np.random.default_rng(3)
    for scale in (1e-3, 1.0, 50.0):
        m = rng.standard_normal((11, 11)) * scale
        ref = scipy.linalg.expm(m)
        assert np.max(np.abs(expm(m) - ref)) <= 1e-10 * np.max(np.abs(ref))
    a = np.array([[0.0, 1.0], [-4.0, -0.4]])
    ad, bd = zoh(a, np.array([0.0, 1.0]), 0.01)
    assert np.allclose(ad, scipy.linalg.expm(a * 0.01))
    # ZOH input column: integral of e^{A s} B over the period
    s = np.linspace(0, 0.01, 2001)
    integ = np.trapezoid([scipy.linalg.expm(a * t) @ np.array([0.0, 1.0]) for t in s], s, axis=0)
    assert np.allclose(bd, integ, rtol=1e-6)


@pytest.mark.parametrize("x,v", [(0.01, 0.1), (0.15, 0.02), (0.29, -0.25), (0.15, 0.0)])
def test_operating_point_is_a_steady_motion(plant_params, quiet_params, x, v):
    op = operating_point(plant_params, x, v)
    plant = AxisPlant(quiet_params, seed=1, initial_position_m=x)
    plant.set_state(op.state())
    plant.effective_current_A = op.current_A
    for _ in range(20):
        plant.step(op.current_A)
    assert plant.velocity_m_per_s == pytest.approx(v, abs=1e-5)
    assert plant.p_head_Pa == pytest.approx(op.p_head_Pa, abs=2e3)
    assert plant.p_rod_Pa == pytest.approx(op.p_rod_Pa, abs=2e3)


# at the stroke ends slowly or away from the end: the rod moving changes the short oil column
# (and its frequency) within the window, which a model frozen at x0 does not follow
@pytest.mark.parametrize("x,v", [(0.01, 0.02), (0.15, 0.02), (0.15, 0.1), (0.15, 0.25), (0.29, -0.1), (0.15, -0.1)])
def test_linear_plant_reproduces_the_nonlinear_small_signal_response(plant_params, quiet_params, x, v):
    """One sample of +0.2 mA on top of the steady current: the filtered head pressure and the
    position deviations over 40 ms (the 98-148 Hz oil-spring mode) against the ZOH model."""
    _small_signal(plant_params, quiet_params, x, v)


def _small_signal(plant_params, quiet_params, x, v):
    """(nonlinear, linear) deviations of (position, filtered head pressure), checked within 3 %."""
    lp = linearise(plant_params, x, v)
    ad, bd = zoh(lp.a, lp.b, DT)
    n, kick = 40, 2e-4

    def run(extra: float) -> np.ndarray:
        plant = AxisPlant(quiet_params, seed=1, initial_position_m=x)
        plant.set_state(lp.op.state())
        plant.effective_current_A = lp.op.current_A
        out = []
        for k in range(n):
            plant.step(lp.op.current_A + (extra if k == 0 else 0.0))
            out.append((plant.position_m, plant.p_head_filtered_Pa))
        return np.array(out)

    sim = run(kick) - run(0.0)
    s = np.zeros(len(lp.state_names))
    lin = []
    for k in range(n):
        s = ad @ s + bd * (kick if k == 0 else 0.0)
        lin.append((s[lp.index("position_m")], s[lp.index("p_head_filtered_Pa")]))
    lin = np.array(lin)
    for j in range(2):
        err = np.max(np.abs(sim[:, j] - lin[:, j])) / np.max(np.abs(lin[:, j]))
        print(f"x {x} v {v}: {('position', 'filtered head pressure')[j]} error {100 * err:.2f} %")
        assert err < 0.03, (j, err)
    return sim, lin


@pytest.mark.parametrize("x,v", [(0.15, 0.1), (0.15, -0.1)])
def test_linear_plant_reproduces_the_ringing_of_a_leak_free_plant(x, v):
    """The nominal plant's flow-pressure coefficient damps the oil spring (zeta_h ~0.35); without the
    leakage paths it rings, and the model has the ringing: the filtered pressure changes sign several
    times, linear and nonlinear alike."""
    tight = load_plant_params(None, ["leakage.cross_port_m3_per_s_per_Pa=0", "leakage.valve_null_m3_per_s_per_Pa=0"])
    quiet = linear_params(tight)
    quiet = quiet.model_copy(update={"sensors": quiet.sensors.model_copy(
        update={"pressure_noise_counts": 0.0, "position_resolution_m": 1e-9})})
    sim, lin = _small_signal(tight, quiet, x, v)
    for series in (lin[:, 1], sim[:, 1]):
        dp = series - np.mean(series)
        assert np.count_nonzero(np.diff(np.sign(dp)) != 0) >= 6


def _closed_loop_run(quiet_params, cfg, gains, x0, v0, delay, n, kick_A):
    """The daemon's observer and control law in lockstep on the nonlinear plant, on a ramp at v0 from
    the steady motion; returns the head pressure over time."""
    axis = cfg.axes["x"]
    op = operating_point(quiet_params, x0, v0)
    plant = AxisPlant(quiet_params, seed=1, initial_position_m=x0)
    plant.set_state(op.state())
    plant.effective_current_A = op.current_A
    obs = CombinedObserver(observer_params(axis, DT))
    ctl = TrackingController(gains)
    cal = plant.calibration
    obs.reset(x0, 0.0, 0)
    a_h, a_r = axis.mechanics.head_area_m2, axis.mechanics.rod_area_m2
    obs.velocity_m_per_s = v0  # the observer converged on the steady motion
    obs.set_friction_estimate(abs(op.p_head_Pa * a_h - op.p_rod_Pa * a_r))
    obs.filtered_position_m = x0 - v0 / obs.p.velocity_gain_rad_s
    queue = [op.current_A] * delay
    p = []
    for k in range(n):
        m = plant.measure()
        x = cal.position_m(m.position_counts)
        fa = cal.pressure_Pa(m.p_head_counts) * a_h - cal.pressure_Pa(m.p_rod_counts) * a_r
        obs.update(x, fa, k * DT, k + 1)
        # the steady current is the operating point's feed-forward (in a move, the lag supplies it)
        i = ctl.compute(x0 + v0 * k * DT, v0, 0.0, x, obs.velocity_m_per_s, obs.accel_m_per_s2) + op.current_A
        queue.append(i)
        plant.step(queue.pop(0) + (kick_A if k == 20 else 0.0))
        p.append(plant.p_head_Pa)
    return np.array(p)


def _dominant(lm):
    w = max((w for w, level in lm.modes() if not level), key=abs)
    return abs(w), abs(np.angle(w)) / (2 * math.pi * DT)


@pytest.mark.parametrize("k1_mA,k2_mA,v0,delay", [
    (1e4, 2.5, 0.1, 2),    # the shipped PD at speed, two samples of delay: decays, slowly (|z| ~ 0.976)
    (1e4, 2.5, 0.02, 1),   # one sample of delay, near the Stribeck region
    (3e4, 2.5, 0.02, 1),   # grows (|z| ~ 1.024)
])
def test_closed_loop_model_predicts_the_simulated_rate_and_frequency(cfg, plant_params, quiet_params,
                                                                     k1_mA, k2_mA, v0, delay):
    gains = replace(control_gains(cfg.axes["x"], ControllerKind.PD, DT), k1_A_per_m=k1_mA * 1e-3,
                    k2_A_per_m_per_s=k2_mA * 1e-3)
    axis = cfg.axes["x"]
    lm = loop_model(linearise(plant_params, 0.15, v0), gains, observer_params(axis, DT),
                    axis.mechanics.head_area_m2, axis.mechanics.rod_area_m2, delay)
    radius, f_Hz = _dominant(lm)
    # rate per sample from the envelope (peaks of |dp| in windows) after the kick's fast transients;
    # a growing oscillation is measured early, before it leaves the small-signal range
    n, kick, start, win = (200, 1e-7, 50, 30) if radius > 1.0 else (300, 1e-5, 60, 40)
    dp = (_closed_loop_run(quiet_params, cfg, gains, 0.15, v0, delay, n, kick)
          - _closed_loop_run(quiet_params, cfg, gains, 0.15, v0, delay, n, 0.0))
    env = np.array([np.max(np.abs(dp[k:k + win])) for k in range(start, n - win, win)])
    rate = (env[-1] / env[0]) ** (1.0 / (win * (len(env) - 1)))
    seg = dp[start:]
    spec = np.abs(np.fft.rfft((seg - seg.mean()) * np.hanning(len(seg)), 16 * len(seg)))
    peak_Hz = np.fft.rfftfreq(16 * len(seg), DT)[int(np.argmax(spec[1:])) + 1]
    print(f"K1 {k1_mA:g} K2 {k2_mA:g} v0 {v0} delay {delay}: model |z| {radius:.4f} at {f_Hz:.1f} Hz; "
          f"simulation {rate:.4f} per sample at {peak_Hz:.1f} Hz")
    assert rate == pytest.approx(radius, abs=0.006)
    assert peak_Hz == pytest.approx(f_Hz, rel=0.05)
    assert (rate > 1.0) == (radius > 1.0)


def test_margins_of_a_known_loop():
    """L(z) = K z^-1 / (z - 1) * T (a sampled integrator with one delay): the textbook margins."""
    # x[k+1] = x[k] + T u[k-1] ... as a LoopModel-like pair (A, B, C)
    T, K = 1e-3, 100.0
    a = np.array([[1.0, T], [0.0, 0.0]])
    b = np.array([0.0, 1.0])
    c = np.array([-K, 0.0])
    from daemon.control.loop_model import LoopModel

    lm = LoopModel(a, b, c, T, 0.0, 0.0, 1, ("x", "d"), np.zeros(2), np.zeros((2, 2)))
    f = frequency_grid(T, 4000)
    mg = margins(f, lm.return_ratio(f))
    # crossover ~ K/(2 pi) = 15.9 Hz; phase there -90 - 1.5 * wT (delay + hold) -> PM ~ 85 deg
    w = K
    assert mg.phase_crossing_Hz == pytest.approx(w / (2 * math.pi), rel=0.02)
    assert mg.phase_margin_deg == pytest.approx(90 - math.degrees(1.5 * w * T), abs=1.0)
    # the exact closed-loop boundary: z^2 - z + K T = 0 has |z| = 1 at K T = 1 -> GM = 20 log10(1/(K T))
    assert mg.gain_margin_dB == pytest.approx(20 * math.log10(1.0 / (K * T)), abs=0.2)
    assert max(abs(lm.poles())) < 1.0


def test_certificate_rejects_unstable_gains(cfg):
    axis = cfg.axes["x"]
    # K1 = 4e4: the ~25 Hz mode of the 30 Hz valve spool and the oil grows, and limit-cycles at rest
    pd_stiff = replace(control_gains(axis, ControllerKind.PD, DT), k1_A_per_m=40.0)
    cert = certify(cfg, "x", pd_stiff, with_margins=False)
    assert not cert.linear_ok and cert.worst.radius > 1.02
    assert not cert.ripple.settled and cert.ripple.position_pp_m > 1e-3  # lap and play removed: mm
    assert not cert.ok
    # the tune-afc gains the config shipped before the certificate existed: linearly unstable here too
    afc = replace(control_gains(axis, ControllerKind.AFC, DT), k1_A_per_m=20.0, k2_A_per_m_per_s=0.020,
                  k3_A_per_m_per_s2=0.1189e-3)
    cert = certify(cfg, "x", afc, with_margins=False)
    assert not cert.linear_ok and cert.worst.radius > 1.0 and not cert.ok


# An overlapped valve (lap 4 %, play 2 %: the plant before the recalibration of issue 14; the nominal
# valve is critical-centre now)
LAPPED_VALVE = ["valve.lap_fraction=0.04", "valve.hysteresis_fraction=0.02"]


def test_lap_and_play_hide_the_limit_cycle(cfg):
    """Gains that limit-cycle settle with an overlapped valve's deadband in place: why the certificate
    removes it. (K2 = 500 mA/(m/s) on the lapped valve: at 600 the deadband no longer hides it.)"""
    pd = replace(control_gains(cfg.axes["x"], ControllerKind.PD, DT), k2_A_per_m_per_s=0.5)
    with_deadband = hold_ripple(cfg, "x", pd, LAPPED_VALVE, remove_deadband=False)
    without = hold_ripple(cfg, "x", pd, LAPPED_VALVE)
    print(f"K2 = 500 hold: {with_deadband.position_pp_m * 1e3:.3f} mm p-p with lap and play, "
          f"{without.position_pp_m * 1e3:.3f} mm without")
    assert without.position_pp_m > 0.5e-3 and not without.settled
    assert with_deadband.settled and with_deadband.position_pp_m < without.position_pp_m / 10


def test_gain_search_rejects_an_uncertified_candidate_unsimulated(cfg):
    plants = linear_plants(cfg.axes["x"], plant_params_for(cfg))
    c = _evaluate((cfg, ControllerKind.PD, "embedded", (), (2.0e4, 2.5, 0.0), 0.25e-3, 0.15, plants))
    assert not c.certified and c.score == math.inf
    assert c.worst_radius > 1.0 and math.isnan(c.rms_position_m)  # not simulated


def test_tune_prints_the_certificate_and_plots(cfg, tmp_path, capsys):
    assert main(["tune", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    cert = rep["x"]["certificate"]
    assert set(cert) == {"pd", "afc"}
    rows = cert["pd"]["by_speed_and_delay"]
    assert {(abs(r["velocity_m_per_s"]), r["delay_samples"]) for r in rows} == {
        (v, d) for v in (0.0, 0.02, 0.1, 0.25) for d in (0, 1, 2)}
    # the table is the certificate's: its worst row is the worst of the model
    ref = certify_linear(cfg.axes["x"], control_gains(cfg.axes["x"], ControllerKind.PD, DT),
                         plant_params_for(cfg), DT, with_margins=False)
    assert cert["pd"]["worst"]["radius"] == pytest.approx(ref.worst.radius)
    assert main(["tune", "--plot", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "stability certificate" in text and "worst |z|" in text
    names = {p.name for p in tmp_path.iterdir()}
    assert {"bode_x_pd.png", "nyquist_x_afc.png"} <= names
