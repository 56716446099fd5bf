"""The ``[zenoh]`` and ``[targets]`` sections of the daemon config (pydantic, units in field names)."""

from __future__ import annotations

import re

from pydantic import BaseModel, ConfigDict, Field, field_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


#: A Zenoh session id as zenoh 1.x accepts it in its config (``id``): 1 to 16 bytes of lowercase
#: hex, no leading zero.
ZENOH_ID_PATTERN = r"^[1-9a-f][0-9a-f]{0,31}$"

#: A Zenoh endpoint, ``<protocol>/<address>[?<metadata>][#<config>]`` (what zenoh 1.x parses).
_ENDPOINT = re.compile(r"^[a-z][a-z0-9+-]*/([^?#\s]+)(\?[^#\s]*)?(#\S*)?$")


def check_endpoint(e: str) -> str:
    m = _ENDPOINT.match(e)
    if not m:
        raise ValueError(f"{e!r} is not a Zenoh endpoint: <protocol>/<address>[?<metadata>][#<config>], "
                         "e.g. tcp/127.0.0.1:7447")
    host, sep, port = m.group(1).rpartition(":")
    if e.startswith(("tcp/", "udp/", "tls/", "quic/", "ws/")) and (
            not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535):
        raise ValueError(f"{e!r}: the address must be HOST:PORT with a port in 1..65535")
    return e


class ZenohConfig(_Strict):
    """How the daemon joins Zenoh. The default is a peer on loopback only, no multicast scouting."""

    enabled: bool = True
    mode: str = Field("peer", pattern="^(peer|client|router)$")
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        return [check_endpoint(e) for e in v]

    config_file: str | None = Field(
        None, description="a full Zenoh JSON5 config (TLS, auth, ACL); overrides the fields above")
    client_config_file: str | None = Field(
        None, description="the Zenoh JSON5 config the CLI connects with (credentials of an ACL deployment); "
                          "its connect endpoints, if any, win over the daemon's listen endpoints")
    daemon_id: str | None = Field(
        None, pattern=ZENOH_ID_PATTERN,
        description="pin the daemon's Zenoh id (lowercase hex): the daemon opens its session with it and the CLI "
                    "accepts replies only from it (without it the CLI refuses when two sessions answer; "
                    "README, Zenoh interface: what this does and does not protect against)")
    telemetry_batch_s: float = Field(0.005, gt=0, le=0.1, description="binary telemetry: one batch per axis this often")
    telemetry_json_rate_hz: float = Field(50.0, gt=0, le=500, description="decimated JSON telemetry for HMIs")
    status_rate_hz: float = Field(10.0, gt=0, le=100)
    event_queue_size: int = Field(1024, ge=16, le=1 << 20,
                                  description="events waiting to be published; beyond it they are dropped and counted")
    # 1e5/s is past what a Python worker turns over; a bigger budget is no budget (flood protection off).
    # The default is twice the 10 000/s flood a good sender must get through: the workers run in the
    # companion process (no GIL shared with the tick), ~30 us of its CPU per rejected message, so the
    # budget caps one worker at about 60 % of a core (docs/zenoh.md, "Ingress under a flood").
    # 0 (SCHED_OTHER) by default: at FIFO the targets got through a 10 000/s flood faster (p99 3.3-4.7 ms
    # against 5-18 ms) but the flood then drove the FIFO load on the housekeeping CPUs into RT throttling,
    # which stopped the real-time emulator beside it in 2 of 6 runs (valve_failsafe): on a machine, the
    # daemon's own FIFO helper threads there (docs/zenoh.md, "Ingress under a flood").
    worker_priority: int = Field(
        0, ge=0, le=95,
        description="SCHED_FIFO priority of the companion's Zenoh runtime and network service threads; 0: "
                    "SCHED_OTHER (a flood then cannot drive FIFO load, which an attacker controls)")
    ingress_budget_per_s: int = Field(
        20_000, ge=10, le=100_000,
        description="most messages per second one ingress worker (targets put, targets query, commands) turns "
                    "over to Python: a bound on the companion's CPU under a flood; beyond it messages are dropped "
                    "inside Zenoh's ring channel, good ones with the bad")


class TargetPolicy(_Strict):
    """What a target must satisfy to be accepted (the rest is rejected with a reason)."""

    # Checked against each axis's soft limits in DaemonConfig (a margin must leave a range).
    soft_limit_margin_m: float = Field(0.001, ge=0, le=0.1, description="targets stay this far inside the soft limits")
    # A target per tick (1 kHz) is the most the loop can take; past that the rate limit is off.
    max_rate_hz: float = Field(50.0, gt=0, le=1000.0)
    rate_burst: int = Field(2, ge=1, le=1000,
                            description="targets allowed back to back before max_rate_hz applies (token bucket depth)")
    max_payload_bytes: int = Field(1024, gt=0, le=65536,
                                   description="a target is ~100 bytes; 64 KiB is the control socket's line cap")
    max_id_length: int = Field(64, ge=1, le=1024)
    max_move_time_s: float = Field(30.0, gt=0, le=3600.0, description="longest move_time_s a target may ask for")
    duplicate_cache_size: int = Field(1024, ge=1, le=1_000_000,
                                      description="ids remembered to answer a duplicate with its earlier reply")
    # Checked against each axis's following-error window in DaemonConfig.
    in_position_tolerance_m: float = Field(2.0e-4, gt=0, le=0.01)
    in_position_settle_s: float = Field(0.02, ge=0, le=10.0)
    # An axis that does not come in position (stuck beyond what the breakaway ramp frees, or the ramp
    # off) would leave its target open for ever and the vision computer waiting: after this long from
    # the reference's end the target is aborted ``not_settled`` with the axis's error; the axis holds on.
    in_position_timeout_s: float = Field(
        2.0, ge=0, le=600.0, description="the reference ended this long ago and an axis is not in position: the "
                                         "target is aborted (not_settled); 0: wait for ever")
