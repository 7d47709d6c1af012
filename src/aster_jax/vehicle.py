"""The paper's vehicle (Table I) as plain numbers, and the check of an ``env.dynamics`` override.

No jax here: the config tree checks ``--set env.dynamics=...`` against these names and shapes
before the numerical stack is imported; ``dynamics.DynamicsParams.nominal`` builds its arrays
from the same table.

``T_max = 3.5 g (m_q + m_l)``: the paper states a thrust-to-weight ratio of 3.5 for the 315 g
quadrotor with its 35 g payload; it is a vehicle property, so it is not rescaled when the
payload mass is randomised. Inertia ``[4e-4, 4e-4, 7e-4] kg m^2`` is typical of a 3-inch,
300 g racing quad. The rate loop (``tau_rate = [0.025, 0.025, 0.04] s``, ``moment_max = [0.3,
0.3, 0.06] N m``) and motor lag (``tau_thrust = 0.02 s``) mimic a Betaflight rate controller
behind 100 Hz commands. ``drag_q = 0.03 N s/m`` (0.15 N at 5 m/s).
"""

from __future__ import annotations

import math
import numbers
from typing import Mapping

GRAVITY = 9.81  # m/s^2, magnitude; the world gravity vector is [0, 0, -GRAVITY] (z up)

_M_Q, _M_L = 0.315, 0.035
NOMINAL: Mapping[str, object] = {
    "m_q": _M_Q,  # kg, quadrotor mass (paper: 315 g)
    "m_l": _M_L,  # kg, payload mass (paper: 35 g)
    "l": 0.4,  # m, cable length (paper)
    "T_max": 3.5 * GRAVITY * (_M_Q + _M_L),  # N, maximal collective thrust
    "omega_max": (10.0, 10.0, 3.0),  # rad/s, body-rate command limits (paper)
    "inertia": (4.0e-4, 4.0e-4, 7.0e-4),  # kg m^2, diagonal inertia (chosen)
    "tau_rate": (0.025, 0.025, 0.04),  # s, rate-loop time constant per axis (chosen)
    "moment_max": (0.3, 0.3, 0.06),  # N m, moment saturation of the rate loop (chosen)
    "tau_thrust": 0.02,  # s, motor/thrust first-order lag (chosen)
    "drag_q": 0.03,  # N s/m, linear drag on the quadrotor (chosen)
    "drag_l": 0.0,  # N s/m, linear drag on the payload (chosen; 0 = ballistic)
    "restitution": 0.0,  # cable re-tautening restitution e (0 = inelastic)
    "g": GRAVITY,  # m/s^2, gravity magnitude
}
STATIC: Mapping[str, object] = {"dt": 0.01, "n_substeps": 4}  # s control step (100 Hz); substeps
FIELDS = tuple(NOMINAL) + tuple(STATIC)


def check_overrides(overrides: Mapping) -> dict:
    """``overrides`` of the nominal vehicle as plain numbers (tuples for the 3-vectors), or a
    ``ValueError`` naming the field: unknown names, a scalar where a 3-vector belongs (or the
    reverse), a value that is not a finite number, a ``dt`` or ``n_substeps`` <= 0."""
    unknown = sorted(set(overrides) - set(FIELDS))
    if unknown:
        raise ValueError(f"DynamicsParams has no field(s) {unknown} (known: {', '.join(FIELDS)})")
    out = {}
    for name, value in overrides.items():
        nominal = {**NOMINAL, **STATIC}[name]
        if name == "n_substeps":
            ok = isinstance(value, numbers.Integral) and not isinstance(value, bool) and value > 0
            if not ok:
                raise ValueError(f"n_substeps must be a positive integer, got {value!r}")
            out[name] = value
            continue
        n = len(nominal) if isinstance(nominal, tuple) else 0
        values = value if n else (value,)
        if (n and not (isinstance(value, (list, tuple)) and len(value) == n)) or not all(
                isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) for v in values):
            raise ValueError(f"{name} must be {f'{n} finite numbers' if n else 'a finite number'}, got {value!r}")
        if name == "dt" and value <= 0:
            raise ValueError(f"dt must be > 0, got {value!r}")
        out[name] = tuple(float(v) for v in value) if n else float(value)
    return out
