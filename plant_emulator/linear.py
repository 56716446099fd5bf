"""Small-signal linearisation of one axis about a steady motion (analysis only; never on a tick).

The plant owns its physics, so it owns this: the Jacobian is taken of ``AxisPlant._rates``, the very
right-hand side the integrator steps (valve orifices of eqs. 2-3, continuity of eq. 4, the spool's
second order, the 200 Hz RC filters, LuGre friction), about an *operating point*: the rod passing
position ``x0`` at constant velocity ``v0``, the spool where the flows carry that velocity and the
chamber pressures where the force balances the steady friction.

What the linear model leaves out, on purpose (``linear_params``): the spool lap and the torque-motor
play (a gain that is stable only because of a deadband is a limit cycle waiting to happen), and the
friction's cycle-to-cycle variation (the nominal plant). Saturations are not linearised (they are
inactive at an interior operating point). The position enters the model through the chamber
volumes only, so the same ``v0`` at the stroke ends and in the middle gives different oil springs.

Friction at v0 = 0: LuGre is not differentiable there. Two linearisations exist:

- ``"sliding"`` (the default, the limit v0 -> 0+): the bristle is not driven (dz'/dv = v0 g'(v0)/g(v0)
  -> 0) and its mode is the constant friction level, which nothing excites; what remains is the
  viscous term sigma2. This is the friction an oscillation of any useful size sees (it slides).
- ``"stuck"`` (pre-sliding): dz/dt = v, the bristle a spring of sigma0 (2e6 N/m) with damping
  sigma1. It stabilises small motions the way a deadband does, so it is never used to certify.

Conventions: state order ``model.STATE_NAMES``; input the valve current in A (the plant's spool
command is current / rated current); time continuous (the daemon's loop model discretises it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant_emulator.friction import steady_state_friction_N
from plant_emulator.model import STATE_NAMES, AxisPlant
from plant_emulator.params import PlantParams

IX, IV, IPH, IPR, IXS, IVS, IZ, IFH, IFR = range(len(STATE_NAMES))

# Finite-difference steps per state (central differences): small against each state's working
# range, large against rounding (pressures ~1e6 Pa, spool ~0.1, bristle ~1e-4 m).
_STEP = (1e-6, 1e-6, 10.0, 10.0, 1e-6, 1e-3, 1e-10, 10.0, 10.0)
_STEP_U = 1e-5  # spool command (normalised)


def linear_params(params: PlantParams) -> PlantParams:
    """The plant the linear model describes: no lap, no play, nominal friction (no variation)."""
    return params.model_copy(update={
        "valve": params.valve.model_copy(update={"lap_fraction": 0.0, "hysteresis_fraction": 0.0}),
        "friction": params.friction.model_copy(update={"variation_fraction": 0.0}),
    })


@dataclass(frozen=True, slots=True)
class OperatingPoint:
    position_m: float
    velocity_m_per_s: float
    current_A: float  # the held current that carries v0 (spool command * rated current)
    spool: float  # the spool command (normalised), = the spool position at rest
    p_head_Pa: float
    p_rod_Pa: float
    bristle_m: float
    friction_N: float

    def state(self) -> list[float]:
        """The plant state at this point (spool at rest at its command, filters settled)."""
        return [self.position_m, self.velocity_m_per_s, self.p_head_Pa, self.p_rod_Pa,
                self.spool, 0.0, self.bristle_m, self.p_head_Pa, self.p_rod_Pa]


@dataclass(frozen=True, slots=True)
class LinearPlant:
    """dX/dt = A X + B i about ``op`` (deviations); outputs picked by state index."""

    op: OperatingPoint
    a: np.ndarray
    b: np.ndarray  # (n,), per A of valve current
    state_names: tuple[str, ...]
    friction: str
    head_area_m2: float
    rod_side_area_m2: float

    def index(self, name: str) -> int:
        return self.state_names.index(name)


def _plant(params: PlantParams) -> AxisPlant:
    return AxisPlant(linear_params(params), seed=0)


def _steady_bristle_m(plant: AxisPlant, v: float) -> float:
    """LuGre's steady bristle deflection at constant v: z = sgn(v) g(v) / sigma0 (dz/dt = 0)."""
    if v == 0.0:
        return 0.0
    fv = plant.friction_variation
    g = steady_state_friction_N(abs(v), fv.coulomb_N, fv.static_N,
                                plant.params.friction.stribeck_velocity_m_per_s, 0.0)
    return math.copysign(g, v) / plant.params.friction.bristle_stiffness_N_per_m


