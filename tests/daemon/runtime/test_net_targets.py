"""Target parsing and validation (daemon/runtime/targets.py), without Zenoh: every kind of bad payload
is rejected with its code and reason and never reaches submit_target; good ones do; duplicates
are answered, not re-run; the rate limit counts the targets that would reach the planner."""

from __future__ import annotations

import json

import pytest

from daemon.config import ConfigError, parse_config
from daemon.runtime import targets as T
from daemon.runtime.api import TargetResult

CFG = parse_config({"targets": {"max_rate_hz": 10.0, "rate_burst": 2, "soft_limit_margin_m": 0.001,
                                "max_payload_bytes": 512, "duplicate_cache_size": 4}})


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Submit:
    def __init__(self, result: TargetResult | None = None) -> None:
        self.calls = []
        self.result = result or TargetResult(True, planned_duration_s=0.3)

    def __call__(self, req):
        self.calls.append(req)
        return self.result


def intake(clock=None, cfg=CFG) -> T.TargetIntake:
    return T.TargetIntake.from_config(cfg, clock=clock or Clock())


def send(it: T.TargetIntake, payload, submit=None) -> T.TargetAnswer:
    data = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
    return it.handle_bytes(data, submit if submit is not None else Submit())


BAD = [
    # (payload, code, words the reason must contain)
    (b"x" * 600, T.OVERSIZE, ["600 bytes", "512"]),
    (b'\xff{"id": "a", "x_m": 0.1}', T.ENCODING, ["UTF-8", "0xff"]),
    (b'{"id": "a", "x_m": 0.1', T.JSON, ["not valid JSON"]),
    (b"", T.JSON, ["not valid JSON"]),
    (b'[1, 2]', T.SCHEMA, ["JSON object", "array"]),
    (b'"a string"', T.SCHEMA, ["JSON object", "string"]),
    (b'{"id": "a", "x_m": NaN}', T.NON_FINITE, ["NaN", "finite"]),
    (b'{"id": "a", "x_m": Infinity}', T.NON_FINITE, ["Infinity"]),
    (b'{"id": "a", "x_m": -Infinity}', T.NON_FINITE, ["-Infinity"]),
    (b'{"id": "a", "x_m": 1e400}', T.NON_FINITE, ["x_m", "not finite"]),
    (b'{"id": "a", "x_m": ' + b"9" * 400 + b"}", T.NON_FINITE, ["x_m", "not finite"]),
    ({"x_m": 0.1}, T.SCHEMA, ["missing field 'id'"]),
    ({"id": "", "x_m": 0.1}, T.SCHEMA, ["id must not be empty"]),
    ({"id": "a" * 65, "x_m": 0.1}, T.SCHEMA, ["65 characters", "64"]),
    ({"id": "a\nb", "x_m": 0.1}, T.SCHEMA, ["control characters"]),
    ({"id": True, "x_m": 0.1}, T.TYPE, ["id must be a string or an integer", "boolean"]),
    ({"id": 1.5, "x_m": 0.1}, T.TYPE, ["id must be", "number"]),
    ({"id": None, "x_m": 0.1}, T.TYPE, ["null"]),
    ({"id": "a", "x_m": True}, T.TYPE, ["x_m must be a number", "boolean"]),
    ({"id": "a", "x_m": "0.1"}, T.TYPE, ["x_m must be a number", "string"]),
    ({"id": "a", "x_m": None}, T.TYPE, ["x_m", "null"]),
    ({"id": "a", "x_m": [0.1]}, T.TYPE, ["x_m", "array"]),
    ({"id": "a", "z_m": 0.1}, T.SCHEMA, ["unknown field 'z_m'", "known: id, x_m, y_m"]),
    ({"id": "a", "x_m": 0.1, "speed": 1, "zz": 2}, T.SCHEMA, ["unknown fields 'speed', 'zz'"]),
    ({"id": "a"}, T.SCHEMA, ["no axis position", "x_m, y_m"]),
    ({"id": "a", "move_time_s": 1.0}, T.SCHEMA, ["no axis position"]),
    (b'{"id": "a", "x_m": 0.1, "x_m": 0.2}', T.SCHEMA, ["'x_m' appears more than once"]),
    ({"id": "a", "x_m": 0.0105}, T.LIMITS,
     ["x_m = 0.0105 m", "outside the soft limits", "1 mm margin", "0.011", "0.289"]),
    ({"id": "a", "y_m": 0.2895}, T.LIMITS, ["y_m = 0.2895 m", "outside"]),
    ({"id": "a", "x_m": -0.1}, T.LIMITS, ["outside"]),
    ({"id": "a", "x_m": 0.1, "move_time_s": 0}, T.LIMITS, ["move_time_s", "> 0"]),
    ({"id": "a", "x_m": 0.1, "move_time_s": -1}, T.LIMITS, ["move_time_s"]),
    ({"id": "a", "x_m": 0.1, "move_time_s": 31}, T.LIMITS, ["at most 30 s"]),
    ({"id": "a", "x_m": 0.1, "move_time_s": "1"}, T.TYPE, ["move_time_s must be a number"]),
    ({"id": "a", "x_m": 0.1, "max_velocity_m_per_s": 0.0}, T.LIMITS, ["max_velocity_m_per_s", "> 0"]),
    ({"id": "a", "x_m": 0.1, "max_velocity_m_per_s": 0.5}, T.LIMITS, ["exceeds axis x", "0.4 m/s", "only lower"]),
    ({"id": "a", "x_m": 0.1, "max_velocity_m_per_s": False}, T.TYPE, ["boolean"]),
]


