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


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_the_delay_sits_between_the_tick_and_the_valve(cfg, monkeypatch, delay):
    """What the tick computed reaches the valve ``delay`` ticks later (``hal.delay.CommandDelay``);
    the tick itself runs undelayed."""
    from daemon.experiments import limit_cycle as LC
    from hal.delay import CommandDelay

    seen: list[tuple[float, float]] = []  # (computed by the tick, applied to the valve) of axis x

    class Spy(CommandDelay):
        def write(self, commands):
            computed = commands[0].current_A if commands[0].enable else 0.0
            super().write(commands)
            seen.append((computed, self.applied[0].current_A))

    monkeypatch.setattr(LC, "CommandDelay", Spy)
    g = control_gains(cfg.axes["x"], ControllerKind.AFC, cfg.sample_period_s)
    hold_ripple(cfg, "x", g, hold_s=0.05, window_s=0.05, delay_samples=delay)
    computed = [c for c, _ in seen]
    applied = [a for _, a in seen]
    assert len(seen) == round(0.15 / cfg.sample_period_s) and max(map(abs, computed)) > 1e-3  # the step drove it
    assert applied[:delay] == [0.0] * delay
    assert applied[delay:] == computed[:len(computed) - delay]