def operating_point(params: PlantParams, position_m: float, velocity_m_per_s: float) -> OperatingPoint:
    """Solve the plant's steady motion at (x0, v0): dp_h/dt = dp_r/dt = 0 and zero acceleration.

    Newton on (spool command, p_h, p_r) with the plant's own right-hand side.
    """
    plant = _plant(params)
    x, v = float(position_m), float(velocity_m_per_s)
    z = _steady_bristle_m(plant, v)
    ph0, pr0 = plant.null_pressures_Pa()
    a_h = plant.head_area_m2
    k = params.valve.flow_coefficient_m3_per_s_per_sqrtPa
    u = a_h * v / (k * math.sqrt(0.5 * params.oil.supply_pressure_Pa))  # flow-gain first guess
    scale = np.array([1.0, 1e6, 1e6])
    y = np.array([u, ph0 / 1e6, pr0 / 1e6])

    def residual(q: np.ndarray) -> np.ndarray:
        uu, ph, pr = q[0], q[1] * 1e6, q[2] * 1e6
        r = plant._rates(x, v, ph, pr, uu, 0.0, z, ph, pr, uu)
        # dp/dt in MPa/s, acceleration in m/s^2: similar sizes at the solution's neighbourhood
        return np.array([r[IPH] / 1e6, r[IPR] / 1e6, r[IV]])

    for _ in range(50):
        r0 = residual(y)
        jac = np.empty((3, 3))
        for j, h in enumerate((1e-7, 1e-5, 1e-5)):
            d = np.zeros(3)
            d[j] = h
            jac[:, j] = (residual(y + d) - residual(y - d)) / (2 * h)
        dy = np.linalg.solve(jac, -r0)
        y = y + dy
        if np.all(np.abs(dy) * scale < np.array([1e-12, 1e-3, 1e-3])):
            break
    else:
        raise ValueError(f"no steady motion found at x = {x} m, v = {v} m/s (residual {residual(y)})")
    u, ph, pr = y[0], y[1] * 1e6, y[2] * 1e6
    if abs(u) >= 1.0:
        raise ValueError(f"v = {v} m/s needs the spool beyond full opening (command {u:.2f})")
    fr = plant.friction_variation
    f = steady_state_friction_N(v, fr.coulomb_N, fr.static_N, params.friction.stribeck_velocity_m_per_s,
                                params.friction.viscous_N_s_per_m)
    return OperatingPoint(x, v, u * params.valve.rated_current_A, u, ph, pr, z, f)


def linearise(params: PlantParams, position_m: float, velocity_m_per_s: float,
              friction: str = "sliding") -> LinearPlant:
    """A, B of the plant about the steady motion at (x0, v0) (see the module note on friction)."""
    if friction not in ("sliding", "stuck"):
        raise ValueError(f"friction must be 'sliding' or 'stuck', got {friction!r}")
    op = operating_point(params, position_m, velocity_m_per_s)
    plant = _plant(params)
    s0 = op.state()
    u0 = op.spool
    n = len(s0)
    steps = list(_STEP)
    if op.velocity_m_per_s != 0.0:  # stay on one side of v = 0, where LuGre is smooth
        steps[IV] = min(steps[IV], 1e-3 * abs(op.velocity_m_per_s))

    def f(state: list[float], u: float) -> np.ndarray:
        x, v, ph, pr, xs, vs, z, fh, fr = state  # the order of AxisPlant._rates's arguments
        return np.array(plant._rates(x, v, ph, pr, xs, vs, z, fh, fr, u))

    a = np.empty((n, n))
    for j in range(n):
        hi, lo = list(s0), list(s0)
        hi[j] += steps[j]
        lo[j] -= steps[j]
        a[:, j] = (f(hi, u0) - f(lo, u0)) / (2 * steps[j])
    b = (f(s0, u0 + _STEP_U) - f(s0, u0 - _STEP_U)) / (2 * _STEP_U) / params.valve.rated_current_A
    names = tuple(STATE_NAMES)
    if op.velocity_m_per_s == 0.0 and friction == "sliding":
        # Central differences at v = 0 give the stuck bristle (dz/dt = v, friction sigma1 v + sigma0 z).
        # Sliding limit: dz/dt no longer depends on v, so sigma1's share of d(acc)/dv goes, and the
        # bristle state (the friction level, undriven) leaves the model.
        a[IV, IV] += params.friction.bristle_damping_N_s_per_m / params.load.moving_mass_kg
        keep = [i for i in range(n) if i != IZ]
        a = a[np.ix_(keep, keep)]
        b = b[keep]
        names = tuple(names[i] for i in keep)
    return LinearPlant(op, a, b, names, friction, plant.head_area_m2, plant.rod_side_area_m2)


__all__ = ["LinearPlant", "OperatingPoint", "linear_params", "linearise", "operating_point"]
