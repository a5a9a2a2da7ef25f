"""The simulated boat and sea: the paper's original equations (1)-(6), integrated with RK4.

Deliberately independent of the controller's model code (onboard.core.vessel): the plant integrates
M nu_r_dot + C(nu_r) nu_r + D nu_r = B tau at the BODY ORIGIN, with its own parameter set, which may
differ from what the controller believes (the mismatch scenarios). The current is irrotational and
enters only the kinematics (docs/method.md §2.1 [choice, as in the paper]). Optional: first-order
thrust lag (docs/method.md §5.6), and the bench's nonlinear hull terms, quadratic surge drag and
cross-flow drag in sway and yaw (docs/method.md §2.6; the thrust curve is in :mod:`hil.hull`).

Plain floats: the simulator steps this at 100 Hz for hundreds of simulated seconds per test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from onboard.core.schema import num


@dataclass(frozen=True)
class PlantParams:
    """Rigid-body plus added-mass inertia, linear damping and input matrix (docs/method.md
    §2.1-2.2)."""

    m11: float = num(gt=0.0, unit="kg")
    m22: float = num(gt=0.0, unit="kg")
    m23: float = num(unit="kg m")
    m33: float = num(gt=0.0, unit="kg m^2")
    d11: float = num(gt=0.0, unit="kg/s")
    d22: float = num(gt=0.0, unit="kg/s")
    d23: float = num(unit="kg m/s")
    d32: float = num(unit="kg m/s")
    d33: float = num(gt=0.0, unit="kg m^2/s")
    b11: float = num(default=1.0)
    b22: float = num(default=0.0)
    b32: float = num(default=1.0)
    thrust_lag_s: float = num(default=0.0, min=0.0, unit="s")
    # Quadratic damping (docs/method.md §2.6): X_|u|u u|u|, Y_|v|v v|v|, N_|r|r r|r| opposing
    # the motion, as positive magnitudes like the linear d's. Zero: the linear model of §2.1.
    x_uu: float = num(default=0.0, min=0.0, unit="kg/m")
    y_vv: float = num(default=0.0, min=0.0, unit="kg/m")
    n_rr: float = num(default=0.0, min=0.0, unit="kg m^2")

    def __post_init__(self) -> None:
        if self.m22 * self.m33 - self.m23**2 <= 0.0:
            raise ValueError("m33: plant mass matrix is not positive definite")

    def scaled(self, factors: dict[str, float]) -> PlantParams:
        """A copy with some parameters multiplied (e.g. {'m22': 1.1} for +10 %)."""
        unknown = set(factors) - set(self.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown plant parameter(s) {sorted(unknown)}")
        return replace(self, **{k: getattr(self, k) * v for k, v in factors.items()})


@dataclass(frozen=True)
class CurrentConfig:
    """Irrotational current V_c = U_c [cos psi_c(t), sin psi_c(t)].

    psi_c(t) = direction + sum(a sin(omega t + phase)) over `direction_terms` [(a rad, omega rad/s,
    phase rad)], which expresses the paper's scenario (c) psi_c = 1 + 0.2 sin(0.12 t) +
    cos(0.3 t + pi/4) (docs/method.md §9).
    """

    speed_mps: float = num(default=0.0, min=0.0, max=5.0, unit="m/s")
    direction_deg: float = num(default=0.0, unit="deg")  # direction the water flows towards
    direction_terms: tuple[tuple[float, float, float], ...] = ()

    def velocity(self, t_s: float) -> tuple[float, float]:
        psi_c = math.radians(self.direction_deg)
        for a, omega, phase in self.direction_terms:
            psi_c += a * math.sin(omega * t_s + phase)
        return self.speed_mps * math.cos(psi_c), self.speed_mps * math.sin(psi_c)


@dataclass(frozen=True)
class WindConfig:
    """A steady wind and the boat's windage (issue #5's field experiment).

    Loads at the body origin from the apparent wind (wind minus the hull's ground velocity) in
    body axes: quadratic drag X = 1/2 rho C_d A_front u_a |u_a|, Y = 1/2 rho C_d A_lat v_a |v_a|,
    and a yaw moment N = Y x_ce from the lateral centre of effort x_ce ahead of the body origin.
    """

    speed_mps: float = num(default=0.0, min=0.0, max=60.0, unit="m/s")
    from_deg: float = num(default=0.0, unit="deg")  # where it blows from: 135 = south-easterly
    frontal_area_m2: float = num(default=0.0, min=0.0, unit="m^2")
    lateral_area_m2: float = num(default=0.0, min=0.0, unit="m^2")
    drag_coefficient: float = num(default=1.0, min=0.0, max=3.0)
    centre_of_effort_x_m: float = num(default=0.0, unit="m")
    air_density_kg_m3: float = num(default=1.225, gt=0.0, unit="kg/m^3")

    def velocity(self) -> tuple[float, float]:
        """The air's velocity over ground (north, east) [m/s]."""
        to = math.radians(self.from_deg) + math.pi
        return self.speed_mps * math.cos(to), self.speed_mps * math.sin(to)

    def loads(self, psi: float, vg_x: float, vg_y: float) -> tuple[float, float, float]:
        """(X, Y, N) on the hull for heading psi and ground velocity (vg_x, vg_y)."""
        if self.speed_mps == 0.0 and self.frontal_area_m2 == 0.0 and self.lateral_area_m2 == 0.0:
            return 0.0, 0.0, 0.0
        wx, wy = self.velocity()
        ax, ay = wx - vg_x, wy - vg_y
        c, s = math.cos(psi), math.sin(psi)
        u_a, v_a = ax * c + ay * s, -ax * s + ay * c
        q = 0.5 * self.air_density_kg_m3 * self.drag_coefficient
        X = q * self.frontal_area_m2 * u_a * abs(u_a)
        Y = q * self.lateral_area_m2 * v_a * abs(v_a)
        return X, Y, Y * self.centre_of_effort_x_m


@dataclass(slots=True)
class PlantState:
    """Body-origin state: position, heading, velocities relative to the water (eta, nu_r)."""

    x_m: float
    y_m: float
    psi_rad: float
    u_mps: float
    v_mps: float
    r_rad_s: float
    # Actual thrust after the actuator lag.
    T_u_n: float = 0.0
    T_r_nm: float = 0.0


@dataclass
class Plant:
    """Integrates eq. (1)-(6) with fixed-step RK4 (docs/method.md §2.1)."""

    params: PlantParams
    current: CurrentConfig = field(default_factory=CurrentConfig)
    wind: WindConfig = field(default_factory=WindConfig)

    def __post_init__(self) -> None:
        p = self.params
        self._det = p.m22 * p.m33 - p.m23**2
        self._quadratic = p.x_uu != 0.0 or p.y_vv != 0.0 or p.n_rr != 0.0

    def derivatives(
        self, t_s: float, s: tuple[float, ...], T_u: float, T_r: float
    ) -> tuple[float, ...]:
        """d/dt of (x, y, psi, u, v, r) for given actual thrust (docs/method.md §2.1, written
        out)."""
        p = self.params
        _, _, psi, u, v, r = s
        Vx, Vy = self.current.velocity(t_s)
        c, sn = math.cos(psi), math.sin(psi)
        # Kinematics, eq. (1): eta_dot = J(psi) nu_r + V_c.
        x_dot = u * c - v * sn + Vx
        y_dot = u * sn + v * c + Vy
        # Wind loads from the apparent wind (zero without wind or windage).
        Xw, Yw, Nw = self.wind.loads(psi, x_dot, y_dot)
        # Kinetics: M nu_r_dot = B tau + tau_wind - C(nu_r) nu_r - D nu_r - D_n(nu_r) nu_r.
        f1 = p.b11 * T_u + Xw + (p.m22 * v + p.m23 * r) * r - p.d11 * u
        f2 = p.b22 * T_r + Yw - p.m11 * u * r - p.d22 * v - p.d23 * r
        f3 = p.b32 * T_r + Nw - (p.m22 * v + p.m23 * r) * u + p.m11 * u * v - p.d32 * v - p.d33 * r
        if self._quadratic:
            f1 -= p.x_uu * u * abs(u)
            f2 -= p.y_vv * v * abs(v)
            f3 -= p.n_rr * r * abs(r)
        u_dot = f1 / p.m11
        v_dot = (p.m33 * f2 - p.m23 * f3) / self._det
        r_dot = (p.m22 * f3 - p.m23 * f2) / self._det
        return x_dot, y_dot, r, u_dot, v_dot, r_dot

    def step(
        self, state: PlantState, t_s: float, dt_s: float, T_u_cmd: float, T_r_cmd: float
    ) -> None:
        """Advance `state` in place by dt with the thrust command held (zero-order hold)."""
        lag = self.params.thrust_lag_s
        if lag > 0.0:
            # Exact discretisation of the first-order lag over the step, held during RK4 stages.
            a = 1.0 - math.exp(-dt_s / lag)
            T_u0, T_r0 = state.T_u_n, state.T_r_nm
            state.T_u_n += a * (T_u_cmd - state.T_u_n)
            state.T_r_nm += a * (T_r_cmd - state.T_r_nm)
            T_u, T_r = 0.5 * (T_u0 + state.T_u_n), 0.5 * (T_r0 + state.T_r_nm)
        else:
            state.T_u_n, state.T_r_nm = T_u_cmd, T_r_cmd
            T_u, T_r = T_u_cmd, T_r_cmd
        s0 = (state.x_m, state.y_m, state.psi_rad, state.u_mps, state.v_mps, state.r_rad_s)
        h = dt_s
        k1 = self.derivatives(t_s, s0, T_u, T_r)
        s1 = tuple(a + 0.5 * h * b for a, b in zip(s0, k1, strict=True))
        k2 = self.derivatives(t_s + 0.5 * h, s1, T_u, T_r)
        s2 = tuple(a + 0.5 * h * b for a, b in zip(s0, k2, strict=True))
        k3 = self.derivatives(t_s + 0.5 * h, s2, T_u, T_r)
        s3 = tuple(a + h * b for a, b in zip(s0, k3, strict=True))
        k4 = self.derivatives(t_s + h, s3, T_u, T_r)
        out = tuple(
            a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(s0, k1, k2, k3, k4, strict=True)
        )
        state.x_m, state.y_m, state.psi_rad, state.u_mps, state.v_mps, state.r_rad_s = out