@pytest.mark.parametrize("payload, code, words", BAD)
def test_bad_payload_is_rejected_with_its_reason_and_never_submitted(payload, code, words):
    submit = Submit()
    a = send(intake(), payload, submit)
    assert not a.accepted and not a.submitted
    assert a.code == code, a.reason
    for w in words:
        assert w in a.reason, (w, a.reason)
    assert submit.calls == []


def test_good_targets_reach_submit_with_si_values():
    submit = Submit(TargetResult(True, replanned=True, planned_duration_s=0.42))
    clock = Clock()
    it = intake(clock)
    a = send(it, {"id": "fish-1", "x_m": 0.1, "y_m": 0.2}, submit)
    assert a.accepted and a.submitted and a.replanned and a.planned_duration_s == 0.42 and a.target_id == "fish-1"
    b = send(it, {"id": 7, "y_m": 0.011, "move_time_s": 0.5, "max_velocity_m_per_s": 0.2}, submit)  # edge of range
    assert b.accepted and b.target_id == "7"
    assert [r.target_id for r in submit.calls] == ["fish-1", "7"]
    assert dict(submit.calls[0].positions_m) == {"x": 0.1, "y": 0.2}
    assert dict(submit.calls[1].positions_m) == {"y": 0.011}
    assert submit.calls[1].move_time_s == 0.5 and submit.calls[1].max_velocity_m_per_s == 0.2
    assert submit.calls[0].move_time_s is None and submit.calls[0].max_velocity_m_per_s is None
    clock.t += 1.0
    c = send(it, {"id": "n", "x_m": 0.1, "move_time_s": None}, submit)  # null optional = absent
    assert c.accepted and submit.calls[-1].move_time_s is None


def test_runtime_rejection_is_reported_as_runtime():
    submit = Submit(TargetResult(False, reason="axis x is not enabled"))
    a = send(intake(), {"id": "r1", "x_m": 0.1}, submit)
    assert not a.accepted and a.submitted and a.code == T.RUNTIME and a.reason == "axis x is not enabled"


def test_runtime_exception_is_answered_and_not_remembered():
    def boom(req):
        raise RuntimeError("mailbox closed")

    it = intake()
    a = send(it, {"id": "e1", "x_m": 0.1}, boom)
    assert not a.accepted and a.code == T.RUNTIME_ERROR and "mailbox closed" in a.reason
    clock = Clock()
    it2 = intake(clock)
    send(it2, {"id": "e1", "x_m": 0.1}, boom)
    clock.t += 1.0
    submit = Submit()
    assert send(it2, {"id": "e1", "x_m": 0.1}, submit).accepted  # retried, runs
    assert len(submit.calls) == 1


def test_duplicate_id_gets_the_earlier_answer_and_is_not_rerun():
    clock = Clock()
    it = intake(clock)
    submit = Submit(TargetResult(True, planned_duration_s=0.25))
    first = send(it, {"id": "d", "x_m": 0.1}, submit)
    clock.t += 1.0
    again = send(it, {"id": "d", "x_m": 0.2}, submit)  # same id, other values: still the first answer
    assert again.duplicate and again.accepted and again.planned_duration_s == 0.25 and not again.submitted
    assert not first.duplicate
    assert len(submit.calls) == 1
    # an id whose first message was invalid stays rejected (a correction needs a new id)
    bad = send(it, {"id": "bad", "x_m": 5.0}, submit)
    clock.t += 1.0
    retry = send(it, {"id": "bad", "x_m": 0.1}, submit)
    assert bad.code == T.LIMITS and retry.duplicate and retry.code == T.LIMITS
    assert len(submit.calls) == 1
    assert it.counters.duplicates == 2


