"""Search the best gains of either controller on the compare move, with one objective for both.

The paper compares its acceleration-feedback controller against "a well-tuned PD"; on a plant that
is not the paper's, only a PD found by the same honest search as the AFC makes the ratio mean
anything. Objective: the lag-compensated RMS position error of eq. 33 (the paper's headline figure)
on the very move ``experiment compare`` runs. A candidate is rejected before it is simulated unless
the stability certificate passes (``daemon.control.certificate``: every pole of the linear loop model
within |z| <= 0.99 at 0-2 samples of delay at every operating point, and no limit cycle in a
step-and-hold with lap and play removed): the lap and play hide an unstable loop on the compare
move. A certified candidate is disqualified if it does not settle:
after the move the position must stay within ``settle_band_m`` of the target over the last
``settle_check_s`` of the record (a loop that limit-cycles or rings wins nothing).

Search: a coarse logarithmic grid (K1 x K2 for PD; K1 x K2 x K3 for AFC), then a pattern search
(halving steps in log space, one gain at a time) from the best grid point. Deterministic: the same
config, seed and plant give the same answer. One simulation per process, both cores. Each candidate
is one ``compare.run_one``: the move through the daemon's control loop, with its supervision (a
candidate that faults the loop, a limit cycle saturating the valve say, is disqualified).
"""

from __future__ import annotations

import itertools
import math
import multiprocessing as mp
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from daemon.config import DaemonConfig
from daemon.control.controllers import ControllerKind

GRID_mA = {
    "k1": (2e3, 5e3, 1e4, 2e4, 3e4, 5e4),
    "k2": (0.0, 10.0, 20.0, 40.0, 100.0),
    "k3": (0.01, 0.03, 0.1, 0.3, 1.0),
}


@dataclass(frozen=True, slots=True)
class Candidate:
    kind: ControllerKind
    k1_mA_per_m: float
    k2_mA_per_m_per_s: float
    k3_mA_per_m_per_s2: float
    rms_position_m: float
    rms_velocity_m_per_s: float
    lag_s: float
    settled: bool
    hold_ripple_m: float
    certified: bool = True
    worst_radius: float = math.nan  # the certificate's largest pole radius
    lapless_ripple_m: float = math.nan  # the certificate's hold peak-to-peak with lap = play = 0

    @property
    def score(self) -> float:
        return self.rms_position_m if self.settled and self.certified else math.inf

    @property
    def gains_mA(self) -> tuple[float, float, float]:
        return (self.k1_mA_per_m, self.k2_mA_per_m_per_s, self.k3_mA_per_m_per_s2)


def _evaluate(args: tuple) -> Candidate:
    """One candidate: the certificate first (when ``args`` carries the linearised plants), then the move."""
    from daemon.experiments.compare import law_gains, run_one
    from daemon.experiments.session import ExperimentAborted

    cfg, kind, hal_name, plant_set, (k1, k2, k3), band_m, check_s = args[:7]
    plants = args[7] if len(args) > 7 else None
    # The compare's gains for the law (the same feed-forward for both: ``compare.law_gains``).
    g = replace(law_gains(cfg, "afc" if kind is ControllerKind.AFC else "pd")[1], k1_A_per_m=k1 * 1e-3,
                k2_A_per_m_per_s=k2 * 1e-3, k3_A_per_m_per_s2=k3 * 1e-3)
    radius = lapless = math.nan
    if plants is not None:
        ok, radius, lapless = _certificate(cfg, plant_set, g, plants)
        if not ok:  # rejected unsimulated
            nan = math.nan
            return Candidate(kind, k1, k2, k3, nan, nan, nan, False, nan, False, radius, lapless)
    try:
        run = run_one(cfg, kind, hal_name, plant_set, gains=g)
    except ExperimentAborted:  # the loop's supervision stopped it (a fault): disqualified, not the search's end
        return Candidate(kind, k1, k2, k3, math.inf, math.inf, math.nan, False, math.inf, True, radius, lapless)
    rec, m = run.recording, run.metrics
    t, x = rec["t"], rec["x"]
    e = cfg.experiments.compare
    tail = t >= t[-1] - check_s
    ripple = float(np.max(np.abs(x[tail] - (e.start_m + e.distance_m))))
    return Candidate(kind, k1, k2, k3, m.rms_position_m, m.rms_velocity_m_per_s, m.lag_s, ripple <= band_m, ripple,
                     True, radius, lapless)


