"""Running as a service: systemd readiness and watchdog notifications, and log set-up.

Nothing here is on the 1 kHz path: the supervisor thread notifies systemd, and logging happens off
the tick (docs/architecture.md, "What stays off the tick").
"""

from daemon.systemd.logging import configure_logging, get_logger, log_levels
from daemon.systemd.sdnotify import Notifier

__all__ = ["Notifier", "configure_logging", "get_logger", "log_levels"]
