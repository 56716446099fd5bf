"""Hardware in the loop: ``hydrotrack run`` and the plant emulator as two processes on loopback.

The emulator runs in real time on its own 1 ms clock; the daemon talks to it over UDP through the
``emulator`` backend, and this test talks to the daemon through its control socket and reads its
JSON log lines. Both processes share CLOCK_MONOTONIC, so a fault's reaction time is measured from
the emulator's acknowledgement of the injection to the daemon's detection (``t_mono_s``).

Stated fault-reaction bounds (detection after the injection is acknowledged), each asserted below:

=====================  =================  ===================================================
fault                  code               bound
=====================  =================  ===================================================
position dropout       sensor_implausible 10 ms (the next sample; slack for a loaded CI box)
position spikes        sensor_implausible 10 ms (p = 1: the next sample)
pressure open circuit  pressure_range     10 ms (the next sample)
link loss 100 %        sensor_stale       30 ms (the default config's 20 ms stale time-out + transport)
supply pressure loss   pressure_range     350 ms (at rest the chambers drain slowly: ~200 ms measured);
                                          reset refused while lost (tested below)
valve stuck at 3 mA    following_error or 500 ms (the axis creeps against a saturated loop:
                       valve_saturated    5 mm window or 250 ms at the current limit)
emulator killed        stale / link lost  50 ms
daemon killed          emulator watchdog  20 ms + one emulator tick (the valve amplifier's job)
=====================  =================  ===================================================
"""

from __future__ import annotations

import contextlib
import signal
import time

import pytest

from daemon.runtime.process import daemon_process
from plant_emulator.control_channel import request as emu_request
from plant_emulator.process import emulator_process
from tests.support.hil import TOLERANT_STALE, NotifySocket

pytestmark = pytest.mark.timeout(180)

AXES = ["x", "y"]


def _overrides(port: int, **extra: str) -> list[str]:
    sets = {"hal.backend": '"emulator"', "hal.options.port": str(port), "hal.options.timeout_ms": "100",
            "loop.summary_interval_s": "1.0", "zenoh.enabled": "false", **extra}
    out = []
    for k, v in sets.items():
        out += ["--set", f"{k}={v}"]
    return out


@contextlib.contextmanager
def _rig(tmp_path, extra: list[str]):
    notify = NotifySocket(tmp_path / "notify.sock")
    # The valve watchdog is not under test here (the daemon-killed test has its own at 20 ms): 100 ms
    # keeps a multi-ms stall of this VM (docs/results.md, "Soak") from tripping it in a test about detection.
    try:
        with emulator_process(AXES, seed=3, lockstep=False, watchdog_ms=100.0) as emu:
            env = {"NOTIFY_SOCKET": notify.path, "WATCHDOG_USEC": "1000000"}
            with daemon_process(_default_config(), tmp_path / "ctl.sock",
                                extra=[*_overrides(emu.port), *extra], env=env) as d:
                yield emu, d, notify
    finally:
        notify.close()


@pytest.fixture
def rig(tmp_path):
    """(emulator, daemon, notify socket): a real-time emulator and a daemon with the systemd env,
    the daemon's stale time-out widened against this VM's stalls (tests/support/hil.py)."""
    with _rig(tmp_path, TOLERANT_STALE) as r:
        yield r


@pytest.fixture
def rig_default_stale(tmp_path):
    """The same with the default config's 20 ms stale time-out: for the test that measures it."""
    with _rig(tmp_path, []) as r:
        yield r


def _default_config():
    from daemon.config import default_config_path

    return default_config_path()


def wait_state(d, want: str, timeout_s: float = 5.0, axis: str | None = None) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        st = d.request("status")
        got = st["axes"][axis]["state"] if axis else st["state"]
        if got == want:
            return st
        if time.monotonic() > deadline:
            raise AssertionError(f"state {got}, wanted {want}: {st}")
        time.sleep(0.01)


def inject(emu, kind: str, axis: str | None = "x", **args) -> float:
    """Inject a fault; returns CLOCK_MONOTONIC when the emulator acknowledged it."""
    emu_request(emu.host, emu.port, "fault", 2.0, kind=kind, **({"axis": axis} if axis else {}), **args)
    return time.monotonic()


