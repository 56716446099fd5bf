"""Log output: JSON lines for journald, console lines on a terminal, levels checked."""

import io
import json
import logging

import pytest
import structlog

from daemon.service.logging import configure_logging, get_logger, log_levels, parse_level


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
