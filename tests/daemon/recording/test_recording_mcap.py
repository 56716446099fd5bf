"""Item 6: recordings in MCAP with the live view's channels and schemas, and the one naming table.

A short lockstep run of the service is recorded to MCAP and read back with the ``mcap`` reader:
one ``/axis/<axis>`` message per tick per axis, ticks consecutive, none missing; the summary (what
``mcap info`` lists) agrees. The same run to CSV reads back to the same values (one naming for
both). ``hydrotrack record`` over Zenoh writes the same channels.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap")
from mcap.reader import make_reader

from daemon.cli import main
from daemon.recording import channels as C
from daemon.recording.reader import load, mcap_summary
from tests.support.net_support import RingWriter, row_value

pytestmark = pytest.mark.timeout(120)
REPO = Path(__file__).resolve().parents[3]


SCRIPT = """
[[step]]
t_s = 0.05
cmd = "enable"

[[step]]
t_s = 0.10
cmd = "move"
id = "fish-1"
positions_m = { x = 0.16, y = 0.13 }
"""


def run_lockstep(tmp_path: Path, record: Path, duration_s: float = 0.4) -> subprocess.CompletedProcess:
    """``hydrotrack run`` on the embedded (lockstep) plant, no Zenoh, a timed script (deterministic:
    the loop holds simulated time for each step), recording to ``record``."""
    script = tmp_path / "script.toml"
    script.write_text(SCRIPT)
    return subprocess.run([sys.executable, "-m", "daemon.cli", "run",
                           "--set", "zenoh.enabled=false", "--set", "hal.options.seed=7",
                           "--set", f"loop.lock_dir={json.dumps(str(tmp_path / 'locks'))}",  # not the machine's
                           "--socket", str(tmp_path / f"{record.stem}.sock"), "--duration-s", str(duration_s),
                           "--script", str(script), "--record", str(record)],
                          cwd=REPO, capture_output=True, text=True, timeout=60)


@pytest.fixture(scope="module")
def lockstep_recordings(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec")
    out = {}
    for name in ("run.mcap", "run.csv"):
        p = tmp / name
        r = run_lockstep(tmp, p)
        assert r.returncode == 0, r.stderr[-2000:]
        out[name] = p
    return out


def test_lockstep_run_to_mcap_has_one_message_per_tick_per_axis_none_missing(lockstep_recordings):
    path = lockstep_recordings["run.mcap"]
    ticks: dict[str, list[int]] = {}
    rows: dict[str, list[int]] = {}
    schemas = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            schemas[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            if channel.topic.startswith("/axis/"):
                m = json.loads(message.data)
                ticks.setdefault(channel.topic, []).append(m["tick"])
                rows.setdefault(channel.topic, []).append(m["row"])
                assert set(C.AXIS_FIELDS) | {"tick", "t_s", "error_m", "state_name"} <= set(m)  # complete rows
    assert set(ticks) == {"/axis/x", "/axis/y"}
    for topic, ks in ticks.items():
        assert len(ks) > 300  # 0.4 s at 1 kHz
        assert ks == list(range(ks[0], ks[0] + len(ks))), f"{topic}: a tick is missing or out of order"
        assert rows[topic] == list(range(len(ks)))  # every sample from the loop's first (lockstep skips none)
    assert ticks["/axis/x"] == ticks["/axis/y"]
    # every tick the loop ran: the last /status (written after the loop stopped) counts them
    with path.open("rb") as f:
        last = [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages(topics=["/status"])][-1]
    assert last["loop"]["ticks"] == len(ticks["/axis/x"]) and ticks["/axis/x"][0] == 1
    assert schemas["/axis/x"] == ("hydrotrack.AxisSample", "jsonschema", "json")
    assert schemas["/events"][0] == "hydrotrack.Event"  # the script's enable and move
    # the summary section (what `mcap info` prints) counts the same
    s = mcap_summary(path)
    counts = {c["topic"]: c["messages"] for c in s["channels"]}
    assert counts["/axis/x"] == counts["/axis/y"] == len(ticks["/axis/x"])
    assert counts["/status"] >= 1 and counts["/faults"] >= 1 and counts["/events"] >= 2
    assert {c["topic"] for c in s["channels"]} == {"/axis/x", "/axis/y", "/events", "/status", "/faults"}


def test_message_schema_is_the_live_views_and_declares_every_field(lockstep_recordings):
    with lockstep_recordings["run.mcap"].open("rb") as f:
        summary = make_reader(f).get_summary()
    by_name = {s.name: json.loads(s.data) for s in summary.schemas.values()}
    assert by_name["hydrotrack.AxisSample"] == C.AXIS_SAMPLE_SCHEMA
    assert by_name["hydrotrack.Event"] == C.EVENT_SCHEMA
    props = C.AXIS_SAMPLE_SCHEMA["properties"]
    assert set(C.AXIS_FIELDS) <= set(props) and props["position_m"]["description"].endswith("[m]")


def test_mcap_and_csv_of_the_same_run_read_back_alike(lockstep_recordings):
    """One naming: the CSV's ``x.position_m`` is the MCAP's ``/axis/x`` ``position_m`` (the lockstep
    plant is deterministic, so the two runs agree sample for sample)."""
    m, c = load(lockstep_recordings["run.mcap"]), load(lockstep_recordings["run.csv"])
    assert set(m.axes) == set(c.axes) == {"x", "y"}
    # the last ticks follow the supervisor's controlled stop (wall time), the rest is the script's
    n = min(len(m.axes["x"]["t_s"]), len(c.axes["x"]["t_s"])) - 50
    assert n > 300
    for a in ("x", "y"):
        for f in ("t_s", "tick", "position_m", "desired_position_m", "current_A", "p_head_Pa", "state"):
            np.testing.assert_allclose(m.axes[a][f][:n], c.axes[a][f][:n], rtol=1e-8, atol=1e-12, err_msg=f"{a}.{f}")
    assert m.metadata["time_base"] == "simulated"
    assert np.ptp(m.axes["x"]["position_m"]) > 0.005 and set(m.axes["x"]["state"]) >= {2.0, 3.0}  # it moved
    assert any(e["kind"] == "accepted" and e["target_id"] == "fish-1" for e in m.events)


def test_plot_and_recording_info_commands(lockstep_recordings, tmp_path, capsys):
    png = tmp_path / "run.png"
    assert main(["plot", str(lockstep_recordings["run.mcap"]), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert main(["plot", str(lockstep_recordings["run.csv"]), "--out", str(tmp_path / "c.png")]) == 0
    capsys.readouterr()
    assert main(["recording-info", str(lockstep_recordings["run.mcap"]), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {c["topic"] for c in info["channels"]} >= {"/axis/x", "/axis/y"}
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    assert main(["plot", str(bad)]) == 2 and main(["recording-info", str(bad)]) == 2
    assert "hydrotrack plot" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "missing.csv")]) == 2


def test_run_refuses_a_record_suffix_it_cannot_name(tmp_path):
    r = run_lockstep(tmp_path, tmp_path / "run.txt", 0.05)
    assert r.returncode == 2 and ".mcap or .csv" in r.stderr


@pytest.fixture
def net_daemon():
    from daemon.net.service import ZenohService
    from tests.support.net_support import FakeHandle, free_port, make_cfg

    port = free_port()
    h = FakeHandle(machine="testline")
    cfg = make_cfg(port)
    svc = ZenohService(h, cfg).start()
    yield h, cfg, port
    svc.close()


def test_zenoh_record_writes_the_same_channels_every_tick(net_daemon, tmp_path, capsys):
    h, _cfg, port = net_daemon
    conf = tmp_path / "c.toml"
    conf.write_text(f'machine = "testline"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    out = tmp_path / "rec.mcap"
    w = RingWriter(h.telemetry, seconds=2.5)
    threading.Timer(0.4, w.start).start()
    threading.Timer(0.8, lambda: h.emit("fault", None, "x", code="sensor_stale", message="test")).start()
    assert main(["record", "--config", str(conf), "--seconds", "1.5", "--out", str(out)]) == 0
    w.stop_event.set()
    w.join(5.0)
    assert "0 batches lost, 0 rows missing" in capsys.readouterr().out
    d = load(out)
    for i, a in enumerate(("x", "y")):
        k = d.axes[a]["tick"].astype(int)
        assert len(k) > 700 and np.array_equal(k, np.arange(k[0], k[0] + len(k)))
        r = d.axes[a]["row"].astype(int)
        assert np.array_equal(r, np.arange(r[0], r[0] + len(r)))
        j = C.AXIS_FIELDS.index("velocity_m_per_s")
        np.testing.assert_allclose(d.axes[a]["velocity_m_per_s"][10], row_value(int(k[10]), i, j), atol=1e-7)
    assert any(e["kind"] == "fault" for e in d.events)
    counts = {c["topic"]: c["messages"] for c in mcap_summary(out)["channels"]}
    assert counts["/status"] >= 5  # 10 Hz for 1.5 s


def test_without_the_mcap_package_record_says_so_before_recording(monkeypatch, tmp_path, capsys):
    for mod in ("mcap", "mcap.writer", "mcap.reader"):
        monkeypatch.setitem(sys.modules, mod, None)  # import then raises ImportError
    assert main(["record", "--seconds", "30", "--out", str(tmp_path / "r.mcap")]) == 2  # at once, not after 30 s
    err = capsys.readouterr().err
    assert "needs the 'mcap' package" in err and "pip install 'hydrotrack[viz]'" in err and "Traceback" not in err
    assert main(["recording-info", str(tmp_path / "r.mcap")]) == 2


def test_faults_are_filed_for_the_first_status_and_on_change_only():
    """``/faults`` (run --record, record, the Foxglove view) is one message per change of the list."""
    from daemon.recording.channels import FaultsOnChange

    on_change = FaultsOnChange()
    stale = [{"axis": "x", "code": "sensor_stale", "message": "no sample", "t_s": 1.0}]
    seen = [on_change.message(t, f) for t, f in ((0.0, []), (0.1, []), (0.2, stale), (0.3, list(stale)), (0.4, []))]
    assert [m is not None for m in seen] == [True, False, True, False, True]
    assert seen[0] == {"t_s": 0.0, "faults": []}
    assert seen[2] == {"t_s": 0.2, "faults": stale}
