"""A frozen position sensor must not let the rod run away: ``position_motion_mismatch`` in the loop.

Hardware in the loop, as a deployment runs: ``hydrotrack run`` and the real-time plant emulator as two
processes on loopback, through the UDP face (``emulator`` backend) and through the CAN face
(``can`` backend over socketcand). The emulator's ``stuck`` fault freezes one axis's position
sensor; the test subscribes to the emulator's TRUTH frames (the plant's true position and the
current its valve really carries, stamped with CLOCK_MONOTONIC like the daemon's fault time) and
measures, per case:

* detection time: from the onset (at rest: the first instant the valve's applied current exceeds
  the motion threshold after the step command; during a move: the injection's acknowledgement) to
  the daemon's fault time;
* true-rod travel: the farthest the true rod got from the frozen reading, until it came to rest
  with the valve safe.

Both are asserted against the stated bounds of ``daemon/runtime/faults.py``
(``MOTION_MISMATCH_DETECTION_BOUND_S``, ``MOTION_MISMATCH_TRAVEL_BOUND_M``; derivation in
``daemon/runtime/safety.py``). Cases: both axes, both directions, at rest (a 2 mm step command,
the issue's reproduction) and 10 mm into a 50 mm move, on both paths.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from collections.abc import Iterator

import pytest

from daemon.config import default_config_path, load_config
from daemon.runtime import faults as F
from daemon.runtime.process import daemon_process
from hal import wire
from plant_emulator.control_channel import request as emu_request
from plant_emulator.process import emulator_process

pytestmark = pytest.mark.timeout(240)

AXES = ["x", "y"]
START_M = 0.15
STEP_M = 0.002      # at rest: the reproduction, `ctl move x=0.148` from 0.15
MOVE_M = 0.050      # during a move: frozen once 10 mm into a 50 mm move (planned ~0.38 s), at speed
FREEZE_AFTER_M = 0.010


class TruthTap:
    """TRUTH frames of an emulator face (UDP control channel), recorded by a thread.

    ``frames`` holds (t_s, arrival_s, [(x_m, current_A) per axis]): ``t_s`` is the plant's time
    (real time: CLOCK_MONOTONIC, the clock of the daemon's ``t_mono_s``; lockstep: simulated),
    ``arrival_s`` CLOCK_MONOTONIC when the frame arrived here."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect((host, port))
        self.sock.settimeout(0.1)
        self.frames: list[tuple[float, float, list[tuple[float, float]]]] = []
        self._lock = threading.Lock()
        self._stop = False
        self._t = threading.Thread(target=self._run, name="truth-tap", daemon=True)
        self._t.start()
        self.sock.send(wire.pack_control({"id": 1, "cmd": "subscribe_truth"}))
        deadline = time.monotonic() + 5.0
        while not self.frames:
            assert time.monotonic() < deadline, "no TRUTH frames from the emulator"
            time.sleep(0.01)

    def _run(self) -> None:
        buf = bytearray(wire.MAX_DATAGRAM)
        head, ax = wire.TRUTH_HEAD, wire.TRUTH_AXIS
        while not self._stop:
            try:
                n = self.sock.recv_into(buf)
            except (TimeoutError, OSError):
                continue
            try:
                if wire.validate(buf, n) != wire.TRUTH:
                    continue
            except wire.WireError:
                continue
            t_ns = head.unpack_from(buf, 0)[-1]
            axes = []
            for k in range(len(AXES)):
                v = ax.unpack_from(buf, head.size + ax.size * k)
                axes.append((v[0], v[7]))  # position_m, applied current_A
            with self._lock:
                self.frames.append((t_ns * 1e-9, time.monotonic(), axes))
                if len(self.frames) > 120_000:
                    del self.frames[:60_000]

    def since(self, arrival_s: float) -> list[tuple[float, float, list[tuple[float, float]]]]:
        """Frames that arrived at or after ``arrival_s`` (CLOCK_MONOTONIC)."""
        with self._lock:
            return [f for f in self.frames if f[1] >= arrival_s]

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.send(wire.pack_control({"id": 2, "cmd": "unsubscribe_truth"}))
        self._stop = True
        self._t.join(1.0)
        self.sock.close()


class Rig:
    def __init__(self, name: str, d, host: str, control_port: int) -> None:
        self.name, self.d, self.host, self.control_port = name, d, host, control_port
        self.tap = TruthTap(host, control_port)

    def fault(self, kind: str, axis: str | None = None, **args) -> float:
        emu_request(self.host, self.control_port, "fault", 2.0, kind=kind, **({"axis": axis} if axis else {}), **args)
        return time.monotonic()

    def clear(self) -> None:
        emu_request(self.host, self.control_port, "clear", 2.0)


def _sets(**kv: str) -> list[str]:
    out = []
    for k, v in {"loop.summary_interval_s": "5.0", "zenoh.enabled": "false", **kv}.items():
        out += ["--set", f"{k}={v}"]
    return out


@contextlib.contextmanager
def _udp_rig(tmp: str) -> Iterator[Rig]:
    # The valve watchdog is not under test: 100 ms keeps a VM stall from tripping it (test_runtime_hil.py).
    with emulator_process(AXES, seed=3, lockstep=False, watchdog_ms=100.0, initial_position_m=START_M) as emu:
        extra = _sets(**{"hal.backend": '"emulator"', "hal.options.port": str(emu.port),
                         "hal.options.timeout_ms": "100"})
        with daemon_process(default_config_path(), f"{tmp}/udp.sock", extra=extra) as d:
            rig = Rig("udp", d, emu.host, emu.port)
            try:
                yield rig
            finally:
                rig.tap.close()


@contextlib.contextmanager
def _can_rig(tmp: str) -> Iterator[Rig]:
    """The CAN path in lockstep (the face steps its plant at each of the daemon's SYNCs, simulated
    time): in real time the can backend's tick needs more than this shared 2-core VM gives it
    (compute p99 1.5 ms against the 1 ms period, 160 overruns in 5 s, following-error and
    TPDO-missing faults on plain moves), which would test the VM, not the supervision."""
    from plant_emulator.process import LOCKSTEP_TIMEOUTS, can_emulator_process

    logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
    with can_emulator_process(AXES, seed=3, lockstep=True, initial_position_m=START_M) as emu:
        opts = {f"hal.options.{k}": ("true" if v is True else repr(v)) for k, v in LOCKSTEP_TIMEOUTS.items()}
        extra = _sets(**{"hal.backend": '"can"', "hal.options.interface": '"socketcand"',
                         "hal.options.host": f'"{emu.host}"', "hal.options.port": str(emu.port),
                         "hal.options.channel": f'"{emu.channel}"', **opts})
        with daemon_process(default_config_path(), f"{tmp}/can.sock", extra=extra) as d:
            rig = Rig("can", d, emu.host, emu.control_port)
            try:
                yield rig
            finally:
                rig.tap.close()


@pytest.fixture(scope="module", params=["udp", "can"])
def rig(request, tmp_path_factory):
    tmp = str(tmp_path_factory.mktemp(f"motion-{request.param}"))
    with (_udp_rig if request.param == "udp" else _can_rig)(tmp) as r:
        yield r


def _status(d) -> dict:
    return d.request("status")


def _wait_state(d, want: str, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        st = _status(d)
        if st["state"] == want:
            return st
        if time.monotonic() > deadline:
            raise AssertionError(f"state {st['state']}, wanted {want}: {st}")
        time.sleep(0.005)


def _ready_at_start(rig: Rig) -> None:
    """Faults cleared, reset (on fresh evidence: retried while refused), enabled, both axes at START_M."""
    d = rig.d
    rig.clear()
    deadline = time.monotonic() + 5.0
    while _status(d)["state"] == "FAULT":
        r = d.request("reset")
        if r["ok"]:
            break
        assert time.monotonic() < deadline, f"reset still refused: {r}"
        time.sleep(0.05)
    assert d.request("enable")["ok"]
    _wait_state(d, "ENABLED", 2.0)
    n = len(d.logs)
    tid = f"home-{time.monotonic_ns()}"
    r = d.request("move", id=tid, positions_m={"x": START_M, "y": START_M})
    assert r["ok"], r
    d.wait_log("in_position", 5.0, lambda o: o.get("target_id") == tid, start=n)
    time.sleep(0.15)  # at rest, the valve back under the motion threshold


CASES = [(axis, sign, phase) for phase in ("rest", "move") for axis in AXES for sign in (-1, +1)]


@pytest.mark.parametrize("axis,sign,phase", CASES, ids=[f"{a}-{'neg' if s < 0 else 'pos'}-{p}" for a, s, p in CASES])
def test_frozen_position_sensor_faults_before_the_rod_runs_away(rig, axis, sign, phase):
    d = rig.d
    _ready_at_start(rig)
    k = AXES.index(axis)
    i_motion_A = load_config().axes[axis].safety.motion_current_mA * 1e-3
    tid = f"{phase}-{axis}-{sign}-{time.monotonic_ns()}"
    if phase == "rest":
        t_inject = rig.fault("stuck", axis)
        time.sleep(0.03)
        r = d.request("move", id=tid, positions_m={axis: START_M + sign * STEP_M})
        assert r["ok"], r
    else:
        r = d.request("move", id=tid, positions_m={axis: START_M + sign * MOVE_M})
        assert r["ok"], r
        deadline = time.monotonic() + 5.0
        while abs(_status(d)["axes"][axis]["position_m"] - START_M) < FREEZE_AFTER_M:  # at speed
            assert time.monotonic() < deadline, "the move did not start"
            time.sleep(0.002)
        t_inject = rig.fault("stuck", axis)
    st = _wait_state(d, "FAULT", 3.0)
    faults = {f["axis"]: f for f in st["faults"]}
    assert axis in faults, st["faults"]
    f = faults[axis]
    assert f["code"] == "position_motion_mismatch", f
    x_frozen = _status(d)["axes"][axis]["position_m"]  # what the daemon still reads
    # During a move the sensor froze before the injection's acknowledgement came back: from a
    # little before it. Plant time throughout (both paths): the valve is safe from the first frame
    # whose applied current is the fail-safe spool's 0 and stays there; wait for 0.25 s past it.
    deadline = time.monotonic() + 10.0
    while True:
        frames = rig.tap.since(t_inject if phase == "rest" else t_inject - 0.1)
        last_live = max((n for n, fr in enumerate(frames) if fr[2][k][1] != 0.0), default=None)
        assert last_live is not None, "no TRUTH frames with the valve driven"
        if last_live + 1 < len(frames) and frames[-1][0] > frames[last_live + 1][0] + 0.25:
            break
        assert time.monotonic() < deadline, "the valve never went safe (or TRUTH frames stopped)"
        time.sleep(0.05)
    t_safe = frames[last_live + 1][0]
    if phase == "rest":
        # The hold at rest stays under the motion threshold; the step command takes it beyond.
        onset_n = next((n for n, fr in enumerate(frames) if abs(fr[2][k][1]) > i_motion_A), None)
        assert onset_n is not None, "the valve current never exceeded the motion threshold"
    else:
        # The sensor froze where the true rod was (to within half a count): the last frame in which
        # the rod had not yet passed the frozen reading.
        half_count = 12.5e-6
        onset_n = max(n for n, fr in enumerate(frames[:last_live + 1]) if (fr[2][k][0] - x_frozen) * sign <= half_count)
    onset = frames[onset_n][0]
    safe_s = t_safe - onset
    travel_m = max(abs(fr[2][k][0] - x_frozen) for fr in frames[onset_n:])
    x_end = frames[-1][2][k][0]
    daemon_s = f["t_mono_s"] - onset if rig.name == "udp" else float("nan")  # real time: one clock
    seen = f" (the daemon's fault at {daemon_s * 1e3:.1f} ms)" if rig.name == "udp" else ""
    print(f"\nmotion mismatch [{rig.name} {axis} {'-' if sign < 0 else '+'} {phase}]: valve safe "
          f"{safe_s * 1e3:.1f} ms after onset{seen}, true-rod travel "
          f"{travel_m * 1e3:.2f} mm (bounds {F.MOTION_MISMATCH_DETECTION_BOUND_S * 1e3:.0f} ms, "
          f"{F.MOTION_MISMATCH_TRAVEL_BOUND_M * 1e3:.0f} mm); {f['message']}")
    assert 0.0 < safe_s <= F.MOTION_MISMATCH_DETECTION_BOUND_S, f
    if rig.name == "udp":
        assert 0.0 < daemon_s <= safe_s + 0.005  # the daemon saw it first; the valve followed
    assert travel_m <= F.MOTION_MISMATCH_TRAVEL_BOUND_M
    # The rod ran the way the valve drove it, and stopped: at rest at the end of the window.
    tail = [fr[2][k][0] for fr in frames if fr[0] >= t_safe + 0.2]
    assert tail and max(tail) - min(tail) < 0.2e-3, "the true rod is still moving with the valve safe"
    assert (x_end - x_frozen) * sign > 0.0
    # Safe output: no axis controlled (the machine's axes stop together).
    assert all(a["state"] in ("FAULT", "DISABLED") for a in _status(d)["axes"].values())


CREEP_CASES = [("x", +1), ("y", -1)]
CREEP_STEP_M = 60e-6  # 2.4 counts: inside the breakaway ramp's 3 counts, where only the rest guard acts
CREEP_BOUND_M = 1.0e-3


@pytest.mark.parametrize("axis,sign", CREEP_CASES, ids=[f"{a}-{'neg' if s < 0 else 'pos'}" for a, s in CREEP_CASES])
def test_a_sensor_frozen_a_few_counts_short_at_rest_leaves_the_valve_at_its_null(rig, axis, sign):
    """The rest push (i_th + K1 e, ~2.5 mA) under the 5.5 mA the frozen-sensor check counts from: with the
    sensor frozen it drove the rod unseen (5.5 mm/s, nominal plant). The rest guard probes at the valve's
    null after 30 ms with the reading unchanged and, with no answer, stays there: the true rod stops
    within CREEP_BOUND_M and the valve carries 0 mA (TRUTH frames). No fault: the daemon cannot tell this
    from a rod that did not spring back."""
    d = rig.d
    _ready_at_start(rig)
    k = AXES.index(axis)
    t_inject = rig.fault("stuck", axis)
    time.sleep(0.03)
    x_read = _status(d)["axes"][axis]["position_m"]  # the frozen reading
    tid = f"creep-{axis}-{sign}-{time.monotonic_ns()}"
    r = d.request("move", id=tid, positions_m={axis: x_read + sign * CREEP_STEP_M})
    assert r["ok"], r
    deadline = time.monotonic() + 10.0
    while True:  # 1.5 s of plant time after the injection
        frames = rig.tap.since(t_inject)
        if frames and frames[-1][0] >= frames[0][0] + 1.5:
            break
        assert time.monotonic() < deadline, "TRUTH frames stopped"
        time.sleep(0.05)
    x0 = frames[0][2][k][0]
    travel_m = max(abs(fr[2][k][0] - x0) for fr in frames)
    tail = [fr for fr in frames if fr[0] >= frames[-1][0] - 0.5]
    tail_A = max(abs(fr[2][k][1]) for fr in tail)
    tail_m = max(fr[2][k][0] for fr in tail) - min(fr[2][k][0] for fr in tail)
    st = _status(d)
    print(f"\nfrozen {sign * CREEP_STEP_M * 1e6:+.0f} um short at rest [{rig.name} {axis}]: true-rod travel "
          f"{travel_m * 1e3:.2f} mm (bound {CREEP_BOUND_M * 1e3:.0f} mm), valve {tail_A * 1e3:.2f} mA over the "
          f"last 0.5 s, state {st['axes'][axis]['state']}")
    assert travel_m <= CREEP_BOUND_M
    assert tail_A == 0.0, "the valve is still driven"
    assert tail_m <= 2.0e-5, "the true rod is still moving"
    assert st["axes"][axis]["state"] != "FAULT", st["faults"]
