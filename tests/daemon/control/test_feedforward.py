"""The feed-forward design (daemon/control/feedforward.py) against the nonlinear plant it is made for."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from daemon.config import load_config
from daemon.control.certificate import plant_params_for
from daemon.control.controllers import ControllerKind
from daemon.control.feedforward import design_feedforward, with_feedforward
from daemon.control.gains import control_gains
from daemon.experiments.compare import run_one
from plant_emulator.linear import linear_params
from plant_emulator.model import AxisPlant

DT = 1e-3


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def ff(cfg):
    return design_feedforward(cfg.axes["x"], plant_params_for(cfg), DT)


def _held_speed(cfg, ff, v: float) -> float:
    plant = AxisPlant(linear_params(plant_params_for(cfg)), seed=1, initial_position_m=0.15 - 0.2 * v)
    fr = plant_params_for(cfg).friction
    f_N = fr.coulomb_N + fr.viscous_N_s_per_m * abs(v)
    i = v * ff.velocity_ff_A_per_m_per_s + np.sign(v) * f_N * ff.friction_ff_A_per_N
    vs = []
    for k in range(400):
        plant.step(i)
        if k >= 300:
            vs.append(plant.velocity_m_per_s)
    return float(np.mean(vs))


@pytest.mark.parametrize("v", [0.1, 0.2])
def test_velocity_gain_is_the_plants_steady_speed_per_ampere(cfg, ff, v):
    """Open loop, lap and play removed: a held current of v/K_v + F(v)/(A K_p) runs the rod at v: the
    mean of both directions within 3 % (K_v is that mean), each direction within 10 % (a single-rod
    cylinder's area ratio splits them)."""
    out, back = _held_speed(cfg, ff, v), _held_speed(cfg, ff, -v)
    assert 0.5 * (out - back) == pytest.approx(v, rel=0.03)
    assert out == pytest.approx(v, rel=0.10) and back == pytest.approx(-v, rel=0.10)


def test_designed_feedforward_cuts_the_unshifted_error(cfg, ff):
    """The PD on the compare move, with and without the designed feed-forward: the lag (and the
    unshifted error it makes) is what feed-forward removes on a flow-controlled valve."""
    pd = control_gains(cfg.axes["x"], ControllerKind.PD, DT)
    bare = run_one(cfg, ControllerKind.PD, "embedded", gains=replace(pd, velocity_ff_A_per_m_per_s=0.0,
                                                                    accel_ff_A_per_m_per_s2=0.0,
                                                                    friction_ff_A_per_N=0.0)).metrics
    fed = run_one(cfg, ControllerKind.PD, "embedded", gains=with_feedforward(pd, ff, threshold=False)).metrics
    print(f"unshifted RMS {bare.rms_position_unshifted_m * 1e3:.4f} -> {fed.rms_position_unshifted_m * 1e3:.4f} mm, "
          f"lag {bare.lag_s * 1e3:.0f} -> {fed.lag_s * 1e3:.0f} ms")
    assert fed.rms_position_unshifted_m < 0.3 * bare.rms_position_unshifted_m
    assert fed.lag_s <= 0.002 < bare.lag_s


def test_threshold_is_the_plant_models_breakaway_in_both_directions(cfg, ff):
    """Step 4 has one implementation: the plant model's per-direction breakaway current (static friction
    against the null pressure gain, plus lap and play; ``plant_emulator/deadband.py``), reached through
    ``hal.plant_model()``; eq. 34's i_th is their mean, and the shipped configs carry that number."""
    import hal

    th = hal.plant_model().threshold_current_A
    p = plant_params_for(cfg)
    out, back = th(p, p.friction.static_N, 1), th(p, p.friction.static_N, -1)
    assert (ff.threshold_extend_A, ff.threshold_retract_A) == (out, back)
    assert ff.threshold_current_A == pytest.approx(0.5 * (out + back), rel=1e-12)
    assert back > 1.05 * out  # the single-rod cylinder's two directions differ: not a constant copied twice
    # the same physics through the linearisation's blocked-rod force gain, to first order
    v = p.valve
    no_flow_A = (v.lap_fraction + v.hysteresis_fraction) * v.rated_current_A
    first_order = p.friction.static_N / ff.force_gain_N_per_A + no_flow_A
    assert first_order == pytest.approx(ff.threshold_current_A, rel=0.005)
    for name in ("hydrotrack.toml", "hardware.example.toml"):
        shipped = load_config(Path(__file__).parents[3] / "config" / name).axes["x"].controller.threshold_current_mA
        assert shipped == pytest.approx(ff.threshold_current_A * 1e3, abs=5e-4), name
