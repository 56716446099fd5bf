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
    position deviations over 40 ms (the oil spring and the 30 Hz valve spool) against the ZOH model."""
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
    # the oscillatory mode is real and the model has it: the filtered pressure swings through its
    # mean and back (on the plant recalibrated in issue 14 the oil spring is damped, zeta_h ~0.35, so
    # twice in 40 ms, where the old, almost undamped 98 Hz mode rang six times and more)
    dp = lin[:, 1] - np.mean(lin[:, 1])
    assert np.count_nonzero(np.diff(np.sign(dp)) != 0) >= 2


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
    # on the plant recalibrated in issue 14 (the dominant mode ~17-29 Hz: 30 Hz spool and oil spring)
    (1.5e4, 2.5, 0.1, 0),  # lockstep at speed: decays, slowly
    (2.5e4, 2.5, 0.1, 1),  # one sample of delay at speed: grows (|z| ~ 1.011, 24 Hz)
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


def test_certificate_rejects_the_tune_pd_optimum_and_the_searched_afc(cfg):
    """A PD at K1 4e4 mA/m and an AFC at twice eq. 28's K3 are linearly unstable on this plant."""
    axis = cfg.axes["x"]
    pd_stiff = replace(control_gains(axis, ControllerKind.PD, DT), k1_A_per_m=40.0, k2_A_per_m_per_s=0.0025)
    afc = replace(control_gains(axis, ControllerKind.AFC, DT), k1_A_per_m=20.0, k2_A_per_m_per_s=0.1,
                  k3_A_per_m_per_s2=2.0e-3)
    for g in (pd_stiff, afc):
        cert = certify(cfg, "x", g, with_margins=False)
        assert not cert.linear_ok and cert.worst.radius > 1.02
        assert not cert.ok


def test_lap_and_play_hide_the_limit_cycle(cfg):
    """Why the certificate does not rest on a run: on this plant (no lap, 0.5 % play) the linearly
    unstable K1 = 4e4 (|z| 1.05) settles in the small lap-free step and hold, static friction holding
    the rod, and with the old plant's 4 % lap and 2 % play it limit-cycles at millimetres. Neither
    run tells the loop's stability; the poles do."""
    g = replace(control_gains(cfg.axes["x"], ControllerKind.PD, DT), k1_A_per_m=40.0, k2_A_per_m_per_s=0.0025)
    lapless = hold_ripple(cfg, "x", g)
    lapped = hold_ripple(cfg, "x", g, plant_set=("valve.lap_fraction=0.04", "valve.hysteresis_fraction=0.02"),
                         remove_deadband=False)
    print(f"K1 = 4e4 hold: {lapless.position_pp_m * 1e3:.3f} mm p-p lap-free, "
          f"{lapped.position_pp_m * 1e3:.3f} mm with a 4 % lap")
    assert lapless.settled
    assert lapped.position_pp_m > 1e-3 and not lapped.settled
    assert not certify(cfg, "x", g, with_margins=False).linear_ok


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
