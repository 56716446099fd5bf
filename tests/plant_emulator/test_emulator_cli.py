"""``hydrotrack-emulator`` is the one command line of both faces: ``--face udp|can`` on each sub-command."""

from __future__ import annotations

import argparse

import pytest

from plant_emulator import cli
from plant_emulator.can_face import server as can_server
from plant_emulator.udp_face import server as udp_server


def _options(p: argparse.ArgumentParser) -> set[str]:
    return {o for a in p._actions for o in a.option_strings if o not in ("-h", "--help")}


def test_both_faces_serve_with_the_same_shared_options():
    shared = {"--face", "--config", "--plant-set", "--lockstep", "--axes", "--seed", "--host", "--port",
              "--failsafe-current-mA", "--rt-priority", "--cpus"}
    udp, can = _options(udp_server.build_serve_parser()), _options(can_server.build_serve_parser())
    assert shared <= udp and shared <= can
    # what differs is each face's own: the UDP face's watchdog and peer, the CAN face's bus
    assert udp - can == {"--watchdog-ms", "--peer"}
    assert can - udp == {"--interface", "--channel", "--control-port", "--position-step-nm", "--master-node-id"}
    for p in (udp_server.build_fault_parser(), can_server.build_fault_parser()):
        assert {"--face", "--host", "--port", "--timeout-s", "--axis"} <= _options(p)


@pytest.mark.parametrize("argv, face, cmd", [
    ([], "udp", "serve"),
    (["--port", "0", "--lockstep"], "udp", "serve"),
    (["serve", "--face", "can", "--port", "0"], "can", "serve"),
    (["serve", "--face=can"], "can", "serve"),
    (["fault", "--port", "1", "stuck"], "udp", "fault"),
    (["fault", "--face", "can", "--port", "1", "pdo-stop"], "can", "fault"),
    (["clear", "--face", "udp", "--port", "1"], "udp", "clear"),
    (["status", "--port", "1", "--face", "can"], "can", "status"),
])
def test_each_sub_command_reaches_the_face_it_names(monkeypatch, argv, face, cmd):
    called = []
    monkeypatch.setattr(udp_server, "serve_main", lambda a: called.append(("udp", "serve", a)) or 0)
    monkeypatch.setattr(udp_server, "status_main", lambda a: called.append(("udp", "status", a)) or 0)
    monkeypatch.setattr(udp_server, "fault_main",
                        lambda a, clear=False: called.append(("udp", "clear" if clear else "fault", a)) or 0)
    monkeypatch.setattr(can_server, "serve_main", lambda a: called.append(("can", "serve", a)) or 0)
    monkeypatch.setattr(can_server, "client_main", lambda a, c: called.append(("can", c, a)) or 0)
    assert cli.main(argv) == 0
    rest = argv[1:] if argv and argv[0] in cli.FACE_COMMANDS else argv
    assert called == [(face, cmd, rest)]


def test_the_old_can_sub_command_is_gone(capsys):
    """One spelling: ``serve --face can``, not ``can``; the help lists no ``can`` sub-command."""
    help_text = cli.build_parser().format_help()
    assert "\n    can " not in help_text and "--face can" in help_text
    with pytest.raises(SystemExit) as exc:
        cli.main(["can", "--port", "0"])  # read as serve (UDP) options: "can" is no option of it
    assert exc.value.code == 2
