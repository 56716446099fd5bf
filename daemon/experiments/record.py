"""Preallocated recording of every per-tick signal of one axis (numpy, filled in place)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from daemon.control.axis import AxisControl

#: Column name -> unit, in CSV order. ``true_*`` columns are the plant's ground truth (NaN when the
#: backend has none, as on real hardware). These short names are the code's (the paper's symbols);
#: the files name them by ``daemon.recording.channels.SHORT_NAMES`` (``x_d`` -> ``x.desired_position_m``).
COLUMNS: dict[str, str] = {
    "t": "s",
    "x_d": "m", "v_d": "m/s", "a_d": "m/s^2",
    "x": "m", "v_hat": "m/s", "acc_hat": "m/s^2",
    "f_applied": "N", "f_coulomb_hat": "N", "f_net_hat": "N", "coulomb_param_hat": "N",
    "p_head": "Pa", "p_rod": "Pa", "current": "A",
    "true_x": "m", "true_v": "m/s", "true_a": "m/s^2", "true_friction": "N", "true_spool": "1",
}


class Recording:
    def __init__(self, n: int, axis: str = "x") -> None:
        self.n = 0
        self.axis = axis  # the recorded axis (taken from the AxisControl by ``add``): names the columns
        self.data = {name: np.full(n, np.nan) for name in COLUMNS}
        #: Real time only: the interval each row's sample closed (the observer's ``observer_dt_s`` pin;
        #: 0 where the tick had no new sample), so an analysis can put the positions on the samples'
        #: own time base (``controller_run.velocity_of``). None in lockstep: every tick is a sample.
        self.sample_dt_s: np.ndarray | None = None

    def add(self, t_s: float, ax: AxisControl, p_head_Pa: float, p_rod_Pa: float,
            truth: tuple[float, float, float, float, float] | None) -> None:
        """One tick; ``truth`` is (x, v, a, friction, spool) of the plant at the sample instant."""
        i = self.n
        d = self.data
        traj, obs = ax.trajectory, ax.observer
        self.axis = ax.name
        d["t"][i] = t_s
        d["x_d"][i], d["v_d"][i], d["a_d"][i] = traj.position_m, traj.velocity_m_per_s, traj.accel_m_per_s2
        d["x"][i], d["v_hat"][i], d["acc_hat"][i] = ax.position_m, obs.velocity_m_per_s, obs.accel_m_per_s2
        d["f_applied"][i], d["f_coulomb_hat"][i] = obs.applied_force_N, obs.coulomb_friction_N
        d["f_net_hat"][i], d["coulomb_param_hat"][i] = obs.net_friction_N, obs.coulomb_param_N
        d["p_head"][i], d["p_rod"][i], d["current"][i] = p_head_Pa, p_rod_Pa, ax.current_A
        if truth is not None:
            d["true_x"][i], d["true_v"][i], d["true_a"][i], d["true_friction"][i], d["true_spool"][i] = truth
        self.n = i + 1

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name][: self.n]

    def write_csv(self, path: Path) -> list[Path]:
        """The CSV (``tick``, ``t_s``, ``<axis>.<field>`` of ``daemon.recording.channels``) and the
        same record as MCAP beside it; returns the paths written."""
        from daemon.recording.tables import write_axis_recording

        return write_axis_recording(path, self.axis, COLUMNS, {c: self[c] for c in COLUMNS})
