"""onboard.core.heading_filter: the 2-state heading Kalman filter on its own (docs/method.md §7.1).

Each step is checked against the textbook matrix form of the Kalman filter with F = [[1, -h],
[0, 1]] and H = [1, 0]; the facade and the closed-loop runs are in tests/test_estimator.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.core.heading_filter import Correction, HeadingFilter

SIGMA_DEG = 0.5
VAR_HEAD = math.radians(SIGMA_DEG) ** 2


def make(gate_reset_count: int = 3) -> HeadingFilter:
    return HeadingFilter(
        heading_sigma_deg=SIGMA_DEG,
        gyro_sigma_rad_s=0.005,
        gyro_bias_rw=2e-5,
        no_gyro_rate_process=0.5,
        init_gyro_bias_sigma_rad_s=0.01,
        gate_sigma=5.0,
        gate_reset_count=gate_reset_count,
    )


def cov(f: HeadingFilter) -> np.ndarray:
    return np.array([[f.p00, f.p01], [f.p01, f.p11]])


def test_initialise_wraps_and_sets_the_priors() -> None:
    f = make()
    assert not f.ready and f.yaw_rate() == 0.0
    f.initialise(3.0 * math.pi + 0.25)
    assert f.ready and f.psi == pytest.approx(-math.pi + 0.25)
    assert (f.bias, f.p00, f.p01, f.p11) == (0.0, VAR_HEAD, 0.0, 0.01**2)
    assert f.yaw_rate() == 0.0  # no gyro sample yet
    f.clear()
    assert not f.ready and (f.psi, f.p00, f.omega) == (0.0, 0.0, None)


@pytest.mark.parametrize("omega", [0.3, None])
def test_predict_is_the_matrix_kalman_prediction(omega: float | None) -> None:
    f = make()
    f.initialise(math.pi - 0.01)  # the gyro turns it across the seam
    f.bias, f.p01, f.p11 = 0.02, -1e-6, 4e-5
    P0, psi0, h = cov(f), f.psi, 0.05
    f.predict(h, omega)
    F = np.array([[1.0, -h], [0.0, 1.0]])
    # No gyro: the rate is unknown, a random walk of no_gyro_rate_process; else the gyro's own
    # noise is added per sample (hold_gyro), not here.
    q_psi = 0.5**2 * h if omega is None else 0.0
    Q = np.diag([q_psi, 2e-5**2 * h])
    np.testing.assert_allclose(cov(f), F @ P0 @ F.T + Q, rtol=1e-12, atol=0.0)
    if omega is None:
        assert f.psi == psi0  # no gyro: the heading is held, its variance grows
    else:
        assert f.psi == pytest.approx(psi0 + (omega - 0.02) * h - 2.0 * math.pi)
        assert -math.pi <= f.psi < math.pi


def test_correct_is_the_matrix_kalman_update_with_a_wrapped_innovation() -> None:
    f = make()
    f.initialise(-math.pi + 0.01)
    f.omega = 0.1
    f.p00, f.p01, f.p11 = 2e-4, -3e-6, 5e-5
    P0, x0 = cov(f), np.array([f.psi, f.bias])
    z = math.pi - 0.01  # 0.02 rad the short way round, not 2 pi - 0.02
    assert f.correct(z, 0.0) is Correction.APPLIED
    H = np.array([[1.0, 0.0]])
    S = float((H @ P0 @ H.T)[0, 0]) + VAR_HEAD
    K = (P0 @ H.T / S).ravel()
    x1 = x0 + K * (-0.02)
    P1 = (np.eye(2) - np.outer(K, H)) @ P0
    assert math.remainder(f.psi - x1[0], 2.0 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert f.bias == pytest.approx(x1[1], rel=1e-12)
    np.testing.assert_allclose(cov(f), P1, rtol=1e-12)


def test_correct_compares_with_the_heading_at_the_sample_time() -> None:
    f = make()
    f.initialise(0.5)
    f.omega, f.bias = 0.2, 0.05  # r = 0.15 rad/s
    age = 0.3
    assert f.correct(0.5 - 0.15 * age, age) is Correction.APPLIED
    assert f.psi == pytest.approx(0.5, abs=1e-15)  # zero innovation: nothing to correct
    assert f.bias == pytest.approx(0.05, abs=1e-15)


def test_outliers_are_gated_and_a_run_reinitialises_keeping_the_bias() -> None:
    f = make(gate_reset_count=3)
    f.initialise(0.0)
    f.bias, f.p11 = 0.003, 1e-6
    before = (f.psi, f.bias, f.p00, f.p01, f.p11)
    assert f.correct(1.0, 0.0) is Correction.GATED
    assert f.correct(1.0, 0.0) is Correction.GATED
    assert (f.psi, f.bias, f.p00, f.p01, f.p11) == before and f.gate_run == 2
    assert f.correct(1.0, 0.0) is Correction.REINITIALISED
    assert (f.psi, f.bias, f.p00, f.p01, f.p11) == (1.0, 0.003, VAR_HEAD, 0.0, 1e-6)
    assert f.gate_run == 0
    # An accepted measurement ends a run.
    f.correct(5.0, 0.0)
    assert f.gate_run == 1
    assert f.correct(1.0, 0.0) is Correction.APPLIED and f.gate_run == 0


def test_correct_before_initialise_is_an_error() -> None:
    with pytest.raises(RuntimeError):
        make().correct(0.0, 0.0)


def test_a_late_gyro_sample_corrects_what_the_prediction_integrated() -> None:
    """Zero-order hold: feeding a sample after the prediction ran past its time stamp gives the
    same heading as feeding it before."""
    h, w0, w1 = 0.05, 0.1, 0.4
    before, after = make(), make()
    for f in (before, after):
        f.initialise(0.2)
        f.hold_gyro(w0, None, None)  # before the first prediction: nothing to correct
        f.predict(h, w0)
        f.record_integrated_rate(w0)
    # Sample w1 taken at the start of the next step: fed before, or after, the prediction.
    before.hold_gyro(w1, 0.0, 0.025)
    before.predict(h, w1)
    before.record_integrated_rate(w1)
    after.predict(h, w0)
    after.record_integrated_rate(w0)
    after.hold_gyro(w1, h, 0.025)
    assert after.psi == pytest.approx(before.psi, abs=1e-15)
    assert after.omega == before.omega == w1
    assert after.yaw_rate() == w1 - after.bias
    # Each sample adds its noise held over its sample period.
    assert after.p00 == pytest.approx(before.p00, rel=1e-12)
    fresh = make()
    fresh.initialise(0.2)
    fresh.hold_gyro(w1, 0.0, 0.025)
    assert fresh.p00 == pytest.approx(VAR_HEAD + 0.005**2 * 0.025**2, rel=1e-12)


def test_no_gyro_prediction_records_a_zero_rate() -> None:
    f = make()
    f.initialise(0.0)
    f.bias = 0.01
    f.hold_gyro(0.3, None, None)
    f.predict(0.05, None)
    f.record_integrated_rate(None)  # integrated nothing: the raw rate equal to the bias
    f.hold_gyro(0.3, 0.05, 0.05)
    assert f.psi == pytest.approx((0.3 - 0.01) * 0.05, abs=1e-15)


def test_finite() -> None:
    f = make()
    f.initialise(0.0)
    assert f.finite()
    f.p01 = math.nan
    assert not f.finite()
