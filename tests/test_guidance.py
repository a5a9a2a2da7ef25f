"""Adaptive-lookahead ILOS guidance (docs/method.md §4): wrap, lookahead, guide(), anti-windup,
baselines.

Tolerances are stated next to every comparison. Closed-loop checks use the kinematics of
docs/method.md §2.4 with perfect heading (psi = psi_d, v_b = 0), which is what the guidance analysis
of 4.3-4.4 assumes.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache
from pathlib import Path as FsPath

import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from onboard.app.files import load
from onboard.core.angles import wrap
from onboard.core.autopilot import Autopilot, AutopilotConfig
from onboard.core.control import ControlConfig, LimitsConfig, ReferenceModelConfig
from onboard.core.estimate import NavState
from onboard.core.guidance import GuidanceConfig, GuidanceOutput, guide, lookahead
from onboard.core.path import Path, SplinePath, StraightPath, errors
from onboard.core.vessel import VesselModel, VesselParams

REPO = FsPath(__file__).resolve().parents[1]
PAPER_WAYPOINTS = ((0.0, 0.0), (100.0, 100.0), (150.0, 200.0), (150.0, 300.0), (200.0, 400.0),
                   (250.0, 600.0))  # fmt: skip
FAST = settings(derandomize=True, deadline=None, max_examples=150)
SLOW = settings(derandomize=True, deadline=None, max_examples=100)

PAPER_ALG2 = GuidanceConfig(delta_min_m=6.0, delta_chi_m=8.0, sigma=3.0, rho_smoothing_m=0.0)
SMOOTH = dataclasses.replace(PAPER_ALG2, rho_smoothing_m=0.05)
PLAIN_LOS = GuidanceConfig(
    delta_min_m=8.0,
    delta_chi_m=0.0,
    gamma=0.0,
    anti_windup=False,
    sideslip_feedforward="off",
    freeze_when_torque_saturated=False,
)


@cache
def vessel() -> VesselModel:
    return VesselModel(load(VesselParams, REPO / "config" / "vessels" / "paper-model.yaml"))


@cache
def paper_path() -> SplinePath:
    return SplinePath(PAPER_WAYPOINTS)


def nav_at(
    path: Path,
    w: float,
    y_e: float,
    *,
    x_e: float = 0.0,
    psi: float | None = None,
    u: float = 1.5,
    v_b: float = 0.0,
    r: float = 0.0,
    current: tuple[float, float] = (0.0, 0.0),
) -> NavState:
    """A pivot-point NavState at (x_e, y_e) from the path frame at w, ground velocity consistent."""
    f = path.frame(w)
    c, s = math.cos(f.gamma_p_rad), math.sin(f.gamma_p_rad)
    x = f.x_m + x_e * c - y_e * s
    y = f.y_m + x_e * s + y_e * c
    psi = f.gamma_p_rad if psi is None else psi
    cp, sp = math.cos(psi), math.sin(psi)
    vg_x = u * cp - v_b * sp + current[0]
    vg_y = u * sp + v_b * cp + current[1]
    return NavState(x, y, psi, u, v_b, r, vg_x, vg_y, current[0], current[1])


def run_guide(
    cfg: GuidanceConfig,
    path: Path,
    nav: NavState,
    w: float,
    beta_hat: float = 0.0,
    *,
    torque_saturated: bool = False,
    v_b_ff: float = 0.0,
) -> GuidanceOutput:
    return guide(cfg, vessel(), path, nav, w, beta_hat, None, torque_saturated, v_b_ff)


def angle_diff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2.0 * math.pi))


# --------------------------------------------------------------------------- wrap

NEXT_BELOW_MINUS_PI = math.nextafter(-math.pi, -math.inf)


@FAST
@given(a=st.floats(min_value=-1e5, max_value=1e5, allow_nan=False))
@example(a=math.pi)
@example(a=-math.pi)
@example(a=3.0 * math.pi)
@example(a=-3.0 * math.pi)
@example(a=math.nextafter(math.pi, 0.0))
@example(a=0.0)
def test_wrap_range_and_congruence(a: float) -> None:
    r = wrap(a)
    # Round-off case checked separately (test_wrap_just_below_minus_pi): a + pi rounds to a tiny
    # negative number whose modulo rounds up to exactly 2 pi.
    assume(not (-1e-15 < a + math.pi < 0.0))
    assert -math.pi <= r < math.pi
    k = (a - r) / (2.0 * math.pi)
    assert abs(k - round(k)) * 2.0 * math.pi < 1e-9  # differs by a multiple of 2 pi (1e-9 rad)


@FAST
@given(a=st.floats(min_value=-math.pi, max_value=math.pi, exclude_max=True))
def test_wrap_is_identity_on_its_range(a: float) -> None:
    assert abs(wrap(a) - a) <= 4.5e-16 or angle_diff(wrap(a), a) <= 1e-15


def test_wrap_just_below_minus_pi() -> None:
    assert wrap(NEXT_BELOW_MINUS_PI) < math.pi


# --------------------------------------------------------------------------- lookahead


@FAST
@given(
    y=st.floats(-1e4, 1e4),
    d_min=st.floats(0.5, 30.0),
    d_chi=st.floats(0.0, 30.0),
    sigma=st.floats(0.0, 6.0),
    y0=st.sampled_from([0.0, 0.05, 0.5]),
)
def test_lookahead_bounds(y: float, d_min: float, d_chi: float, sigma: float, y0: float) -> None:
    cfg = GuidanceConfig(delta_min_m=d_min, delta_chi_m=d_chi, sigma=sigma, rho_smoothing_m=y0)
    delta, h_prime = lookahead(cfg, y)
    assert d_min <= delta <= d_min + d_chi
    # h' = d(y/Delta)/dy is positive and at most 1/Delta_min + (bounded correction).
    assert math.isfinite(h_prime) and h_prime > 0.0
    assert lookahead(cfg, -y) == (delta, h_prime)  # even in y_e
    d0, h0 = lookahead(cfg, 0.0)
    assert d0 == pytest.approx(d_min + d_chi, rel=1e-15)  # Delta(0) = Delta_min + Delta_chi
    # h'(0) = 1/Delta(0) (docs/method.md §4.5)
    assert h0 == pytest.approx(1.0 / (d_min + d_chi), rel=1e-15)


def test_lookahead_method_figures() -> None:
    # docs/method.md §4.1 with the paper's 6 / 8 / 3: 10.1 m at 5 cm, 12.5 m at 5 mm, < 0.4 m above
    # Delta_min beyond 1 m.
    assert lookahead(PAPER_ALG2, 0.05)[0] == pytest.approx(10.1, abs=0.05)
    assert lookahead(PAPER_ALG2, -0.005)[0] == pytest.approx(12.5, abs=0.05)
    assert lookahead(PAPER_ALG2, 1.0)[0] == pytest.approx(6.0 + 8.0 * math.exp(-3.0), rel=1e-12)
    assert lookahead(PAPER_ALG2, 1.0)[0] - 6.0 < 0.4
    assert lookahead(PAPER_ALG2, 0.0)[0] == 14.0
    # The smooth rho: rho = (y^2 + y0^2)^(1/4) - y0^(1/2).
    y, y0 = 0.3, 0.05
    rho = (y * y + y0 * y0) ** 0.25 - math.sqrt(y0)
    assert lookahead(SMOOTH, y)[0] == pytest.approx(6.0 + 8.0 * math.exp(-3.0 * rho), rel=1e-12)
    assert lookahead(SMOOTH, 0.0)[0] == 14.0


def h_of(cfg: GuidanceConfig, y: float) -> float:
    return y / lookahead(cfg, y)[0]


@FAST
@given(
    y=st.floats(1e-3, 50.0),
    sign=st.sampled_from([-1.0, 1.0]),
    cfg=st.sampled_from([PAPER_ALG2, SMOOTH, dataclasses.replace(SMOOTH, sigma=1.0)]),
)
def test_lookahead_h_prime_matches_finite_difference(
    y: float, sign: float, cfg: GuidanceConfig
) -> None:
    y *= sign
    step = 1e-4 * abs(y)
    fd = (h_of(cfg, y + step) - h_of(cfg, y - step)) / (2.0 * step)
    # Central difference: truncation ~ (1e-4)^2 relative (h''' ~ |y|^(-3/2) y^2), round-off ~1e-11.
    assert lookahead(cfg, y)[1] == pytest.approx(fd, rel=2e-6)


def test_lookahead_h_prime_paper_rho_near_zero() -> None:
    # h' is continuous at 0 with the paper's rho (h'' is not, docs/method.md §4.5): h'(y) -> 1/14.
    for y in (1e-6, 1e-8, -1e-10):
        assert lookahead(PAPER_ALG2, y)[1] == pytest.approx(1.0 / 14.0, abs=0.01)


@FAST
@given(y=st.floats(-1e3, 1e3), d_min=st.floats(0.5, 30.0))
def test_fixed_lookahead(y: float, d_min: float) -> None:
    cfg = GuidanceConfig(delta_min_m=d_min, delta_chi_m=0.0)
    assert lookahead(cfg, y) == (d_min, 1.0 / d_min)


# --------------------------------------------------------------------------- guide() outputs

finite = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def nav_states(draw: st.DrawFn, path: Path) -> tuple[NavState, float]:
    """A NavState near `path`, and a path parameter w possibly off its projection."""
    w0 = draw(st.floats(path.w_start - 50.0, path.w_end + 50.0))
    y_e = draw(st.floats(-200.0, 200.0))
    x_e = draw(st.floats(-20.0, 20.0))
    psi = draw(st.floats(-math.pi, math.pi))
    u = draw(st.floats(-0.5, 6.0))
    v_b = draw(st.floats(-2.0, 2.0))
    r = draw(st.floats(-1.5, 1.5))
    cur = draw(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)))
    nav = nav_at(path, w0, y_e, x_e=x_e, psi=psi, u=u, v_b=v_b, r=r, current=cur)
    return nav, w0


guidance_configs = st.builds(
    GuidanceConfig,
    delta_min_m=st.floats(1.0, 20.0),
    delta_chi_m=st.floats(0.0, 10.0),
    sigma=st.floats(0.0, 5.0),
    rho_smoothing_m=st.sampled_from([0.0, 0.05]),
    gamma=st.sampled_from([0.0, 0.0009, 0.002, 0.005, 0.1]),
    anti_windup=st.booleans(),
    sideslip_feedforward=st.just("off"),
)


@FAST
@given(
    data=st.data(),
    cfg=guidance_configs,
    which=st.sampled_from(["line", "spline"]),
    beta_frac=st.floats(-1.0, 1.0),
)
def test_guide_output_bounds(
    data: st.DataObject, cfg: GuidanceConfig, which: str, beta_frac: float
) -> None:
    path: Path = StraightPath((-200.0, 30.0), (300.0, -40.0)) if which == "line" else paper_path()
    nav, w = data.draw(nav_states(path))
    beta_hat = beta_frac * cfg.beta_max_rad
    g = run_guide(cfg, path, nav, w, beta_hat)
    assert math.isfinite(g.psi_d_rad)
    assert -math.pi <= g.psi_d_rad <= math.pi
    # Sideslip feed-forward off: psi_d - gamma_p = -atan(.) lies in the atan range (1e-12 slack).
    assert abs(wrap(g.psi_d_rad - g.gamma_p_rad)) <= math.pi / 2 + 1e-12
    assert math.isfinite(g.psi_d_dot_rad_s)
    assert math.isfinite(g.w_dot) and math.isfinite(g.beta_hat_dot)
    # It is exactly the law of docs/method.md §4.2.
    f = path.frame(w)
    x_e, y_e = errors(f, nav.x_m, nav.y_m)
    assert (g.x_e_m, g.y_e_m) == (x_e, y_e)
    delta = lookahead(cfg, y_e)[0]
    assert g.lookahead_m == delta
    expected = f.gamma_p_rad - math.atan(y_e / delta + beta_hat)
    assert angle_diff(g.psi_d_rad, expected) < 1e-12
    # w_dot = (v_g.t + k_s x_e)/|p'| (docs/method.md §3.2), 1e-12 relative.
    c, s = math.cos(f.gamma_p_rad), math.sin(f.gamma_p_rad)
    v_t = nav.vg_x_mps * c + nav.vg_y_mps * s
    assert g.w_dot == pytest.approx((v_t + cfg.k_s * x_e) / f.ds_dw, rel=1e-12, abs=1e-12)


@FAST
@given(
    data=st.data(),
    heading=st.floats(-math.pi, math.pi),
    k_s=st.floats(0.0, 3.0),
)
def test_w_dot_on_straight_path(data: st.DataObject, heading: float, k_s: float) -> None:
    path = StraightPath(
        (10.0, -5.0), (10.0 + 500 * math.cos(heading), -5 + 500 * math.sin(heading))
    )
    nav, w = data.draw(nav_states(path))
    cfg = GuidanceConfig(k_s=k_s, sideslip_feedforward="off")
    g = run_guide(cfg, path, nav, w)
    # On a line |p'| = 1 and x_e = s_nav - w, so w_dot = v_g.t + k_s (s_nav - w) (1e-9 abs).
    s_nav = path.nearest(nav.x_m, nav.y_m)
    v_t = nav.vg_x_mps * math.cos(heading) + nav.vg_y_mps * math.sin(heading)
    assert g.w_dot == pytest.approx(v_t + k_s * (s_nav - w), abs=1e-9)
    assert g.kappa_per_m == 0.0


@SLOW
@given(
    w0=st.floats(20.0, 640.0),
    y_e=st.floats(0.05, 9.0),
    sign=st.sampled_from([-1.0, 1.0]),
    x_e=st.floats(-3.0, 3.0),
    psi_off=st.floats(-1.2, 1.2),
    u=st.floats(0.3, 4.0),
    beta_frac=st.floats(-0.9, 0.9),
    cfg=st.sampled_from(
        [PAPER_ALG2, SMOOTH, GuidanceConfig(delta_chi_m=0.0), GuidanceConfig(gamma=0.05)]
    ),
    which=st.sampled_from(["line", "spline"]),
)
def test_psi_d_dot_matches_time_derivative(
    w0: float,
    y_e: float,
    sign: float,
    x_e: float,
    psi_off: float,
    u: float,
    beta_frac: float,
    cfg: GuidanceConfig,
    which: str,
) -> None:
    """Analytic psi_d_dot (docs/method.md §4.5) against a central difference along the motion."""
    cfg = dataclasses.replace(cfg, sideslip_feedforward="off")
    path: Path = StraightPath((0.0, 0.0), (700.0, 300.0)) if which == "line" else paper_path()
    f0 = path.frame(w0)
    nav0 = nav_at(path, w0, sign * y_e, x_e=x_e, psi=f0.gamma_p_rad + psi_off, u=u,
                  current=(0.1, -0.2))  # fmt: skip
    b0 = beta_frac * cfg.beta_max_rad
    g0 = run_guide(cfg, path, nav0, w0, b0)

    def psi_d(t: float) -> float:
        nav = dataclasses.replace(
            nav0, x_m=nav0.x_m + t * nav0.vg_x_mps, y_m=nav0.y_m + t * nav0.vg_y_mps
        )
        return run_guide(cfg, path, nav, w0 + t * g0.w_dot, b0 + t * g0.beta_hat_dot).psi_d_rad

    dt = 1e-4
    fd = math.remainder(psi_d(dt) - psi_d(-dt), 2.0 * math.pi) / (2.0 * dt)
    # O(dt^2) truncation, round-off ~1e-12/dt; 1e-6 rad/s + 1e-5 relative.
    assert g0.psi_d_dot_rad_s == pytest.approx(fd, rel=1e-5, abs=1e-6)


def test_psi_d_dot_includes_model_feedforward_rate() -> None:
    """psi_d_dot includes beta_ff_dot of the model feed-forward state (docs/method.md §4.5)."""
    cfg = GuidanceConfig(sideslip_feedforward="model")
    path = paper_path()
    w0 = 353.0
    nav0 = nav_at(path, w0, 1.0, u=3.0)
    v_ff0 = 0.3
    g0 = run_guide(cfg, path, nav0, w0, v_b_ff=v_ff0)

    def psi_d(t: float) -> float:
        nav = dataclasses.replace(
            nav0, x_m=nav0.x_m + t * nav0.vg_x_mps, y_m=nav0.y_m + t * nav0.vg_y_mps
        )
        return run_guide(
            cfg, path, nav, w0 + t * g0.w_dot, t * g0.beta_hat_dot,
            v_b_ff=v_ff0 + t * g0.v_b_ff_dot_mps2,
        ).psi_d_rad  # fmt: skip

    dt = 1e-4
    fd = (psi_d(dt) - psi_d(-dt)) / (2.0 * dt)
    assert g0.psi_d_dot_rad_s == pytest.approx(fd, rel=1e-5, abs=1e-6)


def test_guide_feedforward_modes() -> None:
    path = paper_path()
    w = 353.0
    nav = nav_at(path, w, 2.0, u=2.0, v_b=0.3)
    base = dataclasses.replace(PAPER_ALG2, gamma=0.0)
    f = path.frame(w)
    delta = lookahead(base, 2.0)[0]
    atan_e = math.atan(2.0 / delta + 0.1)
    # measured: beta_ff = atan2(v_b_ff, max(u, 0.5)) (docs/method.md §4.2), 1e-12 rad.
    g = run_guide(dataclasses.replace(base, sideslip_feedforward="measured"), path, nav, w, 0.1,
                  v_b_ff=0.4)  # fmt: skip
    assert angle_diff(g.psi_d_rad, f.gamma_p_rad - math.atan2(0.4, 2.0) - atan_e) < 1e-12
    # model: beta_ff = atan2(v_ff, u) of the model state, whose rate is the zero dynamics driven
    # by the path's turn rate: v_ff_dot = X(u) gamma_p_dot + Y v_ff (docs/method.md §2.4).
    g = run_guide(dataclasses.replace(base, sideslip_feedforward="model"), path, nav, w, 0.1,
                  v_b_ff=0.4)  # fmt: skip
    gamma_p_dot = f.kappa_per_m * f.ds_dw * g.w_dot
    assert angle_diff(g.psi_d_rad, f.gamma_p_rad - math.atan2(0.4, 2.0) - atan_e) < 1e-12
    expected_rate = vessel().X(2.0) * gamma_p_dot + vessel().Y(2.0) * 0.4
    assert g.v_b_ff_dot_mps2 == pytest.approx(expected_rate, rel=1e-12)
    # Its fixed point is the steady-turn sideslip -X gamma_p_dot / Y, which in a right turn
    # (kappa < 0 here) points out of the turn: -X/Y < 0 at u = 2 (X = -1.52, Y = -0.207).
    v_ss = -vessel().X(2.0) * gamma_p_dot / vessel().Y(2.0)
    assert gamma_p_dot < 0.0 and v_ss > 0.0


# --------------------------------------------------------------------------- anti-windup


def raw_update(cfg: GuidanceConfig, U: float, y_e: float, beta_hat: float) -> float:
    delta = lookahead(cfg, y_e)[0]
    return cfg.gamma * U * delta * y_e / math.sqrt(delta**2 + (y_e + delta * beta_hat) ** 2)


@FAST
@given(
    y_e=st.floats(-30.0, 30.0),
    beta_hat=st.floats(-0.6, 0.6),
    u=st.floats(0.0, 5.0),
    v_b=st.floats(-1.0, 1.0),
    gamma=st.floats(1e-4, 0.5),
    gate=st.floats(0.5, 20.0),
    beta_max=st.floats(0.05, 0.5),
    saturated=st.booleans(),
    freeze=st.booleans(),
)
def test_anti_windup_projection_gate_and_freeze(
    y_e: float,
    beta_hat: float,
    u: float,
    v_b: float,
    gamma: float,
    gate: float,
    beta_max: float,
    saturated: bool,
    freeze: bool,
) -> None:
    path = StraightPath((0.0, 0.0), (500.0, 0.0))
    nav = nav_at(path, 100.0, y_e, u=u, v_b=v_b)
    cfg = dataclasses.replace(
        PAPER_ALG2, gamma=gamma, y_gate_m=gate, beta_max_rad=beta_max,
        freeze_when_torque_saturated=freeze, sideslip_feedforward="off",
    )  # fmt: skip
    raw = raw_update(cfg, math.hypot(u, v_b), y_e, beta_hat)
    off = run_guide(dataclasses.replace(cfg, anti_windup=False), path, nav, 100.0, beta_hat)
    on = run_guide(cfg, path, nav, 100.0, beta_hat, torque_saturated=saturated)
    if not (freeze and saturated):
        assert off.beta_hat_dot == pytest.approx(raw, rel=1e-12, abs=1e-300)  # paper eq. (29)
    got = on.beta_hat_dot
    if freeze and saturated:
        assert got == 0.0
    elif abs(y_e) >= gate:
        assert got == 0.0  # gate
    elif beta_hat >= beta_max and raw > 0.0:
        assert got == 0.0  # projection: no outward push at the upper bound
    elif beta_hat <= -beta_max and raw < 0.0:
        assert got == 0.0  # ... nor at the lower bound
    else:
        assert got == off.beta_hat_dot  # inside, or pointing back inwards: untouched
    # Anti-windup never changes psi_d or the other outputs.
    assert on.psi_d_rad == off.psi_d_rad and on.w_dot == off.w_dot


def test_freeze_applies_without_anti_windup_and_can_be_disabled() -> None:
    path = StraightPath((0.0, 0.0), (500.0, 0.0))
    nav = nav_at(path, 100.0, 2.0, u=2.0)
    cfg = dataclasses.replace(PAPER_ALG2, gamma=0.01, anti_windup=False)
    assert run_guide(cfg, path, nav, 100.0, torque_saturated=True).beta_hat_dot == 0.0
    no_freeze = dataclasses.replace(cfg, freeze_when_torque_saturated=False)
    assert run_guide(no_freeze, path, nav, 100.0, torque_saturated=True).beta_hat_dot > 0.0


@st.composite
def nav_sequences(draw: st.DrawFn) -> list[NavState]:
    path = paper_path()
    n = draw(st.integers(50, 200))
    w0 = draw(st.floats(-20.0, 690.0))
    y_bias = draw(st.floats(-12.0, 12.0))
    states = []
    for _ in range(n):
        w = w0 + draw(st.floats(-5.0, 5.0))
        y_e = y_bias + draw(st.floats(-3.0, 3.0))
        psi = draw(st.floats(-math.pi, math.pi))
        u = draw(st.floats(0.0, 4.0))
        v_b = draw(st.floats(-1.0, 1.0))
        r = draw(st.floats(-1.0, 1.0))
        states.append(nav_at(path, w, y_e, psi=psi, u=u, v_b=v_b, r=r, current=(0.1, 0.15)))
    return states


@SLOW
@given(
    navs=nav_sequences(),
    gamma=st.sampled_from([0.002, 0.05, 1.0]),
    feedforward=st.sampled_from(["model", "measured", "off"]),
    torque_limit=st.sampled_from([None, 5.0, 40.0]),
    ref_model=st.booleans(),
    u_mission=st.floats(0.5, 3.0),
)
@pytest.mark.slow
def test_autopilot_keeps_beta_hat_bounded_and_outputs_finite(
    navs: list[NavState],
    gamma: float,
    feedforward: str,
    torque_limit: float | None,
    ref_model: bool,
    u_mission: float,
) -> None:
    gcfg = GuidanceConfig(gamma=gamma, anti_windup=True, sideslip_feedforward=feedforward)
    ccfg = ControlConfig(
        limits=LimitsConfig(max_yaw_moment_nm=torque_limit, max_surge_force_n=20.0),
        reference_model=ReferenceModelConfig(enabled=ref_model),
    )
    ap = Autopilot(vessel(), paper_path(), AutopilotConfig(guidance=gcfg, control=ccfg))
    for i, nav in enumerate(navs):
        out = ap.tick(nav, 0.05 * i, u_mission)
        assert abs(out.beta_hat) <= gcfg.beta_max_rad  # exactly, no slack
        assert abs(ap.beta_hat) <= gcfg.beta_max_rad
        for fld in dataclasses.fields(out):
            value = getattr(out, fld.name)
            if isinstance(value, float):
                assert math.isfinite(value), fld.name
        assert abs(out.surge_force_n) <= 20.0
        if torque_limit is not None:
            assert abs(out.yaw_moment_nm) <= torque_limit


def test_autopilot_beta_hat_sits_on_the_bound() -> None:
    """A constant 5 m offset with a large gain drives beta_hat onto +beta_max and keeps it there."""
    path = paper_path()
    gcfg = GuidanceConfig(gamma=0.5, sideslip_feedforward="off")
    ap = Autopilot(vessel(), path, AutopilotConfig(guidance=gcfg))
    hits = 0
    for i in range(200):
        # The boat is held 5 m to the +n side while the path parameter follows it.
        nav = nav_at(path, 100.0 + 0.1 * i, 5.0, u=2.0)
        ap.tick(nav, 0.05 * i, 2.0)
        assert 0.0 <= ap.beta_hat <= gcfg.beta_max_rad
        hits += ap.beta_hat == gcfg.beta_max_rad
    assert hits > 150
    # Without anti-windup the same run winds past the bound.
    ap2 = Autopilot(
        vessel(), path, AutopilotConfig(guidance=dataclasses.replace(gcfg, anti_windup=False))
    )
    for i in range(200):
        ap2.tick(nav_at(path, 100.0 + 0.1 * i, 5.0, u=2.0), 0.05 * i, 2.0)
    assert ap2.beta_hat > 2.0 * gcfg.beta_max_rad


# --------------------------------------------------------------------------- adaptation sign


@FAST
@given(
    y_e=st.floats(1e-3, 9.9),
    u=st.floats(0.1, 5.0),
    beta_hat=st.floats(-0.24, 0.24),
    heading=st.floats(-math.pi, math.pi),
    cfg=st.sampled_from([PAPER_ALG2, SMOOTH, GuidanceConfig(), GuidanceConfig(delta_chi_m=0)]),
)
def test_adaptation_sign(
    y_e: float, u: float, beta_hat: float, heading: float, cfg: GuidanceConfig
) -> None:
    # docs/method.md §4.3: beta_hat_dot has the sign of y_e (gamma U Delta > 0).
    path = StraightPath((0.0, 0.0), (500.0 * math.cos(heading), 500.0 * math.sin(heading)))
    for sign in (1.0, -1.0):
        nav = nav_at(path, 50.0, sign * y_e, u=u)
        g = run_guide(cfg, path, nav, 50.0, beta_hat)
        assert g.beta_hat_dot * sign > 0.0
        # gamma = 0: plain LOS, no integral.
        g0 = run_guide(dataclasses.replace(cfg, gamma=0.0), path, nav, 50.0, beta_hat)
        assert g0.beta_hat_dot == 0.0
        # A positive estimate steers further towards -n: psi_d decreases with beta_hat.
        g1 = run_guide(cfg, path, nav, 50.0, beta_hat + 0.01)
        assert wrap(g1.psi_d_rad - g.psi_d_rad) < 0.0


def test_adaptation_sign_along_x() -> None:
    path = StraightPath((0.0, 0.0), (100.0, 0.0))
    g = run_guide(GuidanceConfig(), path, nav_at(path, 10.0, 2.0, u=1.5), 10.0)
    assert g.y_e_m == 2.0 and g.beta_hat_dot > 0.0
    assert g.psi_d_rad < 0.0  # on the +y side it steers towards -y


# --------------------------------------------------------------------------- baselines


def simulate_kinematic(
    cfg: GuidanceConfig,
    path: Path,
    y0: float,
    U: float,
    current: tuple[float, float],
    t_end: float,
    dt: float = 0.02,
) -> tuple[float, float]:
    """Perfect heading (psi = psi_d), v_b = 0, RK2 on (x, y, w, beta_hat) -> (y_e, beta_hat)."""
    f = path.frame(0.0)
    x = f.x_m - y0 * math.sin(f.gamma_p_rad)
    y = f.y_m + y0 * math.cos(f.gamma_p_rad)
    w = path.nearest(x, y)
    b = 0.0

    def rates(x: float, y: float, w: float, b: float) -> tuple[float, ...]:
        nav0 = NavState(x, y, 0.0, U, 0.0, 0.0, 0.0, 0.0)
        psi = run_guide(cfg, path, nav0, w, b).psi_d_rad
        vx, vy = U * math.cos(psi) + current[0], U * math.sin(psi) + current[1]
        nav = NavState(x, y, psi, U, 0.0, 0.0, vx, vy, *current)
        g = run_guide(cfg, path, nav, w, b)
        return vx, vy, g.w_dot, g.beta_hat_dot

    for _ in range(int(t_end / dt)):
        k1 = rates(x, y, w, b)
        k2 = rates(x + dt * k1[0], y + dt * k1[1], w + dt * k1[2], b + dt * k1[3])
        x += 0.5 * dt * (k1[0] + k2[0])
        y += 0.5 * dt * (k1[1] + k2[1])
        w += 0.5 * dt * (k1[2] + k2[2])
        b += 0.5 * dt * (k1[3] + k2[3])
    return errors(path.frame(w), x, y)[1], b


@FAST
@given(
    heading=st.floats(-math.pi, math.pi),
    U=st.floats(0.5, 5.0),
    vn_frac=st.floats(-0.9, 0.9),
    v_t=st.floats(-0.5, 0.5),
    delta=st.floats(2.0, 20.0),
)
def test_plain_los_steady_offset_fixed_point(
    heading: float, U: float, vn_frac: float, v_t: float, delta: float
) -> None:
    """psi_d = gamma_p - asin(V_n/U) exactly at y_e = Delta tan(asin(V_n/U)) (docs/method.md
    §4.4)."""
    cfg = dataclasses.replace(PLAIN_LOS, delta_min_m=delta)
    path = StraightPath((5.0, 7.0), (5.0 + 900 * math.cos(heading), 7 + 900 * math.sin(heading)))
    V_n = vn_frac * U
    c, s = math.cos(heading), math.sin(heading)
    current = (v_t * c - V_n * s, v_t * s + V_n * c)
    crab = math.asin(V_n / U)
    y_ss = delta * math.tan(crab)
    psi = heading - crab
    nav = nav_at(path, 100.0, y_ss, psi=psi, u=U, current=current)
    g = run_guide(cfg, path, nav, 100.0)
    assert g.y_e_m == pytest.approx(y_ss, abs=1e-9)
    assert angle_diff(g.psi_d_rad, heading - crab) < 1e-9  # the fixed point, 1e-9 rad
    assert g.beta_hat_dot == 0.0
    # With the boat on that heading the ground track is parallel to the path: no drift.
    v_n = -nav.vg_x_mps * s + nav.vg_y_mps * c
    assert abs(v_n) < 1e-9


def test_plain_los_scenario_a_offset_and_convergence() -> None:
    """Scenario (a): U = 3, current 0.2 m/s towards 30 deg, Delta = 8 -> y_ss = 0.267 m."""
    current = (0.2 * math.cos(math.radians(30)), 0.2 * math.sin(math.radians(30)))
    y_ss = 8.0 * math.tan(math.asin(0.1 / 3.0))
    assert y_ss == pytest.approx(0.267, abs=5e-4)  # docs/method.md §4.4
    path = StraightPath((-200.0, 0.0), (3000.0, 0.0))
    y_e, b = simulate_kinematic(PLAIN_LOS, path, -10.0, 3.0, current, 120.0)
    # Converges to the steady offset, on the side the current pushes to (+n), 1 mm.
    assert y_e == pytest.approx(y_ss, abs=1e-3)
    assert b == 0.0


@pytest.mark.parametrize("cfg", [GuidanceConfig(sideslip_feedforward="off"), PAPER_ALG2])
def test_ilos_removes_the_offset(cfg: GuidanceConfig) -> None:
    """With the integral term y_e -> 0 and beta_hat -> tan(asin(V_n/U)) (docs/method.md §4.3)."""
    cfg = dataclasses.replace(cfg, sideslip_feedforward="off", gamma=0.005)
    current = (0.2 * math.cos(math.radians(30)), 0.2 * math.sin(math.radians(30)))
    path = StraightPath((-200.0, 0.0), (3000.0, 0.0))
    y_e, b = simulate_kinematic(cfg, path, -3.0, 3.0, current, 250.0)
    assert abs(y_e) < 2e-3  # 2 mm
    assert b == pytest.approx(math.tan(math.asin(0.1 / 3.0)), abs=1e-3)


@pytest.mark.parametrize(("filter_s", "keeps_speed"), [(1.0, True), (0.0, False)])
def test_speed_envelope_ignores_yaw_rate_noise_when_filtered(
    filter_s: float, keeps_speed: bool
) -> None:
    """At 10 kn this hull's torque budget (40 N m) sustains only ~0.04 rad/s, so docs/method.md
    §5.4-5's envelope on the measured |r| cuts the speed on every small heading correction and on
    gyro noise; its low-passed |r| does not, while a sustained turn still counts."""
    ctl = ControlConfig(
        limits=LimitsConfig(max_surge_force_n=30.0, max_yaw_moment_nm=40.0),
        envelope_rate_filter_s=filter_s,
    )
    pilot = Autopilot(
        vessel(), StraightPath((0.0, 0.0), (5000.0, 0.0)), AutopilotConfig(control=ctl)
    )
    u_d = 5.144
    out = None
    for k in range(200):  # 10 s of +-0.08 rad/s yaw-rate chatter on a straight course
        r = 0.08 if k % 2 else -0.08
        out = pilot.tick(nav_at(StraightPath((0.0, 0.0), (5000.0, 0.0)), 10.0 + 5 * k * 0.05,
                                0.0, u=u_d, r=r), 0.05 * k, u_d)  # fmt: skip
    assert out is not None
    assert (out.u_cmd_mps > 0.95 * u_d) == keeps_speed, out.u_cmd_mps
    # A sustained turn at that rate still slows the boat, filtered or not.
    for k in range(200, 400):
        out = pilot.tick(nav_at(StraightPath((0.0, 0.0), (5000.0, 0.0)), 10.0 + 5 * k * 0.05,
                                0.0, u=u_d, r=0.08), 0.05 * k, u_d)  # fmt: skip
    assert out.u_cmd_mps < 0.8 * u_d, out.u_cmd_mps


@pytest.mark.parametrize(("u_measured", "u_ref_start"), [(-3.1, 0.0), (0.0, 0.0), (4.0, 4.0)])
def test_engaging_starts_the_speed_reference_from_the_forward_speed_only(
    u_measured: float, u_ref_start: float
) -> None:
    """Re-engaging a boat that moves astern (in the rig, a restarted usv-onboard took over a hull
    that had spun out and read u = -3.1 m/s) must not start the rate-limited u_ref there: from
    -3.1 m/s at 0.5 m/s^2 it commanded full reverse thrust for 4.5 s. A boat moving ahead still
    gets a bumpless start from its measured speed."""
    ctl = ControlConfig(limits=LimitsConfig(max_surge_force_n=30.0, max_yaw_moment_nm=40.0))
    path = StraightPath((0.0, 0.0), (5000.0, 0.0))
    pilot = Autopilot(vessel(), path, AutopilotConfig(control=ctl))
    out = pilot.tick(nav_at(path, 100.0, 0.0, u=u_measured), 0.0, 5.144)
    assert out.u_ref_mps == pytest.approx(u_ref_start)
    if u_measured < 0.0:
        assert out.surge_force_n > 0.0  # braking the sternway, not driving it
    for k in range(1, 41):  # 2 s, the boat still moving as measured: u_ref only rises from there
        out = pilot.tick(nav_at(path, 100.0, 0.0, u=u_measured), 0.05 * k, 5.144)
        assert out.u_ref_mps >= u_ref_start
