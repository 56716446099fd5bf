"""The commissioning experiments through the emulator PROCESS (lockstep, 127.0.0.1), with the truth
from the plant's parameters and from the emulator's TRUTH frames.

Every test that starts a process checks it is gone afterwards; each emulator start has its own
time-out (``emulator_process``: 15 s to listen, SIGTERM then SIGKILL on exit) and the module a hard
pytest time-out.
"""

from __future__ import annotations

import json
import os

import pytest

from daemon.cli import main
from daemon.config import Hal, load_config
from daemon.experiments import observer_offline as OF
from daemon.experiments import quasistatic as QS
from daemon.experiments.session import ExperimentRefused
from plant_emulator import process as EP
from plant_emulator.control_channel import request
from plant_emulator.deadband import threshold_current_A
from plant_emulator.params import load_plant_params

pytestmark = pytest.mark.timeout(90)

P = load_plant_params()
# the breakaway force against the valve's null pressure gain, per direction (plant_emulator.deadband)
I_TH_TRUE_A = {s: threshold_current_A(P, P.friction.static_N, s) for s in (1, -1)}


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def assert_gone(procs, n):
    assert len(procs) == n
    for p in procs:
        assert p.proc.poll() is not None, f"emulator pid {p.pid} still running"
        with pytest.raises(ProcessLookupError):
            os.kill(p.pid, 0)


def test_quasistatic_through_the_emulator_recovers_breakaway_and_threshold(cfg, started_emulators):
    s = cfg.experiments.quasistatic.model_copy(update={"period_s": 20.0})
    r = QS.run(cfg, s, "emulator", quiet=True)
    assert_gone(started_emulators, 1)
    assert r.has_truth  # TRUTH frames over the wire
    summ = QS.analyse(r)
    assert summ["complete"]
    for d in summ["directions"]:
        m, tr = d["measured"], d["truth"]
        assert m["breakaway_N"] == pytest.approx(P.friction.static_N, rel=0.15), d["direction"]
        assert m["threshold_current_A"] == pytest.approx(I_TH_TRUE_A[d["sign"]], rel=0.20), d["direction"]
        assert m["breakaway_N"] == pytest.approx(tr["breakaway_N"], rel=0.03)
        assert m["threshold_current_A"] == pytest.approx(tr["threshold_current_A"], rel=0.03)


def test_observer_offline_through_the_emulator_recovers_coulomb_with_rms_error(cfg, started_emulators,
                                                                               tmp_path, capsys):
    # fitted above 0.12 m/s on a 78 mm sinusoid: below, the plant's Stribeck tail (0.05 m/s) still adds
    # to the Coulomb level (test_experiments_friction.py, the ``offline`` fixture, which says why the
    # planning limit is raised to 0.25 m/s for it)
    from daemon.config import default_config_path

    text = default_config_path().read_text()
    assert "\nvelocity_m_per_s = 0.20\n" in text
    fast = tmp_path / "fast.toml"
    fast.write_text(text.replace("\nvelocity_m_per_s = 0.20\n", "\nvelocity_m_per_s = 0.25\n"))
    rc = main(["experiment", "observer-offline", "--config", str(fast), "--hal", "emulator",
               "--set", "cycles=2", "--set", "amplitude_m=0.078",
               "--set", "coulomb_min_speed_m_per_s=0.12", "--json", "--quiet", "--out", str(tmp_path)])
    assert rc == 0
    assert_gone(started_emulators, 1)
    s = json.loads(capsys.readouterr().out)
    assert s["hal"] == "emulator" and s["has_truth"]
    for name in ("positive", "negative"):
        assert s["coulomb_by_direction_N"][name] == pytest.approx(P.friction.coulomb_N, rel=0.15), name
    e = s["rms_error_vs_true_friction_N"]
    assert 0.0 < e["friedland_park_estimate_sliding"] < 0.15 * P.friction.coulomb_N
    assert (tmp_path / "fig10_coulomb_estimate_x.png").exists()


def test_refuses_a_faulted_axis_on_the_emulator(cfg):
    """A position-sensor dropout injected into a running emulator: the experiment does not start."""
    with EP.emulator_process(list(cfg.axes), seed=1, lockstep=True) as proc:
        request(proc.host, proc.port, "fault", 2.0, kind="dropout", axis="x")
        ecfg = cfg.model_copy(update={"hal": Hal(backend="emulator", options={
            "host": proc.host, "port": proc.port, "lockstep": True, "timeout_ms": 2000.0})})
        with pytest.raises(ExperimentRefused,
                           match=r"axis x is faulted \(position sensor implausible: "
                                 r"the sensor flags its reading invalid"):
            OF.run(ecfg, ecfg.experiments.observer, "emulator", quiet=True)
        request(proc.host, proc.port, "clear", 2.0)
        request(proc.host, proc.port, "fault", 2.0, kind="supply_loss", axis="x")
        with pytest.raises(ExperimentRefused, match="supply pressure lost"):
            QS.run(ecfg, ecfg.experiments.quasistatic, "emulator", quiet=True)
    assert proc.proc.poll() is not None
