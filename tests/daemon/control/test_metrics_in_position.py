"""Time to in position (issue 14's compare figure): when the rod stays within the tolerance."""

import math

import numpy as np
import pytest

from daemon.control.metrics import time_to_in_position

T = np.arange(0.0, 1.0, 1e-3)


def test_settles_after_the_move():
    x = np.where(T < 0.63, 0.05 - 1e-3, 0.05)  # 1 mm short until 0.63 s, then on the target
    assert time_to_in_position(T, x, 0.05, 0.5, 1e-4) == pytest.approx(0.13)


def test_already_in_position_at_the_end_of_the_move():
    assert time_to_in_position(T, np.full_like(T, 0.05 + 5e-5), 0.05, 0.5, 1e-4) == 0.0


def test_a_limit_cycle_that_is_inside_at_the_last_sample_is_not_settled():
    """A 2 mm, 50 Hz limit cycle passes through the band often, and may end inside it."""
    x = 0.05 + 1e-3 * np.sin(2 * math.pi * 50 * T)
    x[-3:] = 0.05
    assert math.isnan(time_to_in_position(T, x, 0.05, 0.5, 1e-4))


def test_never_inside():
    assert math.isnan(time_to_in_position(T, np.full_like(T, 0.06), 0.05, 0.5, 1e-4))
