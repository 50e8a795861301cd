"""Sensor models: encoder quantisation, IMU kinematics and frames, int16 scaling/saturation, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from twiplab.sensors import (
    I16_MAX,
    I16_MIN,
    STANDARD_GRAVITY_M_S2,
    SensorModel,
    SensorParams,
    SensorScales,
    round_half_up,
    wrap_i32,
)

G = 9.81
NOISE_FREE = {"gyro_noise_std_rad_s": 0.0, "accel_noise_std_m_s2": 0.0, "mag_noise_std_uT": 0.0}


def noise_free(**kw: object) -> SensorModel:
    return SensorModel(SensorParams(**NOISE_FREE, **kw))  # type: ignore[arg-type]


def test_scales_from_full_scale_settings() -> None:
    s = SensorScales()
    assert (s.counts_per_rev, s.gyro_full_scale_dps, s.accel_full_scale_g, s.mag_full_scale_uT) == (
        1920,
        2000.0,
        4.0,
        4900.0,
    )
    assert s.rad_per_count == 2.0 * math.pi / 1920
    assert s.gyro_rad_s_per_count == pytest.approx(math.radians(2000.0 / 32768.0), rel=1e-15)
    assert s.accel_m_s2_per_count == pytest.approx(4.0 * 9.80665 / 32768.0, rel=1e-15)
    assert s.mag_uT_per_count == pytest.approx(4900.0 / 32768.0, rel=1e-15)
    # the device model uses exactly the scales a host would rebuild from DeviceInfo
    p = SensorParams(gyro_full_scale_dps=500.0, accel_full_scale_g=8.0, counts_per_rev=2048)
    assert SensorModel(p).scales == SensorScales(
        counts_per_rev=2048, gyro_full_scale_dps=500.0, accel_full_scale_g=8.0, mag_full_scale_uT=4900.0
    )
    assert s.gyro_to_rad_s((100, -3, 0)) == (100 * s.gyro_rad_s_per_count, -3 * s.gyro_rad_s_per_count, 0.0)
    with pytest.raises(ValueError, match="counts_per_rev"):
        SensorScales(counts_per_rev=0)
    with pytest.raises(ValueError, match="gyro_full_scale_dps"):
        SensorScales(gyro_full_scale_dps=-1.0)
    assert SensorScales(counts_per_rev=np.int64(1920)).counts_per_rev == 1920  # type: ignore[arg-type]


@given(st.integers(I16_MIN, I16_MAX))
def test_counts_to_units_and_back_is_exact(counts: int) -> None:
    s = SensorScales()
    c3 = (counts, -counts if counts > I16_MIN else counts, 0)
    assert s.gyro_to_counts(s.gyro_to_rad_s(c3)) == c3
    assert s.accel_to_counts(s.accel_to_m_s2(c3)) == c3
    assert s.mag_to_counts(s.mag_to_uT(c3)) == c3


@given(st.integers(-(2**31), 2**31 - 1))
def test_encoder_counts_to_angle_and_back_is_exact(counts: int) -> None:
    s = SensorScales()
    assert s.rad_to_encoder(s.encoder_to_rad(counts)) == counts


def test_round_half_up_and_wrap() -> None:
    assert [round_half_up(v) for v in (-1.5, -0.5, 0.49, 0.5, 2.5)] == [-1, 0, 0, 1, 3]
    assert wrap_i32(2**31) == -(2**31)
    assert wrap_i32(-(2**31) - 1) == 2**31 - 1
    assert wrap_i32(123) == 123


def test_upright_at_rest_reads_one_g_on_z_and_no_rotation() -> None:
    model = noise_free()
    gyro, accel, mag = model.imu_counts([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])
    s = model.scales
    assert gyro == (0, 0, 0)
    assert accel[0] == 0 and accel[1] == 0
    assert accel[2] == round(G / s.accel_m_s2_per_count) == 8195  # 9.81 / 9.80665 g
    assert s.accel_to_m_s2(accel)[2] == pytest.approx(G, abs=s.accel_m_s2_per_count / 2)
    assert accel[2] * s.accel_m_s2_per_count / STANDARD_GRAVITY_M_S2 == pytest.approx(1.0, abs=1e-3)
    # earth field: 20 µT along the heading (x), 40 µT down (−z)
    assert s.mag_to_uT(mag) == pytest.approx((20.0, 0.0, -40.0), abs=s.mag_uT_per_count / 2)


def test_upright_at_rest_with_noise_is_close() -> None:
    model = SensorModel(SensorParams(seed=3))
    s = model.scales
    gyros = np.array(
        [s.gyro_to_rad_s(model.imu_counts([0, 0, 0, 0], [0, 0, 0, 0]).gyro) for _ in range(2000)]
    )
    assert np.all(np.abs(gyros.mean(axis=0)) < 5e-4)
    assert gyros.std(axis=0) == pytest.approx([0.003] * 3, rel=0.1)


@pytest.mark.parametrize("theta", [0.4363, -0.3, 1.2, -math.pi / 2])
def test_tilted_at_rest_sees_gravity_components(theta: float) -> None:
    model = noise_free()
    s = model.scales
    # at rest: no wheel acceleration, no pitch rate or acceleration (wheel angle is irrelevant)
    gyro, accel, mag = model.imu_counts([3.0, 0.0, theta, 0.0], [0.0, 0.0, 0.0, 0.0])
    assert gyro == (0, 0, 0)
    half = s.accel_m_s2_per_count / 2 + 1e-12
    assert s.accel_to_m_s2(accel) == pytest.approx((-G * math.sin(theta), 0.0, G * math.cos(theta)), abs=half)
    # leaning forward (θ > 0) the specific force (pointing up) appears on −x
    if theta > 0:
        assert accel[0] < 0
    c, sn = math.cos(theta), math.sin(theta)
    expected_mag = (c * 20.0 + sn * 40.0, 0.0, sn * 20.0 - c * 40.0)
    assert s.mag_to_uT(mag) == pytest.approx(expected_mag, abs=s.mag_uT_per_count / 2 + 1e-12)


def test_gyro_reads_pitch_rate_on_y() -> None:
    model = noise_free(gyro_bias_rad_s=(0.01, -0.02, 0.0))
    s = model.scales
    rate = s.gyro_to_rad_s(model.imu_counts([0.0, 0.0, 0.2, 1.5], [0.0, 0.0, 1.5, 0.0]).gyro)
    assert rate == pytest.approx((0.01, 1.5 - 0.02, 0.0), abs=s.gyro_rad_s_per_count / 2 + 1e-12)


def _trajectory(t: float) -> tuple[list[float], list[float]]:
    th = 0.4 * math.exp(-t) * math.cos(6 * t)
    thd = 0.4 * math.exp(-t) * (-math.cos(6 * t) - 6 * math.sin(6 * t))
    thdd = 0.4 * math.exp(-t) * (12 * math.sin(6 * t) - 35 * math.cos(6 * t))
    psi, psid, psidd = 0.02 + t + 0.8 * math.sin(2 * t), 1 + 1.6 * math.cos(2 * t), -3.2 * math.sin(2 * t)
    return [psi, psid, th, thd], [psid, psidd, thd, thdd]


@pytest.mark.parametrize("t", [0.0, 0.13, 0.5, 1.1, 2.7])
def test_accelerometer_kinematics_match_numerical_differentiation(t: float) -> None:
    """f = a_imu − g in body axes, with a_imu from differentiating the IMU position twice."""
    p = SensorParams(imu_height_m=0.07, **NOISE_FREE)  # type: ignore[arg-type]
    model = SensorModel(p)
    h, r = p.imu_height_m, p.wheel_radius_m

    def position(tt: float) -> np.ndarray:
        x, _ = _trajectory(tt)
        return np.array([r * x[0] + h * math.sin(x[2]), 0.0, h * math.cos(x[2])])

    step = 1e-4
    a_world = (position(t + step) - 2 * position(t) + position(t - step)) / step**2
    f_world = a_world + np.array([0.0, 0.0, G])
    theta = _trajectory(t)[0][2]
    c, s = math.cos(theta), math.sin(theta)
    f_body = (c * f_world[0] - s * f_world[2], f_world[1], s * f_world[0] + c * f_world[2])
    _, accel, _ = model.imu_true(*_trajectory(t))
    assert accel == pytest.approx(f_body, abs=1e-5)


def test_counts_saturate_at_int16() -> None:
    model = noise_free()
    gyro, accel, _ = model.imu_counts([0.0, 0.0, 0.0, 100.0], [0.0, 1000.0, 100.0, 0.0])
    assert gyro[1] == I16_MAX  # 100 rad/s > 2000 dps = 34.9 rad/s
    assert accel[0] == I16_MAX  # 0.06·1000 = 60 m/s² > 4 g = 39.2 m/s²
    assert accel[2] == I16_MIN  # −h·θ̇² = −500 m/s²
    gyro, accel, _ = model.imu_counts([0.0, 0.0, 0.0, -100.0], [0.0, -1000.0, -100.0, 0.0])
    assert gyro[1] == I16_MIN and accel[0] == I16_MIN
    assert all(isinstance(v, int) for v in gyro + accel)


def test_same_seed_same_readings_other_seed_differs() -> None:
    def readings(seed: int) -> list[tuple[int, ...]]:
        model = SensorModel(SensorParams(seed=seed))
        out = []
        for k in range(3000):  # crosses the 1024-sample noise block boundary
            x, xd = _trajectory(k * 1e-3)
            g, a, m = model.imu_counts(x, xd)
            out.append(model.encoder_counts(x) + g + a + m)
        return out

    first = readings(7)
    assert readings(7) == first
    assert readings(8) != first
    model = SensorModel(SensorParams(seed=7))
    a = [model.imu_counts([0, 0, 0.1, 0], [0, 0, 0, 0]) for _ in range(5)]
    model.reset()
    assert [model.imu_counts([0, 0, 0.1, 0], [0, 0, 0, 0]) for _ in range(5)] == a


def test_encoder_one_revolution_is_1920_counts_and_quantised() -> None:
    model = SensorModel()
    assert model.encoder_counts([2 * math.pi, 0.0, 0.0, 0.0]) == (1920, 1920)
    assert model.encoder_counts([-2 * math.pi, 0.0, 0.0, 0.0]) == (-1920, -1920)
    q = 2 * math.pi / 1920
    assert model.encoder_counts([0.49 * q, 0, 0, 0]) == (0, 0)
    assert model.encoder_counts([0.51 * q, 0, 0, 0]) == (1, 1)
    assert model.encoder_counts([-0.51 * q, 0, 0, 0]) == (-1, -1)
    for angle in np.linspace(-7.0, 7.0, 1001):
        left, _ = model.encoder_counts([float(angle), 0.0, 0.0, 0.0])
        assert abs(left * q - angle) <= q / 2 + 1e-12


def test_encoder_measures_wheel_relative_to_body() -> None:
    model = SensorModel()
    q = 2 * math.pi / 1920
    # body tilts forward, wheel stays put on the ground: the encoder sees the wheel turn backwards
    left, right = model.encoder_counts([0.0, 0.0, 0.3, 0.0])
    assert left == right == round(-0.3 / q)
    # wheel and body turn together: no relative motion
    assert model.encoder_counts([0.3, 0.0, 0.3, 0.0]) == (0, 0)
    assert model.encoder_angle([1.0, 0.0, 0.25, 0.0]) == 0.75


def test_encoder_offsets_and_int32_wrap() -> None:
    model = SensorModel(SensorParams(encoder_offset_left_counts=5, encoder_offset_right_counts=-(2**31)))
    left, right = model.encoder_counts([2 * math.pi, 0.0, 0.0, 0.0])
    assert left == 1925
    assert right == 1920 - 2**31
    left, right = model.encoder_counts([-2 * math.pi, 0.0, 0.0, 0.0])
    assert right == 2**31 - 1920  # wrapped like a 32-bit hardware counter


def test_param_validation() -> None:
    with pytest.raises(ValueError, match="gyro_bias_rad_s"):
        SensorParams(gyro_bias_rad_s=(0.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="accel_noise_std_m_s2"):
        SensorParams(accel_noise_std_m_s2=-1.0)
    with pytest.raises(ValueError, match="counts_per_rev"):
        SensorParams(counts_per_rev=-5)
    assert SensorParams(earth_field_world_uT=[1, 2, 3]).earth_field_world_uT == (1.0, 2.0, 3.0)  # type: ignore[arg-type]


def _former_stream(
    params: SensorParams, inputs: list[tuple[float, float, float, float]]
) -> list[tuple[int, ...]]:
    """The IMU counts as each sample computed them before the noise was precomputed per block: 9 normals of
    the seeded generator per sample (gyro x y z, accel x y z, mag x y z), each value (true + bias + std ·
    normal) / lsb, rounded half up, saturated, NaN → 0."""
    normals = np.random.default_rng(params.seed).standard_normal(9 * 1024 * 3).tolist()
    sc = params.scales
    h, g, radius = params.imu_height_m, params.gravity_m_s2, params.wheel_radius_m
    bx, by, bz = params.earth_field_world_uT

    def counted(value: float, lsb: float) -> int:
        v = value / lsb
        return 0 if v != v else I16_MAX if v >= I16_MAX else I16_MIN if v <= I16_MIN else math.floor(v + 0.5)

    out = []
    for k, (theta, rate, wheel_accel, pitch_accel) in enumerate(inputs):
        n = normals[9 * k : 9 * k + 9]
        s, c = math.sin(theta), math.cos(theta)
        linear = radius * wheel_accel
        true = (
            (0.0, rate, 0.0),
            (c * linear + h * pitch_accel - g * s, 0.0, s * linear - h * rate * rate + g * c),
            (c * bx - s * bz, by, s * bx + c * bz),
        )
        biases = (params.gyro_bias_rad_s, params.accel_bias_m_s2, params.mag_bias_uT)
        stds = (params.gyro_noise_std_rad_s, params.accel_noise_std_m_s2, params.mag_noise_std_uT)
        lsbs = (sc.gyro_rad_s_per_count, sc.accel_m_s2_per_count, sc.mag_uT_per_count)
        out.append(
            tuple(
                counted(true[v][a] + biases[v][a] + stds[v] * n[3 * v + a], lsbs[v])
                for v in range(3)
                for a in range(3)
            )
        )
    return out


@pytest.mark.parametrize(
    "settings",
    [
        {"seed": 7},
        {"seed": 3, "gyro_bias_rad_s": (0.01, -0.02, 0.03), "accel_bias_m_s2": (0.1, -0.2, 0.05)},
        {"seed": 5, "mag_bias_uT": (1.0, -2.0, 0.5), "earth_field_world_uT": (21.0, 3.0, -39.0)},
        {"seed": 1, "gyro_noise_std_rad_s": 0.0, "accel_noise_std_m_s2": 0.0, "mag_noise_std_uT": 0.0},
        {"seed": 2, "gyro_full_scale_dps": 250.0, "accel_full_scale_g": 2.0, "mag_noise_std_uT": 900.0},
    ],
)
def test_block_drawn_noise_gives_the_former_stream(settings: dict[str, object]) -> None:
    """The noise of a block of 1024 samples is turned into counts and scaled noise ahead (numpy, per
    block): over three blocks, with biases, other field and scales, saturating and NaN inputs, every count
    is the one the per-sample computation gave."""
    params = SensorParams(**settings)  # type: ignore[arg-type]
    rng = np.random.default_rng(11)
    inputs = [
        (float(a), float(b), float(c), float(d))
        for a, b, c, d in zip(
            rng.uniform(-1.6, 1.6, 2600),
            rng.normal(0.0, 3.0, 2600),
            rng.normal(0.0, 40.0, 2600),
            rng.normal(0.0, 80.0, 2600),
            strict=True,
        )
    ]
    inputs[5] = (0.1, 1e6, 1e7, -1e7)  # saturates gyro y and the accelerometer
    inputs[1500] = (0.2, math.nan, 0.0, math.nan)  # NaN counts as 0
    model = SensorModel(params)
    assert [model.sample(*x) for x in inputs] == _former_stream(params, inputs)
    model.reset()  # the stream restarts from the seed
    assert [model.sample(*x) for x in inputs[:10]] == _former_stream(params, inputs[:10])
