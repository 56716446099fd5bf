"""Issue 10, the intake: targets whose rates would plan NaN (defect 2), commands half applied
behind a failure reply (defect 7), stale targets superseding a newer one (defect 9), and the two
faces' parsers disagreeing (the minor items). In one process, on the embedded (lockstep) plant.
"""

from __future__ import annotations

import json
import math
import socket
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daemon.config import load_config
from daemon.control.axis import AxisControl
from daemon.control.controllers import ControllerKind
from daemon.net import commands
from daemon.net.service import ZenohService
from daemon.runtime import requests
from daemon.runtime import targets as T
from daemon.runtime.api import TargetRequest, TargetResult
from daemon.runtime.control_socket import ControlServer, read_line, request
from daemon.runtime.faults import FaultCode
from daemon.runtime.mailbox import ApplyMove
from daemon.runtime.payload import MAX_DEPTH
from daemon.runtime.states import AxisState
from daemon.runtime.targets import TargetIntake, TargetValidator
from tests.daemon.runtime.test_runtime_loop import command, make, ticks
from tests.support.net_support import client, free_port, get_json, wait_until

pytestmark = pytest.mark.timeout(120)

BAD_VELOCITY = 5e-324  # the issue's crashing target


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def enabled(cfg, run_loop: bool = False):
    d, b = make(cfg)
    ticks(d, 2)
    assert command(d, "enable").ok
    ticks(d, 5)
    if run_loop:
        d.start_loop()
    return d, b


# -- defect 2: rates and times bounded, the plan finite and within max_move_time_s ---------------
@pytest.mark.parametrize("extra,words", [
    ({"max_velocity_m_per_s": BAD_VELOCITY}, ["max_velocity_m_per_s", "at least 0.001 m/s"]),
    ({"max_velocity_m_per_s": 1e-9}, ["at least 0.001 m/s"]),
    ({"max_velocity_m_per_s": -0.0}, ["max_velocity_m_per_s"]),
    ({"move_time_s": BAD_VELOCITY}, ["move_time_s", "at least 0.001 s"]),
    ({"move_time_s": 1e-300}, ["move_time_s"]),
    ({"move_time_s": -0.0}, ["move_time_s"]),
])
def test_rates_and_times_below_their_floor_are_refused(cfg, extra, words):
    it = TargetIntake.from_config(cfg)
    calls = []
    a = it.handle_bytes(json.dumps({"id": "c1", "x_m": 0.17, **extra}).encode(),
                        lambda r: calls.append(r) or TargetResult(True))
    assert not a.accepted and a.code == T.LIMITS and not calls
    for w in words:
        assert w in a.reason


def test_the_issues_target_is_refused_and_the_loop_lives(cfg):
    d, _ = enabled(cfg, run_loop=True)
    try:
        it = TargetIntake.from_config(cfg)
        a = it.handle_bytes(b'{"id":"c1","x_m":0.17,"max_velocity_m_per_s":5e-324}', d.submit_target)
        assert not a.accepted and a.code == T.LIMITS
        # 2 mm/s passes the floor, but ~0.13 m at 2 mm/s is a ~120 s move: refused after planning.
        a = it.handle_bytes(b'{"id":"c2","x_m":0.28,"max_velocity_m_per_s":0.002}', d.submit_target)
        assert not a.accepted and a.code == T.RUNTIME and "max_move_time_s" in a.reason, a
        assert d.loop_alive and d.loop.states() == (AxisState.ENABLED, AxisState.ENABLED)
        # Past the validator (a script, a bug): the trajectory refuses an infinite duration itself
        # (the planner's own check of a non-finite plan stays behind it).
        r = d.submit_target(TargetRequest("raw", {"x": 0.17}, max_velocity_m_per_s=BAD_VELOCITY))
        assert not r.accepted and "the move would take inf s" in r.reason, r
        assert d.loop_alive and d.loop.states() == (AxisState.ENABLED, AxisState.ENABLED)
    finally:
        d.close()


_adversarial = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e-300, max_value=1e-300),             # subnormals and tiny, both signs
    st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1e-9, 1e-3, 0.001 - 1e-18,
                     0.001 + 1e-18, 1e308, 1.7976931348623157e308, 0.4, 0.3999999, 30.0, 30.000001]),
    st.integers(min_value=-10, max_value=10**30),
)


