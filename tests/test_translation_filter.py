"""onboard.core.translation_filter: the pivot-point EKF on its own (docs/method.md §7.1).

Initialisation, the lever arm, the prediction's Jacobian (against finite differences of its own
state update), the Joseph-form update (against the textbook form), gating and the gate-run
re-initialisation. The facade and the closed-loop runs are in tests/test_estimator.py.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from onboard.app.files import load
from onboard.core.heading_filter import Correction
from onboard.core.translation_filter import (
    CX,
    CY,
    GX,
    GY,
    N_STATES,
    VB,
    XB,
    YB,
    TranslationFilter,
    U,
)
from onboard.core.vessel import VesselModel, VesselParams

VESSEL = VesselModel(
    load(VesselParams, Path(__file__).resolve().parents[1] / "config/vessels/paper-model.yaml")
)
VAR_POS = 0.3**2


@dataclass(frozen=True)
class Fix:
    north_m: float
    east_m: float
    vn_mps: float
    ve_mps: float


def make(antenna: tuple[float, float] = (0.0, 0.0), gate_reset_count: int = 3) -> TranslationFilter:
    return TranslationFilter(
        VESSEL,
        antenna_x_m=antenna[0],
        antenna_y_m=antenna[1],
        gnss_vel_sigma_mps=0.05,
        gnss_gm_sigma_m=0.2,
        gnss_gm_tau_s=60.0,
        surge_process=0.02,
        sway_process=0.02,
        current_process=0.003,
        position_process=0.01,
        init_current_sigma_mps=0.5,
        gate_sigma=5.0,
        gate_reset_count=gate_reset_count,
    )


def rot(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def test_initialise_moves_the_fix_from_the_antenna_to_the_pivot() -> None:
    f = make(antenna=(0.5, -0.2))
    assert not f.ready
    psi, r = 0.7, 0.1
    fix = Fix(10.0, -4.0, 1.2, 0.8)
    f.initialise(fix, psi, r, VAR_POS, 0.05, -0.02)
    assert f.ready and f.gate_run == 0
    lever = np.array([0.5 - VESSEL.eps_m, -0.2])
    assert f.lever_arm_m == pytest.approx(tuple(lever))
    pivot = np.array([10.0, -4.0]) - rot(psi) @ lever
    np.testing.assert_allclose(f.x[[XB, YB]], pivot, rtol=1e-14)
    # Water velocity = R^T (v_ant - V_c - r R'(psi) l), R' = d R / d psi.
    dR = np.array([[-math.sin(psi), -math.cos(psi)], [math.cos(psi), -math.sin(psi)]])
    water = rot(psi).T @ (np.array([1.2, 0.8]) - np.array([0.05, -0.02]) - r * dR @ lever)
    np.testing.assert_allclose(f.x[[U, VB]], water, rtol=1e-14)
    assert (f.x[CX], f.x[CY], f.x[GX], f.x[GY]) == (0.05, -0.02, 0.0, 0.0)
    np.testing.assert_array_equal(f.P, f.P.T)
    assert np.linalg.eigvalsh(f.P).min() > -1e-15  # positive semi-definite


def _state_update(
    f: TranslationFilter, x: np.ndarray, h: float, psi: float, r: float
) -> np.ndarray:
    g = copy.deepcopy(f)
    g.x = x.copy()
    g.predict(h, psi, r, 4.0, 1e-4)
    return g.x


def test_prediction_jacobian_matches_finite_differences() -> None:
    f = make()
    f.initialise(Fix(0.0, 0.0, 2.0, 0.5), 0.4, 0.2, VAR_POS)
    f.x[[VB, GX, GY]] = [0.1, 0.3, -0.2]
    h, psi, r = 0.05, 0.4, 0.2
    x0 = f.x.copy()
    g = copy.deepcopy(f)
    g.predict(h, psi, r, 4.0, 1e-4)
    F = g._F  # the Jacobian the prediction used (white-box)
    J = np.empty((N_STATES, N_STATES))
    for j in range(N_STATES):
        d = np.zeros(N_STATES)
        d[j] = 1e-6
        J[:, j] = (_state_update(f, x0 + d, h, psi, r) - _state_update(f, x0 - d, h, psi, r)) / 2e-6
    np.testing.assert_allclose(F, J, rtol=0.0, atol=1e-8)
    # The mean: Euler at mid-step heading, pivot kinematics with the current.
    c, s = math.cos(psi + 0.5 * r * h), math.sin(psi + 0.5 * r * h)
    u, vb = x0[U], x0[VB]
    assert g.x[XB] == pytest.approx(x0[XB] + h * (u * c - vb * s + x0[CX]), rel=1e-14)
    assert g.x[YB] == pytest.approx(x0[YB] + h * (u * s + vb * c + x0[CY]), abs=1e-14)
    assert g.x[GX] == pytest.approx(0.3 * math.exp(-h / 60.0), rel=1e-14)
    np.testing.assert_allclose(g.P, g.P.T, rtol=1e-12, atol=1e-18)


def test_heading_variance_enters_the_position_noise() -> None:
    f = make()
    f.initialise(Fix(0.0, 0.0, 2.0, 0.0), 0.0, 0.0, VAR_POS)
    a, b = copy.deepcopy(f), copy.deepcopy(f)
    a.predict(0.05, 0.0, 0.0, 4.0, 0.0)
    b.predict(0.05, 0.0, 0.0, 4.0, 0.01)
    # Heading 0, surge 2 m/s: a heading error moves the pivot sideways (east), not along.
    jy = 2.0 * 1.0
    assert b.P[YB, YB] - a.P[YB, YB] == pytest.approx(0.01 * 0.05**2 * jy * jy, rel=1e-6)
    assert b.P[XB, XB] == a.P[XB, XB]


def test_kalman_update_is_the_textbook_update() -> None:
    rng = np.random.default_rng(3)
    f = make()
    A = rng.standard_normal((N_STATES, N_STATES))
    f.P = A @ A.T * 0.1 + np.eye(N_STATES) * 0.01
    f.x = rng.standard_normal(N_STATES)
    f.H[:] = rng.standard_normal((2, N_STATES))
    P0, x0, H = f.P.copy(), f.x.copy(), f.H.copy()
    R = np.array([[0.2, 0.03], [0.03, 0.1]])
    nu = np.array([0.1, -0.05])
    assert f.kalman_update(nu[0], nu[1], R[0, 0], R[1, 1], R[0, 1])
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(f.x, x0 + K @ nu, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(f.P, (np.eye(N_STATES) - K @ H) @ P0, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(f.P, f.P.T)
    # Beyond the gate (Mahalanobis distance 5): rejected, nothing changes.
    P1, x1 = f.P.copy(), f.x.copy()
    sig = math.sqrt(float((H @ P1 @ H.T)[0, 0]) + R[0, 0])
    assert not f.kalman_update(10.0 * sig, 0.0, R[0, 0], R[1, 1], R[0, 1])
    np.testing.assert_array_equal(f.P, P1)
    np.testing.assert_array_equal(f.x, x1)


def test_position_update_applies_gates_and_reinitialises_on_a_run() -> None:
    f = make(gate_reset_count=3)
    psi = 0.3
    fix = Fix(5.0, 5.0, 1.0, 0.0)
    f.initialise(fix, psi, 0.0, VAR_POS, 0.1, 0.1)
    x0, P0 = f.x.copy(), f.P.copy()
    # The same fix again: zero innovation, the state stays and the position variance shrinks.
    assert f.update_position(fix, 0.0, VAR_POS, psi, 0.0) is Correction.APPLIED
    np.testing.assert_allclose(f.x, x0, rtol=0.0, atol=1e-12)
    assert f.P[XB, XB] < P0[XB, XB]
    # A 30 m jump: gated twice, believed the third time; the current estimate is kept.
    f.x[CX] = 0.15
    jump = Fix(35.0, 5.0, 1.0, 0.0)
    assert f.update_position(jump, 0.0, VAR_POS, psi, 0.0) is Correction.GATED
    assert f.update_position(jump, 0.0, VAR_POS, psi, 0.0) is Correction.GATED
    assert f.gate_run == 2
    assert f.update_position(jump, 0.0, VAR_POS, psi, 0.0) is Correction.REINITIALISED
    assert f.gate_run == 0
    assert f.x[XB] == pytest.approx(35.0 + VESSEL.eps_m * math.cos(psi), rel=1e-12)
    assert f.x[CX] == 0.15


def test_position_update_compares_with_the_state_moved_back_by_the_age() -> None:
    f = make()
    psi = 0.0
    f.initialise(Fix(0.0, 0.0, 2.0, 0.0), psi, 0.0, VAR_POS)
    x0 = f.x.copy()
    # The antenna 0.2 s ago, at 2 m/s along north: 0.4 m behind. Zero innovation.
    late = Fix(-0.4, 0.0, 2.0, 0.0)
    assert f.update_position(late, 0.2, VAR_POS, psi, 0.0) is Correction.APPLIED
    np.testing.assert_allclose(f.x, x0, rtol=0.0, atol=1e-12)


def test_velocity_update_heading_uncertainty_weakens_it() -> None:
    f = make()
    f.initialise(Fix(0.0, 0.0, 2.0, 0.0), 0.0, 0.0, VAR_POS)
    for _ in range(20):
        f.predict(0.05, 0.0, 0.0, 4.0, 0.0)
    a, b = copy.deepcopy(f), copy.deepcopy(f)
    fix = Fix(0.0, 0.0, 2.0, 0.1)  # 0.1 m/s east more than believed
    assert a.update_velocity(fix, 0.0, 0.0, 0.0, 0.0)
    assert b.update_velocity(fix, 0.0, 0.0, 0.0, math.radians(3.0) ** 2)
    moved_a = a.x[[VB, CY]] - f.x[[VB, CY]]
    moved_b = b.x[[VB, CY]] - f.x[[VB, CY]]
    assert 0.0 < np.abs(moved_b).sum() < np.abs(moved_a).sum()
    # A 5 m/s outlier is gated.
    assert not a.update_velocity(Fix(0.0, 0.0, 7.0, 0.0), 0.0, 0.0, 0.0, 0.0)


def test_checks() -> None:
    f = make()
    assert f.finite() and f.max_speed_mps() == 0.0
    f.initialise(Fix(0.0, 0.0, 3.0, -4.0), 0.0, 0.0, VAR_POS)
    assert f.max_speed_mps() == pytest.approx(4.0)
    f.P[1, 2] = math.inf
    assert not f.finite()
    f.clear()
    assert not f.ready and f.finite()
