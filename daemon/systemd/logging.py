"""Logging set-up: structlog, JSON lines for journald, readable lines for a person at a terminal.

Under systemd stderr is a pipe to journald, so each event is one JSON object on one line (a
traceback is escaped into it, never spread over many journal entries) with the same leading keys
in the same order: timestamp (ISO-8601, UTC, 'Z'), level, logger, event, then the bound context
(``axis="x"``) sorted by key. On a TTY the same events go through structlog's ConsoleRenderer, in
colour unless $NO_COLOR is set.

When stderr is the journal (systemd sets ``$JOURNAL_STREAM`` to the device and inode of the stream
it connected; we compare it with the stream's ``fstat``), each line starts with the syslog priority
in angle brackets (``<3>`` error, ``<4>`` warning, ``<6>`` info, ``<7>`` debug; sd-daemon(3)):
journald strips it and stores it as PRIORITY=, so ``journalctl -u hydrotrack -p err`` shows the
faults and the JSON that follows stays clean. ``journal=True/False`` forces it on or off.

Records from libraries that use the standard library's ``logging`` (python-can, zenoh's Python
side) are routed through the same renderer via ``structlog.stdlib.ProcessorFormatter``, so one
stream carries one format.

Loggers are lazy proxies: one made by ``get_logger`` at import time, before ``configure_logging``
runs, follows whatever configuration is current when it logs. We do not cache loggers on first
use, which costs a dictionary lookup per event; logging never happens on the 1 kHz tick
(docs/architecture.md, "What stays off the tick"), so that price is paid off the control path.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any, TextIO

import structlog
from structlog.typing import EventDict, Processor, WrappedLogger

log_levels: dict[str, int] = {
    "debug": logging.DEBUG,
    "info": logging.INFO,
    "warning": logging.WARNING,
    "error": logging.ERROR,
    "critical": logging.CRITICAL,
}

#: syslog priority (PRIORITY=) of each level name, as journald reads it from a "<N>" line prefix.
SYSLOG_PRIORITY: dict[str, int] = {
    "critical": 2,
    "exception": 3,  # log.exception(): an error with a traceback
    "error": 3,
    "warning": 4,
    "warn": 4,
    "info": 6,
    "debug": 7,
}

# The keys every JSON line starts with, in this order; the rest follow sorted.
_LEADING_KEYS = ("timestamp", "level", "logger", "event")


def _ordered_keys(_logger: WrappedLogger, _method: str, event_dict: EventDict) -> EventDict:
    """Deterministic key order, so lines diff cleanly and tests can compare them."""
    ordered = {key: event_dict.pop(key) for key in _LEADING_KEYS if key in event_dict}
    ordered.update(sorted(event_dict.items()))
    return ordered


class _NamedWriteLogger(structlog.WriteLogger):
    """A WriteLogger that knows the name it was asked for, like a stdlib logger does."""

    def __init__(self, file: TextIO, name: str | None) -> None:
        super().__init__(file)
        self.name = name


def _named_write_logger_factory(stream: TextIO):
    def factory(*args: Any) -> _NamedWriteLogger:
        return _NamedWriteLogger(stream, str(args[0]) if args else None)
    return factory


def _add_logger_name(logger: WrappedLogger, _method: str, event_dict: EventDict) -> EventDict:
    """``logger`` = the name given to get_logger(), or the stdlib record's logger name."""
    record = event_dict.get("_record")
    name = record.name if record is not None else getattr(logger, "name", None)
    if name is not None:
        event_dict.setdefault("logger", name)
    return event_dict


def _is_tty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):  # no isatty, or a closed stream
        return False


def parse_level(level: str) -> int:
    """'info' -> logging.INFO; anything not in ``log_levels`` is a ValueError that lists them."""
    try:
        return log_levels[str(level).lower()]
    except KeyError:
        raise ValueError(f"unknown log level {level!r}; expected one of {', '.join(log_levels)}") from None


