"""The 1 kHz loop's time base and its measurement: clocks, latency histograms, real-time setup.

``clock`` gives the loop its ticks (absolute deadlines, or lockstep for HIL); ``histogram`` records
wake latency and compute time without allocating; ``rt`` asks the OS for real-time treatment and
says what it got; ``latency_test`` measures the clock against cyclictest.
"""

from daemon.loop.clock import LockstepClock, RealTimeClock
from daemon.loop.histogram import LatencyHistogram
from daemon.loop.rt import RtReport, setup_realtime

__all__ = ["LatencyHistogram", "LockstepClock", "RealTimeClock", "RtReport", "setup_realtime"]
