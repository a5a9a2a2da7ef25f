"""The controller's vessel model against docs/method.md §2 and against the plant's original
equations."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import pytest

from hil.plant import CurrentConfig, Plant, PlantState, WindConfig
from hil.scenario import plant_params_from_vessel
from onboard.app.files import load
from onboard.core.vessel import VesselModel, VesselParams, froude_scaled

ROOT = Path(__file__).resolve().parents[1]
PAPER_MODEL = ROOT / "config" / "vessels" / "paper-model.yaml"


@pytest.fixture(scope="module")
def params() -> VesselParams:
    return load(VesselParams, PAPER_MODEL)


@pytest.fixture(scope="module")
def model(params: VesselParams) -> VesselModel:
    return VesselModel(params)


def test_derived_constants_match_method_2(model: VesselModel) -> None:
    # docs/method.md §0.2 and 2.4 (b22 = 0 special case).
    assert model.eps_m == pytest.approx(-0.347574, abs=1e-6)
    assert model.g_r == pytest.approx(0.366340, abs=1e-6)
    assert model.Y(0.0) == pytest.approx(-0.207101, abs=1e-6)
    assert model.Y(3.0) == pytest.approx(-0.207101, abs=1e-6)  # independent of u
    assert model.X(0.0) == pytest.approx(0.00323912, abs=1e-8)
    assert model.X(1.0) - model.X(0.0) == pytest.approx(-0.763314, abs=1e-6)
    # F_u = 1.310078 v_b r - 0.0775194 u
    assert model.F_u(1.0, 0.0, 0.0) == pytest.approx(-0.0775194, abs=1e-7)
    assert model.F_u(0.0, 1.0, 1.0) == pytest.approx(1.310078, abs=1e-6)
    # F_r = -0.183258 r + (0.0401078 - 2.930719 u) v_b
    assert model.F_r(0.0, 0.0, 1.0) == pytest.approx(-0.183258, abs=1e-6)
    assert model.F_r(0.0, 1.0, 0.0) == pytest.approx(0.0401078, abs=1e-7)
    # docs/method.md prints -2.930719; -m22 (m22 - m11)/det = -2.9307238 exactly, so 1e-5 here.
    assert model.F_r(1.0, 1.0, 0.0) - model.F_r(0.0, 1.0, 0.0) == pytest.approx(-2.930719, abs=1e-5)
    # The paper's printed gain (b32 m22 - b32 m23)/det = 0.4937 is 34.8 % too high (errata 6).
    printed = (model.b32 * model.m22 - model.b32 * model.m23) / model.det
    assert printed / model.g_r == pytest.approx(1.348, abs=1e-3)


def test_steady_turn_torque_table(model: VesselModel) -> None:
    # docs/method.md §2.5: T_r / r [N m per rad/s] = -c(u)/g_r.
    table = {0.5: -6.6, 1.0: -28.5, 1.5: -65.1, 2.0: -116.4, 3.0: -263.3, 5.144: -777.0}
    for u, expected in table.items():
        assert -model.steady_turn_coefficient(u) / model.g_r == pytest.approx(expected, abs=0.06)


def test_pivot_transformation_round_trip(model: VesselModel) -> None:
    x_b, y_b, v_b = model.to_pivot(10.0, -3.0, 0.7, 0.4, -0.2)
    assert model.from_pivot(x_b, y_b, 0.7, v_b, -0.2) == pytest.approx((10.0, -3.0, 0.4))


State = tuple[float, float, float, float, float, float]


def _rk4(f: Callable[[float, State], State], s: State, t: float, h: float) -> State:
    def add(a: State, b: State, k: float) -> State:
        return tuple(x + k * y for x, y in zip(a, b, strict=True))  # type: ignore[return-value]

    k1 = f(t, s)
    k2 = f(t + h / 2, add(s, k1, h / 2))
    k3 = f(t + h / 2, add(s, k2, h / 2))
    k4 = f(t + h, add(s, k3, h))
    return tuple(
        x + h / 6 * (a + 2 * b + 2 * c + d) for x, a, b, c, d in zip(s, k1, k2, k3, k4, strict=True)
    )  # type: ignore[return-value]


def test_transformed_model_agrees_with_original(model: VesselModel, params: VesselParams) -> None:
    """docs/method.md §2.5: drive both models in closed loop for 60 s from the same state.

    The hull is open-loop unstable above 0.14 m/s, so a PD heading law (on the physical heading
    and yaw rate, identical in both coordinates) and a time-varying surge force keep it bounded
    while u sweeps from about 0.8 to 2.4 m/s. The plant integrates the ORIGINAL eq. (1)-(6) at
    the body origin; the other side integrates the transformed pivot-point model of docs/method.md
    §2.4.
    """
    current = CurrentConfig(speed_mps=0.2, direction_deg=30.0)
    plant = Plant(plant_params_from_vessel(params, 0.0), current)
    Vx, Vy = current.velocity(0.0)

    def inputs(t: float, psi: float, r: float) -> tuple[float, float]:
        psi_ref = 0.5 * math.sin(0.1 * t)
        T_r = -20.0 * (psi - psi_ref) - 15.0 * r
        T_u = 4.0 + 2.0 * math.sin(0.05 * t)
        return T_u, T_r

    def original(t: float, s: State) -> State:
        T_u, T_r = inputs(t, s[2], s[5])
        return plant.derivatives(t, s, T_u, T_r)  # type: ignore[return-value]

    def transformed(t: float, s: State) -> State:
        _, _, psi, u, v_b, r = s
        T_u, T_r = inputs(t, psi, r)
        c, sn = math.cos(psi), math.sin(psi)
        return (
            u * c - v_b * sn + Vx,
            u * sn + v_b * c + Vy,
            r,
            model.F_u(u, v_b, r) + model.b11 / model.m11 * T_u,
            model.v_b_dot(u, v_b, r),
            model.F_r(u, v_b, r) + model.g_r * T_r,
        )

    s_orig: State = (5.0, -2.0, 0.3, 0.8, 0.05, 0.02)
    x_b, y_b, v_b = model.to_pivot(s_orig[0], s_orig[1], s_orig[2], s_orig[4], s_orig[5])
    s_tr: State = (x_b, y_b, s_orig[2], s_orig[3], v_b, s_orig[5])
    h = 0.005
    t = 0.0
    u_seen = []
    for _ in range(int(60.0 / h)):
        s_orig = _rk4(original, s_orig, t, h)
        s_tr = _rk4(transformed, s_tr, t, h)
        t += h
        u_seen.append(s_orig[3])
    assert max(u_seen) > 1.2  # the test exercised the speed-dependent (Munk) terms
    x_map, y_map, v_map = model.to_pivot(s_orig[0], s_orig[1], s_orig[2], s_orig[4], s_orig[5])
    assert math.hypot(x_map - s_tr[0], y_map - s_tr[1]) < 1e-6
    assert abs(v_map - s_tr[4]) < 1e-9
    assert abs(s_orig[2] - s_tr[2]) < 1e-9
    assert abs(s_orig[5] - s_tr[5]) < 1e-9


def test_printed_model_terms_would_not_agree(model: VesselModel) -> None:
    """The printed Y(u) of eq. (16) overstates sway damping ~6x at 1 m/s (errata 5)."""
    printed_Y = -1.0186 * 1.0 - 0.1932
    assert printed_Y / model.Y(1.0) == pytest.approx(5.85, abs=0.05)


def test_field_boat_file_is_the_froude_scaled_model(params: VesselParams) -> None:
    """config/vessels/field-boat.yaml = froude_scaled(paper-model, 6.6) (issue #5)."""
    expected = froude_scaled(params, 6.6, "field-boat", thrust_lag_s=0.4)
    path = Path(__file__).resolve().parents[1] / "config" / "vessels" / "field-boat.yaml"
    got = load(VesselParams, path)
    for group in ("mass", "damping", "input"):
        for key, value in asdict(getattr(expected, group)).items():
            assert getattr(getattr(got, group), key) == pytest.approx(value, rel=1e-7), key
    assert got.length_m == pytest.approx(8.283, abs=1e-3)
    assert VesselModel(got).eps_m == pytest.approx(6.6 * VesselModel(params).eps_m)


@pytest.mark.parametrize("scale", [2.0, 6.6])
def test_froude_scaled_hull_moves_similarly(params: VesselParams, scale: float) -> None:
    """Similarity: forces x lambda^3, moments x lambda^4, times x sqrt(lambda) give the same
    motion with lengths x lambda and speeds x sqrt(lambda), through the plant's equations."""
    big = froude_scaled(params, scale, "big")
    small_plant = Plant(plant_params_from_vessel(params, 0.0), CurrentConfig())
    big_plant = Plant(plant_params_from_vessel(big, 0.0), CurrentConfig())
    s = PlantState(0.0, 0.0, 0.3, 1.0, 0.1, 0.05)
    root = math.sqrt(scale)
    b = PlantState(0.0, 0.0, 0.3, 1.0 * root, 0.1 * root, 0.05 / root)
    dt = 0.01
    for k in range(2000):  # 20 s of the small hull, turning and accelerating
        t = k * dt
        T_u, T_r = 8.0 + 4.0 * math.sin(0.3 * t), 3.0 * math.sin(0.5 * t)
        small_plant.step(s, t, dt, T_u, T_r)
        big_plant.step(b, t * root, dt * root, T_u * scale**3, T_r * scale**4)
    assert b.x_m == pytest.approx(scale * s.x_m, rel=1e-6, abs=1e-6)
    assert b.y_m == pytest.approx(scale * s.y_m, rel=1e-6, abs=1e-6)
    assert b.psi_rad == pytest.approx(s.psi_rad, abs=1e-9)
    assert b.u_mps == pytest.approx(root * s.u_mps, rel=1e-6)
    assert b.r_rad_s == pytest.approx(s.r_rad_s / root, rel=1e-6, abs=1e-9)


def test_wind_loads_and_drift(params: VesselParams) -> None:
    """Quadratic windage: a head wind pushes back, a beam wind sideways with N = Y x_ce; a
    boat without thrust drifts downwind, and its drift tends to the wind's direction."""
    wind = WindConfig(
        speed_mps=3.7, from_deg=135.0, frontal_area_m2=0.1, lateral_area_m2=0.3,
        centre_of_effort_x_m=0.1,
    )  # fmt: skip
    wx, wy = wind.velocity()
    assert (wx, wy) == pytest.approx(
        (3.7 * math.cos(math.radians(315)), 3.7 * math.sin(math.radians(315)))
    )
    X, Y, N = wind.loads(math.radians(135.0), 0.0, 0.0)  # bow into it
    q = 0.5 * 1.225 * 1.0
    assert pytest.approx(-q * 0.1 * 3.7**2) == X and pytest.approx(0.0, abs=1e-9) == Y
    X, Y, N = wind.loads(math.radians(45.0), 0.0, 0.0)  # wind on the starboard beam
    assert pytest.approx(-q * 0.3 * 3.7**2) == Y and pytest.approx(0.1 * Y) == N
    plant = Plant(plant_params_from_vessel(params, 0.0), CurrentConfig(), wind)
    s = PlantState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for k in range(6000):  # 60 s adrift
        plant.step(s, 0.01 * k, 0.01, 0.0, 0.0)
    assert s.x_m > 1.0 and s.y_m < -1.0  # carried towards the north-west