def _mostly(good, bad=_adversarial, share_good: int = 3):
    """``good`` ``share_good`` times in ``share_good + 1``, else ``bad``: so the property reaches
    the planner often, while every adversarial value is still tried."""
    return st.sampled_from([True] * share_good + [False]).flatmap(lambda ok: good if ok else bad)


_position = _mostly(st.floats(min_value=0.011, max_value=0.289))
_move_time = _mostly(st.one_of(st.none(), st.floats(min_value=0.0, max_value=31.0)))
_velocity = _mostly(st.one_of(st.none(), st.floats(min_value=0.0, max_value=0.5),
                              st.floats(min_value=1e-4, max_value=1e-2)))


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(x=_position, y=st.one_of(st.none(), _position), move_time=_move_time, vmax=_velocity, moving=st.booleans())
def test_no_valid_target_plans_a_nonfinite_or_overlong_move(cfg, planners, x, y, move_time, vmax, moving):
    """Property: whatever passes the validator plans finite and within max_move_time_s, or is
    refused by the planner with a reason, from rest and during a move."""
    validator, planner, loop = planners[moving]
    obj = {"id": "p"}
    for k, v in (("x_m", x), ("y_m", y), ("move_time_s", move_time), ("max_velocity_m_per_s", vmax)):
        if v is not None:
            obj[k] = v
    try:
        raw = json.dumps(obj, allow_nan=True).encode()
    except (OverflowError, ValueError):
        return
    try:
        req = validator.request("p", validator.decode(raw))
    except T._Reject:
        return
    pm = planner.plan_target(req, loop.t_s, 1)
    if isinstance(pm, str):
        assert pm  # refused with a reason
        return
    assert isinstance(pm, ApplyMove)
    for traj in pm.trajectories:
        for seg in (traj.first, traj.second):
            if seg is not None:
                vals = (seg.t0_s, seg.duration_s, seg.c0, seg.c1, seg.c2, seg.c3, seg.c4, seg.c5)
                assert all(math.isfinite(v) for v in vals), (obj, vals)
        assert traj.t_end_s - pm.t_apply_s <= cfg.targets.max_move_time_s, obj
        traj.evaluate(pm.t_apply_s + 0.5 * (traj.t_end_s - pm.t_apply_s))
        assert math.isfinite(traj.position_m)


@pytest.fixture(scope="module")
def planners(cfg):
    """(validator, planner, loop) at rest and during a move, on lockstep daemons ticked by hand."""
    out = {}
    made = []
    for moving in (False, True):
        d, _ = enabled(cfg)
        made.append(d)
        if moving:
            pm = d.planner.plan_target(TargetRequest("m", {"x": 0.25, "y": 0.05}), d.loop.t_s, 1)
            assert isinstance(pm, ApplyMove)
            d.loop.post(pm)
            ticks(d, 150)  # mid-move: fast, with velocity and acceleration
            assert d.loop.slots[0].state == AxisState.MOVING
        out[moving] = (TargetValidator.from_config(cfg), d.planner, d.loop)
    yield out
    for d in made:
        d.close()


def test_a_nan_current_faults_the_axis_with_safe_output_in_the_same_tick_and_the_loop_lives(cfg, monkeypatch):
    d, b = enabled(cfg)
    slot = d.loop.slots[0]
    real_step = AxisControl.step
    poisoned = {"on": True}

    def step(self, sample, t_s):  # x's controller computes NaN
        i_A = real_step(self, sample, t_s)
        return math.nan if (self is slot.ctrl and poisoned["on"]) else i_A

    monkeypatch.setattr(AxisControl, "step", step)
    n = len(b.written)
    ticks(d, 1)
    assert slot.state == AxisState.FAULT and slot.fault_code == FaultCode.CONTROL_NONFINITE
    assert b.written[n] == [(0.0, False), (0.0, False)], "NaN reached the valve, or the other axis kept going"
    assert d.loop.slots[1].state == AxisState.DISABLED
    assert "not finite" in d.active_faults()[0]["message"]
    poisoned["on"] = False
    # The loop thread keeps ticking after it.
    d.start_loop()
    t0 = d.loop.tick_count
    time.sleep(0.1)
    assert d.loop_alive and d.loop.tick_count > t0 + 10
    d.close()


