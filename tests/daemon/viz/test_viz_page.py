"""Item 5, the operator page, in a real headless browser (Debian's Chromium) against a running
emulator + daemon + ``hydrotrack viz``, each a separate process on loopback:

* the page loads, its plots advance (points arrive, loop time moves);
* commands: refused without the token (401) and when none is configured (403); with it the page's
  enable button enables the machine, and a target's outcome shows in the targets table;
* a fault injected in the emulator shows on the page (code and message) within a second.

The screenshot goes to the test's directory, and to ``$HYDROTRACK_SCREENSHOT`` when set (that is how
``docs/img/operator-page.png`` is made). Skipped, with the reason, when Chromium is not installed.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import time
import urllib.error
import urllib.request

import pytest

pytest.importorskip("aiohttp")
pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from daemon.config import default_config_path, load_config
from daemon.demo.run import free_tcp_port
from daemon.net.client import DaemonClient
from daemon.runtime.process import daemon_process
from daemon.viz.process import viz_process
from plant_emulator.control_channel import request as emu_request
from plant_emulator.process import emulator_process
from tests.support.cdp import chromium_page, chromium_path
from tests.support.hil import TOLERANT_STALE

pytestmark = [pytest.mark.timeout(180),
              pytest.mark.skipif(chromium_path() is None,
                                 reason="Chromium is not installed (apt-get install -y chromium; .ci/run does it)")]
TOKEN = "test-token-0123456789abcdef"


def post(url: str, body: dict, token: str | None) -> tuple[int, dict]:
    req = urllib.request.Request(url + "/api/command", data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json",
                                          **({"Authorization": f"Bearer {token}"} if token is not None else {})})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


@pytest.fixture
def live_rig(tmp_path):
    """Emulator (real time), daemon (Zenoh on a free loopback port), viz with a command token."""
    config = default_config_path()
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    # The valve-amplifier watchdog at 200 ms, not the demo's 20: on this shared 2-core VM the loop
    # was seen to stall past 20 ms, and a fail-safe fault then would spoil the page's checks (the
    # watchdog has its own tests in test_runtime_hil).
    with emulator_process(["x", "y"], seed=1, lockstep=False, watchdog_ms=200.0) as emu:
        sets = ["--set", "hal.backend=emulator", "--set", f"hal.options.port={emu.port}",
                "--set", f'zenoh.listen=["{endpoint}"]', *TOLERANT_STALE]
        with daemon_process(config, tmp_path / "ctl.sock", extra=sets) as d:
            with viz_process(config, endpoint, token_file=token_file) as v:
                yield emu, d, v, endpoint


def test_operator_page_live_commands_targets_and_a_fault_within_a_second(live_rig, tmp_path):
    emu, d, v, endpoint = live_rig
    assert v.commands and v.page_url.startswith("http://127.0.0.1:")
    # commands are refused without the token, or with a wrong one (server side, before anything runs)
    assert post(v.page_url, {"name": "enable"}, None)[0] == 401
    assert post(v.page_url, {"name": "enable"}, "wrong-token-0123456789")[0] == 401
    assert d.request("status")["state"] == "DISABLED"

    with chromium_page(v.page_url + "/", tmp_path / "chromium") as page:
        # the page loads, connects and its plots fill
        page.wait_for("window.hv && hv.frames > 10 && hv.points.x > 5 && hv.points.y > 5", 20.0)
        assert page.eval("document.querySelectorAll('#plots canvas').length") >= 4
        assert page.eval("document.getElementById('controls').hidden") is False
        t1, p1 = page.eval("hv.lastT"), page.eval("hv.points.x")
        time.sleep(1.0)
        t2, p2 = page.eval("hv.lastT"), page.eval("hv.points.x")
        assert t2 - t1 > 0.5 and p2 - p1 > 20, (t1, t2, p1, p2)  # the plots advance (~50 points a second)
        assert "UTC" not in page.eval("document.getElementById('utc').textContent")
        assert page.eval("document.getElementById('utc').textContent").startswith(time.strftime("%Y-", time.gmtime()))

        # enable from the page, with the token typed in
        page.eval(f"document.getElementById('token').value = {json.dumps(TOKEN)}")
        page.eval("document.querySelector('#controls button[data-cmd=enable]').click()")
        page.wait_for("document.getElementById('cmd-result').textContent.includes('enable: ok')", 10.0)
        page.wait_for("document.getElementById('machine-state').textContent === 'ENABLED'", 5.0)

        # two targets over Zenoh, as the vision computer sends them: outcome and final error on the page
        cfg = load_config(default_config_path())
        with DaemonClient(cfg, connect=[endpoint]) as c:
            for i, (x, y) in enumerate(((0.17, 0.12), (0.13, 0.16))):
                assert c.send_target({"id": f"fish-{i + 1}", "x_m": x, "y_m": y})["accepted"]
                page.wait_for(f"[...document.querySelectorAll('#targets tbody tr')].some(r => "
                              f"r.textContent.startsWith('fish-{i + 1}') && r.textContent.includes('in position'))",
                              10.0)
        assert page.eval("hv.faults.length") == 0

        # a fault in the emulator: on the page within a second
        t_inject = time.time()
        emu_request(emu.host, emu.port, "fault", 2.0, kind="dropout", axis="x")
        page.wait_for("hv.faults.length > 0", 5.0, poll_s=0.01)
        # when the page itself drew it (its wall clock, same machine), not when our polling noticed
        shown_s = page.eval("hv.faultShownAtMs") / 1e3 - t_inject
        print(f"\nfault on the page {shown_s * 1e3:.0f} ms after the injection was sent")
        assert 0 < shown_s < 1.0
        text = page.eval("document.getElementById('faults').textContent")
        assert "sensor_implausible" in text and "axis x" in text, text
        page.wait_for("document.getElementById('machine-state').textContent === 'FAULT'", 2.0)
        time.sleep(0.3)  # let the plots draw the last frames for the picture
        shot = page.screenshot(tmp_path / "operator-page.png")
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 30_000
    if os.environ.get("HYDROTRACK_SCREENSHOT"):
        shutil.copyfile(shot, os.environ["HYDROTRACK_SCREENSHOT"])

    # reset with the token works through the same endpoint; a bad command name is refused with a reason
    emu_request(emu.host, emu.port, "clear", 2.0)
    code, reply = post(v.page_url, {"name": "launch"}, TOKEN)
    assert code == 400 and "name must be one of" in reply["error"]
    code, reply = post(v.page_url, {"name": "controller", "kind": "afc"}, TOKEN)
    assert code in (200, 409) and "ok" in reply


def test_foxglove_of_the_viz_process_gets_every_tick_of_the_running_daemon(live_rig):
    """The judged path: emulator, daemon and ``hydrotrack viz`` as processes, a Foxglove-protocol
    client on the viz's port: every row of both axes, in tick order, message time = loop time in UTC."""
    import asyncio

    from tests.support.foxglove_client import foxglove_collect

    _emu, d, v, _endpoint = live_rig
    want = 1000

    def enough(got):
        return all(len(got.get(t, [])) >= want for t in ("/axis/x", "/axis/y"))

    skipped0 = d.request("status")["loop"]["skipped_deadlines"]
    _, got = asyncio.run(foxglove_collect(v.foxglove_url, {"/axis/x", "/axis/y", "/status"}, enough, 30.0))
    st = d.request("status")
    anchor = st["time"]
    assert anchor["simulated"] is False
    for topic in ("/axis/x", "/axis/y"):
        rows = [m["row"] for _, m in got[topic]]
        assert len(rows) >= want and rows == list(range(rows[0], rows[0] + len(rows))), f"{topic}: a sample is missing"
        # the tick index (deadline k) is consecutive too, but for deadlines the loop itself skipped
        ticks = [m["tick"] for _, m in got[topic]]
        jumps = sum(b - a - 1 for a, b in itertools.pairwise(ticks))
        assert all(b > a for a, b in itertools.pairwise(ticks)) and jumps <= st["loop"]["skipped_deadlines"] - skipped0
        t_ns, m = got[topic][-1]
        assert t_ns == anchor["loop_start_utc_ns"] + round(m["t_s"] * 1e9)  # the timeline is UTC
        assert abs(t_ns - time.time_ns()) < 120e9  # UTC of now, not loop time from 1970 (a stalled test reads late)
    assert got.get("/status") and got["/status"][-1][1]["time"]["loop_start_utc_ns"] == anchor["loop_start_utc_ns"]


def test_read_only_page_refuses_every_command(tmp_path):
    """No token configured: no buttons, and the server refuses the command endpoint (403)."""
    from daemon.net.service import ZenohService
    from tests.support.net_support import FakeHandle, make_cfg

    port = free_tcp_port()
    conf = tmp_path / "c.toml"
    conf.write_text(f'machine = "testline"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    h = FakeHandle(machine="testline")
    with ZenohService(h, make_cfg(port)), viz_process(conf, f"tcp/127.0.0.1:{port}", foxglove_port=None) as v:
        assert not v.commands
        for name in ("enable", "disable", "reset", "controller"):
            code, reply = post(v.page_url, {"name": name, "kind": "pd"}, TOKEN)
            assert code == 403 and "read-only" in reply["error"]
        with chromium_page(v.page_url + "/", tmp_path / "chromium") as page:
            page.wait_for("window.hv && hv.frames > 3", 20.0)
            assert page.eval("document.getElementById('controls').hidden") is True
    assert h.commands == []  # nothing reached the runtime
