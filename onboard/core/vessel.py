"""Vessel model as the controller believes it: parameters, pivot point and transformed terms.

Everything here follows docs/method.md §2. The hull model is the paper's eq. (1)-(6) with the
corrections of docs/method.md §2.1; the pivot-point transformation (paper eq. 7) and the transformed
terms F_u, F_r, g_r, X, Y are those of docs/method.md §2.3-2.4 (the paper's printed g_r, X and Y are
wrong).

Plain floats throughout: the control tick calls these functions every cycle and small numpy arrays
cost more than the arithmetic they hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.core.schema import num


@dataclass(frozen=True)
class MassMatrix:
    """M = [[m11, 0, 0], [0, m22, m23], [0, m23, m33]] including added mass (docs/method.md
    §2.1)."""

    m11: float = num(gt=0.0, unit="kg")
    m22: float = num(gt=0.0, unit="kg")
    m23: float = num(unit="kg m")
    m33: float = num(gt=0.0, unit="kg m^2")

    def __post_init__(self) -> None:
        # The sway-yaw block must be positive definite, or the model has no physical inverse.
        if self.m22 * self.m33 - self.m23**2 <= 0.0:
            raise ValueError(
                "m33: mass matrix is not positive definite "
                f"(m22*m33 - m23^2 = {self.m22 * self.m33 - self.m23**2:.6g} <= 0)"
            )


@dataclass(frozen=True)
class DampingMatrix:
    """Linear damping D = [[d11, 0, 0], [0, d22, d23], [0, d32, d33]] (docs/method.md §2.1)."""

    d11: float = num(gt=0.0, unit="kg/s")
    d22: float = num(gt=0.0, unit="kg/s")
    d23: float = num(unit="kg m/s")
    d32: float = num(unit="kg m/s")
    d33: float = num(gt=0.0, unit="kg m^2/s")


@dataclass(frozen=True)
class InputMatrix:
    """B = [[b11, 0], [0, b22], [0, b32]]: how surge force and yaw moment enter (docs/method.md
    §2.1)."""

    b11: float = num(default=1.0, gt=0.0)
    b22: float = num(default=0.0)
    b32: float = num(default=1.0, gt=0.0)


@dataclass(frozen=True)
class VesselParams:
    """A vessel file: the hull model the controller uses."""

    name: str
    mass: MassMatrix
    damping: DampingMatrix
    input: InputMatrix
    length_m: float = num(default=1.0, gt=0.0, unit="m")
    thrust_lag_s: float = num(default=0.0, min=0.0, max=5.0, unit="s")

    def __post_init__(self) -> None:
        m, b = self.mass, self.input
        if abs(m.m22 * b.b32 - m.m23 * b.b22) < 1e-12:
            raise ValueError("input: m22*b32 - m23*b22 is zero: yaw moment has no authority")


class VesselModel:
    """Derived constants and the transformed dynamics of docs/method.md §2.3-2.4, for any B."""

    def __init__(self, params: VesselParams) -> None:
        self.params = params
        m, d, b = params.mass, params.damping, params.input
        self.m11, self.m22, self.m23, self.m33 = m.m11, m.m22, m.m23, m.m33
        self.d11, self.d22, self.d23, self.d32, self.d33 = d.d11, d.d22, d.d23, d.d32, d.d33
        self.b11, self.b22, self.b32 = b.b11, b.b22, b.b32
        self.det = m.m22 * m.m33 - m.m23**2
        # Pivot point (paper eq. 7, docs/method.md §2.3): the lever arm where yaw torque causes no
        # sway.
        self.eps_m = -(m.m33 * b.b22 - m.m23 * b.b32) / (m.m22 * b.b32 - m.m23 * b.b22)
        # Yaw-moment gain (docs/method.md §2.4; the paper's eq. 13 is wrong).
        self.g_r = (m.m22 * b.b32 - m.m23 * b.b22) / self.det
        # Coefficients of F_r (docs/method.md §2.4, paper eq. 17):
        #   F_r = [k_ur u r + k_r r + (k_u u + k_0) v] / det,  v = v_b - eps r (original sway).
        self._k_ur = m.m11 * m.m23 - m.m22 * m.m23
        self._k_r = m.m23 * d.d23 - m.m22 * d.d33
        self._k_u = m.m11 * m.m22 - m.m22**2
        self._k_0 = m.m23 * d.d22 - m.m22 * d.d32
        # Y(u) = Y1 u + Y0 and X0(u) = X01 u + X00 (docs/method.md §2.4; paper eq. 15-16 are wrong).
        eps = self.eps_m
        self._Y1 = ((m.m22 - m.m11) * m.m23 + eps * self._k_u) / self.det
        self._Y0 = (m.m23 * d.d32 - m.m33 * d.d22 + eps * self._k_0) / self.det
        self._X01 = (m.m23**2 - m.m11 * m.m33 + eps * self._k_ur) / self.det
        self._X00 = (m.m23 * d.d33 - m.m33 * d.d23 + eps * self._k_r) / self.det

    # --- transformed terms (docs/method.md §2.4) --------------------------------------------------

    def F_u(self, u: float, v_b: float, r: float) -> float:
        """Surge drift term: u_dot = F_u + (b11/m11) T_u  (paper eq. 14)."""
        v = v_b - self.eps_m * r
        return (self.m22 * v * r + self.m23 * r * r - self.d11 * u) / self.m11

    def F_r(self, u: float, v_b: float, r: float) -> float:
        """Yaw drift term: r_dot = F_r + g_r T_r  (paper eq. 17)."""
        v = v_b - self.eps_m * r
        return (self._k_ur * u * r + self._k_r * r + (self._k_u * u + self._k_0) * v) / self.det

    def F_r_partials(self, u: float, v_b: float, r: float) -> tuple[float, float, float]:
        """(dF_r/du, dF_r/dv_b, dF_r/dr), for the thrust-lag extension's dF_r/dt (docs/method.md
        §5.6)."""
        v = v_b - self.eps_m * r
        d_du = (self._k_ur * r + self._k_u * v) / self.det
        d_dvb = (self._k_u * u + self._k_0) / self.det
        d_dr = (self._k_ur * u + self._k_r - self.eps_m * (self._k_u * u + self._k_0)) / self.det
        return d_du, d_dvb, d_dr

    def Y(self, u: float) -> float:
        """Sway damping of the zero dynamics v_b_dot = X(u) r + Y(u) v_b (docs/method.md §2.4)."""
        return self._Y1 * u + self._Y0

    def X(self, u: float) -> float:
        """Yaw-to-sway coupling of the zero dynamics: X = X0 - eps Y (docs/method.md §2.4)."""
        return self._X01 * u + self._X00 - self.eps_m * self.Y(u)

    def v_b_dot(self, u: float, v_b: float, r: float) -> float:
        """Under-actuated sway at the pivot point: contains no T_r (docs/method.md §2.4)."""
        return self.X(u) * r + self.Y(u) * v_b

    def steady_turn_coefficient(self, u: float) -> float:
        """c(u) = F_r(u, -X/Y, 1): the yaw drift per unit yaw rate in a steady turn (docs/method.md
        §2.5).

        A steady turn at rate r needs T_r = -c(u) r / g_r.
        """
        return self.F_r(u, -self.X(u) / self.Y(u), 1.0)

    # --- pivot-point transformation (docs/method.md §2.3) -----------------------------------------

    def to_pivot(
        self, x: float, y: float, psi: float, v: float, r: float
    ) -> tuple[float, float, float]:
        """Body-origin position and sway -> pivot point (x_b, y_b) and v_b = v + eps r."""
        return (
            x + self.eps_m * math.cos(psi),
            y + self.eps_m * math.sin(psi),
            v + self.eps_m * r,
        )

    def from_pivot(
        self, x_b: float, y_b: float, psi: float, v_b: float, r: float
    ) -> tuple[float, float, float]:
        """Inverse of to_pivot."""
        return (
            x_b - self.eps_m * math.cos(psi),
            y_b - self.eps_m * math.sin(psi),
            v_b - self.eps_m * r,
        )


def froude_scaled(
    params: VesselParams, scale: float, name: str, thrust_lag_s: float | None = None
) -> VesselParams:
    """The same hull `scale` times longer, Froude-similar (docs/method.md §5.5).

    Lengths scale with lambda, speeds and times with sqrt(lambda), masses and forces with
    lambda^3, inertias with lambda^5, moments with lambda^4. So kg: ^3, kg m: ^4, kg m^2: ^5;
    damping (force per speed) kg/s: ^2.5, kg m/s: ^3.5, kg m^2/s: ^4.5; b11 and b32 (force per
    force, moment per moment) unchanged, b22 (force per moment, 1/m) ^-1. The thrust lag scales
    as a time unless given. Thrust limits (forces ^3, moments ^4) belong to the ship file.
    """
    if not (math.isfinite(scale) and scale > 0.0):
        raise ValueError(f"scale: must be a positive number (got {scale!r})")
    lam = scale
    m, d, b = params.mass, params.damping, params.input
    return VesselParams(
        name=name,
        mass=MassMatrix(m.m11 * lam**3, m.m22 * lam**3, m.m23 * lam**4, m.m33 * lam**5),
        damping=DampingMatrix(
            d.d11 * lam**2.5,
            d.d22 * lam**2.5,
            d.d23 * lam**3.5,
            d.d32 * lam**3.5,
            d.d33 * lam**4.5,
        ),
        input=InputMatrix(b.b11, b.b22 / lam, b.b32),
        length_m=params.length_m * lam,
        thrust_lag_s=params.thrust_lag_s * math.sqrt(lam) if thrust_lag_s is None else thrust_lag_s,
    )
