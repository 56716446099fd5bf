"""A restarted plant peer is recognised and ``reset`` brings the axes back (issue 10, defect 6).

Before: the emulator's sequence restarts at 1, the backend dropped every new frame as older than
the dead emulator's last one, and ``reset`` was refused for as long as the old emulator had run.
Now every frame carries its sender's session epoch (``hal/wire.py``): a new epoch re-synchronises
the backend, faults the loop once (``hal_link_lost``: the plant started over behind its back) and
is counted in the status (``hal.counters.peer_restarts``).
"""

from __future__ import annotations

import socket
import time

import pytest

from daemon.runtime.process import daemon_process
from hal import wire
from plant_emulator.process import emulator_process, started

pytestmark = pytest.mark.timeout(120)


def _sets(port: int) -> list[str]:
    out = []
    for k, v in {"hal.backend": '"emulator"', "hal.options.port": str(port), "hal.options.timeout_ms": "100",
                 "zenoh.enabled": "false"}.items():
        out += ["--set", f"{k}={v}"]
    return out


def _wait_state(d, want: str, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        st = d.request("status")
        if st["state"] == want:
            return st
        if time.monotonic() > deadline:
            raise AssertionError(f"state {st['state']}, wanted {want}: {st}")
        time.sleep(0.01)


def _same_port_args(args: list[str], port: int) -> list[str]:
    i = args.index("--port")
    return [*args[: i + 1], str(port), *args[i + 2:]]


def test_hil_emulator_killed_and_restarted_on_the_same_port_reset_brings_the_axes_back(tmp_path):
    from daemon.config import default_config_path

    with emulator_process(["x", "y"], seed=3, lockstep=False, watchdog_ms=100.0) as emu:
        with daemon_process(default_config_path(), tmp_path / "ctl.sock", extra=_sets(emu.port)) as d:
            assert d.request("enable")["ok"]
            _wait_state(d, "ENABLED", 3.0)
            time.sleep(2.0)  # the old emulator's seq runs to ~2000: the old code refused reset this long
            emu.proc.kill()
            st = _wait_state(d, "FAULT", 3.0)
            codes = {f["code"] for f in st["faults"]}
            assert codes and codes <= {"hal_link_lost", "sensor_stale"}, st["faults"]  # FAULT says why
            time.sleep(0.3)  # past the 100 ms link time-out: the backend has declared the link lost
            r = d.request("reset")
            assert not r["ok"], r  # nobody there: refused, link still down
            with started(_same_port_args(emu.args, emu.port), 15.0, 3.0) as (_proc, info):
                assert info["port"] == emu.port and info["wire_version"] == wire.WIRE_VERSION
                t_up = time.monotonic()
                while True:
                    r = d.request("reset")
                    if r["ok"]:
                        break
                    assert time.monotonic() - t_up < 1.0, f"reset still refused 1 s after the restart: {r}"
                    time.sleep(0.02)
                recovery_s = time.monotonic() - t_up
                print(f"\nreset accepted {recovery_s * 1e3:.0f} ms after the restarted emulator listened")
                st = d.request("status")
                assert st["hal"]["counters"]["peer_restarts"] == 1, st["hal"]
                assert st["state"] == "DISABLED" and st["faults"] == [], st
                assert d.request("enable")["ok"]
                r = d.request("move", id="after-restart", positions_m={"x": 0.17, "y": 0.12})
                assert r["ok"], r
                ev = d.wait_log("in_position", 5.0, lambda o: o.get("target_id") == "after-restart")
                assert all(abs(a["final_error_m"]) <= 2e-4 for a in ev["axes"].values())


def test_a_new_epoch_without_a_link_time_out_still_faults_once(tmp_path):
    """A peer that restarts faster than the link time-out is still a restart: one link error from
    read(), then samples again. Driven by hand against a stand-in emulator socket."""
    from hal.backends.emulator import EmulatorBackend

    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(2.0)
    b = EmulatorBackend(["x"], {"port": peer.getsockname()[1], "timeout_ms": 500}, 0.001)

    def serve_open(epoch: int) -> None:
        import json

        data, addr = peer.recvfrom(2048)  # info
        rid = json.loads(data[6:])["id"]
        peer.sendto(wire.pack_control({"id": rid, "ok": True, "axes": ["x"], "lockstep": False, "period_s": 0.001,
                                       "epoch": epoch}, reply=True), addr)
        _, addr = peer.recvfrom(2048)  # HELLO
        send(1, epoch, addr)

    sw_addr = {}

    def send(seq: int, epoch: int, addr=None) -> None:
        addr = addr or sw_addr["a"]
        sw_addr["a"] = addr
        w = wire.SensorWriter(1, epoch)
        w.axis(0, 6000, 1600, 1900, wire.ST_POSITION_VALID | wire.ST_P_HEAD_VALID | wire.ST_P_ROD_VALID)
        peer.sendto(w.head(seq, time.monotonic_ns(), 0), addr)

    import threading

    t = threading.Thread(target=serve_open, args=(0x1111,))
    t.start()
    b.open()
    t.join()
    try:
        send(5000, 0x1111)
        time.sleep(0.02)
        assert b.read()[0].seq == 5000
        send(1, 0x2222)  # restarted: its seq starts over
        time.sleep(0.02)
        with pytest.raises(wire.HalError, match="restarted .session 0x00001111 -> 0x00002222"):
            b.read()
        assert b.read()[0].seq == 1 and b.counters["peer_restarts"] == 1 and b.peer_epoch == 0x2222
        send(2, 0x2222)
        time.sleep(0.02)
        assert b.read()[0].seq == 2 and b.counters["rx_stale"] == 0
        send(1, 0x2222)  # a real duplicate of the same session is still dropped
        time.sleep(0.02)
        b.read()
        assert b.counters["rx_stale"] == 1
    finally:
        b.close()
        peer.close()


# -- the CAN path: a device's boot-up message -----------------------------------------------------------
def _wait(pred, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, f"no {what} within {timeout_s} s"
        time.sleep(0.002)


@pytest.mark.parametrize("role", ["position", "valve"])
def test_can_device_reboot_is_configured_again_and_reset_brings_the_axes_back(role):
    """A device reboots (NMT reset node: boot-up 0x700 + id, data 0x00, its configuration gone): the
    axis faults; the backend configures the device again from the tick; then ``reset``, ``enable``
    and a move work. The daemon loop runs in lockstep with the CAN face on a virtual bus."""
    from daemon.config import load_config
    from daemon.runtime.api import TargetRequest
    from daemon.runtime.daemon import Daemon
    from daemon.runtime.events import TickEvent
    from hal.canopen import protocol as P
    from plant_emulator.can_face.harness import InProcessCan

    cfg = load_config()
    with InProcessCan(["x", "y"], lockstep=True, seed=3) as rig:
        b = rig.backend()
        d = Daemon(cfg, b)
        d.open()
        d.start_loop()
        try:
            _wait(lambda: d.loop.states()[0].name == "DISABLED" and d.loop.states()[1].name == "DISABLED", 5.0,
                  "DISABLED")
            assert d.command("enable")["ok"]
            node_id = rig.call(lambda f: f.device("x", role).node_id)
            rig.call(lambda f: f.device("x", role).on_nmt(P.NMT_RESET_NODE, f._clock()))
            _wait(lambda: d.status()["state"] == "FAULT", 5.0, "FAULT after the reboot")
            faults = {f["axis"]: f for f in d.active_faults()}
            fx = faults["x"]
            assert fx["code"] == "hal_device" and f"node {node_id}): rebooted" in fx["message"], faults

            def reset_ok() -> bool:
                return d.command("reset")["ok"]

            _wait(reset_ok, 5.0, "reset accepted")  # refused until the device is configured again
            assert b.counters["device_restarts"] == 1 and b.counters["device_reconfigured"] == 1
            assert b.status()["reconfiguring"] == []
            assert d.status()["faults"] == [] and d.command("enable")["ok"]
            r = d.submit_target(TargetRequest("after-reboot", {"x": 0.17, "y": 0.12}))
            assert r.accepted, r.reason

            def in_position() -> bool:
                recs, _, _ = d.loop.events.drain(0)
                return any(rec[0] == TickEvent.IN_POSITION for rec in recs)

            try:
                _wait(in_position, 10.0, "in position after the reboot")
            except AssertionError as err:
                raise AssertionError(f"{err}: {d.status()}; backend {b.status()}") from None
            assert abs(d.status()["axes"]["x"]["position_m"] - 0.17) < 5e-4
        finally:
            d.stop_loop()
