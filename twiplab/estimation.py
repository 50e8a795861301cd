"""State estimation for the TWIP: attitude (Mahony filter), wheel angle/rate (tracking observer), and the
combined :class:`StateEstimator` the host daemon runs at 1 kHz on the device's raw counts.

Conventions (see also :mod:`twiplab.sensors`)
---------------------------------------------
* Output state ``(Ψ_W, Ψ̇_W, θ_p, θ̇_p)`` = the paper's ``x = [x1, x2, x3, x4]``: wheel angle to the
  ground-fixed vertical (rad — we take x1 as an angle, not metres; travel is ``R·Ψ_W``), its rate, body
  pitch (rad, positive = top leans forward, rotation about body +y = axle to the left) and its rate.
* Quaternion ``q = (w, x, y, z)`` rotates body-frame vectors into the world frame (world X = heading,
  Y left, Z up; with a magnetometer, world X is the horizontal magnetic north). Pitch is the ZYX-Euler
  pitch ``atan2(-R20, hypot(R21, R22))``, i.e. the rotation about body y, independent of heading.
* Encoders measure φ_enc = Ψ_W − θ_p (wheel relative to body); the estimator returns
  ``Ψ_W = φ̂_enc + θ̂_p`` and ``Ψ̇_W = φ̂̇_enc + θ̇_p``.

Attitude: explicit complementary filter on SO(3) (Mahony, Hamel & Pflimlin 2008, eqs. (32)/(47)),
quaternion form::

    ω_mes = v_acc × v̂_up  (+ the heading part of m × m̂, if a magnetometer is used)
    q̇     = ½ q ⊗ (0, Ω_gyro − b̂ + k_P·ω_mes),      b̂̇ = −k_I·ω_mes

v_acc is the normalised accelerometer reading (the gravity reference: specific force points up), v̂_up
the world up axis in body coordinates from the current estimate. The magnetometer reference is rebuilt
each step from the measurement rotated into the world, ``b = (‖h_xy‖, 0, h_z)``, and its error is
projected onto the estimated up axis, so magnetic disturbances (DC motors!) only ever affect heading,
never pitch. The quaternion is propagated with the exact exponential of the corrected rate over ``dt``
(robust to lost frames), the bias estimate is clamped to ±``bias_limit_rad_s`` per axis (anti-windup).

Linearised about the truth, the tilt error obeys ``ë + k_P ė + k_I e = (bias, accelerometer disturbance)``.
Defaults ``k_P = 2.0 rad/s``, ``k_I = 0.5 rad/s²`` (poles of s² + 2s + 0.5 at −0.29 and −1.71 rad/s): the
accelerometer is trusted below ≈0.3 Hz and a constant gyro bias is learnt with a ≈3.4 s time constant,
leaving no steady-state tilt error. The bias estimate is also what the returned pitch rate subtracts.

Accelerometer compensation (:class:`StateEstimator`, on by default): a TWIP's accelerometer sees the IMU
point's own acceleration, ``(cosθ·R·Ψ̈ + h·θ̈, 0, sinθ·R·Ψ̈ − h·θ̇²)`` in body axes (the sensor model's
kinematics), and during balancing R·Ψ̈ reaches several m/s² at 1–2 Hz — a tilt error the complementary
filter cannot tell from gravity. The estimator subtracts it, with Ψ̈ and θ̈ from first-order filtered
derivatives (time constant ``accel_compensation_filter_s`` = 10 ms) of its own Ψ̇_W and θ̇_p estimates,
θ̇_p² from the gyro, and θ from the previous step. On the test trajectory (θ = 0.4·e^(−t)·cos 6t,
Ψ = 0.02 + t + 0.8·sin 2t, default sensor noise) the rms pitch error after 1 s is 0.013 rad without it
(k_P = 1 or 2 alike) and 0.005 rad with it at k_P = 2 (worst of 6 seeds). Set the filter time to 0 to
disable it (then prefer k_P ≈ 1). It needs ``imu_height_m`` and ``wheel_radius_m`` to match the robot.

Wheel angle/rate: second-order tracking observer (PLL-style, type 2: zero steady-state error at constant
speed) on φ_enc, discretised exactly as an α-β filter whose poles are ``exp(s·dt)`` of the continuous
poles ``s² + 2ζω_n s + ω_n²`` for the ACTUAL dt of each step (so it stays stable when frames are lost).
Default ω_n = 2π·50 Hz, ζ = 1/√2:

* rate delay (low-frequency group delay of the rate estimate) ``2ζ/ω_n`` = 4.5 ms (the discrete filter's
  rate refers to mid-step, so ≈ 4.0 ms at 1 kHz); during a constant acceleration α the rate lags by α
  times that. At the plant's unstable pole (√219.27 = 14.8 rad/s) that is
  3.8° of phase, and the sliding-motion poles (|λ| ≈ 4.2, 7.2 rad/s) see less.
* quantisation noise: with white ±½-count error (σ_q = q/√12, q = 2π/1920 = 3.27 mrad), the rate noise is
  ``σ_q·sqrt(dt·ω_n³/(4ζ))`` ≈ 0.1 rad/s rms at 1 kHz, versus ≈1.3 rad/s rms (3.27 rad/s steps) for the
  one-sample difference. Noise grows as ω_n^1.5 and the delay falls as 1/ω_n: 25 Hz would give
  0.035 rad/s and 9 ms, 100 Hz 0.28 rad/s and 2.3 ms.

Everything is plain float arithmetic (``math``), so the same input sequence gives bit-identical outputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from twiplab.sensors import SensorScales, wrap_i32

__all__ = [
    "DEFAULT_MAHONY_KI",
    "DEFAULT_MAHONY_KP",
    "DEFAULT_WHEEL_BANDWIDTH_HZ",
    "DEFAULT_WHEEL_DAMPING",
    "AngleTrackingObserver",
    "MahonyFilter",
    "StateEstimator",
    "quaternion_from_pitch",
    "quaternion_pitch",
]

DEFAULT_MAHONY_KP = 2.0  # rad/s
DEFAULT_MAHONY_KI = 0.5  # rad/s²
DEFAULT_GYRO_BIAS_LIMIT_RAD_S = 0.2  # ≈ 11 dps, above any MEMS gyro's zero-rate offset
DEFAULT_WHEEL_BANDWIDTH_HZ = 50.0
DEFAULT_WHEEL_DAMPING = 1.0 / math.sqrt(2.0)

Quaternion = tuple[float, float, float, float]
Vector3 = tuple[float, float, float]
State = tuple[float, float, float, float]

_GAIN_CACHE_SIZE = 64  # step lengths whose observer gains are kept (a lost frame is another dt)
_SMALL_ANGLE = 1e-4  # below this half-rotation (rad) sin(a)/a, cos(a) use their Taylor series


def quaternion_from_pitch(pitch_rad: float) -> Quaternion:
    """Quaternion of a pure rotation about body +y by ``pitch_rad`` (top leaning forward for > 0)."""
    half = 0.5 * pitch_rad
    return (math.cos(half), 0.0, math.sin(half), 0.0)


def quaternion_pitch(q: Sequence[float]) -> float:
    """ZYX-Euler pitch (rad) of a body-to-world quaternion (w, x, y, z), in [−π/2, π/2]."""
    w, x, y, z = q
    r20 = 2.0 * (x * z - w * y)
    r21 = 2.0 * (y * z + w * x)
    r22 = w * w - x * x - y * y + z * z
    return math.atan2(-r20, math.sqrt(r21 * r21 + r22 * r22))


def _quaternion_from_euler(roll: float, pitch: float, yaw: float) -> Quaternion:
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class MahonyFilter:
    """Explicit complementary filter on SO(3) with gyro-bias estimation (see the module docstring).

    ``initial_quaternion=None`` (default): the first :meth:`update` initialises the attitude from its
    accelerometer reading (and heading from the magnetometer, if given) and does not propagate. With an
    initial quaternion the filter starts from that guess instead; from a large wrong guess the integral
    term winds up on the way in, so the error overshoots (by ≈20 % of the initial error at the default
    gains) and then decays with the slow pole of s² + k_P s + k_I.
    """

    __slots__ = ("_bias_limit", "_bx", "_by", "_bz", "_initialised", "_q", "ki", "kp", "use_magnetometer")

    def __init__(
        self,
        kp: float = DEFAULT_MAHONY_KP,
        ki: float = DEFAULT_MAHONY_KI,
        *,
        bias_limit_rad_s: float = DEFAULT_GYRO_BIAS_LIMIT_RAD_S,
        use_magnetometer: bool = True,
        initial_quaternion: Sequence[float] | None = None,
        initial_gyro_bias_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        if not (kp >= 0.0 and ki >= 0.0 and bias_limit_rad_s >= 0.0):
            raise ValueError("kp, ki and bias_limit_rad_s must be >= 0")
        self.kp = float(kp)
        self.ki = float(ki)
        self._bias_limit = float(bias_limit_rad_s)
        self.use_magnetometer = use_magnetometer
        self._q: Quaternion = (1.0, 0.0, 0.0, 0.0)
        self._bx = self._by = self._bz = 0.0
        self._initialised = False
        self.reset(initial_quaternion, initial_gyro_bias_rad_s)

    def reset(
        self,
        quaternion: Sequence[float] | None = None,
        gyro_bias_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Forget the attitude (re-initialise from the next accelerometer reading) or set it to
        ``quaternion``; set the bias estimate."""
        if quaternion is None:
            self._q = (1.0, 0.0, 0.0, 0.0)
            self._initialised = False
        else:
            w, x, y, z = (float(v) for v in quaternion)
            n = math.sqrt(w * w + x * x + y * y + z * z)
            if not n > 0.0 or not math.isfinite(n):
                raise ValueError(f"invalid quaternion {quaternion!r}")
            self._q = (w / n, x / n, y / n, z / n)
            self._initialised = True
        self._bx, self._by, self._bz = (float(v) for v in gyro_bias_rad_s)

    def initialise(self, accel: Sequence[float], mag: Sequence[float] | None = None) -> None:
        """Set the attitude from one accelerometer reading (roll, pitch) and optionally the
        magnetometer (heading; otherwise heading 0). Keeps the bias estimate."""
        ax, ay, az = accel
        if ax == 0.0 and ay == 0.0 and az == 0.0:
            raise ValueError("cannot initialise the attitude from a zero accelerometer reading")
        roll = math.atan2(ay, az)
        pitch = math.atan2(-ax, math.sqrt(ay * ay + az * az))
        yaw = 0.0
        if mag is not None and self.use_magnetometer:
            mx, my, mz = mag
            cr, sr = math.cos(roll), math.sin(roll)
            cp, sp = math.cos(pitch), math.sin(pitch)
            # field with heading 0: h = R_y(pitch) R_x(roll) m
            my_r = cr * my - sr * mz
            mz_r = sr * my + cr * mz
            hx = cp * mx + sp * mz_r
            hy = my_r
            if hx != 0.0 or hy != 0.0:
                yaw = -math.atan2(hy, hx)
        self._q = _quaternion_from_euler(roll, pitch, yaw)
        self._initialised = True

    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def quaternion(self) -> Quaternion:
        """Attitude (w, x, y, z), body to world."""
        return self._q

    @property
    def gyro_bias(self) -> Vector3:
        """Gyro bias estimate b̂ (rad/s, body frame); the filter uses gyro − b̂."""
        return (self._bx, self._by, self._bz)

    @property
    def pitch(self) -> float:
        """Body pitch θ_p (rad), rotation about body y, positive = top leaning forward."""
        return quaternion_pitch(self._q)

    @property
    def roll(self) -> float:
        """ZYX-Euler roll (rad) about body x."""
        w, x, y, z = self._q
        return math.atan2(2.0 * (y * z + w * x), w * w - x * x - y * y + z * z)

    @property
    def yaw(self) -> float:
        """ZYX-Euler heading (rad) about world z."""
        w, x, y, z = self._q
        return math.atan2(2.0 * (x * y + w * z), w * w + x * x - y * y - z * z)

    def update(
        self,
        gyro_rad_s: Sequence[float],
        accel: Sequence[float],
        dt: float,
        mag: Sequence[float] | None = None,
    ) -> Quaternion:
        """One filter step over ``dt`` seconds with body-frame gyro rates (rad/s), accelerometer (any unit:
        only its direction is used) and optional magnetometer (any unit). Returns the new quaternion.

        An all-zero accelerometer (or magnetometer) reading contributes no correction. ``dt <= 0`` leaves
        the state unchanged.
        """
        gx, gy, gz = gyro_rad_s
        ax, ay, az = accel
        if mag is None:
            return self.update_components(gx, gy, gz, ax, ay, az, 0.0, 0.0, 0.0, dt)
        mx, my, mz = mag
        return self.update_components(gx, gy, gz, ax, ay, az, mx, my, mz, dt)

    def update_components(
        self,
        gx: float,
        gy: float,
        gz: float,
        ax: float,
        ay: float,
        az: float,
        mx: float,
        my: float,
        mz: float,
        dt: float,
    ) -> Quaternion:
        """:meth:`update` with each vector as its three components (the 1 kHz path: no tuples); no
        magnetometer is an all-zero one."""
        if not self._initialised:
            self.initialise((ax, ay, az), (mx, my, mz))
            return self._q
        if not dt > 0.0:
            return self._q
        q0, q1, q2, q3 = self._q
        # world up axis in body coordinates: third row of R(q)
        vx = 2.0 * (q1 * q3 - q0 * q2)
        vy = 2.0 * (q0 * q1 + q2 * q3)
        vz = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
        norm2 = ax * ax + ay * ay + az * az
        if norm2 > 0.0:
            inv = 1.0 / math.sqrt(norm2)
            ax *= inv
            ay *= inv
            az *= inv
            ex = ay * vz - az * vy
            ey = az * vx - ax * vz
            ez = ax * vy - ay * vx
        else:
            ex = ey = ez = 0.0
        if self.use_magnetometer:
            norm2 = mx * mx + my * my + mz * mz
            if norm2 > 0.0:
                inv = 1.0 / math.sqrt(norm2)
                mx *= inv
                my *= inv
                mz *= inv
                r00 = 1.0 - 2.0 * (q2 * q2 + q3 * q3)
                r01 = 2.0 * (q1 * q2 - q0 * q3)
                r02 = 2.0 * (q1 * q3 + q0 * q2)
                r10 = 2.0 * (q1 * q2 + q0 * q3)
                r11 = 1.0 - 2.0 * (q1 * q1 + q3 * q3)
                r12 = 2.0 * (q2 * q3 - q0 * q1)
                # field in the world frame, and its reference (horizontal part along X, vertical kept)
                hx = r00 * mx + r01 * my + r02 * mz
                hy = r10 * mx + r11 * my + r12 * mz
                hz = vx * mx + vy * my + vz * mz
                bh = math.sqrt(hx * hx + hy * hy)
                # reference rotated back into the body frame: R^T (bh, 0, hz)
                wx = r00 * bh + vx * hz
                wy = r01 * bh + vy * hz
                wz = r02 * bh + vz * hz
                cx = my * wz - mz * wy
                cy = mz * wx - mx * wz
                cz = mx * wy - my * wx
                along_up = cx * vx + cy * vy + cz * vz  # heading part only
                ex += along_up * vx
                ey += along_up * vy
                ez += along_up * vz
        ki = self.ki
        if ki > 0.0:
            limit = self._bias_limit
            k = ki * dt
            bx = self._bx - k * ex
            by = self._by - k * ey
            bz = self._bz - k * ez
            bx = limit if bx > limit else (-limit if bx < -limit else bx)
            by = limit if by > limit else (-limit if by < -limit else by)
            bz = limit if bz > limit else (-limit if bz < -limit else bz)
            self._bx = bx
            self._by = by
            self._bz = bz
        else:
            bx, by, bz = self._bx, self._by, self._bz
        kp = self.kp
        half_dt = 0.5 * dt
        hx = (gx - bx + kp * ex) * half_dt
        hy = (gy - by + kp * ey) * half_dt
        hz = (gz - bz + kp * ez) * half_dt
        angle2 = hx * hx + hy * hy + hz * hz
        if angle2 < _SMALL_ANGLE * _SMALL_ANGLE:
            c = 1.0 - 0.5 * angle2
            s = 1.0 - angle2 / 6.0
        else:
            angle = math.sqrt(angle2)
            c = math.cos(angle)
            s = math.sin(angle) / angle
        hx *= s
        hy *= s
        hz *= s
        # q ⊗ (c, hx, hy, hz)
        n0 = q0 * c - q1 * hx - q2 * hy - q3 * hz
        n1 = q0 * hx + q1 * c + q2 * hz - q3 * hy
        n2 = q0 * hy - q1 * hz + q2 * c + q3 * hx
        n3 = q0 * hz + q1 * hy - q2 * hx + q3 * c
        inv = 1.0 / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
        self._q = q = (n0 * inv, n1 * inv, n2 * inv, n3 * inv)
        return q


