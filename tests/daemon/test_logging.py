"""Log output: JSON lines for journald, console lines on a terminal, levels checked."""

import io
import json
import logging
import os

import pytest
import structlog

from daemon.systemd.logging import configure_logging, get_logger, log_levels, parse_level


class FakeTTY(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture(autouse=True)
def _restore_logging():
    yield
    structlog.reset_defaults()
    root = logging.getLogger()
    for handler in [h for h in root.handlers if type(h).__name__ == "_OurHandler"]:
        root.removeHandler(handler)
    root.setLevel(logging.WARNING)


def _lines(stream):
    return [json.loads(line) for line in stream.getvalue().splitlines()]


def test_json_lines_on_a_non_tty_stream():
    stream = io.StringIO()
    log = get_logger("hydrotrack.axis", axis="x")  # made before configuration: still follows it
    configure_logging("info", stream=stream)
    log.info("following error", error_mm=1.5)
    log.debug("not shown at info")
    log.bind(move=3).warning("overrun", late_us=412)
    try:
        raise RuntimeError("valve not answering")
    except RuntimeError:
        log.exception("lost communication")

    first, second, third = _lines(stream)
    assert list(first) == ["timestamp", "level", "logger", "event", "axis", "error_mm"]
    assert first["level"] == "info" and first["logger"] == "hydrotrack.axis" and first["axis"] == "x"
    assert first["event"] == "following error" and first["error_mm"] == 1.5
    assert first["timestamp"].endswith("Z") and "T" in first["timestamp"]
    assert list(second)[4:] == ["axis", "late_us", "move"]  # bound context sorted after the fixed keys
    assert third["level"] == "error" and "RuntimeError: valve not answering" in third["exception"]
    assert len(stream.getvalue().splitlines()) == 3  # the traceback stays inside its line


def test_stdlib_records_share_the_format_and_reconfiguring_does_not_stack_handlers():
    stream = io.StringIO()
    configure_logging("debug", stream=stream)
    configure_logging("debug", stream=stream)
    logging.getLogger("can.interfaces.socketcan").warning("bus %s is down", "can0")
    (line,) = _lines(stream)
    assert line["logger"] == "can.interfaces.socketcan" and line["event"] == "bus can0 is down"
    assert line["level"] == "warning"


def test_console_lines_on_a_tty(monkeypatch):
    monkeypatch.delenv("NO_COLOR", raising=False)
    stream = FakeTTY()
    configure_logging("info", stream=stream)
    get_logger("hydrotrack.loop", axis="y").info("loop started", period_us=1000)
    out = stream.getvalue()
    assert "loop started" in out and "axis" in out and "period_us" in out and "hydrotrack.loop" in out
    assert not out.lstrip().startswith("{")
    assert "\x1b[" in out  # colours on a terminal


def test_no_color_and_forced_modes(monkeypatch):
    monkeypatch.setenv("NO_COLOR", "1")
    stream = FakeTTY()
    configure_logging("info", stream=stream)
    get_logger("t").info("plain")
    assert "\x1b[" not in stream.getvalue() and "plain" in stream.getvalue()
    stream = FakeTTY()
    configure_logging("info", json=True, stream=stream)
    get_logger("t").info("forced json")
    assert _lines(stream)[0]["event"] == "forced json"


def test_levels():
    assert parse_level("WARNING") == logging.WARNING
    assert set(log_levels) == {"debug", "info", "warning", "error", "critical"}
    expected = "unknown log level 'verbose'; expected one of debug, info, warning, error, critical"
    with pytest.raises(ValueError, match=expected):
        configure_logging("verbose", stream=io.StringIO())


@pytest.mark.parametrize("method, prio", [("debug", 7), ("info", 6), ("warning", 4), ("error", 3),
                                          ("critical", 2), ("exception", 3)])
def test_journal_lines_carry_the_syslog_priority(method, prio):
    """journald reads "<N>" at the start of a line as PRIORITY=N (sd-daemon(3)); the JSON after it is intact."""
    stream = io.StringIO()
    configure_logging("debug", stream=stream, journal=True)
    log = get_logger("hydrotrack")
    try:
        raise RuntimeError("boom")
    except RuntimeError:
        getattr(log, method)("fault", code="sensor_stale")
    (line,) = stream.getvalue().splitlines()
    assert line.startswith(f"<{prio}>{{")
    assert json.loads(line[len(f"<{prio}>"):])["code"] == "sensor_stale"


def test_stdlib_records_carry_the_priority_too():
    stream = io.StringIO()
    configure_logging("info", stream=stream, journal=True)
    logging.getLogger("can").error("bus off")
    logging.getLogger("zenoh").warning("slow")
    assert [line[:3] for line in stream.getvalue().splitlines()] == ["<3>", "<4>"]


def test_the_journal_is_detected_by_its_device_and_inode(tmp_path, monkeypatch):
    from daemon.systemd.logging import stream_is_journal

    with open(tmp_path / "journal", "w") as f, open(tmp_path / "other", "w") as g:
        st = os.fstat(f.fileno())
        monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
        assert stream_is_journal(f) and not stream_is_journal(g)  # stderr redirected elsewhere: no prefix
        configure_logging("info", stream=f)
        get_logger("hydrotrack").error("fault")
        f.flush()
        monkeypatch.setenv("JOURNAL_STREAM", "junk")
        assert not stream_is_journal(f)
    assert (tmp_path / "journal").read_text().startswith("<3>{")
    monkeypatch.delenv("JOURNAL_STREAM")
    plain = io.StringIO()
    configure_logging("info", stream=plain)
    get_logger("hydrotrack").error("fault")
    assert plain.getvalue().startswith("{")  # not the journal: plain JSON, as before


def test_the_service_prefixes_its_lines_when_stderr_is_the_journal(tmp_path):
    """``hydrotrack run`` with $JOURNAL_STREAM naming its stderr (as systemd sets it): every line has
    its priority; with the variable naming another stream it writes plain JSON."""
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    base = {k: v for k, v in os.environ.items() if not k.startswith(("HYDROTRACK", "JOURNAL_STREAM"))}
    base["PYTHONPATH"] = str(repo)
    cmd = [sys.executable, "-m", "daemon.cli", "run", "--duration-s", "0.2", "--set", "zenoh.enabled=false",
           "--socket", str(tmp_path / "ctl.sock"), "--set", f"loop.lock_dir={json.dumps(str(tmp_path / 'locks'))}"]
    out = {}
    for name in ("journal", "file"):
        path = tmp_path / f"{name}.log"
        with open(path, "w") as err:
            st = os.fstat(err.fileno())
            stream = f"{st.st_dev}:{st.st_ino}" if name == "journal" else f"{st.st_dev}:{st.st_ino + 1}"
            r = subprocess.run(cmd, stderr=err, stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                               env={**base, "JOURNAL_STREAM": stream}, timeout=120)
        assert r.returncode == 0, path.read_text()
        out[name] = path.read_text().splitlines()
    assert out["journal"] and all(line[:3] in ("<6>", "<4>", "<7>") for line in out["journal"]), out["journal"]
    starting = next(json.loads(line[3:]) for line in out["journal"] if '"starting"' in line)
    assert out["journal"][0].startswith("<6>") and starting["config_from"] == "packaged default"
    assert all(line.startswith("{") for line in out["file"]), out["file"]
