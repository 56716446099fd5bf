"""What the hardware-in-the-loop tests share about the machine they run on.

CI runs the suite on a shared 2-core virtual machine. There a process is now and then not scheduled
for 20-30 ms: on 2026-12-16 the emulator process sent no SENSOR frame for 23.5 ms and the daemon,
rightly, faulted ``sensor_stale`` against the default 20 ms, in a test about moving both axes. A
real sensor is a device on the bus, not a process on a busy VM, so the product keeps its time-out;
the tests whose subject is not the stale time-out run with a wider one instead, and the tests that
measure stale detection (``test_runtime_hil``'s link loss, the emulator killed) keep the default.
"""

from __future__ import annotations

#: 100 ms: four times the longest gap seen in CI, still far under any test's own time-out.
TOLERANT_STALE_TIMEOUT_S = 0.1

#: ``hydrotrack run`` overrides for a daemon whose test is not about ``sensor_stale``.
TOLERANT_STALE = ["--set", f"axis_defaults.safety.stale_timeout_s={TOLERANT_STALE_TIMEOUT_S}"]