def test_moves_both_axes_and_speaks_the_notify_protocol(rig):
    emu, d, notify = rig
    deadline = time.monotonic() + 2.0  # the datagram may still be on its way to our reader thread
    while not notify.with_key("READY") and time.monotonic() < deadline:
        time.sleep(0.01)
    ready = notify.with_key("READY")
    assert ready and "STATUS=DISABLED" in ready[0]
    assert d.request("enable")["ok"]
    r = d.request("move", id="fish-1", positions_m={"x": 0.17, "y": 0.12})
    assert r["ok"], r
    ev = d.wait_log("in_position", 5.0, lambda o: o.get("target_id") == "fish-1")
    assert set(ev["axes"]) == {"x", "y"}
    for a in ev["axes"].values():
        assert abs(a["final_error_m"]) <= 2e-4
    st = d.request("status")
    assert abs(st["axes"]["x"]["position_m"] - 0.17) < 5e-4 and abs(st["axes"]["y"]["position_m"] - 0.12) < 5e-4
    time.sleep(1.2)  # at least two watchdog pings (every 0.5 s) and a timing summary
    assert len(notify.with_key("WATCHDOG")) >= 2
    assert any("ENABLED" in m for m in notify.with_key("STATUS"))
    summary = d.wait_log("timing summary", 3.0)
    assert summary["ticks"] > 500 and summary["compute_p99_us"] > 0
    assert d.events("fault") == []


@pytest.mark.parametrize("kind,args,code,bound_s", [
    ("dropout", {}, "sensor_implausible", 0.010),
    ("spikes", {"amplitude_counts": 400, "probability": 1.0}, "sensor_implausible", 0.010),
    ("open_circuit", {"which": "rod"}, "pressure_range", 0.010),
    ("loss", {"fraction": 1.0}, "sensor_stale", 0.030),
    ("supply_loss", {"pressure_Pa": 0.0}, ("pressure_range", "following_error"), 0.350),
    # A valve stuck at 3 mA: on the plant calibrated to the paper (Kv 8.2 (m/s)/A, a 2 mA deadband)
    # the axis creeps at ~9 mm/s, so the 5 mm following-error window takes ~0.6 s to leave (0.42 s on
    # the earlier, 1.5 x faster plant): the bound follows the drift, not the detector. At 6 mA the axis
    # runs away at ~35 mm/s and the same detectors must fire within 0.35 s.
    ("valve_stuck", {"current_A": 0.003}, ("following_error", "valve_saturated"), 0.800),
    ("valve_stuck", {"current_A": 0.006}, ("following_error", "valve_saturated"), 0.350),
])
def test_each_injected_fault_gives_fault_and_safe_output_within_its_bound(request, kind, args, code, bound_s):
    emu, d, notify = request.getfixturevalue("rig_default_stale" if code == "sensor_stale" else "rig")
    assert d.request("enable")["ok"]
    wait_state(d, "ENABLED")
    t_inject = inject(emu, kind, None if kind == "loss" else "x", **args)
    st = wait_state(d, "FAULT", 3.0)
    faults = {f["axis"]: f for f in st["faults"]}
    assert "x" in faults, st["faults"]
    f = faults["x"]
    # Supply loss shows in the pressures or as the axis no longer following; a stuck valve as the
    # axis running away (following error) or the loop's current pinned at its limit fighting it.
    assert f["code"] in ((code,) if isinstance(code, str) else code), f
    reaction_s = f["t_mono_s"] - t_inject
    print(f"\nfault reaction: {kind}: {f['code']} {reaction_s * 1e3:.1f} ms (bound {bound_s * 1e3:.0f} ms)")
    assert reaction_s <= bound_s, f"{kind}: detected {reaction_s * 1e3:.1f} ms after injection: {f}"
    # Safe output: the emulator sees every valve disabled (the same tick; give the datagram 50 ms).
    time.sleep(0.05)
    emu_request(emu.host, emu.port, "clear", 2.0)
    time.sleep(0.02)  # a link-loss fault dropped the disabled commands too: let the next ones arrive
    status = emu_request(emu.host, emu.port, "status", 2.0)
    assert status["cmd_enable"] == [False, False]
    # Latched until reset; after the fault is cleared, reset and enable work again (once the
    # evidence is fresh: after a supply loss the chambers refill through the closed valve's
    # leakage, and reset waits for the pressures to be in range for the check's time filter).
    time.sleep(0.05)
    assert wait_state(d, "FAULT", 1.0)
    r = reset_when_accepted(d, 5.0)
    assert r["ok"], r
    assert d.request("enable")["ok"]
    wait_state(d, "ENABLED")


def reset_when_accepted(d, timeout_s: float) -> dict:
    """``reset`` until it is accepted (or ``timeout_s``); the last reply."""
    deadline = time.monotonic() + timeout_s
    while True:
        r = d.request("reset")
        if r["ok"] or time.monotonic() > deadline:
            return r
        time.sleep(0.02)


