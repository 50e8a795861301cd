"""Sensor models of the TWIP (wheel encoders, 9-axis IMU) and the count scales host and device share.

The simulated STM32 turns the true state into raw counts with :class:`SensorModel`; the host turns counts
back into physical units with :class:`SensorScales`, built from the full-scale settings the device reports
in its DeviceInfo (counts per revolution, gyro full scale in dps, accel full scale in g, mag full scale in
µT). Both sides use the same :class:`SensorScales` object, so there is one definition of every scale.

Conventions
-----------
* Paper state ``x = [Ψ_W, Ψ̇_W, θ_p, θ̇_p]`` (rad, rad/s) and its derivative
  ``xdot = [Ψ̇_W, Ψ̈_W, θ̇_p, θ̈_p]``. Ψ_W is the wheel's rotation relative to the ground-fixed vertical
  (travel ``R·Ψ_W``, ``R = wheel_radius_m = 0.06`` m, Table 1).
* Frames: world X = the robot's (fixed) heading, horizontal; world Y to the robot's left; world Z up.
  Body frame: x forward, y along the axle to the left, z up along the body's long axis when upright.
  Body-to-world rotation ``R_y(θ_p)``: positive θ_p leans the top forward (+x), positive Ψ_W rolls forward.
* Encoders measure the wheel RELATIVE to the body: ``φ_enc = Ψ_W − θ_p``. Both counters count up when the
  wheel turns forward relative to the body (the firmware mirrors the right-hand motor's sign).
  Counts are ``round_half_up(φ_enc / rad_per_count) + offset`` (round to nearest, so the host's
  ``counts · rad_per_count`` has a zero-mean error within ±½ count), wrapped to int32 like a 32-bit
  hardware counter. 1920 counts per wheel revolution = 64 CPR motor encoder (4x decoding of a 16-line
  disc) × 30:1 gearbox. Encoders are noise-free (quantisation only) and draw no random numbers.
* IMU on the body axis at ``imu_height_m`` above the axle.
    - Gyro: body rates ``(0, θ̇_p, 0)`` + bias + noise (heading is fixed, no roll).
    - Accelerometer: specific force ``f = a_imu − g_world`` in the body frame. With the IMU at
      ``p = (R·Ψ_W + h·sinθ, 0, h·cosθ)`` this is, in body axes,
      ``f_x = cosθ·R·Ψ̈ + h·θ̈ − g·sinθ``, ``f_y = 0``, ``f_z = sinθ·R·Ψ̈ − h·θ̇² + g·cosθ``
      (+ bias + noise): upright at rest reads +1 g on z, leaning forward by θ at rest reads
      ``(−g·sinθ, 0, g·cosθ)``.
    - Magnetometer: the earth field, fixed in the world frame (default 20 µT horizontal along the heading
      = robot facing magnetic north, 40 µT down), rotated into the body frame, + hard-iron bias + noise.
* Raw IMU counts are int16, ``round_half_up(value / lsb)`` saturated to [−32768, 32767], with
  ``lsb = full_scale / 32768`` for every axis type:
    - gyro  ±2000 dps → 0.06103515625 dps/LSB (16.384 LSB/dps; datasheets round it to 16.4),
    - accel ±4 g      → 1/8192 g/LSB, with 1 g = 9.80665 m/s² (standard gravity, the chip's unit; the
      simulated world's gravity is ``SensorParams.gravity_m_s2`` = 9.81 as in the paper, so upright at
      rest reads 9.81/9.80665 g = 8195 counts),
    - mag   ±4900 µT  → 0.1495 µT/LSB (AK09916 / ICM-20948-class 9-axis part, ≈0.15 µT/LSB).
* Default noise (standard deviation per sample, white, independent per axis) for an ICM-20948-class part
  with its digital low-pass at ~100 Hz (≈150 Hz noise bandwidth): gyro 0.015 dps/√Hz → 0.003 rad/s;
  accel 230 µg/√Hz → 0.025 m/s²; mag 0.5 µT. Biases default to zero (set them to test bias rejection).
* Randomness: one seeded ``numpy.random.Generator`` (PCG64) per model; normals are drawn in blocks of
  ``9 × 1024`` and consumed 9 per :meth:`SensorModel.imu_counts` call (gyro xyz, accel xyz, mag xyz), so a
  given seed and call sequence always gives the same readings.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field
from math import floor
from typing import NamedTuple

import numpy as np

__all__ = [
    "I16_MAX",
    "I16_MIN",
    "STANDARD_GRAVITY_M_S2",
    "ImuCounts",
    "ImuMounting",
    "SensorModel",
    "SensorParams",
    "SensorScales",
    "accel_m_s2_per_count",
    "encoder_rad_per_count",
    "gyro_rad_s_per_count",
    "mag_uT_per_count",
    "round_half_up",
    "wrap_i32",
]

STANDARD_GRAVITY_M_S2 = 9.80665  # the accelerometer's "g" (ISO 80000-3)
I16_MIN = -32768
I16_MAX = 32767
_I16_SPAN = 32768.0  # counts per full scale
_TWO_PI = 2.0 * math.pi
_DEG_TO_RAD = math.pi / 180.0

Vector3 = tuple[float, float, float]
Counts3 = tuple[int, int, int]


# --- scales: counts <-> physical units (shared by device and host) ------------------------------------


def gyro_rad_s_per_count(full_scale_dps: float) -> float:
    """rad/s per gyro LSB for a ±``full_scale_dps`` range over the int16 span."""
    return full_scale_dps * _DEG_TO_RAD / _I16_SPAN


def accel_m_s2_per_count(full_scale_g: float) -> float:
    """m/s² per accel LSB for a ±``full_scale_g`` range (1 g = 9.80665 m/s²)."""
    return full_scale_g * STANDARD_GRAVITY_M_S2 / _I16_SPAN


def mag_uT_per_count(full_scale_uT: float) -> float:
    """µT per magnetometer LSB for a ±``full_scale_uT`` range."""
    return full_scale_uT / _I16_SPAN


def encoder_rad_per_count(counts_per_rev: int) -> float:
    """Wheel radians per encoder count."""
    return _TWO_PI / counts_per_rev


def round_half_up(value: float) -> int:
    """Round to the nearest integer, ties towards +inf (deterministic, unlike banker's ``round``)."""
    return math.floor(value + 0.5)


def wrap_i32(value: int) -> int:
    """Two's-complement wrap of an integer to int32, like a 32-bit hardware counter."""
    return ((value + 0x80000000) & 0xFFFFFFFF) - 0x80000000


def _i16(value: float) -> int:
    # round half up + saturate; NaN saturates to 0 is not meaningful, so NaN -> 0 explicitly.
    if value != value:
        return 0
    if value >= I16_MAX:
        return I16_MAX
    if value <= I16_MIN:
        return I16_MIN
    return math.floor(value + 0.5)


@dataclass(frozen=True, slots=True)
class SensorScales:
    """Full-scale settings as the device reports them in DeviceInfo, and the per-count scales derived
    from them. Build one on the host from DeviceInfo; the device model builds the same from its params."""

    counts_per_rev: int = 1920
    gyro_full_scale_dps: float = 2000.0
    accel_full_scale_g: float = 4.0
    mag_full_scale_uT: float = 4900.0
    rad_per_count: float = field(init=False)
    gyro_rad_s_per_count: float = field(init=False)
    accel_m_s2_per_count: float = field(init=False)
    mag_uT_per_count: float = field(init=False)

    def __post_init__(self) -> None:
        if isinstance(self.counts_per_rev, bool):
            raise ValueError(f"counts_per_rev must be an int, got {self.counts_per_rev!r}")
        try:
            object.__setattr__(self, "counts_per_rev", operator.index(self.counts_per_rev))
        except TypeError:
            raise ValueError(f"counts_per_rev must be an int, got {self.counts_per_rev!r}") from None
        if self.counts_per_rev <= 0:
            raise ValueError(f"counts_per_rev must be > 0, got {self.counts_per_rev}")
        for name in ("gyro_full_scale_dps", "accel_full_scale_g", "mag_full_scale_uT"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        object.__setattr__(self, "rad_per_count", encoder_rad_per_count(self.counts_per_rev))
        object.__setattr__(self, "gyro_rad_s_per_count", gyro_rad_s_per_count(self.gyro_full_scale_dps))
        object.__setattr__(self, "accel_m_s2_per_count", accel_m_s2_per_count(self.accel_full_scale_g))
        object.__setattr__(self, "mag_uT_per_count", mag_uT_per_count(self.mag_full_scale_uT))

    # host side: counts -> units
    def encoder_to_rad(self, counts: int) -> float:
        return counts * self.rad_per_count

    def gyro_to_rad_s(self, counts: Sequence[int]) -> Vector3:
        s = self.gyro_rad_s_per_count
        return (counts[0] * s, counts[1] * s, counts[2] * s)

    def accel_to_m_s2(self, counts: Sequence[int]) -> Vector3:
        s = self.accel_m_s2_per_count
        return (counts[0] * s, counts[1] * s, counts[2] * s)

    def mag_to_uT(self, counts: Sequence[int]) -> Vector3:
        s = self.mag_uT_per_count
        return (counts[0] * s, counts[1] * s, counts[2] * s)

    # device side: units -> counts (round half up, saturated to int16 / wrapped to int32)
    def rad_to_encoder(self, angle_rad: float) -> int:
        return wrap_i32(round_half_up(angle_rad / self.rad_per_count))

    def gyro_to_counts(self, rate_rad_s: Sequence[float]) -> Counts3:
        s = self.gyro_rad_s_per_count
        return (_i16(rate_rad_s[0] / s), _i16(rate_rad_s[1] / s), _i16(rate_rad_s[2] / s))

    def accel_to_counts(self, accel_m_s2: Sequence[float]) -> Counts3:
        s = self.accel_m_s2_per_count
        return (_i16(accel_m_s2[0] / s), _i16(accel_m_s2[1] / s), _i16(accel_m_s2[2] / s))

    def mag_to_counts(self, field_uT: Sequence[float]) -> Counts3:
        s = self.mag_uT_per_count
        return (_i16(field_uT[0] / s), _i16(field_uT[1] / s), _i16(field_uT[2] / s))


_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}
BODY_AXES = ("forward", "left", "up")
DEFAULT_IMU_AXES = ("+x", "+y", "+z")


@dataclass(frozen=True, slots=True)
class ImuMounting:
    """How the IMU is mounted: for each body axis (forward, left, up), the signed sensor axis measuring it.

    ``("+x", "-y", "-z")`` is an IMU mounted x forward, y right, z down (FRD). The same mapping turns the
    sensor's gyro, accelerometer and magnetometer readings into body axes (the host,
    :meth:`to_body`) and body-axis values into what such a sensor reads (the simulated board,
    :meth:`to_sensor`).
    """

    axes: tuple[str, str, str] = DEFAULT_IMU_AXES
    index: tuple[int, int, int] = field(init=False)
    sign: tuple[int, int, int] = field(init=False)

    def __post_init__(self) -> None:
        axes = tuple(self.axes)
        if len(axes) != 3 or not all(isinstance(a, str) for a in axes):
            raise ValueError(f"imu_axes must be 3 signed axes such as ['+x', '-y', '-z'], got {self.axes!r}")
        index: list[int] = []
        sign: list[int] = []
        for body, a in zip(BODY_AXES, axes, strict=True):
            if len(a) != 2 or a[0] not in "+-" or a[1] not in _AXIS_INDEX:
                raise ValueError(f"imu_axes: {body} axis {a!r} is not one of +x -x +y -y +z -z")
            index.append(_AXIS_INDEX[a[1]])
            sign.append(1 if a[0] == "+" else -1)
        if len(set(index)) != 3:
            raise ValueError(f"imu_axes: {list(axes)!r} uses a sensor axis twice")
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "index", tuple(index))
        object.__setattr__(self, "sign", tuple(sign))

    @property
    def identity(self) -> bool:
        return self.axes == DEFAULT_IMU_AXES

    def to_body(self, sensor: Sequence[int]) -> Counts3:
        """Sensor-axis counts → body-axis counts (forward, left, up)."""
        i, s = self.index, self.sign
        return (s[0] * sensor[i[0]], s[1] * sensor[i[1]], s[2] * sensor[i[2]])

    def to_sensor(self, body: Sequence[int]) -> Counts3:
        """Body-axis counts → what the sensor, mounted so, reads on its own x, y, z (int16: −(−32768)
        saturates to 32767)."""
        out = [0, 0, 0]
        for b in range(3):
            out[self.index[b]] = min(I16_MAX, self.sign[b] * body[b])
        return (out[0], out[1], out[2])


