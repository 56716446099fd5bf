"""The certificate's lap-free hold runs on the daemon's one tick, with its supervision."""

from __future__ import annotations

import math
import re

import pytest

from daemon.config import load_config
from daemon.control.controllers import ControllerKind
from daemon.control.gains import control_gains
from daemon.experiments.limit_cycle import hold_ripple
from daemon.runtime import loop as loop_module

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def cfg():
    return load_config(None)


def test_the_hold_is_ticked_by_control_loop(cfg, monkeypatch):
    ticks = []
    real = loop_module.ControlLoop.tick

    def counting(self, t_s):
        ticks.append(t_s)
        return real(self, t_s)

    monkeypatch.setattr(loop_module.ControlLoop, "tick", counting)
    g = control_gains(cfg.axes["x"], ControllerKind.PD, cfg.sample_period_s)
    r = hold_ripple(cfg, "x", g, hold_s=0.2, window_s=0.1)
    assert len(ticks) == round(0.3 / cfg.sample_period_s)  # every sample of the run is one tick of the loop
    assert r.settled and r.fault == ""


def test_the_hold_is_supervised_like_the_service(cfg):
    """Outside the soft limits the loop faults on its first tick: the hold reports that, not a figure,
    and it does not settle (the certificate and the gain search refuse it)."""
    lim = cfg.axes["x"].limits
    g = control_gains(cfg.axes["x"], ControllerKind.PD, cfg.sample_period_s)
    r = hold_ripple(cfg, "x", g, start_m=lim.soft_max_m + 4e-3, step_m=-6e-3)
    assert not r.settled and r.position_pp_m == math.inf
    assert re.search("faulted in the lap-free hold.*soft limits", r.fault), r.fault
    r = hold_ripple(cfg, "x", g, start_m=lim.soft_max_m - 1e-3, step_m=2e-3)
    assert not r.settled and re.search("the step was not taken.*outside", r.fault), r.fault


@pytest.mark.parametrize("delay", [1, 2])
def test_a_delayed_hold_differs_from_the_undelayed_one(cfg, delay):
    """The delay reaches the valve: the AFC hold on x ripples by a count per sample of delay (the
    figures of ``hydrotrack tune``), where the undelayed one is still."""
    g = control_gains(cfg.axes["x"], ControllerKind.AFC, cfg.sample_period_s)
    res = 25e-6  # the sensor's count
    assert hold_ripple(cfg, "x", g).position_pp_m == 0.0
    assert hold_ripple(cfg, "x", g, delay_samples=delay).position_pp_m == pytest.approx(delay * res, rel=1e-6)