class AngleTrackingObserver:
    """Second-order (type-2, PLL-style) tracking observer of an angle and its rate from quantised angle
    measurements, exact-pole discretisation per step (see the module docstring for the trade-off).

    ``update(measured_angle_rad, dt_s)`` returns ``(angle, rate)``; the first call after construction or
    :meth:`reset` without a state just latches the measurement (rate 0).
    """

    __slots__ = (
        "_alpha",
        "_angle",
        "_beta_over_dt",
        "_dt",
        "_gains_by_dt",
        "_initialised",
        "_rate",
        "bandwidth_hz",
        "damping",
    )

    def __init__(
        self, bandwidth_hz: float = DEFAULT_WHEEL_BANDWIDTH_HZ, damping: float = DEFAULT_WHEEL_DAMPING
    ) -> None:
        if not (bandwidth_hz > 0.0 and math.isfinite(bandwidth_hz)):
            raise ValueError(f"bandwidth_hz must be > 0, got {bandwidth_hz!r}")
        if not (damping > 0.0 and math.isfinite(damping)):
            raise ValueError(f"damping must be > 0, got {damping!r}")
        self.bandwidth_hz = float(bandwidth_hz)
        self.damping = float(damping)
        self._angle = 0.0
        self._rate = 0.0
        self._initialised = False
        self._dt = math.nan
        self._alpha = 0.0
        self._beta_over_dt = 0.0
        # (α, β/dt) per step length seen: a device clock in µs gives a handful of distinct float dt
        self._gains_by_dt: dict[float, tuple[float, float]] = {}

    @property
    def natural_frequency_rad_s(self) -> float:
        return 2.0 * math.pi * self.bandwidth_hz

    @property
    def rate_delay_s(self) -> float:
        """Low-frequency group delay of the rate estimate, 2ζ/ω_n (continuous-time value)."""
        return 2.0 * self.damping / self.natural_frequency_rad_s

    @property
    def angle(self) -> float:
        return self._angle

    @property
    def rate(self) -> float:
        return self._rate

    @property
    def initialised(self) -> bool:
        return self._initialised

    def reset(self, angle_rad: float | None = None, rate_rad_s: float = 0.0) -> None:
        """Set the state, or (``angle_rad=None``) latch the next measurement."""
        if angle_rad is None:
            self._initialised = False
            self._angle = 0.0
            self._rate = 0.0
        else:
            self._initialised = True
            self._angle = float(angle_rad)
            self._rate = float(rate_rad_s)

    def gains(self, dt_s: float) -> tuple[float, float]:
        """(α, β) of the α-β form for a step of ``dt_s``: z² − (2−α−β)z + (1−α) has the roots exp(s·dt)."""
        wn = 2.0 * math.pi * self.bandwidth_hz
        zeta = self.damping
        decay = math.exp(-zeta * wn * dt_s)
        if zeta < 1.0:
            osc = math.cos(wn * math.sqrt(1.0 - zeta * zeta) * dt_s)
        elif zeta > 1.0:
            osc = math.cosh(wn * math.sqrt(zeta * zeta - 1.0) * dt_s)
        else:
            osc = 1.0
        alpha = 1.0 - decay * decay
        beta = 2.0 - alpha - 2.0 * decay * osc
        return alpha, beta

    def update(self, measured_angle_rad: float, dt_s: float) -> tuple[float, float]:
        """One step: predict over ``dt_s``, correct with the measurement. ``dt_s <= 0`` changes nothing."""
        if not self._initialised:
            self._angle = measured_angle_rad
            self._rate = 0.0
            self._initialised = True
            return measured_angle_rad, 0.0
        if not dt_s > 0.0:
            return self._angle, self._rate
        if dt_s != self._dt:
            cached = self._gains_by_dt.get(dt_s)
            if cached is None:
                alpha, beta = self.gains(dt_s)
                cached = (alpha, beta / dt_s)
                if len(self._gains_by_dt) >= _GAIN_CACHE_SIZE:
                    self._gains_by_dt.clear()
                self._gains_by_dt[dt_s] = cached
            self._alpha, self._beta_over_dt = cached
            self._dt = dt_s
        predicted = self._angle + self._rate * dt_s
        residual = measured_angle_rad - predicted
        self._angle = angle = predicted + self._alpha * residual
        self._rate = rate = self._rate + self._beta_over_dt * residual
        return angle, rate