def _vector3(name: str, value: Sequence[float]) -> Vector3:
    if len(value) != 3:
        raise ValueError(f"{name} must have 3 components, got {len(value)}")
    out = (float(value[0]), float(value[1]), float(value[2]))
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return out


@dataclass(frozen=True, slots=True)
class SensorParams:
    """Everything :class:`SensorModel` needs. Units are in the field names; vectors are body-frame
    (x, y, z) except ``earth_field_world_uT`` (world frame: heading, left, up)."""

    counts_per_rev: int = 1920
    gyro_full_scale_dps: float = 2000.0
    accel_full_scale_g: float = 4.0
    mag_full_scale_uT: float = 4900.0
    gyro_noise_std_rad_s: float = 0.003
    accel_noise_std_m_s2: float = 0.025
    mag_noise_std_uT: float = 0.5
    gyro_bias_rad_s: Vector3 = (0.0, 0.0, 0.0)
    accel_bias_m_s2: Vector3 = (0.0, 0.0, 0.0)
    mag_bias_uT: Vector3 = (0.0, 0.0, 0.0)
    encoder_offset_left_counts: int = 0
    encoder_offset_right_counts: int = 0
    imu_height_m: float = 0.05
    wheel_radius_m: float = 0.06
    gravity_m_s2: float = 9.81
    earth_field_world_uT: Vector3 = (20.0, 0.0, -40.0)
    # the board's mounting: for each body axis (forward, left, up), the signed sensor axis (ImuMounting)
    imu_axes: tuple[str, str, str] = DEFAULT_IMU_AXES
    # (left, right) sign of each counter relative to "wheel forward relative to the body" (mirrored: -1)
    encoder_signs: tuple[int, int] = (1, 1)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("gyro_bias_rad_s", "accel_bias_m_s2", "mag_bias_uT", "earth_field_world_uT"):
            object.__setattr__(self, name, _vector3(name, getattr(self, name)))
        for name in ("gyro_noise_std_rad_s", "accel_noise_std_m_s2", "mag_noise_std_uT"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        for name in ("imu_height_m", "wheel_radius_m", "gravity_m_s2"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if self.wheel_radius_m <= 0.0:
            raise ValueError(f"wheel_radius_m must be > 0, got {self.wheel_radius_m!r}")
        _ = self.scales  # validates counts_per_rev and the full scales
        object.__setattr__(self, "imu_axes", ImuMounting(tuple(self.imu_axes)).axes)  # type: ignore[arg-type]
        signs = tuple(self.encoder_signs)
        if len(signs) != 2 or any(v not in (1, -1) for v in signs):
            raise ValueError(f"encoder_signs must be two of 1 or -1, got {self.encoder_signs!r}")
        object.__setattr__(self, "encoder_signs", signs)

    @property
    def scales(self) -> SensorScales:
        """The scales the device reports (and the host rebuilds) from these full-scale settings."""
        return SensorScales(
            counts_per_rev=self.counts_per_rev,
            gyro_full_scale_dps=self.gyro_full_scale_dps,
            accel_full_scale_g=self.accel_full_scale_g,
            mag_full_scale_uT=self.mag_full_scale_uT,
        )


class ImuCounts(NamedTuple):
    """Raw int16 IMU counts, body frame (x, y, z) each."""

    gyro: Counts3
    accel: Counts3
    mag: Counts3


_NOISE_BLOCK = 1024  # IMU samples per block of pre-drawn normals


def _i16_array(values: np.ndarray) -> list[int]:
    """:func:`_i16` of each value (round half up, saturated, NaN → 0), as Python ints."""
    inside = (values > -32768.0) & (values < 32767.0)
    counts = np.floor(np.where(inside, values, 0.0) + 0.5).astype(np.int64).tolist()
    if not inside.all():
        for i in np.flatnonzero(~inside).tolist():
            counts[i] = _i16(float(values[i]))
    return counts  # type: ignore[no-any-return]


class SensorModel:
    """Turns the true state ``x`` (and ``xdot``) into raw encoder and IMU counts (see module docstring).

    :meth:`sample` is the one implementation (the simulated board calls it every period, on floats);
    :meth:`imu_counts`, :meth:`imu_true` and :meth:`encoder_counts` are its views. The constants it needs
    are taken from ``params`` once, at construction.
    """

    def __init__(self, params: SensorParams | None = None) -> None:
        self.params = p = params if params is not None else SensorParams()
        self.scales = sc = p.scales
        self._rng = np.random.default_rng(p.seed)
        # per sample of the current block of normals: what sample() takes from them (_draw_block)
        self._block: list[tuple[int, int, int, int, float, float, float, float, float]] = []
        self._noise_index = 0
        self.mounting = ImuMounting(p.imu_axes)
        self._remount = not self.mounting.identity  # the counts go to the sensor's own axes
        # -- what sample() reads every period, resolved once
        gb, ab, mb = p.gyro_bias_rad_s, p.accel_bias_m_s2, p.mag_bias_uT
        # the true gyro x and z rates are 0.0 (fixed heading, no roll): 0.0 + bias, as imu_true + bias
        self._gyro_bias = (0.0 + gb[0], gb[1], 0.0 + gb[2])
        self._accel_bias = ab
        self._mag_bias = mb
        self._noise_std = (p.gyro_noise_std_rad_s, p.accel_noise_std_m_s2, p.mag_noise_std_uT)
        self._lsb = (sc.gyro_rad_s_per_count, sc.accel_m_s2_per_count, sc.mag_uT_per_count)
        self._body = (p.imu_height_m, p.gravity_m_s2, p.wheel_radius_m, p.earth_field_world_uT)
        # the body-frame components that do not depend on the state (no roll, no yaw): f_y = 0, and the
        # field's y component is the world's
        self._accel_y = 0.0
        self._mag_y = p.earth_field_world_uT[1]
        self._rad_per_count = sc.rad_per_count
        self._encoder = (
            p.encoder_signs[0],
            p.encoder_signs[1],
            p.encoder_offset_left_counts,
            p.encoder_offset_right_counts,
        )

    def reset(self) -> None:
        """Restart the noise stream from the seed."""
        self._rng = np.random.default_rng(self.params.seed)
        self._block = []
        self._noise_index = 0

    # --- encoders -----------------------------------------------------------------------------------

    def encoder_angle(self, x: Sequence[float]) -> float:
        """The encoder-relative wheel angle φ_enc = Ψ_W − θ_p (rad)."""
        return float(x[0]) - float(x[2])

    def encoder_counts(self, x: Sequence[float]) -> tuple[int, int]:
        """(left, right) int32 encoder counts for state ``x``."""
        return self.encoder_counts_of(float(x[0]), float(x[2]))

    def encoder_counts_of(self, wheel_rad: float, pitch_rad: float) -> tuple[int, int]:
        """(left, right) int32 encoder counts at wheel angle Ψ_W and pitch θ_p (floats)."""
        nominal = math.floor((wheel_rad - pitch_rad) / self._rad_per_count + 0.5)  # round_half_up
        sl, sr, off_l, off_r = self._encoder
        return (
            ((sl * nominal + off_l + 0x80000000) & 0xFFFFFFFF) - 0x80000000,  # wrap_i32
            ((sr * nominal + off_r + 0x80000000) & 0xFFFFFFFF) - 0x80000000,
        )

    # --- IMU ----------------------------------------------------------------------------------------

    def imu_true(self, x: Sequence[float], xdot: Sequence[float]) -> tuple[Vector3, Vector3, Vector3]:
        """Noise- and bias-free (gyro rad/s, specific force m/s², field µT), body frame."""
        theta, pitch_rate = float(x[2]), float(x[3])
        accel, mag = self._accel_mag(theta, pitch_rate, float(xdot[1]), float(xdot[3]))
        return (0.0, pitch_rate, 0.0), accel, mag

    def _accel_mag(
        self, theta: float, pitch_rate: float, wheel_accel: float, pitch_accel: float
    ) -> tuple[Vector3, Vector3]:
        """The true specific force (m/s²) and magnetic field (µT) in body axes (module docstring)."""
        h, g, radius, (bx, _, bz) = self._body
        s = math.sin(theta)
        c = math.cos(theta)
        linear = radius * wheel_accel
        accel = (
            c * linear + h * pitch_accel - g * s,
            self._accel_y,
            s * linear - h * pitch_rate * pitch_rate + g * c,
        )
        # body = R_y(θ)^T · world
        return accel, (c * bx - s * bz, self._mag_y, s * bx + c * bz)

    def _draw_block(self) -> list[tuple[int, int, int, int, float, float, float, float, float]]:
        """The next block of normals (9 a sample: gyro x y z, accel x y z, mag x y z, as drawn), as
        :meth:`sample` uses them: the counts of the four channels whose true value does not depend on the
        state — gyro x and z (0.0 + bias: no roll, fixed heading), accelerometer y (f_y + bias) and
        magnetometer y (the world field's y + bias) — and, for the other five, the noise in their units
        (std · normal). The same operations, in the same order, as sample() did on each value."""
        n = self._rng.standard_normal(9 * _NOISE_BLOCK).reshape(_NOISE_BLOCK, 9)
        gb, ab, mb = self._gyro_bias, self._accel_bias, self._mag_bias
        gs, as_, ms = self._noise_std
        gl, al, ml = self._lsb
        constant = (  # (true value + bias + noise) / lsb, counted
            _i16_array((gb[0] + gs * n[:, 0]) / gl),
            _i16_array((gb[2] + gs * n[:, 2]) / gl),
            _i16_array((self._accel_y + ab[1] + as_ * n[:, 4]) / al),
            _i16_array((self._mag_y + mb[1] + ms * n[:, 7]) / ml),
        )
        noise = (gs * n[:, 1], as_ * n[:, 3], as_ * n[:, 5], ms * n[:, 6], ms * n[:, 8])
        return list(zip(*constant, *(v.tolist() for v in noise), strict=True))

    def imu_counts(self, x: Sequence[float], xdot: Sequence[float]) -> ImuCounts:
        """Raw int16 (gyro, accel, mag) counts with bias and noise; consumes 9 normals. Biases and noise are
        in body axes; the counts are on the sensor's axes as mounted (``imu_axes``)."""
        c = self.sample(float(x[2]), float(x[3]), float(xdot[1]), float(xdot[3]))
        return ImuCounts(c[0:3], c[3:6], c[6:9])

    def sample(
        self, theta: float, pitch_rate: float, wheel_accel: float, pitch_accel: float
    ) -> tuple[int, int, int, int, int, int, int, int, int]:
        """One raw IMU sample from pitch θ_p, its rate θ̇_p and the accelerations Ψ̈_W, θ̈_p (floats):
        (gyro x y z, accel x y z, mag x y z) int16 counts on the sensor's axes, bias and noise included;
        consumes 9 normals."""
        (ax, _, az), (mx, _, mz) = self._accel_mag(theta, pitch_rate, wheel_accel, pitch_accel)
        i = self._noise_index  # the next sample of the current block (its 9 normals)
        block = self._block
        if i >= len(block):
            block = self._block = self._draw_block()
            i = 0
        self._noise_index = i + 1
        # the counts of gyro x, z, accel y, mag y; the noise of gyro y, accel x, z, mag x, z
        gyro_x, gyro_z, accel_y, mag_y, noise_gy, noise_ax, noise_az, noise_mx, noise_mz = block[i]
        gb, ab, mb = self._gyro_bias, self._accel_bias, self._mag_bias
        gl, al, ml = self._lsb
        # each (true value + bias + noise) in LSB, then _i16 of each (round half up, saturated, NaN → 0), its
        # common case written out (no loop: a comprehension is a call of its own, as much as the arithmetic)
        v1 = (pitch_rate + gb[1] + noise_gy) / gl
        v3 = (ax + ab[0] + noise_ax) / al
        v5 = (az + ab[2] + noise_az) / al
        v6 = (mx + mb[0] + noise_mx) / ml
        v8 = (mz + mb[2] + noise_mz) / ml
        counts = (
            gyro_x,
            floor(v1 + 0.5) if -32768.0 < v1 < 32767.0 else _i16(v1),
            gyro_z,
            floor(v3 + 0.5) if -32768.0 < v3 < 32767.0 else _i16(v3),
            accel_y,
            floor(v5 + 0.5) if -32768.0 < v5 < 32767.0 else _i16(v5),
            floor(v6 + 0.5) if -32768.0 < v6 < 32767.0 else _i16(v6),
            mag_y,
            floor(v8 + 0.5) if -32768.0 < v8 < 32767.0 else _i16(v8),
        )
        if not self._remount:
            return counts  # type: ignore[return-value]
        mounting = self.mounting
        gyro = mounting.to_sensor(counts[0:3])
        accel = mounting.to_sensor(counts[3:6])
        mag = mounting.to_sensor(counts[6:9])
        return (*gyro, *accel, *mag)  # type: ignore[return-value]