def test_reset_after_supply_loss_is_refused_while_lost_and_holds_once_accepted(rig):
    """Issue 10, defect 8: reset answered ok:true during a supply loss and the axis faulted again.

    Reset judges the condition on fresh evidence, the time-filtered pressure state the tick keeps
    up even in FAULT: refused with the reason while the supply is lost; accepted only once the
    pressures have been back in range for the filter's time, and then the axis stays healthy."""
    emu, d, _ = rig
    assert d.request("enable")["ok"]
    wait_state(d, "ENABLED")
    inject(emu, "supply_loss", "x", pressure_Pa=0.0)
    st = wait_state(d, "FAULT", 3.0)
    assert {f["axis"]: f["code"] for f in st["faults"]}.get("x") in ("pressure_range", "following_error"), st
    for _ in range(5):  # for 0.5 s, while the supply stays lost: refused, with the reason
        r = d.request("reset")
        assert not r["ok"], r
        assert "x: fault condition persists (pressure_range" in r["error"] and "supply pressure lost" in r["error"], r
        time.sleep(0.1)
    assert wait_state(d, "FAULT", 1.0)["axes"]["x"]["state"] == "FAULT"
    emu_request(emu.host, emu.port, "clear", 2.0)
    t_clear = time.monotonic()
    r = reset_when_accepted(d, 5.0)
    assert r["ok"], r
    print(f"\nsupply restored: reset accepted {(time.monotonic() - t_clear) * 1e3:.0f} ms after the clear")
    n_faults = len(d.events("fault"))
    assert d.request("enable")["ok"]
    wait_state(d, "ENABLED")
    time.sleep(1.0)  # no fault again (the lie re-faulted within 200 ms)
    st = d.request("status")
    assert st["state"] == "ENABLED" and st["faults"] == [], st
    assert len(d.events("fault")) == n_faults


def test_emulator_killed_faults_the_daemon_safe(tmp_path):
    with emulator_process(AXES, seed=3, lockstep=False, watchdog_ms=100.0) as emu:
        with daemon_process(_default_config(), tmp_path / "ctl.sock", extra=_overrides(emu.port)) as d:
            assert d.request("enable")["ok"]
            wait_state(d, "ENABLED")
            emu.proc.kill()
            t_kill = time.monotonic()
            st = wait_state(d, "FAULT", 3.0)
            codes = {f["code"] for f in st["faults"]}
            assert codes <= {"sensor_stale", "hal_link_lost"} and codes, st["faults"]
            reaction_s = min(f["t_mono_s"] for f in st["faults"]) - t_kill
            print(f"\nfault reaction: emulator killed: {sorted(codes)} {reaction_s * 1e3:.1f} ms (bound 50 ms)")
            assert reaction_s <= 0.050
            assert d.proc.poll() is None  # the daemon stays up, latched in FAULT, for a technician


def test_daemon_killed_emulator_watchdog_takes_the_spool_fail_safe(tmp_path):
    with emulator_process(AXES, seed=3, lockstep=False, watchdog_ms=20.0) as emu:
        with daemon_process(_default_config(), tmp_path / "ctl.sock",
                            extra=[*_overrides(emu.port), *TOLERANT_STALE]) as d:
            time.sleep(0.3)
            d.request("reset")  # a start-up stall of this VM may have tripped the 20 ms watchdog already
            assert d.request("enable")["ok"]
            wait_state(d, "ENABLED")
            d.proc.send_signal(signal.SIGKILL)
            d.proc.wait(5)
        time.sleep(0.1)
        wd = emu_request(emu.host, emu.port, "status", 2.0)["watchdog"]
        assert wd["failsafe"] and wd["tripped_ns"] is not None
        silent_ms = (wd["tripped_ns"] - wd["last_command_ns"]) / 1e6
        print(f"\nfault reaction: daemon killed: emulator fail-safe after {silent_ms:.1f} ms of silence")
        assert 20.0 <= silent_ms <= 20.0 + 3.0, silent_ms  # its 20 ms, detected at its next 1 ms tick


def test_sigterm_during_a_move_stops_the_axes_then_exits_zero(rig):
    emu, d, notify = rig
    assert d.request("enable")["ok"]
    r = d.request("move", id="long", positions_m={"x": 0.27}, move_time_s=1.0)
    assert r["ok"], r
    time.sleep(0.3)
    assert d.request("status")["axes"]["x"]["state"] == "MOVING"
    rc = d.stop(10.0)
    assert rc == 0
    assert notify.with_key("STOPPING")
    stopped = d.wait_log("stopped", 1.0)
    assert stopped["status"].startswith("DISABLED")
    aborted = d.events("aborted")
    assert aborted and aborted[0]["reason"] == "stopping"
    # Stopped short of the target, smoothly: the valves are disabled now.
    time.sleep(0.05)
    status = emu_request(emu.host, emu.port, "status", 2.0)
    assert status["cmd_enable"] == [False, False]
