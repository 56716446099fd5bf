"""Lockstep through the CAN path is the plant plus exactly one sample period of delay, nothing else.

CANopen's synchronous cycle: at SYNC k the sensors sample the plant at t(k) and the valve acts on the
setpoint it received before the SYNC. A command computed from the sample of SYNC k is sent before
SYNC k+1 and acts over [t(k+1), t(k+2)], one period later than on the ``embedded`` backend, which
applies a command over the period that starts at its sample. So the CAN path with commands
c0, c1, ... must equal the embedded backend fed 0, c0, c1, ...: with setpoints on the CiA 408 grid
(rated / 16384) and the same seed, sample for sample at the same instants, bit for bit in position
(the same sensor noise draws too), and the pressure within half a process-value step (0.01 bar).
"""

from __future__ import annotations

import math

import pytest

import hal
from hal import ValveCommand
from hal.canopen import pdo
from plant_emulator.can_face.harness import InProcessCan


def test_can_lockstep_is_embedded_delayed_by_one_sample():
    seed = 11
    with InProcessCan(["x"], lockstep=True, seed=seed) as rig:
        rated_A = rig.params.valve.rated_current_A
        grid = [0] * 3 + [2500] * 30 + [-4000] * 30 + [600] * 20  # setpoints: exact on both paths
        currents = [pdo.current_from_setpoint(n, rated_A) for n in grid]
        can_b = rig.backend(axes={"x": {"valve": {"rated_current_mA": rated_A * 1e3}}})
        emb = hal.create("embedded", ["x"], {"seed": seed}, rig.params.sensors.sample_period_s)
        emb.open()
        undelayed = hal.create("embedded", ["x"], {"seed": seed}, rig.params.sensors.sample_period_s)
        undelayed.open()
        u_pos = [undelayed.read()[0].position_counts]
        pa_per_count = can_b.cfg.pressure_Pa_per_count[0]
        c_pos, c_ph, c_t = [can_b.read()[0].position_counts], [can_b.read()[0].p_head_Pa], [can_b.read()[0].t_s]
        e_pos, e_ph = [emb.read()[0].position_counts], [emb.read()[0].p_head_Pa]
        delayed = [0.0, *currents[:-1]]  # what the embedded plant must get to match: one write later
        for i, i_delayed in zip(currents, delayed, strict=True):
            can_b.write([ValveCommand("x", i)])
            s = can_b.read()[0]
            c_pos.append(s.position_counts)
            c_ph.append(s.p_head_Pa)
            c_t.append(s.t_s)
            emb.write([ValveCommand("x", i_delayed)])
            e = emb.read()[0]
            e_pos.append(e.position_counts)
            e_ph.append(e.p_head_Pa)
            undelayed.write([ValveCommand("x", i)])
            u_pos.append(undelayed.read()[0].position_counts)
        emb.close()
        undelayed.close()
    assert max(c_pos) - min(c_pos) > 20, "the move must be big enough to show a shift"
    assert c_pos == e_pos
    assert u_pos != c_pos and u_pos[:-1] == c_pos[1:]  # without the delay: one sample ahead
    assert all(abs(a - b) <= 0.5 * pa_per_count + 1e-6 for a, b in zip(c_ph, e_ph, strict=True))
    # simulated time: one period per write, from 0
    assert all(math.isclose(t, k * 1e-3, abs_tol=1e-12) for k, t in enumerate(c_t))


def test_lockstep_write_waits_for_the_sync_and_time_advances_per_write():
    with InProcessCan(["x", "y"], lockstep=True) as rig:
        b = rig.backend()
        assert b.lockstep
        seq0 = [s.seq for s in b.read()]
        steps0 = rig.call(lambda f: f.step_count)
        for _ in range(25):
            b.write([ValveCommand("x"), ValveCommand("y")])
        assert [s.seq for s in b.read()] == [q + 25 for q in seq0]
        assert rig.call(lambda f: f.step_count) == steps0 + 25
        assert b.read()[1].t_s == pytest.approx(b.read()[0].t_s) == pytest.approx(b.sync_index * 1e-3)
        assert b.counters["lockstep_timeouts"] == 0
