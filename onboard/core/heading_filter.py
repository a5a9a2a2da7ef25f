"""Heading filter: a 2-state Kalman filter on [psi, b_gyro] (docs/method.md §7.1).

    predict  psi+ = psi + (omega_gyro - b) dt,  b+ = b + w_b     (gyro drives the prediction)
    correct  z = yaw (compass / flight-controller yaw), innovation wrap(z - psi) (angles wrap!)
    yaw rate out: r = omega_gyro - b.

The gyro is integrated as a zero-order hold of its latest sample; a sample fed after the
estimator's predict() already ran past its time stamp corrects psi by
(omega_new - omega_used) (t_filter - t_sample), so heading and rate come out the same whether a
tick feeds its gyro samples before or after predict() (without it, feeding them after would delay
the gyro by a tick: 3 deg of heading error at 1 rad/s). Each sample adds sigma_gyro^2 dt_hold^2
to the heading variance (its noise held over its sample period).

A heading sample up to the estimator's `max_sample_age_s` old is compared with the heading moved
back by the rate times its age. An innovation beyond `gate_sigma` (Mahalanobis distance) is
gated; a run of `gate_reset_count` consecutive gated headings re-initialises the heading from the
measurement (keeping the bias and its variance), so that a diverged filter cannot lock out its
sensor forever.

The gyro bias is observable from the heading sensor whenever it is present.

No I/O and no clock: times and ages are arguments. The estimator (onboard.core.estimator) keeps
the clock, the sample times and the counters, and reads the outcome of each correction.
"""

from __future__ import annotations

import enum
import math

from onboard.core.angles import wrap

__all__ = ["Correction", "HeadingFilter"]


class Correction(enum.Enum):
    """What a measurement correction did, so that the caller can count it."""

    APPLIED = "applied"
    GATED = "gated"  # rejected on the Mahalanobis gate, the state unchanged
    REINITIALISED = "reinitialised"  # gated for the gate_reset_count-th time in a row: reset


class HeadingFilter:
    """Kalman filter on [psi, b_gyro] with covariance [[p00, p01], [p01, p11]].

    The state is public for reading (psi, bias, p00, p01, p11, ready, gate_run); `omega` is the
    latest raw gyro rate (None: none yet), which the estimator propagates through a gyro gap.
    """

    ready: bool  # initialised from a heading measurement
    psi: float  # heading, rad, [-pi, pi)
    bias: float  # gyro bias, rad/s
    p00: float  # var(psi)
    p01: float  # cov(psi, bias)
    p11: float  # var(bias)
    gate_run: int  # consecutive gated headings
    omega: float | None
    _omega_used: float

    def __init__(
        self,
        *,
        heading_sigma_deg: float,
        gyro_sigma_rad_s: float,
        gyro_bias_rw: float,
        no_gyro_rate_process: float,
        init_gyro_bias_sigma_rad_s: float,
        gate_sigma: float,
        gate_reset_count: int,
    ) -> None:
        self._var_head = math.radians(heading_sigma_deg) ** 2
        self._var_gyro = gyro_sigma_rad_s**2
        self._q_bias = gyro_bias_rw**2
        self._q_no_gyro = no_gyro_rate_process**2
        self._var_bias0 = init_gyro_bias_sigma_rad_s**2
        self._gate2 = gate_sigma**2
        self._gate_reset_count = gate_reset_count
        self.clear()

    def clear(self) -> None:
        """Forget the heading, the bias and the gyro rate: not ready until initialise()."""
        self.ready = False
        self.psi = self.bias = 0.0
        self.p00 = self.p01 = self.p11 = 0.0
        self.gate_run = 0
        self.omega = None  # latest raw gyro rate
        self._omega_used = 0.0  # raw rate the last prediction integrated (the bias: none)

    def initialise(self, z_rad: float) -> None:
        """Heading from one measurement, zero bias with its prior variance."""
        self.psi = wrap(z_rad)
        self.bias = 0.0
        self.p00 = self._var_head
        self.p01 = 0.0
        self.p11 = self._var_bias0
        self.gate_run = 0
        self.ready = True

    def yaw_rate(self) -> float:
        """r = omega_gyro - b; 0 before the first gyro sample."""
        return 0.0 if self.omega is None else self.omega - self.bias

    def predict(self, h: float, omega: float | None) -> None:
        """Advance by h seconds with the raw gyro rate omega held (None: no usable gyro)."""
        if omega is None:
            # No gyro: hold the heading and let the compass take over.
            q_psi = self._q_no_gyro * h
        else:
            self.psi = wrap(self.psi + (omega - self.bias) * h)
            q_psi = 0.0  # the gyro's own noise is added per sample (hold_gyro)
        p00, p01, p11 = self.p00, self.p01, self.p11
        # P+ = F P F^T + Q with F = [[1, -h], [0, 1]].
        self.p00 = p00 - 2.0 * h * p01 + h * h * p11 + q_psi
        self.p01 = p01 - h * p11
        self.p11 = p11 + self._q_bias * h

    def record_integrated_rate(self, omega: float | None) -> None:
        """After a prediction: the raw rate it integrated (None: zero rate, i.e. the bias)."""
        self._omega_used = self.bias if omega is None else omega

    def hold_gyro(self, rate: float, since_s: float | None, hold_s: float | None) -> None:
        """Take a gyro sample as the rate from its time stamp on (zero-order hold).

        since_s: filter time minus the sample's time (None before the first prediction: nothing
        was integrated yet); hold_s: how long the previous sample was held (None: no previous).
        """
        if self.ready and since_s is not None:
            # Undo what the prediction integrated with the old rate between the sample's time
            # and now (negative if the sample is newer).
            self.psi = wrap(self.psi + (rate - self._omega_used) * since_s)
            if hold_s is not None:
                self.p00 += self._var_gyro * hold_s * hold_s
        self._omega_used = rate
        self.omega = rate

    def correct(self, z_rad: float, age_s: float) -> Correction:
        """Correct with a heading measured age_s ago. Requires ready (initialise() first)."""
        if not self.ready:
            raise RuntimeError("HeadingFilter.correct() before initialise()")
        # Innovation against the heading at the sample time; wrapped (docs/method.md §1: wrap).
        nu = wrap(z_rad - (self.psi - self.yaw_rate() * age_s))
        S = self.p00 + self._var_head
        if nu * nu > self._gate2 * S:
            self.gate_run += 1
            if self.gate_run >= self._gate_reset_count:
                # The filter and the sensor disagree persistently: believe the sensor. The bias
                # is a property of the gyro, not of the heading: keep it and its variance.
                bias, p11 = self.bias, self.p11
                self.initialise(z_rad)
                self.bias, self.p11 = bias, p11
                return Correction.REINITIALISED
            return Correction.GATED
        self.gate_run = 0
        k0, k1 = self.p00 / S, self.p01 / S
        self.psi = wrap(self.psi + k0 * nu)
        self.bias += k1 * nu
        p00, p01 = self.p00, self.p01
        self.p00 = (1.0 - k0) * p00
        self.p01 = (1.0 - k0) * p01
        self.p11 -= k1 * p01
        return Correction.APPLIED

    def finite(self) -> bool:
        """Whether the state and covariance are all finite."""
        return all(math.isfinite(v) for v in (self.psi, self.bias, self.p00, self.p01, self.p11))