class StateEstimator:
    """Raw device counts → paper state ``(Ψ_W, Ψ̇_W, θ_p, θ̇_p)`` (floats), at the device's sample times.

    ``scales`` are the full-scale settings from the device's DeviceInfo (:class:`SensorScales`). The
    encoder-relative angle is the mean of the left and right counters (each unwrapped across int32
    wrap-around, minus its ``encoder_offset_*_counts``). The gyro is integrated with the trapezoidal
    rule (mean of the previous and current sample) over ``dt = t_s − t_prev`` from the device timestamps.

    * First sample: attitude from the accelerometer (+ heading from the magnetometer), encoder observer
      latched, rate 0; the returned pitch is already the accelerometer tilt (e.g. 0.4363 rad).
    * ``dt <= 0`` (duplicate / out-of-order timestamp), or an all-zero accelerometer frame where the
      attitude must be (re)initialised: the sample is ignored, the previous estimate is returned and
      ``rejected_samples`` counts it.
    * ``dt > reset_after_gap_s`` (long outage): attitude re-initialised from the accelerometer (bias kept),
      encoder observer re-latched; ``gap_resets`` counts it. Shorter gaps are integrated normally.
    * Accelerometer compensation (module docstring) with ``imu_height_m``, ``wheel_radius_m`` and
      ``accel_compensation_filter_s`` (0 disables it).

    Internals for logging: :attr:`quaternion`, :attr:`gyro_bias`, :attr:`encoder_angle`,
    :attr:`encoder_rate`, :attr:`encoder_counts_unwrapped`, :attr:`last_dt_s`, :attr:`samples`,
    :attr:`rejected_samples`, :attr:`gap_resets`; the filters themselves are :attr:`attitude`
    (:class:`MahonyFilter`) and :attr:`wheel` (:class:`AngleTrackingObserver`).
    """

    __slots__ = (
        "_accel_filter_s",
        "_accel_scale",
        "_enc_left",
        "_enc_left_raw",
        "_enc_right",
        "_enc_right_raw",
        "_gyro_prev_x",
        "_gyro_prev_y",
        "_gyro_prev_z",
        "_gyro_scale",
        "_imu_height",
        "_mag_scale",
        "_pitch_rate_lp",
        "_rad_per_half_count",
        "_state",
        "_t_prev",
        "_use_mag",
        "_wheel_radius",
        "_wheel_rate_lp",
        "attitude",
        "encoder_offset_left_counts",
        "encoder_offset_right_counts",
        "gap_resets",
        "last_dt_s",
        "rejected_samples",
        "reset_after_gap_s",
        "samples",
        "scales",
        "wheel",
    )

    def __init__(
        self,
        scales: SensorScales | None = None,
        *,
        mahony_kp: float = DEFAULT_MAHONY_KP,
        mahony_ki: float = DEFAULT_MAHONY_KI,
        gyro_bias_limit_rad_s: float = DEFAULT_GYRO_BIAS_LIMIT_RAD_S,
        use_magnetometer: bool = True,
        wheel_bandwidth_hz: float = DEFAULT_WHEEL_BANDWIDTH_HZ,
        wheel_damping: float = DEFAULT_WHEEL_DAMPING,
        encoder_offset_left_counts: int = 0,
        encoder_offset_right_counts: int = 0,
        reset_after_gap_s: float = 0.5,
        imu_height_m: float = 0.05,
        wheel_radius_m: float = 0.06,
        accel_compensation_filter_s: float = 0.01,
    ) -> None:
        if not accel_compensation_filter_s >= 0.0:
            raise ValueError(f"accel_compensation_filter_s must be >= 0, got {accel_compensation_filter_s!r}")
        self._imu_height = float(imu_height_m)
        self._wheel_radius = float(wheel_radius_m)
        self._accel_filter_s = float(accel_compensation_filter_s)
        self.scales = scales if scales is not None else SensorScales()
        self.attitude = MahonyFilter(
            mahony_kp, mahony_ki, bias_limit_rad_s=gyro_bias_limit_rad_s, use_magnetometer=use_magnetometer
        )
        self.wheel = AngleTrackingObserver(wheel_bandwidth_hz, wheel_damping)
        self._use_mag = use_magnetometer
        self.encoder_offset_left_counts = int(encoder_offset_left_counts)
        self.encoder_offset_right_counts = int(encoder_offset_right_counts)
        if not reset_after_gap_s > 0.0:
            raise ValueError(f"reset_after_gap_s must be > 0, got {reset_after_gap_s!r}")
        self.reset_after_gap_s = float(reset_after_gap_s)
        self._gyro_scale = self.scales.gyro_rad_s_per_count
        self._accel_scale = self.scales.accel_m_s2_per_count
        self._mag_scale = self.scales.mag_uT_per_count
        self._rad_per_half_count = 0.5 * self.scales.rad_per_count
        self.reset()

    def reset(self) -> None:
        """Back to the uninitialised state (the next sample initialises); the bias estimate is zeroed."""
        self.attitude.reset()
        self.wheel.reset()
        self._t_prev: float | None = None
        self._enc_left_raw = 0
        self._enc_right_raw = 0
        self._enc_left = 0
        self._enc_right = 0
        self._gyro_prev_x = self._gyro_prev_y = self._gyro_prev_z = 0.0  # rad/s, the previous sample
        self._state: State = (0.0, 0.0, 0.0, 0.0)
        self._wheel_rate_lp = 0.0
        self._pitch_rate_lp = 0.0
        self.samples = 0
        self.rejected_samples = 0
        self.gap_resets = 0
        self.last_dt_s = 0.0

    # --- internals exposed for logging ----------------------------------------------------------------

    @property
    def initialised(self) -> bool:
        return self._t_prev is not None

    @property
    def state(self) -> State:
        """The last returned ``(Ψ_W, Ψ̇_W, θ_p, θ̇_p)``."""
        return self._state

    @property
    def quaternion(self) -> Quaternion:
        return self.attitude.quaternion

    @property
    def gyro_bias(self) -> Vector3:
        """Gyro bias estimate (rad/s, body frame)."""
        return self.attitude.gyro_bias

    @property
    def encoder_angle(self) -> float:
        """Observer estimate of φ_enc = Ψ_W − θ_p (rad)."""
        return self.wheel.angle

    @property
    def encoder_rate(self) -> float:
        """Observer estimate of φ̇_enc (rad/s)."""
        return self.wheel.rate

    @property
    def encoder_counts_unwrapped(self) -> tuple[int, int]:
        """(left, right) counter values unwrapped across int32 wrap-around, offsets removed."""
        return (self._enc_left, self._enc_right)

    def internals(self) -> tuple[float, ...]:
        """What the log's estimator record holds, in its order: the quaternion (w, x, y, z), the gyro bias
        (x, y, z), the encoder angle and rate, the last dt (one call per sample instead of five)."""
        attitude = self.attitude
        wheel = self.wheel
        return (
            *attitude._q,
            attitude._bx,
            attitude._by,
            attitude._bz,
            wheel._angle,
            wheel._rate,
            self.last_dt_s,
        )

    # --- the 1 kHz path -------------------------------------------------------------------------------

    def update(
        self,
        t_s: float,
        enc_left: int,
        enc_right: int,
        gyro_counts: Sequence[int],
        accel_counts: Sequence[int],
        mag_counts: Sequence[int] | None = None,
    ) -> State:
        """One sample of raw counts at device time ``t_s`` (s) → ``(Ψ_W, Ψ̇_W, θ_p, θ̇_p)``."""
        if mag_counts is None:
            return self.update_counts(t_s, enc_left, enc_right, (*gyro_counts, *accel_counts, 0, 0, 0))
        return self.update_counts(t_s, enc_left, enc_right, (*gyro_counts, *accel_counts, *mag_counts))

    def update_counts(self, t_s: float, enc_left: int, enc_right: int, imu_counts: Sequence[int]) -> State:
        """:meth:`update` with the IMU's nine counts in one sequence — gyro x, y, z, accelerometer x, y, z,
        magnetometer x, y, z (as a Telemetry orders them) — the 1 kHz path, no tuple per vector; no
        magnetometer is an all-zero reading (it corrects nothing)."""
        gyro_x, gyro_y, gyro_z, accel_x, accel_y, accel_z, mag_x, mag_y, mag_z = imu_counts
        gs = self._gyro_scale
        gx = gyro_x * gs
        gy = gyro_y * gs
        gz = gyro_z * gs
        a_s = self._accel_scale
        ax = accel_x * a_s
        ay = accel_y * a_s
        az = accel_z * a_s
        if self._use_mag:
            ms = self._mag_scale
            mx = mag_x * ms
            my = mag_y * ms
            mz = mag_z * ms
        else:
            mx = my = mz = 0.0
        attitude = self.attitude
        wheel = self.wheel
        t_prev = self._t_prev
        if t_prev is None or t_s - t_prev > self.reset_after_gap_s:
            # first sample, or a long outage: start over from this sample
            if ax == 0.0 and ay == 0.0 and az == 0.0:
                self.rejected_samples += 1  # no gravity reference to start from (sensor fault)
                return self._state
            if t_prev is not None:
                self.gap_resets += 1
                self.last_dt_s = t_s - t_prev
            self._enc_left_raw = enc_left
            self._enc_right_raw = enc_right
            self._enc_left = wrap_i32(enc_left) - self.encoder_offset_left_counts
            self._enc_right = wrap_i32(enc_right) - self.encoder_offset_right_counts
            attitude.reset(None, attitude.gyro_bias)
            attitude.initialise((ax, ay, az), (mx, my, mz))
            wheel.reset()
            self._pitch_rate_lp = self._wheel_rate_lp = gy - attitude._by
            encoder_angle, encoder_rate = wheel.update(
                (self._enc_left + self._enc_right) * self._rad_per_half_count, 0.0
            )
        else:
            dt = t_s - t_prev
            if not dt > 0.0:
                self.rejected_samples += 1
                return self._state
            self.last_dt_s = dt
            # counter deltas modulo 2^32 (inline wrap_i32: the counters may wrap around)
            left = self._enc_left + (((enc_left - self._enc_left_raw + 0x80000000) & 0xFFFFFFFF) - 0x80000000)
            right = self._enc_right + (
                ((enc_right - self._enc_right_raw + 0x80000000) & 0xFFFFFFFF) - 0x80000000
            )
            self._enc_left_raw = enc_left
            self._enc_right_raw = enc_right
            self._enc_left = left
            self._enc_right = right
            encoder_angle, encoder_rate = wheel.update((left + right) * self._rad_per_half_count, dt)
            if self._accel_filter_s > 0.0:
                # remove the IMU point's kinematic acceleration (sensors.py) from the gravity reference
                pitch_rate_now = gy - attitude._by
                k = dt / (self._accel_filter_s + dt)
                d_wheel = k * (encoder_rate + pitch_rate_now - self._wheel_rate_lp)
                d_pitch = k * (pitch_rate_now - self._pitch_rate_lp)
                self._wheel_rate_lp += d_wheel
                self._pitch_rate_lp += d_pitch
                linear = self._wheel_radius * d_wheel / dt
                pitch_prev = self._state[2]
                h = self._imu_height
                ax = ax - math.cos(pitch_prev) * linear - h * d_pitch / dt
                az = az - math.sin(pitch_prev) * linear + h * pitch_rate_now * pitch_rate_now
            # the gyro integrated with the trapezoidal rule: the mean of the previous and this sample
            attitude.update_components(
                0.5 * (self._gyro_prev_x + gx),
                0.5 * (self._gyro_prev_y + gy),
                0.5 * (self._gyro_prev_z + gz),
                ax,
                ay,
                az,
                mx,
                my,
                mz,
                dt,
            )
        self._t_prev = t_s
        self._gyro_prev_x = gx
        self._gyro_prev_y = gy
        self._gyro_prev_z = gz
        self.samples += 1
        # pitch = quaternion_pitch(q), inlined
        q0, q1, q2, q3 = attitude._q
        r21 = 2.0 * (q2 * q3 + q0 * q1)
        r22 = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
        pitch = math.atan2(2.0 * (q0 * q2 - q1 * q3), math.sqrt(r21 * r21 + r22 * r22))
        pitch_rate = gy - attitude._by
        self._state = state = (encoder_angle + pitch, encoder_rate + pitch_rate, pitch, pitch_rate)
        return state