def test_duplicate_cache_is_bounded_lru():
    clock = Clock()
    it = intake(clock)
    submit = Submit()
    for i in range(5):  # capacity 4: id 0 falls out
        clock.t += 1.0
        send(it, {"id": i, "x_m": 0.1}, submit)
    assert len(it.cache) == 4
    clock.t += 1.0
    assert not send(it, {"id": 0, "x_m": 0.1}, submit).duplicate
    clock.t += 1.0
    assert send(it, {"id": 4, "x_m": 0.1}, submit).duplicate
    assert len(submit.calls) == 6


def test_rate_limit_rejects_targets_faster_than_max_rate():
    clock = Clock()
    it = intake(clock)
    submit = Submit()
    answers = [send(it, {"id": f"r{i}", "x_m": 0.1}, submit) for i in range(4)]  # all at one instant
    assert [a.accepted for a in answers] == [True, True, False, False]  # burst of 2
    assert answers[2].code == T.RATE and "10 Hz" in answers[2].reason and answers[2].target_id == "r2"
    clock.t += 0.1  # one token at 10 Hz
    assert send(it, {"id": "r2", "x_m": 0.1}, submit).accepted  # a rate rejection is not remembered
    assert not send(it, {"id": "r5", "x_m": 0.1}, submit).accepted
    assert len(submit.calls) == 3
    # at 10 Hz exactly, every target passes
    for i in range(10):
        clock.t += 0.1
        assert send(it, {"id": f"s{i}", "x_m": 0.1}, submit).accepted


def test_bad_payloads_do_not_use_up_the_rate():
    clock = Clock()
    it = intake(clock)
    submit = Submit()
    for i in range(50):  # a flood of malformed messages at one instant
        send(it, {"id": f"b{i}", "x_m": "bad"}, submit)
    assert send(it, {"id": "good", "x_m": 0.1}, submit).accepted
    assert it.counters.rejected[T.TYPE] == 50 and it.counters.rejected[T.RATE] == 0


def test_counters_add_up():
    it = intake()
    submit = Submit()
    send(it, b"nope", submit)
    send(it, {"id": "a", "x_m": 0.1}, submit)
    c = it.counters.as_dict()
    assert c["received"] == 2 and c["submitted"] == 1 and c["accepted"] == 1 and c["rejected"][T.JSON] == 1


def test_margin_that_leaves_no_range_is_a_config_error():
    with pytest.raises(ConfigError) as exc:
        parse_config({"targets": {"soft_limit_margin_m": 0.06},
                      "axes": {"x": {"limits": {"soft_min_m": 0.1, "soft_max_m": 0.2}}, "y": {}}})
    assert [p for p, r in exc.value.errors if "leaves no range" in r] == ["targets.soft_limit_margin_m"]
    # The validator keeps its own guard for a config built past validation.
    cfg = parse_config({})
    cfg = cfg.model_copy(update={"targets": cfg.targets.model_copy(update={"soft_limit_margin_m": 0.2})})
    with pytest.raises(ValueError, match="leave no range"):
        T.TargetValidator.from_config(cfg)


def test_answer_json_round_trips():
    a = T.TargetAnswer("x", False, T.LIMITS, "why")
    assert json.loads(json.dumps(a.to_json())) == {"id": "x", "accepted": False, "code": "limits", "reason": "why",
                                                   "replanned": False, "planned_duration_s": 0.0, "duplicate": False}


def test_a_flood_of_refused_ids_does_not_evict_an_accepted_one():
    """Once one LRU held every id: bad targets with new ids (a flood) pushed the accepted ones out,
    and a retried copy of an accepted target ran again. Refusals now churn their own LRU."""
    clock = Clock()
    it = intake(clock)  # duplicate_cache_size 4
    submit = Submit()
    assert send(it, {"id": "good", "x_m": 0.1}, submit).accepted
    for i in range(50):
        assert send(it, {"id": f"bad{i}", "x_m": 5.0}, submit).code == T.LIMITS
    clock.t += 1.0
    again = send(it, {"id": "good", "x_m": 0.1}, submit)
    assert again.duplicate and again.accepted
    assert len(submit.calls) == 1
    assert len(it.cache) == 1 and len(it.refused_cache) == 4
    # and a refused id is still answered as refused (its own LRU, newest kept)
    assert send(it, {"id": "bad49", "x_m": 0.1}, submit).duplicate
    assert len(submit.calls) == 1
