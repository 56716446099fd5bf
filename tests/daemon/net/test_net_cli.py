"""The network CLI (daemon/net/cli.py) against a running ZenohService with a fake handle, through
the parser the lead wires into ``hydrotrack`` (``add_net_parsers``)."""

from __future__ import annotations

import argparse
import csv
import json
import threading
from pathlib import Path

import pytest

from daemon.cli import _add_config
from daemon.net.cli import add_net_parsers
from daemon.net.service import ZenohService
from daemon.runtime.telemetry import AXIS_FIELDS
from tests.support.net_support import FakeHandle, RingWriter, free_port, make_cfg, row_value

pytestmark = pytest.mark.timeout(60)


def run_cli(*argv: str) -> int:
    p = argparse.ArgumentParser(prog="hydrotrack")
    sub = p.add_subparsers(dest="command", required=True)
    add_net_parsers(sub, _add_config)
    args = p.parse_args(list(argv))
    return args.func(args)


@pytest.fixture
def daemon(tmp_path: Path):
    port = free_port()
    conf = tmp_path / "hydrotrack.toml"
    conf.write_text(f'machine = "testline"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n'
                    "[targets]\nmax_rate_hz = 1000.0\nrate_burst = 100\n")
    h = FakeHandle()
    with ZenohService(h, make_cfg(port, targets={"max_rate_hz": 1000.0, "rate_burst": 100})):
        yield h, str(conf)


def test_status_human_and_json(daemon, capsys):
    h, conf = daemon
    assert run_cli("status", "--config", conf) == 0
    out = capsys.readouterr().out
    assert "machine testline: ENABLED" in out and "axis x" in out and "faults: none" in out
    assert run_cli("status", "--config", conf, "--json") == 0
    st = json.loads(capsys.readouterr().out)
    assert st["axes"]["y"]["state"] == "ENABLED" and "net" in st


def test_axis_commands_and_controller(daemon, capsys):
    h, conf = daemon
    assert run_cli("enable", "--config", conf) == 0
    assert run_cli("disable", "--config", conf, "--axis", "y") == 0
    assert run_cli("reset", "--config", conf, "--axis", "x") == 0
    assert run_cli("controller", "pd", "--config", conf) == 0
    assert h.commands == [("enable", None), ("disable", {"axis": "y"}), ("reset", {"axis": "x"}),
                          ("controller", {"kind": "pd"})]
    assert "enable: ok" in capsys.readouterr().out
    assert run_cli("enable", "--config", conf, "--axis", "q") == 1
    assert "axis 'q' is not a configured axis" in capsys.readouterr().err
    assert len(h.commands) == 4


def test_target_accepted_and_rejected(daemon, capsys):
    h, conf = daemon
    assert run_cli("target", "0.1", "0.2", "--config", conf, "--id", "t1") == 0
    assert "target t1 accepted" in capsys.readouterr().out
    assert [(r.target_id, dict(r.positions_m)) for r in h.requests()] == [("t1", {"x": 0.1, "y": 0.2})]
    assert run_cli("target", "0.5", "0.2", "--config", conf, "--id", "t2") == 1
    err = capsys.readouterr().err
    assert "target t2 rejected (limits)" in err and "x_m = 0.5 m" in err
    assert run_cli("target", "0.1", "--config", conf) == 2
    assert "one position per axis" in capsys.readouterr().err
    assert len(h.requests()) == 1


def test_target_wait_prints_in_position(daemon, capsys):
    h, conf = daemon

    def settle_later(req):
        threading.Timer(0.2, lambda: h.emit("in_position", req.target_id, time_to_in_position_s=0.2,
                                            axes={"x": {"final_error_m": 2.0e-5}})).start()

    h.after_submit = settle_later
    assert run_cli("target", "0.1", "0.2", "--config", conf, "--id", "w1", "--wait") == 0
    out = capsys.readouterr().out
    assert "target w1 in position after 0.200 s" in out and "final_error_m 0.020 mm" in out


def test_target_wait_reports_abort(daemon, capsys):
    h, conf = daemon
    h.after_submit = lambda req: threading.Timer(0.1, lambda: h.emit("aborted", req.target_id,
                                                                      reason="superseded")).start()
    assert run_cli("target", "0.1", "0.2", "--config", conf, "--id", "a1", "--wait", "--json") == 1
    out = json.loads(capsys.readouterr().out)
    assert out["event"]["kind"] == "aborted" and out["answer"]["accepted"]


def test_record_writes_every_tick_to_csv(daemon, tmp_path, capsys):
    h, conf = daemon
    out = tmp_path / "rec.csv"
    w = RingWriter(h.telemetry, seconds=2.5)
    threading.Timer(0.4, w.start).start()  # rows start after the recorder subscribed
    assert run_cli("record", "--config", conf, "--seconds", "1.5", "--out", str(out)) == 0
    w.join(5.0)
    msg = capsys.readouterr().out
    assert "0 batches lost, 0 rows missing" in msg
    rows = list(csv.reader(out.open()))
    header, body = rows[0], rows[1:]
    assert header[:2] == ["tick", "t_s"] and header[2] == "x.desired_position_m"
    assert len(header) == 2 + 2 * len(AXIS_FIELDS)
    ticks = [int(r[0]) for r in body]
    assert len(body) > 700 and ticks == list(range(ticks[0], ticks[0] + len(body)))  # none missing
    k = ticks[10]
    r = body[10]
    assert float(r[1]) == pytest.approx(k * 0.001)
    assert float(r[2 + len(AXIS_FIELDS) + 3]) == pytest.approx(row_value(k, 1, 3), abs=1e-7)  # y.velocity_m_per_s


def test_watch_shows_both_axes(daemon, capsys):
    h, conf = daemon
    w = RingWriter(h.telemetry, seconds=1.5)
    w.start()
    assert run_cli("watch", "--config", conf, "--seconds", "1.0") == 0
    w.join(5.0)
    out = capsys.readouterr().out
    assert "hydrotrack/testline   machine ENABLED" in out
    assert "  x    ENABLED" in out and "  y    ENABLED" in out and "faults: none" in out


def test_no_daemon_is_exit_3_with_a_reason(tmp_path, capsys):
    conf = tmp_path / "h.toml"
    conf.write_text(f'machine = "testline"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n')
    assert run_cli("status", "--config", str(conf), "--timeout-s", "0.5") == 3
    err = capsys.readouterr().err
    assert "hydrotrack status:" in err and "cannot open the client Zenoh session" in err
