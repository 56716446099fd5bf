"""Hardware-in-the-loop through the CAN path: the ``can`` backend and the emulator's CAN face in two
processes (socketcand on 127.0.0.1), lockstep, tracking the compare move.

The CAN path adds exactly one sample period of delay (``test_can_lockstep.py``), the CiA 408
setpoint grid (rated / 16384 = 2.2 uA instead of the UDP wire's 1 uA) and 0.01 bar pressure steps.
On this type-1 loop a pure delay leaves the steady ramp lag unchanged and costs damping, so the
tolerance against ``--hal emulator`` is: lag-compensated RMS position error within 10 %, unshifted RMS
within 2 %, the lag found within one sample, peak current within 2 %.
"""

from __future__ import annotations

import pytest

from daemon.config import load_config
from daemon.control.controllers import ControllerKind
from daemon.experiments.compare import run_one

pytestmark = pytest.mark.timeout(120)


def test_can_hil_tracks_the_compare_move_like_the_udp_emulator():
    cfg = load_config(None)
    can_run = run_one(cfg, ControllerKind.PD, "can")
    udp_run = run_one(cfg, ControllerKind.PD, "emulator")
    c, u = can_run.metrics, udp_run.metrics
    e = cfg.experiments.compare
    rec = can_run.recording
    assert abs(rec["x"][-1] - (e.start_m + e.distance_m)) < 0.5e-3  # it got there
    assert abs(c.rms_position_m - u.rms_position_m) <= 0.10 * u.rms_position_m
    # 2 %, or a tenth of a 25 um count: with the feed-forward (issue 14) the unshifted error is a few
    # counts, and the CAN current quantum alone moves it by ~1.5 um
    assert abs(c.rms_position_unshifted_m - u.rms_position_unshifted_m) <= max(0.02 * u.rms_position_unshifted_m,
                                                                               2.5e-6)
    assert abs(c.lag_s - u.lag_s) <= cfg.sample_period_s + 1e-9
    assert abs(c.peak_current_A - u.peak_current_A) <= 0.02 * u.peak_current_A
    # the ground truth came through (TRUTH frames paired with the CAN samples of the same instant)
    assert rec["true_v"].max() > 1.5 * e.distance_m / e.duration_s
    assert abs(rec["true_x"] - rec["x"]).max() <= 0.5 * 25e-6 + 1e-9  # same instant: only the 25 um quantum