def test_an_encoder_that_raises_on_a_value_faults_every_axis_and_the_loop_lives(cfg):
    d, b = enabled(cfg)
    calls = {"n": 0}

    def encoder(cmds):
        calls["n"] += 1
        if calls["n"] == 3:
            raise ValueError("cannot convert float NaN to integer")  # what the UDP wire encoder raised

    b.on_write = encoder
    d.start_loop()
    deadline = time.monotonic() + 5.0
    while calls["n"] < 50 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert d.loop_alive and calls["n"] >= 50
    assert all(s.state == AxisState.FAULT and s.fault_code == FaultCode.CONTROL_NONFINITE for s in d.loop.slots)
    assert b.safe_calls >= 1
    d.close()


# -- defect 7: all the named axes or none, and nothing moves while the machine is FAULT ---------
def test_controller_switch_during_a_move_changes_no_axis(cfg):
    d, _ = enabled(cfg, run_loop=True)
    try:
        assert d.submit_target(TargetRequest("a", {"x": 0.27})).accepted  # x moves, y holds
        assert d.loop.slots[0].state == AxisState.MOVING
        kinds = [s.ctrl.kind for s in d.loop.slots]
        r = d.command("controller", {"kind": "afc" if kinds[1] == ControllerKind.PD else "pd"})
        assert not r["ok"] and "MOVING" in r["error"]
        assert [s.ctrl.kind for s in d.loop.slots] == kinds, "y was switched behind a failure reply"
        assert r["axes"] == {"x": "unchanged", "y": "unchanged"}
    finally:
        d.close()


def test_with_one_axis_in_fault_nothing_is_enabled_or_moved(cfg):
    d, b = make(cfg)
    ticks(d, 2)

    def dropout(samples):
        samples[0].position_valid = False  # x's sensor: a condition that persists

    b.on_read = dropout
    ticks(d, 3)
    assert d.loop.states() == (AxisState.FAULT, AxisState.DISABLED)
    d.start_loop()
    try:
        for args in (None, {"axis": "y"}):
            r = d.command("enable", args)
            assert not r["ok"] and "FAULT" in r["error"] and "reset first" in r["error"], r
            assert d.loop.slots[1].state == AxisState.DISABLED, "y was enabled while x is in FAULT"
            assert r["axes"]["y"] == "unchanged"
        y0 = d.loop.slots[1].ctrl.position_m
        r = d.submit_target(TargetRequest("y-only", {"y": y0 + 0.02}))
        assert not r.accepted and "FAULT" in r.reason
        assert d.loop.slots[1].state == AxisState.DISABLED and d.loop.slots[1].serial == 0
        # Reset once the condition is gone: then enable works on both, and the reply says so.
        b.on_read = None
        time.sleep(0.05)
        assert d.command("reset")["ok"]
        r = d.command("enable")
        assert r["ok"] and r["axes"] == {"x": "enabled", "y": "enabled"}, r
    finally:
        d.close()


def test_a_target_planned_before_a_fault_is_not_applied_after_it(cfg):
    """The tick re-checks the machine state: a plan for y made while x was fine is refused once x
    faulted (y's own generation says nothing about x)."""
    d, b = enabled(cfg)
    pm = d.planner.plan_target(TargetRequest("y", {"y": 0.12}), d.loop.t_s + 0.003, 7)
    assert isinstance(pm, ApplyMove)
    d.loop._fault(d.loop.slots[0], int(FaultCode.SENSOR_IMPLAUSIBLE), d.loop.t_s, 1.0, 0.0)
    pm.expect = ((1, d.loop.slots[1].gen),)  # as if y had not been touched by the fault
    d.loop._apply_move(pm, d.loop.t_s)
    assert pm.done and not pm.ok and not pm.retry and "FAULT" in pm.reason
    assert d.loop.slots[1].serial == 0
    d.close()


# -- defect 9: the order of arrival ------------------------------------------------------------
def test_a_target_older_than_the_newest_accepted_is_superseded(cfg):
    d, _ = enabled(cfg, run_loop=True)
    try:
        now = d.arrival_ns()
        assert d.submit_target(TargetRequest("new", {"x": 0.2}, arrival_ns=now)).accepted
        r = d.submit_target(TargetRequest("old", {"x": 0.1}, arrival_ns=now - 1_000_000))
        assert not r.accepted and r.superseded and "superseded" in r.reason
        assert d.loop.slots[0].target_m == pytest.approx(0.2)
        assert d.status()["targets"] == {"newest_accepted_id": "new", "superseded": 1}
        # Unstamped (a script, the control socket): stamped on entry, so newer than both.
        assert d.submit_target(TargetRequest("later", {"x": 0.15})).accepted
    finally:
        d.close()


