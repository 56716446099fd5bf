"""Every gain set the config ships, certified on the plant of config/plant.toml (daemon.control.certificate).

Certified: every pole of the linear loop within |z| <= 0.99 at 0, 1 and 2 samples of delay at every
operating point, and no limit cycle in the step and hold with lap and play removed. On the plant as
recalibrated (issue 14, item 1) the designed gains (daemon/control/stiffness_design.py) pass; these
were strict xfails on the old plant, where no gain set with K2 >= 0 was certifiable at zero delay.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from daemon.config import load_config
from daemon.control.certificate import configured_plant_set, plant_params_for
from daemon.control.controllers import ControllerKind
from daemon.control.gains import control_gains
from daemon.experiments.limit_cycle import certify, hold_ripple

CONFIG = Path(__file__).resolve().parents[3] / "config"
@pytest.mark.parametrize("config", ["hydrotrack.toml", "hardware.example.toml"])
@pytest.mark.parametrize("kind", [ControllerKind.PD, ControllerKind.AFC])
def test_shipped_gains_are_certified(config, kind):
    cfg = load_config(CONFIG / config)
    failures = []
    for name, axis in cfg.axes.items():
        cert = certify(cfg, name, control_gains(axis, kind, cfg.sample_period_s), with_margins=False)
        if not cert.ok:
            w = cert.worst
            failures.append(f"{name}: worst |z| {w.radius:.4f} at {w.velocity_m_per_s:+.2f} m/s, "
                            f"x {w.position_m:.3f} m, delay {w.delay_samples}; "
                            f"lap-free hold {cert.ripple.position_pp_m * 1e3:.3f} mm p-p")
    assert not failures, failures


@pytest.mark.parametrize("config", ["hydrotrack.toml", "hardware.example.toml"])
@pytest.mark.parametrize("kind", [ControllerKind.PD, ControllerKind.AFC])
def test_shipped_gains_are_certified_with_one_or_two_samples_of_delay(config, kind):
    """Both shipped laws, at the real-time emulator's delay of one or two samples, at every operating
    point, and no limit cycle with lap and play removed at one and two samples of delay too."""
    cfg = load_config(CONFIG / config)
    for name, axis in cfg.axes.items():
        gains = control_gains(axis, kind, cfg.sample_period_s)
        cert = certify(cfg, name, gains, delays=(1, 2), with_margins=False)
        assert cert.ok, (name, cert.worst, cert.ripple)
        for d in (1, 2):
            assert hold_ripple(cfg, name, gains, delay_samples=d).settled, (name, d)


def test_a_plant_set_given_as_one_string_is_one_override():
    """``hal.options.plant_set`` may be one string (the backends take it so); the certificate's
    lap-free run used to split it into characters ('override 'l' is not of the form ...')."""
    one = load_config(CONFIG / "hydrotrack.toml", ['hal.options.plant_set="load.moving_mass_kg=40"'])
    listed = load_config(CONFIG / "hydrotrack.toml", ['hal.options.plant_set=["load.moving_mass_kg=40"]'])
    assert configured_plant_set(one) == configured_plant_set(listed) == ["load.moving_mass_kg=40"]
    gains = control_gains(one.axes["x"], ControllerKind.PD, one.sample_period_s)
    a = certify(one, "x", gains, delays=(1,), with_margins=False)
    b = certify(listed, "x", gains, delays=(1,), with_margins=False)
    assert a.rows == b.rows and a.ripple == b.ripple
    assert plant_params_for(one).load.moving_mass_kg == 40.0