def _certificate(cfg: DaemonConfig, plant_set: Sequence[str], gains, plants) -> tuple[bool, float, float]:
    """(certified, worst pole radius, lap- and play-free hold peak-to-peak or nan if not run)."""
    from daemon.control.certificate import certify_linear, configured_plant_set
    from daemon.experiments.limit_cycle import hold_ripple

    name = cfg.experiments.compare.axis
    cert = certify_linear(cfg.axes[name], gains, None, cfg.sample_period_s, with_margins=False, plants=plants)
    if not cert.linear_ok:
        return False, cert.worst.radius, math.nan
    r = hold_ripple(cfg, name, gains, configured_plant_set(cfg) + list(plant_set))
    return r.settled, cert.worst.radius, r.position_pp_m


def search(cfg: DaemonConfig, kind: ControllerKind, hal_name: str | None = None, plant_set: Sequence[str] = (),
           settle_band_m: float = 0.25e-3, settle_check_s: float = 0.15, refine_steps: int = 3,
           processes: int = 2, progress: Callable[[Candidate], None] | None = None,
           certify: bool = True) -> tuple[Candidate, list[Candidate]]:
    """Return (best, every candidate evaluated, best first). ``hal_name`` defaults to the configured
    backend. ``certify`` False: the old search (no certificate; for comparison only: its optimum can
    be linearly unstable)."""
    from daemon.control.certificate import linear_plants, plant_params_for

    hal_name = hal_name or cfg.hal.backend
    ps = tuple(plant_set)
    plants = linear_plants(cfg.axes[cfg.experiments.compare.axis], plant_params_for(cfg, ps)) if certify else None
    seen: dict[tuple[float, float, float], Candidate] = {}
    n_gains = 3 if kind is ControllerKind.AFC else 2

    def run(points: list[tuple[float, float, float]]) -> None:
        todo = list(dict.fromkeys(p for p in points if p not in seen))
        if not todo:
            return
        args = [(cfg, kind, hal_name, ps, p, settle_band_m, settle_check_s, plants) for p in todo]
        if processes > 1:
            with mp.get_context("fork").Pool(processes) as pool:
                res = pool.map(_evaluate, args)
        else:
            res = [_evaluate(a) for a in args]
        for p, c in zip(todo, res, strict=True):
            seen[p] = c
            if progress:
                progress(c)

    k3_grid = GRID_mA["k3"] if n_gains == 3 else (0.0,)
    run(list(itertools.product(GRID_mA["k1"], GRID_mA["k2"], k3_grid)))
    best = min(seen.values(), key=lambda c: c.score)
    step = math.log(2.0)
    for _ in range(refine_steps):
        improved = True
        while improved:
            pts: list[tuple[float, float, float]] = []
            g = list(best.gains_mA)
            for i in range(n_gains):
                for sgn in (1.0, -1.0):
                    q = list(g)
                    # A zero gain (K2 = 0) is explored additively from a small value.
                    q[i] = q[i] * math.exp(sgn * step) if q[i] > 0 else (5.0 if sgn > 0 else 0.0)
                    pts.append((round(q[0], 4), round(q[1], 4), round(q[2], 4)))  # k3 = 0 for PD
            run(pts)
            new = min(seen.values(), key=lambda c: c.score)
            improved = new.score < best.score
            best = new
        step /= 2.0
    return best, sorted(seen.values(), key=lambda c: c.score)