def test_a_socket_target_is_ordered_after_a_queued_put_whose_sender_clock_runs_ahead(cfg):
    """Zenoh's HLC keeps a sender's timestamp (up to its 500 ms delta ahead); a target stamped by
    the daemon itself (control socket, script) is stamped from that same clock, so a put queued
    before it cannot supersede it."""
    d, _ = enabled(cfg, run_loop=True)
    try:
        ahead_ns = time.time_ns() + 300_000_000  # the queued put's stamp: its sender runs 300 ms ahead
        d.add_arrival_clock(lambda: ahead_ns + 1)  # the session's HLC has seen it
        assert d.submit_target(TargetRequest("socket", {"x": 0.2})).accepted
        r = d.submit_target(TargetRequest("queued-put", {"x": 0.1}, arrival_ns=ahead_ns))
        assert not r.accepted and r.superseded
        assert d.loop.slots[0].target_m == pytest.approx(0.2)
    finally:
        d.close()


def test_the_intake_refuses_stale_targets_before_the_rate_and_remembers_why(cfg):
    it = TargetIntake.from_config(cfg)
    submitted = []

    def submit(req):
        submitted.append(req)
        return TargetResult(True)

    assert it.handle_bytes(b'{"id": "legit", "x_m": 0.1}', submit, arrival_ns=2_000).accepted
    tokens = it.bucket._tokens
    a = it.handle_bytes(b'{"id": "stale", "x_m": 0.2}', submit, arrival_ns=1_000)
    assert not a.accepted and a.code == T.SUPERSEDED and "superseded" in a.reason
    assert [r.target_id for r in submitted] == ["legit"] and it.bucket._tokens >= tokens
    assert it.counters.rejected[T.SUPERSEDED] == 1


def test_flood_then_a_legit_target_the_legit_one_stays_and_no_rejection_goes_untold():
    """10,000 valid distinct targets put in about a second, then one by query: once accepted, the
    flood's leftovers in the ring (256 of them, ~130 ms of draining) never replace it. Every put
    refused while the rejection events were rate-limited is counted where the sender can see it.
    The worker's budget is held below the flood's rate so that leftovers are still queued when the
    legit target is accepted (at the default budget the worker keeps up and none are left)."""
    cfg = load_config(None, [f'zenoh.listen=["tcp/127.0.0.1:{free_port()}"]', "zenoh.multicast_scouting=false",
                             "zenoh.ingress_budget_per_s=2000"])
    d, _ = enabled(cfg, run_loop=True)
    svc = ZenohService(d, cfg).start()
    try:
        with client(cfg) as c:
            assert get_json(c, svc.keys.targets, json.dumps({"id": "hello", "x_m": 0.15}))[0]["accepted"]
            pub = c.declare_publisher(svc.keys.targets)
            t0 = time.monotonic()
            for k in range(10_000):
                pub.put(json.dumps({"id": f"flood-{k}", "x_m": 0.14 + k * 2e-6}))  # distinct, near x
            flood_s = time.monotonic() - t0
            legit_x = 0.2231  # far from the flood's positions
            legit = None
            for attempt in range(100):  # the flood may have just used the rate's token: retry
                r = get_json(c, svc.keys.targets, json.dumps({"id": f"legit-{attempt}", "x_m": legit_x}))[0]
                if r["accepted"]:
                    legit = r["id"]
                    break
                assert r["code"] == T.RATE, (r, d.active_faults())
                time.sleep(0.01)
            assert legit is not None
            time.sleep(0.6)  # longer than the ring took to drain (~130 ms)
            x = d.loop.slots[0]
            assert x.target_m == pytest.approx(legit_x), \
                f"a stale flood target replaced {legit} (flood {flood_s:.2f} s)"
            assert d.newest_accepted_id == legit
            assert svc.intake.counters.rejected[T.SUPERSEDED] + d.superseded >= 1  # the leftovers were refused
            # Suppressed rejection events are counted, and the count stays visible after the next
            # rejection is published (it once went back to 0 there).
            suppressed = svc.stats()["events"]["rejections_suppressed"]
            assert suppressed > 0
            time.sleep(1.1)  # the rejection events' bucket refills
            events: list[dict] = []
            sub = c.declare_subscriber(svc.keys.events, lambda smp: events.append(json.loads(smp.payload.to_bytes())))
            time.sleep(0.2)
            c.put(svc.keys.targets, json.dumps({"id": "bad", "x_m": 5.0}))
            assert wait_until(lambda: any(e.get("target_id") == "bad" for e in events), 3.0)
            assert svc.stats()["events"]["rejections_suppressed"] >= suppressed
            bad = next(e for e in events if e.get("target_id") == "bad")
            assert bad["data"]["suppressed_total"] >= suppressed
            sub.undeclare()
    finally:
        svc.close()
        d.close()


