"""The bench's nonlinear hull: a scenario's `plant.hull` (docs/method.md §2.6).

The controller's vessel file stays linear; the simulated boat may have quadratic surge drag,
cross-flow drag in sway and yaw (carried into :class:`~hil.plant.PlantParams` by
:func:`with_hull`) and a propeller thrust curve, which acts where the flight controller's
outputs become forces: :func:`skid_forces` and :func:`separate_forces` for the rig's emulated
outputs (:func:`hil.boat.forces_from_outputs`), :func:`forces_through_thrusters` for
`usv-hil sim`, whose controller hands over forces.

Thrust curve, per propeller output o in [-1, 1] (the FC's output sets the propeller speed
n = o n_max linearly), with the limit T_max of the thruster model on that side:

* ``linear``: T = eta(o) T_lin(o), T_lin the thruster model's own curve (`thrust_expo`);
* ``n_abs_n``: T = eta(o) T_max o |o| (thrust proportional to n |n|);

eta(o) = 1 ahead (o >= 0), ``reverse_efficiency`` astern. The propellers are a skid pair's two
motors, or a `separate` set's throttle; `separate` steering keeps its linear yaw moment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

from hil.plant import PlantParams
from onboard.core.schema import num
from onboard.core.thrusters import ThrusterConfig, forces_to_normalised, normalised_to_forces

__all__ = [
    "HullSpec",
    "ThrustCurve",
    "forces_through_thrusters",
    "propeller_thrust_n",
    "separate_forces",
    "skid_forces",
    "with_hull",
]

ThrustCurveKind = Literal["linear", "n_abs_n"]


@dataclass(frozen=True)
class ThrustCurve:
    """How a propeller's thrust follows its output (module docstring)."""

    kind: ThrustCurveKind = "linear"
    # Astern thrust over what the thruster model gives for the same output magnitude.
    reverse_efficiency: float = num(default=1.0, gt=0.0, max=2.0)

    @property
    def is_model(self) -> bool:
        """The thruster model itself: the forces are exactly what it says."""
        return self.kind == "linear" and self.reverse_efficiency == 1.0


@dataclass(frozen=True)
class HullSpec:
    """`plant.hull`: the nonlinear terms the vessel file does not have. Defaults: none."""

    quadratic_surge_drag_kg_m: float = num(default=0.0, min=0.0, unit="kg/m")  # X_|u|u
    cross_flow_sway_drag_kg_m: float = num(default=0.0, min=0.0, unit="kg/m")  # Y_|v|v
    cross_flow_yaw_drag_kg_m2: float = num(default=0.0, min=0.0, unit="kg m^2")  # N_|r|r
    thrust_curve: ThrustCurve = field(default_factory=ThrustCurve)


def with_hull(p: PlantParams, hull: HullSpec) -> PlantParams:
    """The plant's parameters with the hull's quadratic damping terms."""
    return replace(
        p,
        x_uu=hull.quadratic_surge_drag_kg_m,
        y_vv=hull.cross_flow_sway_drag_kg_m,
        n_rr=hull.cross_flow_yaw_drag_kg_m2,
    )


def _clip_output(value: float) -> float:
    if not math.isfinite(value):
        return 0.0
    return -1.0 if value < -1.0 else 1.0 if value > 1.0 else value


def propeller_thrust_n(cfg: ThrusterConfig, curve: ThrustCurve, output: float) -> float:
    """Thrust [N] of one propeller at output o in [-1, 1] (clipped; non-finite: 0), the
    thruster model's limit ahead or astern being this output's full thrust."""
    o = _clip_output(output)
    limit_n = cfg.max_forward_thrust_n if o >= 0.0 else cfg.max_reverse_thrust_n
    eta = 1.0 if o >= 0.0 else curve.reverse_efficiency
    if curve.kind == "n_abs_n":
        return eta * limit_n * o * abs(o)
    e = cfg.thrust_expo
    c = abs(o)
    return eta * limit_n * math.copysign((1.0 - e) * c + e * c * c, o)


def skid_forces(
    cfg: ThrusterConfig, curve: ThrustCurve, left: float, right: float
) -> tuple[float, float]:
    """(T_u [N], T_r [N m]) of a skid pair from its motor outputs."""
    if curve.is_model:
        # t = (l + r)/2, s = (l - r)/2 has |t| + |s| <= 1: the model's mixer gives l, r back.
        return normalised_to_forces(cfg, 0.5 * (left + right), 0.5 * (left - right))
    left_n = propeller_thrust_n(cfg, curve, left)
    right_n = propeller_thrust_n(cfg, curve, right)
    return left_n + right_n, (left_n - right_n) * cfg.lever_arm_m


def separate_forces(
    cfg: ThrusterConfig, curve: ThrustCurve, throttle: float, steering: float
) -> tuple[float, float]:
    """(T_u [N], T_r [N m]) of a `separate` set: the throttle's propeller, the steering's
    linear yaw moment."""
    if curve.is_model:
        return normalised_to_forces(cfg, throttle, steering)
    return propeller_thrust_n(cfg, curve, throttle), _clip_output(steering) * cfg.max_yaw_moment_nm


def forces_through_thrusters(
    cfg: ThrusterConfig, curve: ThrustCurve, T_u_n: float, T_r_nm: float
) -> tuple[float, float]:
    """The forces a controller's request becomes on the bench's propellers: the sticks the
    thruster model's inverse gives (what usv-onboard sends), mixed as the FC mixes them
    (|throttle| + |steering| <= 1, so left = t + s, right = t - s exactly), then the curve."""
    throttle, steering, _ = forces_to_normalised(cfg, T_u_n, T_r_nm)
    if cfg.kind == "skid":
        return skid_forces(cfg, curve, throttle + steering, throttle - steering)
    return separate_forces(cfg, curve, throttle, steering)
