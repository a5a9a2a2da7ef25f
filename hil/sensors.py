"""Sensor models for the simulator: GNSS, heading and gyro with noise, latency and dropouts.

What the boat's flight controller would report (docs/design.md §2, `hil/` sensor models;
docs/method.md §7.1 default sensor noise), generated from the plant's true BODY-ORIGIN state
(hil.plant.PlantState) and the
true current:

- GNSS (default 5 Hz): antenna position in local NED = body origin + R(psi) [antenna_x, antenna_y],
  plus white noise (0.3 m per axis) plus a first-order Gauss-Markov error (0.2 m stationary std
  per axis, 60 s correlation time: the slow atmospheric / multipath part that docs/method.md §7.1
  says becomes cross-track error 1:1). Velocity = ground velocity of the antenna,
  R(psi) [u, v] + V_c + r dR/dpsi [antenna_x, antenna_y], plus white noise (0.05 m/s per axis).
- Heading (default 10 Hz): psi plus white noise (0.5 deg), wrapped to [-pi, pi).
- Gyro (default 50 Hz): r plus a constant bias (0.002 rad/s) plus white noise (0.005 rad/s).

Each sensor samples on its own fixed grid (t = phase + k / rate), optionally drops samples
(probability per sample, and scheduled outage windows during which GNSS is silent or reports
"no fix"), and delivers each sample `latency_s` after it was taken. A sample carries the time it
was TAKEN (t_s), as a receiver's own time stamp would; it arrives later.

Determinism: every random stream (GNSS white noise, GNSS Gauss-Markov, each sensor's dropouts,
...) is its own child of one seed, and every stream is drawn whether or not the sample is
dropped, so a given seed gives the same noise with and without dropouts or latency.

The simulator side is independent of the controller's code (docs/design.md §2): this module imports
neither onboard.core.estimator nor onboard.core.vessel. Its sample types mirror the estimator's
inputs field for field (``GnssFix(**dataclasses.asdict(m))``); a bench rig would encode them as
MAVLink.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Generic, Literal, TypeVar

import numpy as np

from hil.plant import PlantState
from onboard.core.schema import integer, num

__all__ = [
    "GaussMarkov",
    "GnssMeasurement",
    "GnssSensorConfig",
    "GyroMeasurement",
    "GyroSensorConfig",
    "HeadingMeasurement",
    "HeadingSensorConfig",
    "SensorConfig",
    "SensorSamples",
    "SensorSuite",
]

_S = TypeVar("_S")
_EPS_T_S = 1e-9  # tolerance on sample epochs, against float drift of t = k dt


def _check_outages(outages_s: tuple[tuple[float, float], ...]) -> None:
    for start, end in outages_s:
        if not end > start:
            raise ValueError(f"outages_s: window ({start}, {end}) must have end > start")


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class GnssSensorConfig:
    """GNSS receiver: position and velocity of the antenna in local NED."""

    rate_hz: float = num(default=5.0, gt=0.0, max=100.0, unit="Hz")
    pos_noise_m: float = num(default=0.3, min=0.0, unit="m", doc="white, per axis")
    gm_sigma_m: float = num(default=0.2, min=0.0, unit="m", doc="Gauss-Markov, stationary std")
    gm_tau_s: float = num(default=60.0, gt=0.0, unit="s", doc="Gauss-Markov correlation time")
    vel_noise_mps: float = num(default=0.05, min=0.0, unit="m/s", doc="white, per axis")
    antenna_x_m: float = num(default=0.0, unit="m", doc="antenna in body axes, from the origin")
    antenna_y_m: float = num(default=0.0, unit="m")
    eph_m: float = num(default=0.5, min=0.0, unit="m", doc="reported horizontal accuracy")
    sats: int = integer(default=12, min=0)
    latency_s: float = num(default=0.0, min=0.0, max=5.0, unit="s")
    dropout_prob: float = num(default=0.0, min=0.0, max=1.0)
    outages_s: tuple[tuple[float, float], ...] = ()  # (start, end) windows
    outage_mode: Literal["silent", "no_fix"] = "silent"  # no_fix: fix_ok false, NaN position
    phase_s: float = num(default=0.0, min=0.0, unit="s", doc="time of the first sample")

    def __post_init__(self) -> None:
        _check_outages(self.outages_s)


@dataclass(frozen=True)
class HeadingSensorConfig:
    """Compass / flight-controller yaw."""

    rate_hz: float = num(default=10.0, gt=0.0, max=1000.0, unit="Hz")
    noise_deg: float = num(default=0.5, min=0.0, max=180.0, unit="deg", doc="white")
    latency_s: float = num(default=0.0, min=0.0, max=5.0, unit="s")
    dropout_prob: float = num(default=0.0, min=0.0, max=1.0)
    outages_s: tuple[tuple[float, float], ...] = ()
    phase_s: float = num(default=0.0, min=0.0, unit="s")

    def __post_init__(self) -> None:
        _check_outages(self.outages_s)


@dataclass(frozen=True)
class GyroSensorConfig:
    """Yaw-rate gyro."""

    rate_hz: float = num(default=50.0, gt=0.0, max=2000.0, unit="Hz")
    noise_rad_s: float = num(default=0.005, min=0.0, unit="rad/s", doc="white, per sample")
    bias_rad_s: float = num(default=0.002, unit="rad/s", doc="constant")
    latency_s: float = num(default=0.0, min=0.0, max=5.0, unit="s")
    dropout_prob: float = num(default=0.0, min=0.0, max=1.0)
    outages_s: tuple[tuple[float, float], ...] = ()
    phase_s: float = num(default=0.0, min=0.0, unit="s")

    def __post_init__(self) -> None:
        _check_outages(self.outages_s)


@dataclass(frozen=True)
class SensorConfig:
    """The sensor suite of one boat; `seed` makes the noise reproducible."""

    seed: int = integer(default=0, min=0)
    gnss: GnssSensorConfig = field(default_factory=GnssSensorConfig)
    heading: HeadingSensorConfig = field(default_factory=HeadingSensorConfig)
    gyro: GyroSensorConfig = field(default_factory=GyroSensorConfig)


# --------------------------------------------------------------------------- samples


@dataclass(frozen=True, slots=True)
class GnssMeasurement:
    """A GNSS fix: antenna position and ground velocity in local NED, taken at t_s."""

    t_s: float
    north_m: float
    east_m: float
    vn_mps: float
    ve_mps: float
    fix_ok: bool
    eph_m: float | None
    sats: int


@dataclass(frozen=True, slots=True)
class HeadingMeasurement:
    t_s: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class GyroMeasurement:
    t_s: float
    yaw_rate_rad_s: float


@dataclass(frozen=True, slots=True)
class SensorSamples:
    """Everything delivered at one call, oldest first within each kind."""

    fixes: tuple[GnssMeasurement, ...] = ()
    headings: tuple[HeadingMeasurement, ...] = ()
    gyros: tuple[GyroMeasurement, ...] = ()


# --------------------------------------------------------------------------- building blocks


class GaussMarkov:
    """Independent first-order Gauss-Markov processes x_dot = -x / tau + w, stationary std sigma.

    Exact discretisation over any step: x+ = a x + sigma sqrt(1 - a^2) n, a = exp(-dt / tau), so
    irregular sample times (dropouts do not stop the error evolving) keep the right statistics.
    Starts from the stationary distribution.
    """

    def __init__(self, sigma: float, tau_s: float, rng: np.random.Generator, n: int = 2) -> None:
        self.sigma, self.tau_s = sigma, tau_s
        self._rng = rng
        self.value: list[float] = [sigma * float(z) for z in rng.standard_normal(n)]

    def step(self, dt_s: float) -> list[float]:
        a = math.exp(-dt_s / self.tau_s)
        k = self.sigma * math.sqrt(max(0.0, 1.0 - a * a))
        z = self._rng.standard_normal(len(self.value)).tolist()
        self.value = [a * x + k * n for x, n in zip(self.value, z, strict=True)]
        return self.value


class _Channel(Generic[_S]):
    """Sample grid, dropouts, outage windows and the delivery delay of one sensor."""

    def __init__(
        self,
        rate_hz: float,
        phase_s: float,
        latency_s: float,
        dropout_prob: float,
        outages_s: tuple[tuple[float, float], ...],
        rng: np.random.Generator,
    ) -> None:
        self.period_s = 1.0 / rate_hz
        self.phase_s = phase_s
        self.latency_s = latency_s
        self.dropout_prob = dropout_prob
        self.outages_s = outages_s
        self._rng = rng
        self._k = 0  # index of the next epoch: phase + k * period
        self.queue: deque[tuple[float, _S]] = deque()

    def due(self, t_s: float) -> bool:
        """True once per epoch reached (a late call takes one sample, never a burst)."""
        if t_s + _EPS_T_S < self.phase_s + self._k * self.period_s:
            return False
        self._k = math.floor((t_s - self.phase_s) / self.period_s + 1e-6) + 1
        return True

    def kept(self, t_s: float) -> tuple[bool, bool]:
        """(not dropped, not in an outage) for a sample taken now; draws the dropout stream."""
        dropped = float(self._rng.random()) < self.dropout_prob
        in_outage = any(a <= t_s < b for a, b in self.outages_s)
        return not dropped, not in_outage

    def send(self, t_s: float, sample: _S) -> None:
        self.queue.append((t_s + self.latency_s, sample))

    def deliver(self, t_s: float) -> tuple[_S, ...]:
        out = []
        q = self.queue
        while q and q[0][0] <= t_s + _EPS_T_S:
            out.append(q.popleft()[1])
        return tuple(out)


# --------------------------------------------------------------------------- the suite


class SensorSuite:
    """GNSS, heading and gyro of one boat. Call `sample` at every plant step, in time order."""

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator | None = None) -> None:
        self.cfg = cfg
        # One independent child stream per purpose, so that switching one feature (dropouts,
        # another sensor's rate) leaves every other stream's numbers unchanged.
        if rng is None:
            rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(cfg.seed).spawn(7)]
        else:
            rngs = rng.spawn(7)
        g, h, y = cfg.gnss, cfg.heading, cfg.gyro
        self._gnss_noise, self._heading_noise, self._gyro_noise = rngs[0], rngs[1], rngs[2]
        self._gm = GaussMarkov(g.gm_sigma_m, g.gm_tau_s, rngs[3])
        self._gnss: _Channel[GnssMeasurement] = _Channel(
            g.rate_hz, g.phase_s, g.latency_s, g.dropout_prob, g.outages_s, rngs[4]
        )
        self._heading: _Channel[HeadingMeasurement] = _Channel(
            h.rate_hz, h.phase_s, h.latency_s, h.dropout_prob, h.outages_s, rngs[5]
        )
        self._gyro: _Channel[GyroMeasurement] = _Channel(
            y.rate_hz, y.phase_s, y.latency_s, y.dropout_prob, y.outages_s, rngs[6]
        )
        self._heading_sigma_rad = math.radians(h.noise_deg)
        self._t_last_s = -math.inf
        self._t_gm_s: float | None = None

    @property
    def gnss_slow_error_m(self) -> tuple[float, float]:
        """The current Gauss-Markov part of the GNSS position error (truth, for analysis)."""
        return self._gm.value[0], self._gm.value[1]

    def sample(
        self, t_s: float, state: PlantState, current_x_mps: float, current_y_mps: float
    ) -> SensorSamples:
        """Take the samples due at t_s from the true state, and return those delivered now."""
        if t_s < self._t_last_s:
            raise ValueError(f"sensor time went backwards ({t_s} < {self._t_last_s})")
        self._t_last_s = t_s
        psi = state.psi_rad
        c, s = math.cos(psi), math.sin(psi)
        if self._gnss.due(t_s):
            self._take_gnss(t_s, state, c, s, current_x_mps, current_y_mps)
        if self._heading.due(t_s):
            z = self._heading_sigma_rad * float(self._heading_noise.standard_normal())
            keep, up = self._heading.kept(t_s)
            if keep and up:
                yaw = (psi + z + math.pi) % (2.0 * math.pi) - math.pi
                self._heading.send(t_s, HeadingMeasurement(t_s, yaw))
        if self._gyro.due(t_s):
            y = self.cfg.gyro
            z = y.noise_rad_s * float(self._gyro_noise.standard_normal())
            keep, up = self._gyro.kept(t_s)
            if keep and up:
                self._gyro.send(t_s, GyroMeasurement(t_s, state.r_rad_s + y.bias_rad_s + z))
        fixes = self._gnss.deliver(t_s)
        headings = self._heading.deliver(t_s)
        gyros = self._gyro.deliver(t_s)
        if not (fixes or headings or gyros):
            return _EMPTY
        return SensorSamples(fixes, headings, gyros)

    def _take_gnss(
        self, t_s: float, st: PlantState, c: float, s: float, Vx: float, Vy: float
    ) -> None:
        g = self.cfg.gnss
        # The slow error evolves whether or not this sample gets through.
        dt = 0.0 if self._t_gm_s is None else t_s - self._t_gm_s
        self._t_gm_s = t_s
        gx, gy = self._gm.step(dt) if dt > 0.0 else self._gm.value
        zn, ze, zvn, zve = self._gnss_noise.standard_normal(4).tolist()
        keep, up = self._gnss.kept(t_s)
        if not keep:
            return
        if not up:
            if g.outage_mode == "no_fix":
                nan = math.nan
                self._gnss.send(t_s, GnssMeasurement(t_s, nan, nan, nan, nan, False, None, 0))
            return
        ax, ay = g.antenna_x_m, g.antenna_y_m
        r = st.r_rad_s
        # Antenna position p + R(psi) a and its ground velocity R(psi) nu_r + V_c + r R'(psi) a
        # (docs/method.md §2.1 kinematics).
        north = st.x_m + ax * c - ay * s + gx + g.pos_noise_m * zn
        east = st.y_m + ax * s + ay * c + gy + g.pos_noise_m * ze
        vn = st.u_mps * c - st.v_mps * s + Vx + r * (-ax * s - ay * c) + g.vel_noise_mps * zvn
        ve = st.u_mps * s + st.v_mps * c + Vy + r * (ax * c - ay * s) + g.vel_noise_mps * zve
        self._gnss.send(t_s, GnssMeasurement(t_s, north, east, vn, ve, True, g.eph_m, g.sats))


_EMPTY = SensorSamples()
