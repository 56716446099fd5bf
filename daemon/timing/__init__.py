"""The 1 kHz loop's time base and its measurement: clocks, latency histograms, real-time setup.

``clock`` gives the loop its ticks (absolute deadlines, or lockstep for HIL); ``histogram`` records
wake latency and compute time without allocating; ``rt`` asks the OS for real-time treatment and
says what it got; ``latency_check`` measures the clock against cyclictest.
"""

from daemon.timing.clock import LockstepClock, RealTimeClock
from daemon.timing.histogram import LatencyHistogram
from daemon.timing.rt import RtReport, setup_realtime

__all__ = ["LatencyHistogram", "LockstepClock", "RealTimeClock", "RtReport", "setup_realtime"]