def stream_is_journal(stream: TextIO, env: dict[str, str] | None = None) -> bool:
    """True when ``stream`` is the journal stream systemd gave us ($JOURNAL_STREAM = "dev:inode").
    Compared with the stream's own fstat, so stdout redirected to a file under systemd is not taken
    for the journal (systemd.exec(5), $JOURNAL_STREAM)."""
    value = (os.environ if env is None else env).get("JOURNAL_STREAM", "")
    dev, sep, ino = value.partition(":")
    if not sep:
        return False
    try:
        st = os.fstat(stream.fileno())
        return st.st_dev == int(dev) and st.st_ino == int(ino)
    except (AttributeError, ValueError, OSError):  # no fileno (a StringIO), a closed stream, junk
        return False


class _PriorityPrefix:
    """Wraps the final renderer: ``<N>`` + the rendered line, N the level's syslog priority."""

    def __init__(self, renderer: Processor) -> None:
        self.renderer = renderer

    def __call__(self, logger: WrappedLogger, method: str, event_dict: EventDict) -> str:
        level = str(event_dict.get("level", method)).lower()
        return f"<{SYSLOG_PRIORITY.get(level, 6)}>" + str(self.renderer(logger, method, event_dict))


class _OurHandler(logging.StreamHandler):
    """Marks the stdlib handler we install, so a second configure_logging() replaces it."""


def configure_logging(level: str = "info", json: bool | None = None, stream: TextIO | None = None,
                      journal: bool | None = None) -> None:
    """Configure structlog (and the stdlib root logger) to write to ``stream``.

    ``json=None`` picks JSON lines when ``stream`` is not a TTY, console lines when it is.
    ``journal=None`` prefixes each line with its syslog priority when ``stream`` is the journal
    (``stream_is_journal``); True or False forces the prefix on or off.
    ``stream`` defaults to sys.stderr as it is at call time (so pytest's capture works).
    Calling this again replaces the previous configuration; it never stacks handlers.
    """
    numeric = parse_level(level)
    stream = sys.stderr if stream is None else stream
    as_json = not _is_tty(stream) if json is None else json
    prefix = stream_is_journal(stream) if journal is None else journal

    shared: list[Processor] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        _add_logger_name,
        structlog.processors.TimeStamper(fmt="iso", utc=True, key="timestamp"),
        structlog.processors.StackInfoRenderer(),
    ]
    renderer: list[Processor]
    if as_json:
        renderer = [
            structlog.processors.format_exc_info,
            _ordered_keys,
            structlog.processors.JSONRenderer(),
        ]
    else:
        colors = _is_tty(stream) and "NO_COLOR" not in os.environ
        renderer = [structlog.dev.ConsoleRenderer(colors=colors)]  # renders exc_info itself
    if prefix:
        renderer[-1] = _PriorityPrefix(renderer[-1])

    structlog.configure(
        processors=[*shared, *renderer],
        wrapper_class=structlog.make_filtering_bound_logger(numeric),
        context_class=dict,
        logger_factory=_named_write_logger_factory(stream),
        cache_logger_on_first_use=False,
    )

    # Foreign (stdlib) records: same processors, logger name from the record.
    handler = _OurHandler(stream)
    handler.setFormatter(structlog.stdlib.ProcessorFormatter(
        foreign_pre_chain=shared,
        processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta, *renderer],
    ))
    root = logging.getLogger()
    for old in [h for h in root.handlers if isinstance(h, _OurHandler)]:
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(numeric)


def get_logger(name: str, **bound: Any) -> Any:
    """A structlog logger whose events carry ``logger=name`` and ``bound`` (e.g. ``axis="x"``)."""
    # The name travels as the logger factory's argument (structlog.get_logger(logger=...) is taken
    # by structlog itself); _add_logger_name copies it into the event.
    return structlog.get_logger(name, **bound)
