"""Logging set-up: structlog, JSON lines for journald, readable lines for a person at a terminal.

Under systemd stderr is a pipe to journald, so each event is one JSON object on one line (a
traceback is escaped into it, never spread over many journal entries) with the same leading keys
in the same order: timestamp (ISO-8601, UTC, 'Z'), level, logger, event, then the bound context
(``axis="x"``) sorted by key. On a TTY the same events go through structlog's ConsoleRenderer, in
colour unless $NO_COLOR is set.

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


class _OurHandler(logging.StreamHandler):
    """Marks the stdlib handler we install, so a second configure_logging() replaces it."""


def configure_logging(level: str = "info", json: bool | None = None, stream: TextIO | None = None) -> None:
    """Configure structlog (and the stdlib root logger) to write to ``stream``.

    ``json=None`` picks JSON lines when ``stream`` is not a TTY, console lines when it is.
    ``stream`` defaults to sys.stderr as it is at call time (so pytest's capture works).
    Calling this again replaces the previous configuration; it never stacks handlers.
    """
    numeric = parse_level(level)
    stream = sys.stderr if stream is None else stream
    as_json = not _is_tty(stream) if json is None else json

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