# -- the minor items: one parser, one set of rules on both faces -------------------------------
class _Handle:
    axes = ("x", "y")

    def __init__(self):
        self.calls = []

    def command(self, name, args=None):
        self.calls.append((name, args))
        return {"ok": True}

    def submit_target(self, req):
        self.calls.append(("target", req))
        return TargetResult(True)


class _Log:
    def info(self, *a, **k) -> None:
        pass


def _socket_reply(cfg, line: bytes) -> dict:
    """The control socket's reply to one request line (the server's own entry point, unstarted)."""
    return ControlServer(Path("/nonexistent/ctl.sock"), _Handle(), cfg, _Log()).handle_request(line)


@pytest.mark.parametrize("name,payload,socket_line,words", [
    ("controller", b'{"kind": "PD"}', b'{"cmd": "controller", "kind": "PD"}', "kind must be one of"),
    ("enable", b'{"axis": "x", "axis": "y"}', b'{"cmd": "enable", "axis": "x", "axis": "y"}', "more than once"),
    ("enable", b'{"axis": "X"}', b'{"cmd": "enable", "axis": "X"}', "not a configured axis"),
    ("enable", b'{"axis": NaN}', b'{"cmd": "enable", "axis": NaN}', "NaN"),
    ("reset", b'[' * 3000, b'[' * 3000, "nests deeper"),
])
def test_both_faces_refuse_the_same_requests_for_the_same_reason(cfg, name, payload, socket_line, words):
    with pytest.raises(commands.CommandError, match=words):
        commands.parse_args(name, payload[:commands.MAX_ARGS_BYTES], {}, tuple(cfg.axes))
    r = _socket_reply(cfg, socket_line)
    assert r["ok"] is False and words in r["error"], r


def test_a_selector_parameter_repeated_or_given_twice_is_refused(cfg):
    with pytest.raises(commands.CommandError, match="more than once"):
        commands.parse_args("enable", None, [("axis", "x"), ("axis", "y")], ("x", "y"))
    with pytest.raises(commands.CommandError, match="both as a selector parameter"):
        commands.parse_args("enable", b'{"axis": "y"}', [("axis", "x")], ("x", "y"))


@pytest.mark.parametrize("line,words", [
    (b'{"cmd": "move", "positions_m": {"x": 0.1}, "speed_m_per_s": 0.1}', "unknown field 'speed_m_per_s'"),
    (b'{"cmd": "move", "positions_m": {"x": 0.1, "x": 0.2}}', "more than once"),
    (b'{"cmd": "move", "positions_m": {"x": 0.17}, "max_velocity_m_per_s": 5e-324}', "at least 0.001 m/s"),
    (b'{"cmd": "move", "positions_m": {"x": 0.1}, "id": ""}', "id must not be empty"),
    (b'{"cmd": "Status"}', "unknown cmd"),
])
def test_socket_moves_and_commands_follow_the_target_rules(cfg, line, words):
    r = _socket_reply(cfg, line)
    assert r["ok"] is False and words in r["error"], r


def test_socket_moves_carry_the_velocity_like_targets(cfg):
    h = _Handle()
    r = requests.handle_line(b'{"cmd": "move", "id": "m", "positions_m": {"x": 0.1}, "max_velocity_m_per_s": 0.2}',
                             h, TargetValidator.from_config(cfg), ("x", "y"))
    assert r["ok"] and h.calls[0][1].max_velocity_m_per_s == 0.2 and h.calls[0][1].target_id == "m"


def test_deeply_nested_json_on_the_control_socket_gets_a_reply(cfg, tmp_path):
    """60 kB of nesting once raised RecursionError in the client's thread: no reply at all."""
    path = tmp_path / "ctl.sock"
    srv = ControlServer(path, _Handle(), cfg, _Log())
    srv.start()
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(5.0)
            s.connect(str(path))
            s.sendall(b"[" * 60000 + b"\n")
            buf = read_line(s)
        r = json.loads(buf)
        assert r["ok"] is False and r["code"] == "json" and str(MAX_DEPTH) in r["error"]
        assert request(path, {"cmd": "status"})["ok"]  # and the server still answers
    finally:
        srv.close()

