"""hil.sensors: noise statistics, Gauss-Markov correlation, rates, dropouts, latency, seeding."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hil.plant import PlantState
from hil.sensors import (
    GaussMarkov,
    GnssMeasurement,
    GnssSensorConfig,
    GyroMeasurement,
    GyroSensorConfig,
    HeadingMeasurement,
    HeadingSensorConfig,
    SensorConfig,
    SensorSamples,
    SensorSuite,
)
from onboard.core.schema import ConfigError, build

Measurement = GnssMeasurement | HeadingMeasurement | GyroMeasurement

# A state that moves: the noise is measured against the exact kinematics, not against zero.
U, V, R = 2.0, 0.3, 0.05
CURRENT = (0.1, -0.2)


def moving_state(t_s: float) -> PlantState:
    """Constant u, v, r: a circle, written out exactly (not integrated)."""
    psi = 0.4 + R * t_s
    return PlantState(10.0 + 0.5 * t_s, -3.0 + 0.2 * t_s, psi, U, V, R)


def antenna_truth(
    st: PlantState, ax: float = 0.0, ay: float = 0.0
) -> tuple[float, float, float, float]:
    c, s = math.cos(st.psi_rad), math.sin(st.psi_rad)
    r = st.r_rad_s
    return (
        st.x_m + ax * c - ay * s,
        st.y_m + ax * s + ay * c,
        st.u_mps * c - st.v_mps * s + CURRENT[0] + r * (-ax * s - ay * c),
        st.u_mps * s + st.v_mps * c + CURRENT[1] + r * (ax * c - ay * s),
    )


def collect(cfg: SensorConfig, duration_s: float, dt_s: float = 0.01) -> Delivered:
    """Call the suite every dt_s along moving_state."""
    suite = SensorSuite(cfg)
    out: Delivered = []
    for k in range(round(duration_s / dt_s) + 1):
        t = k * dt_s
        out.append((t, suite.sample(t, moving_state(t), *CURRENT)))
    return out


Delivered = list[tuple[float, SensorSamples]]


def fixes_of(samples: Delivered) -> list[tuple[float, GnssMeasurement]]:
    """(delivery time, sample) pairs."""
    return [(t, m) for t, s in samples for m in s.fixes]


def headings_of(samples: Delivered) -> list[tuple[float, HeadingMeasurement]]:
    return [(t, m) for t, s in samples for m in s.headings]


def gyros_of(samples: Delivered) -> list[tuple[float, GyroMeasurement]]:
    return [(t, m) for t, s in samples for m in s.gyros]


def of_kind(samples: Delivered, kind: str) -> list[tuple[float, Measurement]]:
    out: list[tuple[float, Measurement]] = []
    if kind == "fixes":
        out.extend(fixes_of(samples))
    elif kind == "headings":
        out.extend(headings_of(samples))
    else:
        out.extend(gyros_of(samples))
    return out


QUIET = SensorConfig(
    gnss=GnssSensorConfig(pos_noise_m=0.0, gm_sigma_m=0.0, vel_noise_mps=0.0),
    heading=HeadingSensorConfig(noise_deg=0.0),
    gyro=GyroSensorConfig(noise_rad_s=0.0, bias_rad_s=0.0),
)


def test_noise_free_measurements_are_the_kinematics() -> None:
    cfg = dataclasses.replace(
        QUIET, gnss=dataclasses.replace(QUIET.gnss, antenna_x_m=0.6, antenna_y_m=-0.25)
    )
    samples = collect(cfg, 20.0)
    fixes = fixes_of(samples)
    assert len(fixes) == 101
    for _, f in fixes:
        assert isinstance(f, GnssMeasurement)
        truth = antenna_truth(moving_state(f.t_s), 0.6, -0.25)
        got = (f.north_m, f.east_m, f.vn_mps, f.ve_mps)
        assert got == pytest.approx(truth, abs=1e-12)
        assert f.fix_ok and f.sats == 12 and f.eph_m == 0.5
    for _, h in headings_of(samples):
        assert h.yaw_rad == pytest.approx(
            math.remainder(moving_state(h.t_s).psi_rad, 2 * math.pi),
            abs=1e-12,
        )
    for _, g in gyros_of(samples):
        assert g.yaw_rate_rad_s == pytest.approx(R, abs=1e-15)


def test_rates_and_epochs() -> None:
    samples = collect(SensorConfig(), 100.0)
    fixes, headings, gyros = (fixes_of(samples), headings_of(samples), gyros_of(samples))
    assert (len(fixes), len(headings), len(gyros)) == (501, 1001, 5001)
    # Without latency each sample is delivered at the call that took it, on its own grid.
    for period, ms in ((0.2, fixes), (0.1, headings), (0.02, gyros)):
        for t, m in ms:
            assert m.t_s == t
            assert abs(t / period - round(t / period)) < 1e-6


def test_late_calls_take_one_sample_never_a_burst() -> None:
    samples = collect(SensorConfig(), 10.0, dt_s=0.05)  # called at 20 Hz, gyro is 50 Hz
    assert len(gyros_of(samples)) == 201
    assert len(fixes_of(samples)) == 51


def test_white_noise_statistics() -> None:
    """Std within 10 % of the configured values over a long run (GNSS slow error off)."""
    cfg = SensorConfig(seed=7, gnss=GnssSensorConfig(gm_sigma_m=0.0))
    samples = collect(cfg, 1000.0, dt_s=0.02)
    err = np.array(
        [
            np.subtract((f.north_m, f.east_m, f.vn_mps, f.ve_mps), antenna_truth(moving_state(t)))
            for t, f in fixes_of(samples)
        ]
    )
    assert len(err) == 5001
    std = err.std(axis=0)
    assert std[:2] == pytest.approx([0.3, 0.3], rel=0.1)
    assert std[2:] == pytest.approx([0.05, 0.05], rel=0.1)
    assert np.abs(err.mean(axis=0)[:2]).max() < 0.03
    heading_err = np.array(
        [
            math.remainder(h.yaw_rad - moving_state(h.t_s).psi_rad, 2 * math.pi)
            for _, h in headings_of(samples)
        ]
    )
    assert heading_err.std() == pytest.approx(math.radians(0.5), rel=0.1)
    gyro = np.array([g.yaw_rate_rad_s for _, g in gyros_of(samples)])
    assert len(gyro) == 50001
    assert (gyro - R).std() == pytest.approx(0.005, rel=0.1)
    assert (gyro - R).mean() == pytest.approx(0.002, abs=1e-4)  # the constant bias


def _correlation_time_s(x: np.ndarray, dt_s: float) -> float:
    """From the lag-1 AR coefficient: a = exp(-dt/tau)."""
    a = float(np.dot(x[1:], x[:-1]) / np.dot(x[:-1], x[:-1]))
    return -dt_s / math.log(a)


def test_gauss_markov_process_statistics() -> None:
    gm = GaussMarkov(0.2, 60.0, np.random.default_rng(3), n=2)
    x = np.array([gm.step(0.2) for _ in range(200_000)])  # 40 000 s: 670 correlation times
    assert x.std(axis=0) == pytest.approx([0.2, 0.2], rel=0.1)
    for i in range(2):
        assert _correlation_time_s(x[:, i], 0.2) == pytest.approx(60.0, rel=0.2)
        rho_tau = float(np.dot(x[300:, i], x[:-300, i]) / np.dot(x[:, i], x[:, i]))
        assert rho_tau == pytest.approx(math.exp(-1.0), abs=0.06)  # autocorrelation at 60 s
    # Irregular steps keep the statistics: the exact discretisation.
    gm = GaussMarkov(1.0, 5.0, np.random.default_rng(4), n=1)
    steps = np.random.default_rng(5).uniform(0.01, 3.0, 50_000)
    y = np.array([gm.step(float(h))[0] for h in steps])
    assert y.std() == pytest.approx(1.0, rel=0.1)


def test_gnss_slow_error_through_the_suite() -> None:
    cfg = SensorConfig(
        seed=11,
        gnss=GnssSensorConfig(pos_noise_m=0.0, vel_noise_mps=0.0),
        heading=HeadingSensorConfig(rate_hz=0.01),
        gyro=GyroSensorConfig(rate_hz=0.01),
    )
    suite = SensorSuite(cfg)
    still = PlantState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    err = []
    for k in range(100_000):  # 20 000 s at 5 Hz
        for f in suite.sample(0.2 * k, still, 0.0, 0.0).fixes:
            err.append((f.north_m, f.east_m))
            assert (f.north_m, f.east_m) == suite.gnss_slow_error_m
    e = np.array(err)
    assert e.std(axis=0) == pytest.approx([0.2, 0.2], rel=0.1)
    for i in range(2):
        assert _correlation_time_s(e[:, i], 0.2) == pytest.approx(60.0, rel=0.25)


def test_same_seed_same_samples_and_streams_are_independent() -> None:
    a = collect(SensorConfig(seed=5), 30.0)
    b = collect(SensorConfig(seed=5), 30.0)
    c = collect(SensorConfig(seed=6), 30.0)
    assert a == b
    assert fixes_of(a) != fixes_of(c)
    # A Generator passed in works the same way.
    s1 = SensorSuite(SensorConfig(), np.random.default_rng(9))
    s2 = SensorSuite(SensorConfig(), np.random.default_rng(9))
    st = moving_state(0.0)
    assert s1.sample(0.0, st, *CURRENT) == s2.sample(0.0, st, *CURRENT)
    # Dropouts draw their own stream: the samples that survive carry the same noise.
    drop = dataclasses.replace(
        SensorConfig(seed=5),
        gnss=GnssSensorConfig(dropout_prob=0.5),
        gyro=GyroSensorConfig(dropout_prob=0.5),
    )
    d = collect(drop, 30.0)
    kept = {m.t_s: m for _, m in fixes_of(d)}
    full = {m.t_s: m for _, m in fixes_of(a)}
    assert 0 < len(kept) < len(full)
    assert all(full[t] == m for t, m in kept.items())
    assert headings_of(d) == headings_of(a)


def test_dropouts_and_outage_windows() -> None:
    cfg = SensorConfig(
        seed=2,
        gnss=GnssSensorConfig(dropout_prob=0.3, outages_s=((20.0, 30.0), (50.0, 51.0))),
        heading=HeadingSensorConfig(outages_s=((10.0, 12.0),)),
        gyro=GyroSensorConfig(dropout_prob=0.1),
    )
    samples = collect(cfg, 200.0)
    fix_t = [m.t_s for _, m in fixes_of(samples)]
    assert not any(20.0 <= t < 30.0 or 50.0 <= t < 51.0 for t in fix_t)
    epochs_up = 1001 - 50 - 5
    assert len(fix_t) / epochs_up == pytest.approx(0.7, abs=0.04)
    head_t = [m.t_s for _, m in headings_of(samples)]
    assert len(head_t) == 2001 - 20 and not any(10.0 <= t < 12.0 for t in head_t)
    assert len(gyros_of(samples)) / 10001 == pytest.approx(0.9, abs=0.01)


def test_no_fix_outage_mode() -> None:
    cfg = SensorConfig(gnss=GnssSensorConfig(outages_s=((2.0, 3.0),), outage_mode="no_fix"))
    samples = collect(cfg, 5.0)
    fixes = [m for _, m in fixes_of(samples)]
    bad = [f for f in fixes if not f.fix_ok]
    assert len(fixes) == 26 and len(bad) == 5
    assert all(2.0 <= f.t_s < 3.0 and math.isnan(f.north_m) and f.sats == 0 for f in bad)


def test_latency_delays_delivery_not_the_time_stamp() -> None:
    base = SensorConfig(seed=3)
    late = dataclasses.replace(
        base,
        gnss=GnssSensorConfig(latency_s=0.25),
        heading=HeadingSensorConfig(latency_s=0.05),
        gyro=GyroSensorConfig(latency_s=0.03),
    )
    a = collect(base, 20.0)
    b = collect(late, 20.0)
    for kind, delay, rate_hz in (("fixes", 0.25, 5), ("headings", 0.05, 10), ("gyros", 0.03, 50)):
        on_time, delayed = of_kind(a, kind), of_kind(b, kind)
        assert all(abs(t - m.t_s - delay) < 1e-6 for t, m in delayed)
        # Same measurements, just later (the ones still in flight at the end are missing).
        assert [m for _, m in delayed] == [m for _, m in on_time][: len(delayed)]
        assert len(on_time) - len(delayed) <= math.ceil(delay * rate_hz) + 1


def test_time_must_not_go_backwards() -> None:
    suite = SensorSuite(SensorConfig())
    st = moving_state(0.0)
    suite.sample(1.0, st, 0.0, 0.0)
    with pytest.raises(ValueError, match="backwards"):
        suite.sample(0.5, st, 0.0, 0.0)


def test_config_from_yaml_data() -> None:
    data = {
        "seed": 4,
        "gnss": {"rate_hz": 10, "outages_s": [[10, 20]], "outage_mode": "no_fix"},
        "heading": {"noise_deg": 1.0},
    }
    cfg = build(SensorConfig, data, "scenario.yaml", "sensors")
    assert cfg.gnss.rate_hz == 10.0 and cfg.gnss.outages_s == ((10.0, 20.0),)
    assert cfg.heading.noise_deg == 1.0 and cfg.gyro == GyroSensorConfig()
    with pytest.raises(ConfigError, match=r"sensors\.gnss\.outages_s: window"):
        build(SensorConfig, {"gnss": {"outages_s": [[5, 5]]}}, "scenario.yaml", "sensors")
    with pytest.raises(ConfigError, match=r"sensors\.gyro\.dropout_prob: must be <= 1"):
        build(SensorConfig, {"gyro": {"dropout_prob": 1.5}}, "scenario.yaml", "sensors")
