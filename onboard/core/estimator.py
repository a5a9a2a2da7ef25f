"""State estimator: GNSS, heading and gyro -> the pivot-point NavState the laws need (METHOD 7.1).

The control laws need RELATIVE velocities (u_r, v_b), the pivot point's position and ground
velocity, heading, yaw rate and the current (METHOD 7 step 1, 7.1). GNSS measures none of the
relative velocities, so the current has to be estimated with a model of the hull. Two filters:

Heading: a 2-state Kalman filter on [psi, b_gyro] (METHOD 7.1)
    predict  psi+ = psi + (omega_gyro - b) dt,  b+ = b + w_b     (gyro drives the prediction)
    correct  z = yaw (compass / flight-controller yaw), innovation wrap(z - psi) (angles wrap!)
    yaw rate out: r = omega_gyro - b. The gyro is integrated as a zero-order hold of its latest
    sample; a sample fed after predict() already ran past its time stamp corrects psi by
    (omega_new - omega_used) (t_filter - t_sample), so heading and rate come out the same
    whether a tick feeds its gyro samples before or after predict() (without it, feeding them
    after would delay the gyro by a tick: 3 deg of heading error at 1 rad/s). Each sample adds
    sigma_gyro^2 dt_hold^2 to the heading variance (its noise held over its sample period).

Translation: an EKF at the pivot point on x = [x_b, y_b, u_r, v_b, V_cx, V_cy, g_x, g_y]
    x_b_dot = u cos psi - v_b sin psi + V_cx          (METHOD 2.4; psi, r are inputs from the
    y_b_dot = u sin psi + v_b cos psi + V_cy           heading filter, at mid-step)
    u_dot   = F_u(u, v_b, r) + (b11/m11) T_u,act       (T_u,act: the first-order thrust-lag
    v_b_dot = X(u) r + Y(u) v_b                         model of the surge command, METHOD 5.6)
    V_c_dot = w_c                                      (random walk)
    g_dot   = -g / tau_g + w_g                         (first-order Gauss-Markov GNSS error)
  predicted at the loop rate (Euler; the hull's time constants, 4.8 s sway and 12.9 s surge for
  Table 1, are far slower than a 20-50 Hz step) and corrected by
    GNSS position: p_ant = p_b + R(psi) [a_x - eps, a_y] + g      (pivot -> antenna lever arm)
    GNSS velocity: v_ant = R(psi) [u, v_b] + V_c + r R'(psi) [a_x - eps, a_y]
  Both are linear in the state for given psi; the nonlinearity is in the prediction only. The
  velocity (Doppler) error is taken as white and independent of the position's slow error. The
  heading filter's variance enters as a "consider" term: the velocity measurement's noise gets
  J P_psi J^T with J = d(R(psi) [u, v_b]) / dpsi, and the position process noise the same
  times dt^2, instead of a 9th state that would couple the two filters.
  Ground velocity for guidance = R(psi) [u, v_b] + V_c (METHOD 7.1).

Measurement latency: a sample carries the time it was taken; one up to `max_sample_age_s` old is
compared with the state moved back by its age (position minus ground velocity times age, heading
minus rate times age), which removes the ~v * latency bias at first order for no cost (0.2 s of
GNSS latency at 3 m/s: 0.73 m position RMS uncompensated, 0.17 m compensated, in simulation).

Why the Gauss-Markov states: the slow part of the GNSS error (multipath, atmosphere; correlation
time ~60 s) is not white. A filter that assumes white noise averages it as if it were and then
believes its position far better than it is (METHOD 7.1: 0.07 m believed against 0.18 m actual),
which makes the gating and the settling logic erratic. With g modelled, P stays consistent.

What is observable (METHOD 7.1):
- Position, heading and the ground velocity are, directly.
- The split of ground velocity into water velocity R(psi) [u, v_b] and current V_c is NOT, from
  GNSS alone on a straight line: both enter the measurement the same way. In turns it becomes
  observable, because R(psi) rotates the water velocity and not the current. On a straight line
  the thrust model carries it: u_dot = F_u + T_u/m11 fixes the steady surge speed at b11 T_u/d11,
  and the zero dynamics pull v_b to 0. So the current estimate along the heading is only as good
  as the surge model: a 10 % error in d11 becomes about 0.27 m/s of speed error at 3 m/s. A
  water-speed sensor (log, DVL) would remove that; it is not modelled here.
- The GNSS slow error g and the position separate only through the dynamics (g decays, the
  position does not); the estimate of g is weak, its purpose is consistency, not correction:
  the slow error still goes 1:1 into the position estimate.
- The gyro bias is observable from the heading sensor whenever it is present.

Tuning (defaults match the default simulated sensors, hil.sensors): GNSS position white 0.3 m
per axis, Gauss-Markov 0.2 m with 60 s, velocity 0.05 m/s, heading 0.5 deg, gyro 0.005 rad/s
per sample. Process noise: surge and sway model error 0.02 m/s/sqrt(s) each (unmodelled
forces, waves), current random walk 0.003 m/s/sqrt(s) (slowly varying currents: about 0.02 m/s
per minute), position 0.01 m/sqrt(s), gyro bias random walk 2e-5 rad/s/sqrt(s). Raise the
current noise for fast-varying currents (METHOD 9 scenario (c) rotates its current in ~21 s),
and the surge noise for a poorly identified hull (it then trusts GNSS velocity and the turns more,
the thrust model less).

Input hygiene (the same rule as for peer messages, DESIGN 4): NaN, infinite or physically
impossible inputs (speed above `max_speed_mps`, yaw rate above `max_yaw_rate_rad_s`, positions
beyond `max_position_m`), samples out of time order, too old or from the future, and
innovations beyond `gate_sigma` (Mahalanobis distance) are rejected and counted, never applied.
The position and velocity halves of a fix are gated separately. A run of `gate_reset_count`
consecutive gated GNSS positions (or headings) re-initialises that filter from the measurement,
so that a diverged filter cannot lock out its sensors forever. A non-finite or impossible state
(a speed above `max_speed_mps`) resets the estimator: nav() is None until a heading and a fix
re-initialise it, and healthy() says why.

Use, once per control tick at time t (no I/O and no clock here: time is an argument, DESIGN 2):
    est.predict(t, T_u, T_r)        # the command sent at the previous tick, held since
    est.update_gyro(...) / update_heading(...) / update_gnss(...)   # every sample received
    nav = est.nav(); ok, why = est.healthy(t)
T_r is accepted for symmetry and its lag is modelled (`thrust_model`), but the translation model
does not need it: at the pivot point sway has no T_r in it (METHOD 2.3), and the gyro gives r.

Measured in simulation (tests/test_estimator.py: paper-model hull, default sensor noise, 0.2 m/s
current, PD heading hold at 3 m/s with heading changes, after 100 s, three seeds): current error
<= 0.011 m/s, heading <= 0.27 deg, gyro bias <= 0.0002 rad/s, surge <= 0.042 m/s, pivot
position RMS 0.20-0.26 m (believed 0.25 m). Cost on the development machine: about 15 us per
predict, 55 us per tick with a gyro, a heading and a GNSS update (numpy on 8x8 arrays).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from onboard.core.estimate import NavState
from onboard.core.schema import integer, num
from onboard.core.vessel import VesselModel

__all__ = [
    "EstimatorConfig",
    "EstimatorCounters",
    "GnssFix",
    "GyroSample",
    "HeadingSample",
    "NavUncertainty",
    "StateEstimator",
]

_TWO_PI = 2.0 * math.pi
# Indices into the translation state.
_XB, _YB, _U, _VB, _CX, _CY, _GX, _GY = range(8)
_N = 8


def _wrap(a_rad: float) -> float:
    """Map an angle to [-pi, pi)."""
    return (a_rad + math.pi) % _TWO_PI - math.pi


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


# --------------------------------------------------------------------------- inputs


@dataclass(frozen=True, slots=True)
class GnssFix:
    """A GNSS fix: ANTENNA position (local NED) and ground velocity, taken at t_s."""

    t_s: float
    north_m: float
    east_m: float
    vn_mps: float
    ve_mps: float
    fix_ok: bool
    eph_m: float | None  # horizontal accuracy the receiver reports, if it does
    sats: int


@dataclass(frozen=True, slots=True)
class HeadingSample:
    """Compass or flight-controller yaw (clockwise from north), taken at t_s."""

    t_s: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class GyroSample:
    """Body yaw rate from the gyro (bias included), taken at t_s."""

    t_s: float
    yaw_rate_rad_s: float


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class EstimatorConfig:
    """Sensor geometry, noise model, gates and health limits (METHOD 7.1)."""

    # Geometry: GNSS antenna in body axes, relative to the BODY ORIGIN (not the pivot point).
    antenna_x_m: float = num(default=0.0, min=-50.0, max=50.0, unit="m")
    antenna_y_m: float = num(default=0.0, min=-50.0, max=50.0, unit="m")
    # Measurement noise (1 sigma).
    gnss_pos_sigma_m: float = num(default=0.3, gt=0.0, unit="m", doc="white, per axis")
    gnss_gm_sigma_m: float = num(default=0.2, min=0.0, unit="m", doc="slow error, stationary")
    gnss_gm_tau_s: float = num(default=60.0, gt=0.0, unit="s", doc="slow error correlation")
    gnss_vel_sigma_mps: float = num(default=0.05, gt=0.0, unit="m/s", doc="per axis")
    use_eph: bool = False  # per-axis sigma = max(gnss_pos_sigma_m, eph_m / sqrt 2)
    heading_sigma_deg: float = num(default=0.5, gt=0.0, max=90.0, unit="deg")
    gyro_sigma_rad_s: float = num(default=0.005, gt=0.0, unit="rad/s", doc="per sample")
    # Process noise (white-noise densities).
    gyro_bias_rw: float = num(default=2e-5, min=0.0, unit="rad/s/sqrt(s)")
    surge_process: float = num(default=0.02, gt=0.0, unit="m/s/sqrt(s)")
    sway_process: float = num(default=0.02, gt=0.0, unit="m/s/sqrt(s)")
    current_process: float = num(default=0.003, min=0.0, unit="m/s/sqrt(s)")
    position_process: float = num(default=0.01, min=0.0, unit="m/sqrt(s)")
    no_gyro_rate_process: float = num(default=0.5, gt=0.0, unit="rad/s/sqrt(s)")
    # Thrust lag of the surge command (METHOD 5.6); None: the vessel file's thrust_lag_s.
    thrust_lag_s: float | None = num(default=None, min=0.0, max=5.0, unit="s")
    # Initial uncertainty.
    init_current_sigma_mps: float = num(default=0.5, gt=0.0, unit="m/s")
    init_gyro_bias_sigma_rad_s: float = num(default=0.01, gt=0.0, unit="rad/s")
    # Input hygiene.
    gate_sigma: float = num(default=5.0, gt=1.0, unit="sigma", doc="Mahalanobis gate")
    gate_reset_count: int = integer(default=10, min=1, doc="consecutive gated -> re-initialise")
    max_speed_mps: float = num(default=30.0, gt=0.0, unit="m/s")
    max_yaw_rate_rad_s: float = num(default=10.0, gt=0.0, unit="rad/s")
    max_position_m: float = num(default=1e6, gt=0.0, unit="m", doc="from the datum")
    max_sample_age_s: float = num(default=1.0, gt=0.0, unit="s", doc="older samples rejected")
    future_tolerance_s: float = num(default=0.1, min=0.0, unit="s", doc="about one tick")
    min_sats: int = integer(default=5, min=0)
    max_eph_m: float = num(default=5.0, gt=0.0, unit="m")
    # Health limits.
    # Ages tolerate a lossy link (1 % byte errors lose ~40 % of GPS_RAW_INT frames): the filter
    # predicts through gaps this long with errors well inside the position limit below.
    max_fix_age_s: float = num(default=3.0, gt=0.0, unit="s")
    max_heading_age_s: float = num(default=1.0, gt=0.0, unit="s")
    max_gyro_age_s: float = num(default=1.0, gt=0.0, unit="s")
    # A gyro sample older than this (lost ATTITUDE frames) is no longer held: the yaw rate is
    # propagated with the model, r_dot = F_r(u, v_b, r) + g_r T_r (METHOD 2.4), for at most
    # `gyro_gap_model_max_s`, then held. On this directionally unstable hull a held rate let a
    # 0.2 s telemetry gap at 3 m/s grow into a spin (hil-straight fault-corrupt-bytes: 3 of 6
    # runs without it). The cap: at 10 kn the yaw is open-loop unstable (+7.5 1/s) and a long
    # propagation runs away. 0 = always hold.
    gyro_gap_model_s: float = num(default=0.08, min=0.0, max=1.0, unit="s")
    gyro_gap_model_max_s: float = num(default=0.2, min=0.0, max=1.0, unit="s")
    max_position_sigma_m: float = num(default=3.0, gt=0.0, unit="m")
    max_heading_sigma_deg: float = num(default=5.0, gt=0.0, unit="deg")
    # Prediction step: longer intervals are split; a gap above max_gap_s resets.
    max_step_s: float = num(default=0.1, gt=0.0, max=1.0, unit="s")
    max_gap_s: float = num(default=5.0, gt=0.0, unit="s")


@dataclass(frozen=True, slots=True)
class EstimatorCounters:
    """Rejected inputs by cause, and resets. Never reset by the estimator itself."""

    gnss_invalid: int = 0  # NaN, inf, impossible speed or position, bad eph / sats
    gnss_no_fix: int = 0  # receiver reports no fix
    gnss_degraded: int = 0  # too few satellites or eph too large
    gnss_late: int = 0  # out of order, too old, or from the future
    gnss_gate_position: int = 0
    gnss_gate_velocity: int = 0
    heading_invalid: int = 0
    heading_late: int = 0
    heading_gate: int = 0
    gyro_invalid: int = 0
    gyro_late: int = 0
    command_invalid: int = 0  # non-finite thrust command (the last valid one is used)
    time_invalid: int = 0  # non-finite or backwards predict time
    resets: int = 0  # full resets and gate-run re-initialisations

    @property
    def rejected(self) -> int:
        n: int = sum(getattr(self, f.name) for f in dataclasses.fields(self))
        return n - self.resets


_COUNTER_NAMES = tuple(f.name for f in dataclasses.fields(EstimatorCounters))


@dataclass(frozen=True, slots=True)
class NavUncertainty:
    """1-sigma uncertainties the filters believe."""

    position_m: float  # sqrt(P_xx + P_yy) of the pivot point
    psi_rad: float
    u_mps: float
    v_b_mps: float
    current_mps: float  # sqrt(P_VxVx + P_VyVy)
    gyro_bias_rad_s: float


# --------------------------------------------------------------------------- the estimator


class StateEstimator:
    """Heading KF + pivot-point translation EKF (METHOD 7.1). Feed it, then read nav().

    Per control tick: predict(t, command held since the last tick) first, then every sample
    that arrived (update_gyro / update_heading / update_gnss, any order), then nav().
    """

    def __init__(self, vessel: VesselModel, cfg: EstimatorConfig | None = None) -> None:
        self.vessel = vessel
        self.cfg = cfg = cfg if cfg is not None else EstimatorConfig()
        p = vessel.params
        self._tau_lag_s = p.thrust_lag_s if cfg.thrust_lag_s is None else cfg.thrust_lag_s
        self._b11_m11 = vessel.b11 / vessel.m11
        self._m22_m11 = vessel.m22 / vessel.m11
        self._d11_m11 = vessel.d11 / vessel.m11
        # X(u) and Y(u) are affine in u (METHOD 2.4): keep intercept and slope for the Jacobian.
        self._X0, self._dX = vessel.X(0.0), vessel.X(1.0) - vessel.X(0.0)
        self._Y0, self._dY = vessel.Y(0.0), vessel.Y(1.0) - vessel.Y(0.0)
        # Antenna relative to the pivot point, body axes: a - [eps, 0] (METHOD 2.3).
        self._lx = cfg.antenna_x_m - vessel.eps_m
        self._ly = cfg.antenna_y_m
        self._var_pos = cfg.gnss_pos_sigma_m**2
        self._var_vel = cfg.gnss_vel_sigma_mps**2
        self._var_gm = cfg.gnss_gm_sigma_m**2
        self._var_head = math.radians(cfg.heading_sigma_deg) ** 2
        self._var_gyro = cfg.gyro_sigma_rad_s**2
        self._gate2 = cfg.gate_sigma**2
        self._F = np.eye(_N)
        self._H = np.zeros((2, _N))
        self._I = np.eye(_N)
        self._n = dict.fromkeys(_COUNTER_NAMES, 0)
        # Thrust-lag model state and the last valid command.
        self._T_u_act = self._T_r_act = 0.0
        self._T_u_cmd = self._T_r_cmd = 0.0
        self._t: float | None = None
        self._predicted = False  # has predict() ever advanced the clock?
        self._clear("")

    def _clear(self, reason: str) -> None:
        """Forget the estimate (not the clock, thrust model or counters)."""
        self._reset_reason = reason
        # Heading filter.
        self._heading_ready = False
        self._psi = self._bias = 0.0
        self._p00 = self._p01 = self._p11 = 0.0
        self._heading_gate_run = 0
        # Translation filter.
        self._nav_ready = False
        self._x = np.zeros(_N)
        self._P = np.eye(_N)
        self._pos_gate_run = 0
        # Sensor bookkeeping.
        self._omega: float | None = None  # latest raw gyro rate
        self._omega_used = 0.0  # raw rate the last prediction integrated (the bias: none)
        self._t_gyro: float | None = None
        self._t_heading: float | None = None
        self._t_fix_used: float | None = None  # last fix applied (or used to initialise)
        self._t_fix_seen: float | None = None  # last fix with valid data, applied or not
        self._fix_status = "no fix received"

    # ----------------------------------------------------------------------- read-out

    @property
    def time_s(self) -> float | None:
        return self._t

    @property
    def thrust_model(self) -> tuple[float, float]:
        """Modelled actual (surge force N, yaw moment N m) after the thrust lag (METHOD 5.6)."""
        return self._T_u_act, self._T_r_act

    @property
    def gyro_bias_rad_s(self) -> float:
        return self._bias

    @property
    def gnss_slow_error_m(self) -> tuple[float, float]:
        """Estimated Gauss-Markov part of the GNSS error (g_x, g_y)."""
        return float(self._x[_GX]), float(self._x[_GY])

    def counters(self) -> EstimatorCounters:
        return EstimatorCounters(**self._n)

    def _yaw_rate(self) -> float:
        return 0.0 if self._omega is None else self._omega - self._bias

    def nav(self) -> NavState | None:
        """The pivot-point state at the last predict time; None until initialised."""
        if not (self._heading_ready and self._nav_ready):
            return None
        x = self._x.tolist()
        psi = self._psi
        c, s = math.cos(psi), math.sin(psi)
        u, vb, cx, cy = x[_U], x[_VB], x[_CX], x[_CY]
        # METHOD 7.1: ground velocity = R(psi) [u_r, v_b] + V_c_hat.
        return NavState(
            x[_XB], x[_YB], psi, u, vb, self._yaw_rate(),
            u * c - vb * s + cx, u * s + vb * c + cy, cx, cy,
        )  # fmt: skip

    def uncertainty(self) -> NavUncertainty | None:
        if not (self._heading_ready and self._nav_ready):
            return None
        d = self._P.diagonal().tolist()
        return NavUncertainty(
            math.sqrt(d[_XB] + d[_YB]), math.sqrt(self._p00), math.sqrt(d[_U]),
            math.sqrt(d[_VB]), math.sqrt(d[_CX] + d[_CY]), math.sqrt(self._p11),
        )  # fmt: skip

    def healthy(self, t_s: float) -> tuple[bool, str]:
        """(ok, one-line reason): may the control laws act on nav() at time t_s?"""
        cfg = self.cfg
        if not self._heading_ready or not self._nav_ready:
            what = (
                "no heading" if not self._heading_ready else f"no usable fix ({self._fix_status})"
            )
            pre = f"reset ({self._reset_reason}); " if self._reset_reason else ""
            return False, f"{pre}not initialised: {what}"
        if self._fix_status != "ok":
            return False, self._fix_status
        if self._t_fix_used is None or t_s - self._t_fix_used > cfg.max_fix_age_s:
            age = math.inf if self._t_fix_used is None else t_s - self._t_fix_used
            return False, f"stale fix: last used {age:.2f} s ago > {cfg.max_fix_age_s} s"
        for what, t_last, max_age in (
            ("heading", self._t_heading, cfg.max_heading_age_s),
            ("gyro", self._t_gyro, cfg.max_gyro_age_s),
        ):
            if t_last is None or t_s - t_last > max_age:
                age = math.inf if t_last is None else t_s - t_last
                return False, f"stale {what}: last {age:.2f} s ago > {max_age} s"
        sig_pos = math.sqrt(float(self._P[_XB, _XB] + self._P[_YB, _YB]))
        if sig_pos > cfg.max_position_sigma_m:
            return False, f"position covariance too large: {sig_pos:.2f} m"
        if math.degrees(math.sqrt(self._p00)) > cfg.max_heading_sigma_deg:
            return (
                False,
                f"heading covariance too large: {math.degrees(math.sqrt(self._p00)):.1f} deg",
            )
        return True, "ok"

    # ----------------------------------------------------------------------- prediction

    def predict(self, t_s: float, surge_force_cmd_n: float, yaw_moment_cmd_nm: float) -> None:
        """Advance both filters to t_s; the command is the one held over (t_last, t_s]."""
        if not math.isfinite(t_s):
            self._n["time_invalid"] += 1
            return
        if _finite(surge_force_cmd_n, yaw_moment_cmd_nm):
            self._T_u_cmd, self._T_r_cmd = surge_force_cmd_n, yaw_moment_cmd_nm
        else:
            self._n["command_invalid"] += 1  # keep the last valid command
        if not self._predicted:
            self._predicted = True
            if self._t is None or t_s >= self._t:
                self._t = t_s
                self._T_u_act, self._T_r_act = self._T_u_cmd, self._T_r_cmd
                return
        assert self._t is not None
        dt = t_s - self._t
        if dt < 0.0:
            self._n["time_invalid"] += 1
            return
        if dt == 0.0:
            return
        if dt > self.cfg.max_gap_s:
            self._reset(f"prediction gap of {dt:.1f} s")
            self._t = t_s
            self._T_u_act, self._T_r_act = self._T_u_cmd, self._T_r_cmd
            return
        steps = max(1, math.ceil(dt / self.cfg.max_step_s - 1e-9))
        h = dt / steps
        gyro_fresh = self._t_gyro is not None and t_s - self._t_gyro <= self.cfg.max_gyro_age_s
        omega = self._omega if gyro_fresh else None
        gap_s = self.cfg.gyro_gap_model_s
        t_step = self._t
        for _ in range(steps):
            r = 0.0 if omega is None else omega - self._bias
            T_r0 = self._T_r_act
            T_u = self._step_thrust(h)
            if self._nav_ready:
                u, vb = float(self._x[_U]), float(self._x[_VB])
                self._predict_translation(h, r, T_u)
                if (
                    omega is not None
                    and gap_s > 0.0
                    and self._t_gyro is not None
                    and gap_s <= t_step - self._t_gyro < gap_s + self.cfg.gyro_gap_model_max_s
                ):
                    T_r = 0.5 * (T_r0 + self._T_r_act)
                    omega += h * (self.vessel.F_r(u, vb, r) + self.vessel.g_r * T_r)
                    self._omega = omega
            if self._heading_ready:
                self._predict_heading(h, omega)
            t_step += h
        self._omega_used = self._bias if omega is None else omega
        self._t = t_s
        self._check_state("prediction")

    def _step_thrust(self, h: float) -> float:
        """First-order thrust lag (METHOD 5.6), exact over the step; returns the mean T_u."""
        tau = self._tau_lag_s
        if tau <= 0.0:
            self._T_u_act, self._T_r_act = self._T_u_cmd, self._T_r_cmd
            return self._T_u_cmd
        a = math.exp(-h / tau)
        T_u0 = self._T_u_act
        self._T_u_act = self._T_u_cmd + (T_u0 - self._T_u_cmd) * a
        self._T_r_act = self._T_r_cmd + (self._T_r_act - self._T_r_cmd) * a
        return 0.5 * (T_u0 + self._T_u_act)  # as the plant holds it over its step

    def _predict_heading(self, h: float, omega: float | None) -> None:
        if omega is None:
            # No gyro: hold the heading and let the compass take over.
            q_psi = self.cfg.no_gyro_rate_process**2 * h
        else:
            self._psi = _wrap(self._psi + (omega - self._bias) * h)
            q_psi = 0.0  # the gyro's own noise is added per sample (update_gyro)
        p00, p01, p11 = self._p00, self._p01, self._p11
        # P+ = F P F^T + Q with F = [[1, -h], [0, 1]].
        self._p00 = p00 - 2.0 * h * p01 + h * h * p11 + q_psi
        self._p01 = p01 - h * p11
        self._p11 = p11 + self.cfg.gyro_bias_rw**2 * h

    def _predict_translation(self, h: float, r: float, T_u: float) -> None:
        cfg = self.cfg
        x = self._x
        xs = x.tolist()
        u, vb = xs[_U], xs[_VB]
        psi_mid = self._psi + 0.5 * r * h  # heading at mid-step (it is predicted after this)
        c, s = math.cos(psi_mid), math.sin(psi_mid)
        Y = self._Y0 + self._dY * u
        # METHOD 2.4 transformed dynamics at the pivot point.
        u_dot = self.vessel.F_u(u, vb, r) + self._b11_m11 * T_u
        vb_dot = (self._X0 + self._dX * u) * r + Y * vb
        a_g = math.exp(-h / cfg.gnss_gm_tau_s)
        x[_XB] += h * (u * c - vb * s + xs[_CX])
        x[_YB] += h * (u * s + vb * c + xs[_CY])
        x[_U] += h * u_dot
        x[_VB] += h * vb_dot
        x[_GX] *= a_g
        x[_GY] *= a_g
        # Jacobian F = I + h A (entries not written here are constant: identity or zero).
        F = self._F
        F[_XB, _U], F[_XB, _VB], F[_XB, _CX] = h * c, -h * s, h
        F[_YB, _U], F[_YB, _VB], F[_YB, _CY] = h * s, h * c, h
        F[_U, _U] = 1.0 - h * self._d11_m11  # dF_u/du = -d11/m11
        F[_U, _VB] = h * self._m22_m11 * r  # dF_u/dv_b = m22 r / m11
        F[_VB, _U] = h * (self._dX * r + self._dY * vb)
        F[_VB, _VB] = 1.0 + h * Y
        F[_GX, _GX] = F[_GY, _GY] = a_g
        P = F @ self._P @ F.T
        # Process noise; the heading uncertainty enters the position as a consider term.
        jx, jy = -u * s - vb * c, u * c - vb * s
        k_psi = self._p00 * h * h
        q_pos = cfg.position_process**2 * h
        P[_XB, _XB] += q_pos + k_psi * jx * jx
        P[_YB, _YB] += q_pos + k_psi * jy * jy
        P[_XB, _YB] += k_psi * jx * jy
        P[_YB, _XB] += k_psi * jx * jy
        P[_U, _U] += cfg.surge_process**2 * h
        P[_VB, _VB] += cfg.sway_process**2 * h
        q_c = cfg.current_process**2 * h
        P[_CX, _CX] += q_c
        P[_CY, _CY] += q_c
        q_g = self._var_gm * (1.0 - a_g * a_g)  # exact for the Gauss-Markov state
        P[_GX, _GX] += q_g
        P[_GY, _GY] += q_g
        self._P = P

    # ----------------------------------------------------------------------- updates

    def _sample_age(self, t_sample: float, t_last: float | None) -> float | None:
        """Age of a sample relative to the filter time, or None if it must be rejected."""
        if t_last is not None and t_sample <= t_last:
            return None  # out of order or duplicate
        if not self._predicted:
            # Before the first prediction nothing moves: the newest sample sets the clock.
            if self._t is None or t_sample > self._t:
                self._t = t_sample
            return 0.0
        assert self._t is not None
        age = self._t - t_sample
        if age < -self.cfg.future_tolerance_s or age > self.cfg.max_sample_age_s:
            return None
        return max(age, 0.0)

    def update_gyro(self, sample: GyroSample) -> bool:
        """Take a gyro sample as the rate from its time on. Returns whether it was accepted."""
        cfg = self.cfg
        w = sample.yaw_rate_rad_s
        if not _finite(sample.t_s, w) or abs(w) > cfg.max_yaw_rate_rad_s:
            self._n["gyro_invalid"] += 1
            return False
        if self._sample_age(sample.t_s, self._t_gyro) is None:
            self._n["gyro_late"] += 1
            return False
        if self._heading_ready and self._predicted and self._t is not None:
            # Zero-order hold from the sample's time: undo what the prediction integrated with
            # the old rate between the sample's time and now (negative if the sample is newer).
            self._psi = _wrap(self._psi + (w - self._omega_used) * (self._t - sample.t_s))
            if self._t_gyro is not None:
                hold = min(sample.t_s - self._t_gyro, cfg.max_gyro_age_s)
                self._p00 += self._var_gyro * hold * hold
        self._omega_used = w
        self._omega = w
        self._t_gyro = sample.t_s
        return True

    def update_heading(self, sample: HeadingSample) -> bool:
        """Correct the heading filter with a compass / FC yaw. Returns whether it was applied."""
        z = sample.yaw_rad
        if not _finite(sample.t_s, z):
            self._n["heading_invalid"] += 1
            return False
        age = self._sample_age(sample.t_s, self._t_heading)
        if age is None:
            self._n["heading_late"] += 1
            return False
        self._t_heading = sample.t_s
        if not self._heading_ready:
            self._init_heading(z)
            return True
        # Innovation against the heading at the sample time; wrapped (METHOD 1: wrap).
        nu = _wrap(z - (self._psi - self._yaw_rate() * age))
        S = self._p00 + self._var_head
        if nu * nu > self._gate2 * S:
            self._n["heading_gate"] += 1
            self._heading_gate_run += 1
            if self._heading_gate_run >= self.cfg.gate_reset_count:
                self._n["resets"] += 1
                bias, p11 = self._bias, self._p11
                self._init_heading(z)
                self._bias, self._p11 = bias, p11
            return False
        self._heading_gate_run = 0
        k0, k1 = self._p00 / S, self._p01 / S
        self._psi = _wrap(self._psi + k0 * nu)
        self._bias += k1 * nu
        p00, p01 = self._p00, self._p01
        self._p00 = (1.0 - k0) * p00
        self._p01 = (1.0 - k0) * p01
        self._p11 -= k1 * p01
        return True

    def _init_heading(self, z: float) -> None:
        self._psi = _wrap(z)
        self._bias = 0.0
        self._p00 = self._var_head
        self._p01 = 0.0
        self._p11 = self.cfg.init_gyro_bias_sigma_rad_s**2
        self._heading_gate_run = 0
        self._heading_ready = True

    def update_gnss(self, fix: GnssFix) -> bool:
        """Correct the translation filter with a GNSS fix. Returns whether any of it was applied."""
        cfg = self.cfg
        if not math.isfinite(fix.t_s):
            self._n["gnss_invalid"] += 1
            return False
        if not fix.fix_ok:
            self._n["gnss_no_fix"] += 1
            self._fix_status = "no fix"
            return False
        eph = fix.eph_m
        if (
            not _finite(fix.north_m, fix.east_m, fix.vn_mps, fix.ve_mps)
            or math.hypot(fix.vn_mps, fix.ve_mps) > cfg.max_speed_mps
            or max(abs(fix.north_m), abs(fix.east_m)) > cfg.max_position_m
            or (eph is not None and not (math.isfinite(eph) and eph >= 0.0))
            or fix.sats < 0
        ):
            self._n["gnss_invalid"] += 1
            return False
        age = self._sample_age(fix.t_s, self._t_fix_seen)
        if age is None:
            self._n["gnss_late"] += 1
            return False
        self._t_fix_seen = fix.t_s
        if fix.sats < cfg.min_sats or (eph is not None and eph > cfg.max_eph_m):
            self._n["gnss_degraded"] += 1
            self._fix_status = f"degraded fix: {fix.sats} satellites, eph {eph} m"
            return False
        self._fix_status = "ok"
        if not self._heading_ready:
            return False  # the lever arm needs the heading: wait for it
        var_pos = self._var_pos
        if cfg.use_eph and eph is not None:
            var_pos = max(var_pos, 0.5 * eph * eph)
        if not self._nav_ready:
            self._init_translation(fix, 0.0, 0.0, cfg.init_current_sigma_mps**2, var_pos)
            self._t_fix_used = fix.t_s
            return True
        used = self._update_position(fix, age, var_pos)
        used = self._update_velocity(fix, age) or used
        if used:
            self._t_fix_used = fix.t_s
        self._check_state("GNSS update")
        return used

    def _init_translation(
        self, fix: GnssFix, cx: float, cy: float, var_c: float, var_pos: float
    ) -> None:
        """State and covariance from one fix, the heading and a current prior (cx, cy, var_c)."""
        psi, r = self._psi, self._yaw_rate()
        c, s = math.cos(psi), math.sin(psi)
        lx, ly = self._lx, self._ly
        # Pivot = antenna - R(psi) l; water velocity = R^T (v_ant - V_c - r R'(psi) l).
        xb, yb = fix.north_m - (lx * c - ly * s), fix.east_m - (lx * s + ly * c)
        wn = fix.vn_mps - cx - r * (-lx * s - ly * c)
        we = fix.ve_mps - cy - r * (lx * c - ly * s)
        u, vb = wn * c + we * s, -wn * s + we * c
        self._x = np.array([xb, yb, u, vb, cx, cy, 0.0, 0.0])
        P = np.zeros((_N, _N))
        # p_b = z - R l - g - w: error g + w, and -g for g's estimate (0).
        for i, j in ((_XB, _GX), (_YB, _GY)):
            P[i, i] = var_pos + self._var_gm
            P[j, j] = self._var_gm
            P[i, j] = P[j, i] = -self._var_gm
        # [u, v_b] = R^T (z_v - V_c ...): error R^T (w_v + dV_c), and -dV_c for the current.
        P[_U, _U] = P[_VB, _VB] = self._var_vel + var_c
        P[_CX, _CX] = P[_CY, _CY] = var_c
        # Cross block -var_c R^T (rows u, v_b; columns V_cx, V_cy).
        P[_U, _CX], P[_U, _CY] = -var_c * c, -var_c * s
        P[_VB, _CX], P[_VB, _CY] = var_c * s, -var_c * c
        P[_CX : _CY + 1, _U : _VB + 1] = P[_U : _VB + 1, _CX : _CY + 1].T
        self._P = P
        self._pos_gate_run = 0
        self._nav_ready = True
        self._reset_reason = ""

    def _update_position(self, fix: GnssFix, age: float, var_pos: float) -> bool:
        x = self._x.tolist()
        r = self._yaw_rate()
        psi = self._psi
        c, s = math.cos(psi), math.sin(psi)
        u, vb = x[_U], x[_VB]
        cm, sm = math.cos(psi - r * age), math.sin(psi - r * age)
        lx, ly = self._lx, self._ly
        # Pivot at the sample time = now - age * ground velocity; antenna = that + R l + g.
        vgx, vgy = u * c - vb * s + x[_CX], u * s + vb * c + x[_CY]
        hx = x[_XB] - age * vgx + lx * cm - ly * sm + x[_GX]
        hy = x[_YB] - age * vgy + lx * sm + ly * cm + x[_GY]
        H = self._H
        H.fill(0.0)
        H[0, _XB] = H[0, _GX] = H[1, _YB] = H[1, _GY] = 1.0
        if age > 0.0:
            H[0, _U], H[0, _VB], H[0, _CX] = -age * c, age * s, -age
            H[1, _U], H[1, _VB], H[1, _CY] = -age * s, -age * c, -age
        ok = self._kalman_update(fix.north_m - hx, fix.east_m - hy, var_pos, var_pos, 0.0)
        if not ok:
            self._n["gnss_gate_position"] += 1
            self._pos_gate_run += 1
            if self._pos_gate_run >= self.cfg.gate_reset_count:
                # The filter and GNSS disagree persistently: believe GNSS, keep the current.
                self._n["resets"] += 1
                cx, cy = float(self._x[_CX]), float(self._x[_CY])
                var_c = self.cfg.init_current_sigma_mps**2
                self._init_translation(fix, cx, cy, var_c, var_pos)
                return True
            return False
        self._pos_gate_run = 0
        return True

    def _update_velocity(self, fix: GnssFix, age: float) -> bool:
        x = self._x.tolist()
        r = self._yaw_rate()
        psi_m = self._psi - r * age
        c, s = math.cos(psi_m), math.sin(psi_m)
        u, vb = x[_U], x[_VB]
        lx, ly = self._lx, self._ly
        hx = u * c - vb * s + x[_CX] + r * (-lx * s - ly * c)
        hy = u * s + vb * c + x[_CY] + r * (lx * c - ly * s)
        H = self._H
        H.fill(0.0)
        H[0, _U], H[0, _VB], H[0, _CX] = c, -s, 1.0
        H[1, _U], H[1, _VB], H[1, _CY] = s, c, 1.0
        # Heading uncertainty as measurement noise: J P_psi J^T, J = d(R [u, v_b])/dpsi.
        jx, jy = -u * s - vb * c, u * c - vb * s
        p = self._p00
        rxx = self._var_vel + p * jx * jx
        ryy = self._var_vel + p * jy * jy
        ok = self._kalman_update(fix.vn_mps - hx, fix.ve_mps - hy, rxx, ryy, p * jx * jy)
        if not ok:
            self._n["gnss_gate_velocity"] += 1
        return ok

    def _kalman_update(self, nu0: float, nu1: float, r00: float, r11: float, r01: float) -> bool:
        """2-D measurement update with self._H, gated on the Mahalanobis distance."""
        P, H = self._P, self._H
        PHt = P @ H.T  # (8, 2)
        S = H @ PHt
        s00, s01, s11 = float(S[0, 0]) + r00, float(S[0, 1]) + r01, float(S[1, 1]) + r11
        det = s00 * s11 - s01 * s01
        if not det > 0.0:
            return False
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        d2 = nu0 * (i00 * nu0 + i01 * nu1) + nu1 * (i01 * nu0 + i11 * nu1)
        if d2 > self._gate2:
            return False
        Sinv = np.array([[i00, i01], [i01, i11]])
        K = PHt @ Sinv  # (8, 2)
        self._x += K @ np.array([nu0, nu1])
        # Joseph form: stays symmetric positive semi-definite with rounding.
        A = self._I - K @ H
        R = np.array([[r00, r01], [r01, r11]])
        P = A @ P @ A.T + K @ R @ K.T
        self._P = 0.5 * (P + P.T)
        return True

    # ----------------------------------------------------------------------- resets

    def _check_state(self, after: str) -> None:
        """Reset on a non-finite or physically impossible state: never hand it to the laws."""
        if not (
            _finite(self._psi, self._bias, self._p00, self._p01, self._p11)
            and bool(np.isfinite(self._x).all())
            and bool(np.isfinite(self._P).all())
        ):
            self._reset(f"non-finite state after {after}")
            return
        x = self._x.tolist()
        limit = self.cfg.max_speed_mps
        if self._nav_ready and max(abs(x[_U]), abs(x[_VB]), abs(x[_CX]), abs(x[_CY])) > limit:
            self._reset(f"implausible state after {after}: a speed above {limit} m/s")

    def _reset(self, reason: str) -> None:
        self._n["resets"] += 1
        self._clear(reason)

    def reset(self, reason: str = "requested") -> None:
        """Forget the estimate; it re-initialises from the next heading and fix."""
        self._reset(reason)
