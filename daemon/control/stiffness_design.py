"""Gain design on the certificate: the stiffest loop each law can have with margin (analysis only).

With the feed-forward carrying the reference (``feedforward``), what is left to the feedback is the
error the feed-forward misses (friction's variation, the valve's nonlinearity, the oil column), and a
stiffer loop leaves less of it: the tracking error falls about as 1/K1. So the design question for
either law is how stiff the certificate lets it be. The acceleration feedback's claim (paper section
VI) is that K3 (a_d - acc_hat) damps the oil-spring mode, so that it allows a stiffer position loop
than a PD does; the design tests exactly that, with the same procedure for both laws:

1. for every (K3, K2) of the grid (the PD: K3 = 0 and as many K2 values, so both laws get the same
   number of certificate evaluations: equal design effort), the largest K1 whose loop is certified
   (``certificate.certify_linear``: every pole |z| <= 0.99 at 0-2 samples of delay, at every
   operating point) on the nominal plant *and on every robustness variant* the plant model declares
   (payload +-50 %, seals new and worn, supply -20 %, oil at 20 and 60 C: ``variant_plants``), with
   the gains unchanged; bisection in log K1, the slow position pole bounding it from below;
2. K1 = ``MARGIN`` * K1_max: a gain margin of 1/0.9 (0.9 dB) inside that boundary, for what the
   variants do not cover;
3. the hold budget: at rest the rod may sit on a count boundary of the position sensor and dither
   by one count q; the velocity filter turns that step into k_v q for a sample, so a one-count
   dither costs (K1 + 2 K2 k_v) q of current peak to peak, which must stay within ``HOLD_PP_A``
   (1 mA, issue 14). The acceleration term costs nothing there: the law drops K3 while the reference
   rests (eq. 15's blend alone would not hold acc_hat at 0: the one-count step reads v_hat = k_v q =
   10 mm/s, half of D_v). Of the (K3, K2) that meet it, the one with the largest K1_max.

The lap- and play-free run (``limit_cycle``) and the compare check the result; nothing here runs a
move. ``hydrotrack tune`` prints the tables.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from daemon.config import DaemonConfig
from daemon.control.controllers import ControlGains, ControllerKind

K3_GRID_mA = (0.0, 0.25, 0.5, 0.75, 1.0)  # mA/(m/s^2); eq. 28's design value is 1.02
K2_GRID_mA = (0.0, 25.0, 50.0, 100.0, 150.0)  # mA/(m/s); Table II's 110 inside the range
PD_K2_GRID_mA = tuple(float(v) for v in np.linspace(0.0, 200.0, len(K3_GRID_mA) * len(K2_GRID_mA)))
K1_RANGE_mA = (3.0e3, 1.0e5)
BISECTIONS = 12
MARGIN = 0.9
HOLD_PP_A = 1.0e-3


@dataclass(frozen=True, slots=True)
class StiffnessDesign:
    kind: ControllerKind
    k1_max_mA_per_m: float
    k1_mA_per_m: float
    k2_mA_per_m_per_s: float
    k3_mA_per_m_per_s2: float
    radius: float  # worst |z| at the designed gains
    evaluations: int  # certificate evaluations spent
    table: tuple[tuple[float, float, float], ...]  # (K3, K2, K1_max) in mA units; K1_max 0: none certified


def _radius(axis, base: ControlGains, plants, dt: float, k1: float, k2: float, k3: float) -> float:
    from daemon.control.certificate import certify_linear

    g = replace(base, k1_A_per_m=k1 * 1e-3, k2_A_per_m_per_s=k2 * 1e-3, k3_A_per_m_per_s2=k3 * 1e-3)
    cert = certify_linear(axis, g, None, dt, with_margins=False, plants=plants)
    return cert.worst.radius if cert.linear_ok else max(cert.worst.radius, 1.0 + 1e-9)


def hold_pp_A(k1_mA: float, k2_mA: float, velocity_gain_rad_s: float, count_m: float) -> float:
    """Step 3: current peak to peak of a one-count dither at rest."""
    return (k1_mA + 2.0 * k2_mA * velocity_gain_rad_s) * 1e-3 * count_m


def design_stiffness(cfg: DaemonConfig, axis_name: str, base: ControlGains, plants=None,
                     count_m: float = 25e-6) -> StiffnessDesign:
    """Steps 1-3 for ``base.kind`` (``base`` supplies everything but K1-K3: feed-forward, i_c).
    ``plants`` default: the nominal plant and every robustness variant (``certificate.variant_plants``)."""
    from daemon.control.certificate import RADIUS_LIMIT, variant_plants

    axis = cfg.axes[axis_name]
    dt = cfg.sample_period_s
    if plants is None:
        plants = variant_plants(cfg, axis_name)
    afc = base.kind is ControllerKind.AFC
    pairs = ([(k3, k2) for k3 in K3_GRID_mA for k2 in K2_GRID_mA] if afc else [(0.0, k2) for k2 in PD_K2_GRID_mA])
    n_eval = 0
    table = []
    for k3, k2 in pairs:
        lo, hi = K1_RANGE_mA
        n_eval += 1
        if _radius(axis, base, plants, dt, lo, k2, k3) > RADIUS_LIMIT:
            table.append((k3, k2, 0.0))
            continue
        for _ in range(BISECTIONS):
            mid = (lo * hi) ** 0.5
            n_eval += 1
            if _radius(axis, base, plants, dt, mid, k2, k3) <= RADIUS_LIMIT:
                lo = mid
            else:
                hi = mid
        table.append((k3, k2, lo))
    from daemon.control.gains import observer_params

    kv = observer_params(axis, dt).velocity_gain_rad_s
    ok = [r for r in table if r[2] > 0 and hold_pp_A(MARGIN * r[2], r[1], kv, count_m) <= HOLD_PP_A]
    k3, k2, k1_max = max(ok or table, key=lambda r: r[2])
    k1 = round(MARGIN * k1_max, -2)
    return StiffnessDesign(base.kind, k1_max, k1, k2, k3, _radius(axis, base, plants, dt, k1, k2, k3), n_eval,
                           tuple(table))
