"""The exit codes of every command (``hydrotrack`` and ``hydrotrack-emulator``), one table.

The same meaning whichever way a command reaches the daemon (the local control socket or Zenoh),
so a script can tell "the daemon said no" from "there is no daemon" without knowing the transport.
The README's *Exit codes* table is this one.
"""

from __future__ import annotations

from enum import IntEnum


class Exit(IntEnum):
    #: done as asked
    OK = 0
    #: ran, and did not succeed: the daemon refused (a target rejected or aborted, a command not
    #: ok), an experiment refused to start or stopped on a fault, a recording with gaps, the
    #: service stopped on a fault or failed to start (HAL not configured, no samples)
    FAILED = 1
    #: the command line or a file it names is wrong: an unknown option (argparse's own 2), an
    #: invalid config (every error as ``field.path: reason``), a bad script or setting, an
    #: optional dependency the command needs is not installed
    USAGE = 2
    #: nothing answered: no daemon on the control socket or over Zenoh, no emulator on its port,
    #: a HAL backend that cannot reach its devices
    UNREACHABLE = 3
    #: an answer did not come from the daemon alone: another Zenoh session answered on its keys
    #: (``daemon/net/client.py`` says what is checked; ``--daemon-id`` pins the daemon)
    NOT_THE_DAEMON = 4


OK, FAILED, USAGE, UNREACHABLE, NOT_THE_DAEMON = (Exit.OK, Exit.FAILED, Exit.USAGE, Exit.UNREACHABLE,
                                                  Exit.NOT_THE_DAEMON)

#: The table as an argparse epilog (``hydrotrack --help``).
EPILOG = ("exit codes:\n"
          "  0  done\n"
          "  1  refused or failed (target rejected/aborted, command not ok, experiment refused or\n"
          "     stopped on a fault, recording with gaps, service stopped on a fault or failed to start)\n"
          "  2  usage: bad option, invalid config (field.path: reason), missing optional extra\n"
          "  3  unreachable: no daemon (socket or Zenoh), no emulator, HAL cannot reach its devices\n"
          "  4  not the daemon's answer: another Zenoh session answered on the daemon's keys")
