"""System identification: what the paper's model leaves uncertain, fitted to device recordings.

``twiplab fit LOG.mcap [LOG2.mcap ...]`` (:mod:`twiplab.commands.fit`) estimates the drive-motor constants,
the friction torques and, optionally, the body's geometry (L, J_θp) by least squares on recordings made
with ``twiplab run``, with 95 % confidence intervals, and writes an experiment file that uses them.

What the fit uses: only what a real robot's log has
---------------------------------------------------
* ``/wire/telemetry``: the raw encoder counts, the raw pitch gyro, the duty the board APPLIED (after its
  duty limit; zero once its watchdog or tilt cut-off disarmed it), the battery voltage, the status flags;
  ``/wire/device_info``: the count scales and the Telemetry rate.
* ``/twip/state``: the host estimator's pitch θ̂_p, only as the slow anchor of the gyro's integral.
* Never ``/sim/truth``: a real robot has none (the tests use it to check this module, not the fit).

Samples count only while the board was armed (flag ARMED, mode ARMED or ONBOARD) with no safety or sensor
fault flag: disarmed, the H-bridges are off and neither the duty nor the back-EMF braking acts (and a
simulated board held at ``plant.x0`` does not move). Samples the board clipped to its duty limit are KEPT:
Telemetry reports the clipped duty, which is what the motors saw, and they are the most informative
large-torque samples. Lost Telemetry, a reset or a disarm split a recording into segments, each processed
on its own; several recordings are fitted together as more segments of one model (the way to combine,
say, a balancing run, which pins down the motor, with runs that roll, which pin down the ground friction).

Signals
-------
Per segment, sample period T, Telemetry k at device time t_k:

* θ_p: the trapezoidal integral of the gyro plus an offset and drift fitted to θ̂_p. Over seconds the
  gyro is far better than the attitude filter, whose transient errors (a few mrad) would put an error
  n3·δθ on the gravity torque as large as the friction being estimated. Fitting the offset and drift to
  θ̂_p is itself off by the filter's error, so the fit keeps, per segment, a pitch offset and drift as
  nuisance parameters, determined by the gravity torque; on a real robot they also absorb a centre of
  gravity that is not above the axle when θ̂_p = 0 (they are reported, not written).
* Accelerations: the Savitzky-Golay second-derivative filter h (quadratic, ``--window``) of Ψ_W = φ + θ_p
  (φ: mean of the two encoders, the wheel relative to the body) and of θ_p. h is divisible by the second
  difference, h = Δ² ⋆ g, and the second difference of samples is exactly an average of the continuous
  acceleration over the two periods around t_k (for the integrated gyro: the same average, box-weighted).
  So h ⋆ Ψ_W = g ⋆ (that average), and every term of the model is put through the same g, evaluated per
  sample as (state-dependent factor at t_k) × (duty over the two periods, ½(d_k + d_{k+1}): Telemetry k
  reports the duty held during (t_{k−1}, t_k]). The equations then hold for the zero-order-hold duty,
  chattering or not, up to the variation of the factors within a period: the window trades encoder
  quantisation noise against nothing, not against bandwidth (a "state-variable filter").
* Rates at the samples: θ̇_p = the gyro (bias-corrected). The relative rate ω_rel must be known at each
  sample to a fraction of the Coulomb width ω_s, but a 1920-count encoder resolves 3.3 mrad, and a
  smoothed derivative of its staircase misses both the millisecond motion of an SMC's switching and
  slow motion (it reads standing still between counts). The regular form helps: ω2 = Ψ̇_W + κ(θ)·θ̇_p,
  κ = (n1 + n2 cosθ)/(n2 cosθ + n4) (Θ of eq. 13 at θ = 0), has no input term in its derivative,
  ω̇2 = u(θ, θ̇) + (f_Ψ + κ f_θ)·τ_W, with u the gravity and centripetal terms, known from the gyro. So
  ω2 = d/dt of P = φ + θ + K(θ) (K' = κ): P minus the double integral of ω̇2 is nearly a ramp; it is
  sampled where the encoder count changes (the wheel is on a count boundary in the middle of that
  period, far more exact than ±½ count), interpolated, differentiated by Savitzky-Golay (cubic,
  ``--rate-window``: a cubic absorbs a pitch offset and drift) and the integral added back. Then
  ω_rel = ω2 − (1 + κ)·θ̇_p and Ψ̇_W = ω_rel + θ̇_p, sample by sample. The τ_W term needs c_W and Ψ̇_W:
  the whole fit runs twice, the second time with the first's c_W (and geometry).

Model and equation error
------------------------
Eq. (3) (:mod:`twiplab.model`) with the motor of :mod:`twiplab.motor` and two friction torques::

    [Ψ̈_W, θ̈_p] = F(x) + G(x)·v + f_u1(x)·τ_W,            θ_p + δθ_s(t) in x
    v   = a·(d_L + d_R)·V_bat/V_nom − 2b·ω_rel + τ_B       (u + τ_B: both motors)
    τ_B = −f_B·tanh(ω_rel/ω_s)                              (joint / gearbox Coulomb friction)
    τ_W = c_W·Ψ̇_W                                           (wheel-ground rolling, viscous)

per motor a = η·G·k_t·V_nom/R_a (its stall torque at V_nom = ``motor.supply_voltage_V``) and
b = η·G²·k_t·k_e/R_a (its back-EMF braking per rad/s of ω_rel = Ψ̇_W − θ̇_p). The residual is the filtered
measured minus the filtered model acceleration, both channels, each divided by its residual RMS (an
unweighted pass first), minimised by :func:`scipy.optimize.least_squares` with an analytic Jacobian
(finite differences, inside, for the nonlinear δθ, L, J_θp). V_bat is the logged battery voltage (V_nom
where none is reported; ``--no-battery``: always V_nom).

Identifiable, and fixed
-----------------------
* a and b are; the motor's constants are not separately: k_t, R_a and η appear only as η·G·k_t/R_a, and
  G with k_t and k_e only as G·k_t, G·k_e. The written file keeps ``supply_voltage_V``, ``gear_ratio``,
  ``armature_resistance_ohm``, ``gearbox_efficiency`` and ``max_duty`` and sets
  ``torque_constant_Nm_per_A = a·R_a/(η·G·V_nom)``, ``back_emf_V_s_per_rad = b·V_nom/(a·G)``, which give a
  and b back exactly (and the host's torque → duty inverse with them).
* A viscous joint friction (∝ ω_rel, in the input channel) is indistinguishable from the back-EMF term:
  the fitted b (hence k_e) includes it, which is what the host's duty law must compensate anyway. A
  Coulomb joint friction f_B is identifiable (another function of ω_rel), and so is a viscous ground
  friction c_W (it acts through the unmatched channel f_u1, not through G). ω_s (``--coulomb-width``) is
  a model choice, not estimated. They are written as ``disturbance.tau_B`` / ``tau_W``, the torques the
  simulators apply to the plant (replacing what the log's experiment had there).
* The model is homogeneous (all n_i and all torques scaled together change no acceleration); M_B, M_W, R,
  J_W and g stay fixed (they fix n4, hence the scale), and then L and J_θp are identifiable (``--geometry``):
  L through n3 = M_B g L and n2 = 2 M_B L R, J_θp through n1 = M_B L² + J_θp.
* Nothing is identifiable without excitation: a run that hardly rolls determines c_W poorly, one without
  reversals f_B. The condition number of the column-normalised Jacobian and each parameter's interval
  are reported, with a warning for a parameter the recordings do not pin down; a recording whose wheels
  hardly turn, or whose Jacobian is singular, is refused.

Confidence intervals
--------------------
95 % intervals from the Jacobian J at the solution. Residuals of filtered signals are correlated over a
window or more, so s²·(JᵀJ)⁻¹, which assumes independent residuals, would be too narrow by about the root
of the correlation length; the covariance is the Newey-West (Bartlett weights, 2 windows of lags)
sandwich (JᵀJ)⁻¹·S·(JᵀJ)⁻¹, S = Σ_l w_l Σ_k s_k s_{k+l}ᵀ over the per-sample scores s_k = J_kᵀ r_k within
segments, which reduces to s²·(JᵀJ)⁻¹ for independent residuals of equal variance. The intervals cover
noise, not model error (a friction law unlike the one above, say).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import deconvolve, savgol_coeffs, savgol_filter

from twiplab import protocol as p
from twiplab.config import Experiment
from twiplab.errors import LogFormatError, TwiplabError
from twiplab.log import Log
from twiplab.model import Coefficients, TwipParameters, eq4_terms
from twiplab.pipeline import unwrap_time_us
from twiplab.sensors import encoder_rad_per_count, gyro_rad_s_per_count

__all__ = [
    "FitError",
    "FitOptions",
    "FitParameter",
    "FitResult",
    "Recording",
    "fit_recordings",
    "fitted_experiment_data",
    "model_accelerations",
    "recording_from_log",
]

Z95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal

_ARMED = int(p.StatusFlags.ARMED)
_STOP_FLAGS = int(
    p.StatusFlags.WATCHDOG_TRIPPED
    | p.StatusFlags.TILT_CUTOFF
    | p.StatusFlags.ESTOP
    | p.StatusFlags.IMU_FAULT
    | p.StatusFlags.ENCODER_FAULT
)
_DRIVING_MODES = (int(p.Mode.ARMED), int(p.Mode.ONBOARD))

MIN_USABLE_S = 0.5  # of armed samples left after the filters' edges
MIN_RATE_STD_RAD_S = 0.05  # ω_rel must vary at least this much
MAX_SEGMENTS = 20  # gap-free stretches fitted (each brings two nuisance parameters)
MAX_CONDITION = 1e7  # beyond this the parameters are not separable for practical purposes
POOR_RELATIVE_CI = 0.10  # a ± 95 % interval wider than this fraction of the estimate is flagged


class FitError(TwiplabError):
    """The recording cannot be fitted (too short, never armed, no excitation): one line, exit 2."""


# -- the recording ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Recording:
    """The signals of a device log the fit uses, per Telemetry sample (no truth)."""

    source: str  # the log's path, for messages
    time_us: np.ndarray  # device time, µs, unwrapped (int64); a reset makes it jump back
    period_s: float  # Telemetry period
    encoder_rad: np.ndarray  # mean of the two encoders, rad: Ψ_W − θ_p (+ a constant)
    gyro_rad_s: np.ndarray  # pitch gyro θ̇_p (raw, bias included)
    pitch_est_rad: np.ndarray  # host estimator's θ̂_p (NaN where the host logged none)
    duty_sum: np.ndarray  # applied duty left + right (fractions, −2..2), held during (t_{k−1}, t_k]
    battery_V: np.ndarray  # NaN where not reported
    driving: np.ndarray  # bool: armed and no safety flag latched


def recording_from_log(log: Log, source: str | None = None) -> Recording:
    """The fit's signals from a device log; one without them raises :class:`LogFormatError`."""
    src = source or str(log.path)
    if "/wire/telemetry" not in log.topics:
        kind = log.metadata.get("twiplab.run", {}).get("kind", "")
        what = "a simulation log (twiplab sim)" if kind == "sim" else "no /wire/telemetry in this log"
        raise LogFormatError(
            f"{src}: {what}: fit needs a device recording (twiplab run) with raw Telemetry "
            "(encoder counts, gyro, applied duty)"
        )
    tel = log.topics["/wire/telemetry"]
    info = log.topics.get("/wire/device_info")
    if info is None or len(info) == 0:
        raise LogFormatError(f"{src}: no /wire/device_info: the encoder and gyro scales are unknown")
    state = log.topics.get("/twip/state")
    if state is None or len(state) == 0:
        raise LogFormatError(f"{src}: no /twip/state: the estimator's pitch (the gyro's anchor) is missing")
    cpr = int(info["encoder_counts_per_rev"][-1])
    gyro_fs = float(info["gyro_full_scale_dps"][-1])
    rate_hz = float(info["telemetry_rate_Hz"][-1])
    if cpr <= 0 or gyro_fs <= 0 or rate_hz <= 0:
        raise LogFormatError(f"{src}: /wire/device_info reports no encoder, gyro or telemetry rate")
    enc = 0.5 * (tel["encoder_left"].astype(np.float64) + tel["encoder_right"].astype(np.float64))
    # the host logs /twip/state at the experiment time of the Telemetry it came from
    pitch = np.full(len(tel), np.nan)
    idx = np.minimum(np.searchsorted(state.log_time_ns, tel.log_time_ns), len(state) - 1)
    same = state.log_time_ns[idx] == tel.log_time_ns
    pitch[same] = state["pitch_rad"][idx[same]]
    flags = tel["status_flags"].astype(np.int64)
    mode = tel["device_mode"].astype(np.int64)
    driving = ((flags & _ARMED) != 0) & ((flags & _STOP_FLAGS) == 0) & np.isin(mode, _DRIVING_MODES)
    battery = tel["battery_voltage_mV"].astype(np.float64) * 1e-3
    battery[battery <= 0.0] = np.nan
    return Recording(
        source=src,
        time_us=unwrap_time_us(tel["time_us"]),
        period_s=1.0 / rate_hz,
        encoder_rad=enc * encoder_rad_per_count(cpr),
        gyro_rad_s=tel["gyro_y"].astype(np.float64) * gyro_rad_s_per_count(gyro_fs),
        pitch_est_rad=pitch,
        duty_sum=(tel["applied_duty_left_bp"].astype(np.float64) + tel["applied_duty_right_bp"]) * 1e-4,
        battery_V=battery,
        driving=driving & np.isfinite(pitch),
    )


# -- the model, vectorised -----------------------------------------------------------------------------------


def model_accelerations(
    c: Coefficients, x: np.ndarray, v: np.ndarray, tau_W: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(Ψ̈_W, θ̈_p) of eq. (3) for states ``x`` (N×4), input-channel torque ``v`` = u + τ_B and ``tau_W``."""
    t = eq4_terms(c, x[:, 2], x[:, 3])
    return t.F_psi + t.G_psi * v + t.f_psi * tau_W, t.F_theta + t.G_theta * v + t.f_theta * tau_W


# -- options and results -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FitOptions:
    geometry: bool = False  # also estimate L and J_θp
    window_s: float = 0.08  # Savitzky-Golay window of the acceleration filter
    rate_window_s: float = 0.2  # Savitzky-Golay window of the smooth rate ω2
    coulomb_width_rad_s: float = 0.1  # ω_s of τ_B = −f_B tanh(ω_rel/ω_s)
    use_battery: bool = True  # scale the duty by the logged battery voltage


@dataclass
class FitParameter:
    name: str  # key in the JSON output
    label: str  # for the table
    unit: str
    estimate: float
    ci95: float  # half-width of the 95 % interval
    experiment: float  # the value the log's experiment implies (NaN: none)
    written_as: str  # where -o puts it ("" if it is not written)
    typical: float = (
        math.nan
    )  # a typical magnitude (the experiment's value, or 0.01 N·m(·s/rad) for friction)

    @property
    def poorly_determined(self) -> bool:
        """The interval is wide against the estimate, or, for an estimate near zero, against the typical
        magnitude (a friction that is truly absent is well determined as about 0)."""
        scale = max(abs(self.estimate), abs(self.typical) if math.isfinite(self.typical) else 0.0)
        return scale == 0.0 or self.ci95 > POOR_RELATIVE_CI * scale

    @property
    def relative_change(self) -> float:
        if not math.isfinite(self.experiment) or self.experiment == 0.0:
            return math.nan
        return (self.estimate - self.experiment) / abs(self.experiment)

    @property
    def relative_ci(self) -> float:
        return self.ci95 / abs(self.estimate) if self.estimate != 0.0 else math.inf

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "unit": self.unit,
            "estimate": self.estimate,
            "ci95": self.ci95,
            "experiment": _finite_or_none(self.experiment),
            "relative_change": _finite_or_none(self.relative_change),
            "written_as": self.written_as or None,
        }


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


@dataclass
class FitResult:
    parameters: list[FitParameter]  # the physical parameters (written with -o)
    nuisance: list[FitParameter]  # pitch offset and drift of each segment (not written)
    derived: dict[str, float]  # experiment keys → values -o writes (motor constants, geometry)
    disturbance: dict[str, str]  # disturbance.tau_B / tau_W expressions -o writes
    correlation: np.ndarray  # of ``parameters``
    samples: int  # samples in the fit (per channel)
    segments: int
    duration_s: float  # armed time covered by the fitted samples
    window_samples: int
    battery_V: float  # mean battery voltage over the fitted samples (NaN: none logged)
    supply_voltage_V: float  # V_nom
    residual_rms: dict[str, float]  # rad/s² per channel
    condition_number: float
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "parameters": [q.as_dict() for q in self.parameters],
            "pitch_offsets_and_drifts": [q.as_dict() for q in self.nuisance],
            "derived": self.derived,
            "disturbance": self.disturbance,
            "correlation": np.round(self.correlation, 4).tolist(),
            "samples": self.samples,
            "segments": self.segments,
            "duration_s": self.duration_s,
            "window_samples": self.window_samples,
            "battery_V": _finite_or_none(self.battery_V),
            "supply_voltage_V": self.supply_voltage_V,
            "residual_rms_rad_s2": self.residual_rms,
            "condition_number": self.condition_number,
            "warnings": self.warnings,
        }


# -- preparing the segments ---------------------------------------------------------------------------------


@dataclass
class _Segment:
    """One contiguous driving stretch. ``acc_*``: the filtered measured accelerations at the kept centres;
    the other arrays are per sample m = 1 .. n−2, put through :meth:`filt` to meet them."""

    source: str
    kernel: np.ndarray  # g, unit spacing
    keep: slice  # of the 'valid' convolution outputs
    acc_psi: np.ndarray
    acc_theta: np.ndarray
    t: np.ndarray  # s since the recording's first sample
    theta: np.ndarray
    theta_rate: np.ndarray
    omega_rel: np.ndarray
    psi_rate: np.ndarray
    drive: np.ndarray  # (d_L + d_R)·V_bat/V_nom over (t_{m−1}, t_{m+1})
    battery_V: np.ndarray  # at the kept centres (NaN: none)
    period_s: float

    @property
    def duration_s(self) -> float:
        return len(self.acc_psi) * self.period_s

    @property
    def t_mid(self) -> float:
        return 0.5 * float(self.t[0] + self.t[-1])

    def filt(self, x: np.ndarray) -> np.ndarray:
        return np.convolve(x, self.kernel, mode="valid")[self.keep]

    def __len__(self) -> int:
        return len(self.acc_psi)


def _odd(n: int) -> int:
    return n if n % 2 else n + 1


def _kernels(window: int) -> tuple[np.ndarray, np.ndarray]:
    """(h, g): the quadratic Savitzky-Golay second-derivative kernel for unit spacing, and g with
    h = [1, −2, 1] ⋆ g (exact: h annihilates constants and ramps, so (z − 1)² divides it)."""
    h = savgol_coeffs(window, 2, deriv=2, delta=1.0, use="conv")
    g, rem = deconvolve(h, np.array([1.0, -2.0, 1.0]))
    if np.max(np.abs(rem)) > 1e-9 * np.max(np.abs(h)):  # pragma: no cover - a property of the kernel
        raise ArithmeticError("Savitzky-Golay kernel not divisible by the second difference")
    return h, g


def _runs(rec: Recording) -> list[tuple[int, int]]:
    """[start, stop) ranges of driving samples at the regular Telemetry period."""
    period_us = rec.period_s * 1e6
    regular = np.abs(np.diff(rec.time_us) - period_us) <= 0.25 * period_us
    joined = np.concatenate([[False], rec.driving[1:] & rec.driving[:-1] & regular])
    starts = np.flatnonzero(rec.driving & ~joined)
    out = []
    for s in starts:
        e = s + 1
        while e < len(joined) and joined[e]:
            e += 1
        out.append((int(s), int(e)))
    return out


def _smooth_derivative(
    encoder: np.ndarray, known: np.ndarray, second: np.ndarray, window: int, T: float
) -> np.ndarray:
    """d/dt of encoder + known, whose second derivative is ``second`` plus something smooth.

    The encoder is quantised: between two samples whose counts differ, the wheel crossed the count
    boundary, so at the middle of that period the angle is the mean of the two readings to within the
    motion in half a period, far better than ±½ count at low speed where a sampled staircase is biased
    towards standing still. The smooth remainder R = encoder + known − ∬second is taken at those crossings,
    interpolated linearly to the samples, and differentiated by Savitzky-Golay."""
    i1 = np.concatenate([[0.0], np.cumsum(0.5 * (second[1:] + second[:-1]) * T)])
    i2 = np.concatenate([[0.0], np.cumsum(0.5 * (i1[1:] + i1[:-1]) * T)])
    rest = known - i2
    n = len(encoder)
    k = np.flatnonzero(np.diff(encoder) != 0.0) + 1
    t_pts = np.concatenate([[0.0], k - 0.5, [n - 1.0]])
    r_pts = np.concatenate(
        [
            [encoder[0] + rest[0]],
            0.5 * (encoder[k - 1] + encoder[k] + rest[k - 1] + rest[k]),
            [encoder[-1] + rest[-1]],
        ]
    )
    R = np.interp(np.arange(n, dtype=np.float64), t_pts, r_pts)
    return savgol_filter(R, window, 3, deriv=1, delta=T) + i1


def _prepare(
    rec: Recording,
    opt: FitOptions,
    coeffs: Coefficients,
    c_W: float,
    v_nom: float,
) -> tuple[list[_Segment], int]:
    """The segments of ``rec``; ``coeffs`` and ``c_W`` (a previous pass's, or the experiment's) enter only
    the smooth part of the rate reconstruction."""
    T = rec.period_s
    window = _odd(max(7, round(opt.window_s / T)))
    rate_window = _odd(max(7, round(opt.rate_window_s / T)))
    h, g = _kernels(window)
    half = window // 2
    trim = rate_window // 8  # the smoothed rate is least accurate at a segment's very ends
    segments: list[_Segment] = []
    for start, stop in _runs(rec):
        n = stop - start
        if n < max(window, rate_window) + 2 * trim + 3:
            continue
        sl = slice(start, stop)
        t = (rec.time_us[sl] - rec.time_us[0]) * 1e-6
        gyro = rec.gyro_rad_s[sl]
        theta_g = np.concatenate([[0.0], np.cumsum(0.5 * (gyro[1:] + gyro[:-1]) * T)])
        # anchor: θ = ∫gyro + c0 + c1·t fitted to the estimator (c1 = −gyro bias)
        A = np.column_stack([np.ones(n), t - t[0]])
        c0, c1 = np.linalg.lstsq(A, rec.pitch_est_rad[sl] - theta_g, rcond=None)[0]
        theta = theta_g + c0 + c1 * (t - t[0])
        rate = gyro + c1
        co = np.cos(theta)
        kappa = (coeffs.n1 + coeffs.n2 * co) / (coeffs.n2 * co + coeffs.n4)
        K = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(theta))])
        # ω̇2 = u: the gravity and centripetal terms (known from the gyro's θ, θ̇) and the τ_W term (small;
        # with the Ψ̇_W of a first estimate). Subtract the double integral of u from the primitive of ω2,
        # smooth what is left (a ramp, up to model error and a cubic for a pitch offset and drift), add
        # the integral back.
        tr = eq4_terms(coeffs, theta, rate)
        dkappa = -coeffs.n2 * np.sin(theta) * (coeffs.n4 - coeffs.n1) / (coeffs.n2 * co + coeffs.n4) ** 2
        u = tr.F_psi + kappa * tr.F_theta + dkappa * rate**2
        enc = rec.encoder_rad[sl]
        omega2 = _smooth_derivative(enc, theta + K, u, rate_window, T)
        if c_W != 0.0:
            psi_rate = omega2 - kappa * rate
            u = u + (tr.f_psi + kappa * tr.f_theta) * c_W * psi_rate
            omega2 = _smooth_derivative(enc, theta + K, u, rate_window, T)
        omega = omega2 - (1.0 + kappa) * rate
        psi = rec.encoder_rad[sl] + theta
        acc_psi = np.convolve(psi, h, mode="valid") / T**2
        acc_theta = np.convolve(theta, h, mode="valid") / T**2
        bat = rec.battery_V[sl] if opt.use_battery else np.full(n, np.nan)
        held = rec.duty_sum[sl] * np.where(np.isfinite(bat), bat, v_nom) / v_nom  # over (t_{k−1}, t_k]
        n_out = n - window + 1  # 'valid' outputs; output i is centred on sample i + half
        keep = slice(trim, n_out - trim)
        m = slice(1, n - 1)
        segments.append(
            _Segment(
                source=rec.source,
                kernel=g,
                keep=keep,
                acc_psi=acc_psi[keep],
                acc_theta=acc_theta[keep],
                t=t[m],
                theta=theta[m],
                theta_rate=rate[m],
                omega_rel=omega[m],
                psi_rate=omega[m] + rate[m],
                drive=0.5 * (held[1:-1] + held[2:]),
                battery_V=bat[np.arange(n_out)[keep] + half],
                period_s=T,
            )
        )
    return segments, window


# -- the fit -------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Spec:
    name: str
    label: str
    unit: str
    scale: float  # typical magnitude: the optimiser works on value / scale
    written_as: str


_LINEAR = 4  # a, b, f_B, c_W
_NEEDS = {
    "a": "larger torques",
    "b": "faster wheel motion relative to the body",
    "f_B": "more reversals of the wheels relative to the body",
    "c_W": "more rolling (drive to a reference and back)",
    "L": "larger pitch excursions",
    "J_theta": "faster pitch motion",
}
_OFFSET_SCALE = 1e-3  # rad
_DRIFT_SCALE = 1e-4  # rad/s
_FD_THETA = 1e-6  # rad, finite-difference steps for the pitch offset and drift
_FD_RATE = 1e-6  # rad/s
_FD_REL = 1e-6  # relative step for ∂/∂L, ∂/∂J_θp


def _sample_model(
    seg: _Segment, c: Coefficients, offset: tuple[float, float], ws: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per sample: F of both channels and their linear columns X (4, n), with the pitch corrected by
    δθ = offset[0] + offset[1]·(t − t_mid) (a drift also corrects θ̇_p and Ψ̇_W; ω_rel is the encoders')."""
    theta = seg.theta + offset[0] + offset[1] * (seg.t - seg.t_mid)
    rate = seg.theta_rate + offset[1]
    psi_rate = seg.psi_rate + offset[1]
    tr = eq4_terms(c, theta, rate)
    coul = -np.tanh(seg.omega_rel / ws)
    cols_psi = np.stack(
        [tr.G_psi * seg.drive, -2.0 * tr.G_psi * seg.omega_rel, tr.G_psi * coul, tr.f_psi * psi_rate]
    )
    cols_theta = np.stack(
        [tr.G_theta * seg.drive, -2.0 * tr.G_theta * seg.omega_rel, tr.G_theta * coul, tr.f_theta * psi_rate]
    )
    return tr.F_psi, tr.F_theta, cols_psi, cols_theta


class _Problem:
    """Residuals and Jacobian of the weighted equation error, in scaled parameters z = value / scale."""

    def __init__(
        self, segments: list[_Segment], params: TwipParameters, specs: list[_Spec], geometry: bool, ws: float
    ) -> None:
        self.segments = segments
        self.params = params
        self.specs = specs
        self.geometry = geometry
        self.ws = ws
        self.scales = np.array([s.scale for s in specs])
        self.n_physical = len(specs) - 2 * len(segments)
        self.weights = np.ones(2)
        self._cache: tuple[bytes, np.ndarray, np.ndarray] | None = None

    def _coefficients(self, values: np.ndarray) -> Coefficients:
        if not self.geometry:
            return Coefficients.from_parameters(self.params)
        return Coefficients.from_parameters(
            replace(self.params, L=float(values[4]), J_theta=float(values[5]))
        )

    def _model(
        self, seg: _Segment, c: Coefficients, lin: np.ndarray, offset: tuple[float, float]
    ) -> np.ndarray:
        Fp, Ft, Xp, Xt = _sample_model(seg, c, offset, self.ws)
        return np.stack([Fp + lin @ Xp, Ft + lin @ Xt])

    def evaluate(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = z.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2]
        values = z * self.scales
        lin = values[:_LINEAR]
        c = self._coefficients(values)
        rows = sum(2 * len(s) for s in self.segments)
        r = np.empty(rows)
        J = np.zeros((rows, len(values)))
        row = 0
        for i, seg in enumerate(self.segments):
            n = len(seg)
            k = self.n_physical + 2 * i
            off0, off1 = float(values[k]), float(values[k + 1])
            offset = (off0, off1)
            Fp, Ft, Xp, Xt = _sample_model(seg, c, offset, self.ws)
            pred = np.stack([seg.filt(Fp + lin @ Xp), seg.filt(Ft + lin @ Xt)])
            dlin = np.stack([np.stack([seg.filt(x) for x in Xp]), np.stack([seg.filt(x) for x in Xt])])
            doff = []
            for hi_off, lo_off, step in (
                ((off0 + _FD_THETA, off1), (off0 - _FD_THETA, off1), _FD_THETA),
                ((off0, off1 + _FD_RATE), (off0, off1 - _FD_RATE), _FD_RATE),
            ):
                d = (self._model(seg, c, lin, hi_off) - self._model(seg, c, lin, lo_off)) / (2 * step)
                doff.append(np.stack([seg.filt(x) for x in d]))
            dgeom = []
            if self.geometry:
                for j in (4, 5):
                    step = _FD_REL * values[j]
                    up, dn = values.copy(), values.copy()
                    up[j] += step
                    dn[j] -= step
                    d = (
                        self._model(seg, self._coefficients(up), lin, offset)
                        - self._model(seg, self._coefficients(dn), lin, offset)
                    ) / (2 * step)
                    dgeom.append(np.stack([seg.filt(x) for x in d]))
            for ch, target in enumerate((seg.acc_psi, seg.acc_theta)):
                sl = slice(row + ch * n, row + (ch + 1) * n)
                w = self.weights[ch]
                r[sl] = (target - pred[ch]) / w
                J[sl, :_LINEAR] = -dlin[ch].T / w
                for j, d in enumerate(dgeom):
                    J[sl, _LINEAR + j] = -d[ch] / w
                J[sl, k] = -doff[0][ch] / w
                J[sl, k + 1] = -doff[1][ch] / w
            row += 2 * n
        J *= self.scales
        self._cache = (key, r, J)
        return r, J

    def set_weights(self, weights: np.ndarray) -> None:
        self.weights = np.where(weights > 0, weights, 1.0)
        self._cache = None

    def residuals(self, z: np.ndarray) -> np.ndarray:
        return self.evaluate(z)[0]

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        return self.evaluate(z)[1]

    def channel_rms(self, z: np.ndarray) -> np.ndarray:
        r = self.residuals(z)
        out = np.zeros(2)
        counts = np.zeros(2)
        row = 0
        for seg in self.segments:
            n = len(seg)
            for ch in range(2):
                part = r[row + ch * n : row + (ch + 1) * n] * self.weights[ch]
                out[ch] += float(part @ part)
                counts[ch] += n
            row += 2 * n
        return np.sqrt(out / counts)


def fit_recordings(
    recordings: Sequence[Recording], exp: Experiment, options: FitOptions | None = None
) -> FitResult:
    """Fit the motor, friction and (optionally) geometry parameters of ``exp`` to the recordings."""
    opt = options or FitOptions()
    names = ", ".join(r.source for r in recordings)
    for rec in recordings:
        if not rec.driving.any():
            raise FitError(
                f"{rec.source}: no armed samples: the motors were never driven in this recording "
                "(run.arm: false?)"
            )
    if not opt.coulomb_width_rad_s > 0:
        raise FitError(f"the Coulomb friction width must be positive, got {opt.coulomb_width_rad_s!r}")
    motor = exp.motor_params()
    a0, b0 = motor.stall_torque_Nm, motor.back_emf_damping_Nm_s_per_rad
    v_nom = motor.supply_voltage_V
    params = exp.plant.params
    f_exp, c_exp = math.nan, math.nan
    geometry = (params.L, params.J_theta)
    c_W_rates = 0.0
    for outer in range(2):
        # pass 1 reconstructs the rates with the experiment's geometry and no ground friction, pass 2 with
        # what pass 1 fitted
        coeffs = Coefficients.from_parameters(replace(params, L=geometry[0], J_theta=geometry[1]))
        segments, windows, armed_s = [], set(), 0.0
        for rec in recordings:
            segs, window = _prepare(rec, opt, coeffs, c_W_rates, v_nom)
            segments += segs
            windows.add(window)
            armed_s += float(rec.driving.sum()) * rec.period_s
        dropped = max(0, len(segments) - MAX_SEGMENTS)
        if dropped:  # each has its pitch offset and drift: keep the problem's size bounded
            longest = sorted(range(len(segments)), key=lambda i: -segments[i].duration_s)[:MAX_SEGMENTS]
            segments = [segments[i] for i in sorted(longest)]
        usable_s = sum(s.duration_s for s in segments)
        if outer == 0:
            _check_excitation(names, segments, armed_s, usable_s, opt)
            f_exp, c_exp = _experiment_friction(exp, segments, opt.coulomb_width_rad_s)
        specs = _specs(a0, b0, params, opt.geometry, len(segments))
        problem = _Problem(segments, params, specs, opt.geometry, opt.coulomb_width_rad_s)
        z = _solve(problem, names)
        values = z * problem.scales
        c_W_rates = max(0.0, float(values[3]))  # a negative one is noise: it would not help the rates
        if opt.geometry and values[4] > 0 and values[5] > 0:
            geometry = (float(values[4]), float(values[5]))
    r, J = problem.evaluate(z)
    cov_z, cond = _hac_covariance(J, r, [len(s) for s in segments], 2 * max(windows))
    if not math.isfinite(cond) or cond > MAX_CONDITION:
        raise FitError(
            f"{names}: no excitation: the parameters are not identifiable from this recording "
            f"(condition number {cond:.3g}); record a run with more motion (a reference, a push)"
        )
    values = z * problem.scales
    cov = cov_z * np.outer(problem.scales, problem.scales)
    ci = Z95 * np.sqrt(np.clip(np.diag(cov), 0.0, None))
    experiment_values = [a0, b0, f_exp, c_exp]
    if opt.geometry:
        experiment_values += [params.L, params.J_theta]
    experiment_values += [math.nan] * (2 * len(segments))
    fitted = [
        FitParameter(s.name, s.label, s.unit, float(v), float(c), float(e), s.written_as, s.scale)
        for s, v, c, e in zip(specs, values, ci, experiment_values, strict=True)
    ]
    physical, nuisance = fitted[: problem.n_physical], fitted[problem.n_physical :]
    warnings = (
        [
            f"the recordings split into {len(segments) + dropped} gap-free stretches (lost Telemetry, "
            f"disarms); the fit uses the {MAX_SEGMENTS} longest"
        ]
        if dropped
        else []
    )
    warnings += [
        f"{q.name} = {q.estimate:.3g} ± {q.ci95:.2g} {q.unit} (95 %) is poorly determined by "
        f"this recording: it needs {_NEEDS.get(q.name, 'more excitation')}"
        for q in physical
        if q.poorly_determined
    ]
    a, b = values[0], values[1]
    if a <= 0:
        warnings.append(f"the fitted stall torque a = {a:.4g} N·m is not positive (a duty or encoder sign?)")
    if b < 0:
        warnings.append(f"the fitted back-EMF damping b = {b:.4g} N·m·s/rad is negative")
    if values[2] < 0 or values[3] < 0:
        warnings.append("a fitted friction coefficient is negative (a friction that drives): check signs")
    derived: dict[str, float] = {}
    if a > 0 and b >= 0:
        eta, gear, r_a = motor.gearbox_efficiency, motor.gear_ratio, motor.armature_resistance_ohm
        derived["motor.torque_constant_Nm_per_A"] = float(a * r_a / (eta * gear * v_nom))
        derived["motor.back_emf_V_s_per_rad"] = float(b * v_nom / (a * gear))
    if opt.geometry:
        derived["plant.params.L"] = float(values[4])
        derived["plant.params.J_theta"] = float(values[5])
    f_B, c_W, ws = values[2], values[3], opt.coulomb_width_rad_s
    disturbance = {"tau_B": f"{-f_B:.6g}*tanh((x2 - x4)/{ws:g})", "tau_W": f"{c_W:.6g}*x2"}
    bat = np.concatenate([s.battery_V for s in segments])
    rms = problem.channel_rms(z)
    n_phys = problem.n_physical
    return FitResult(
        parameters=physical,
        nuisance=nuisance,
        derived=derived,
        disturbance=disturbance,
        correlation=_correlation(cov[:n_phys, :n_phys]),
        samples=sum(len(s) for s in segments),
        segments=len(segments),
        duration_s=usable_s,
        window_samples=max(windows),
        battery_V=float(np.nanmean(bat)) if np.isfinite(bat).any() else math.nan,
        supply_voltage_V=v_nom,
        residual_rms={"wheel": float(rms[0]), "pitch": float(rms[1])},
        condition_number=cond,
        warnings=warnings,
    )


def _check_excitation(
    names: str, segments: list[_Segment], armed_s: float, usable_s: float, opt: FitOptions
) -> None:
    if usable_s < MIN_USABLE_S:
        raise FitError(
            f"{names}: too short: {armed_s:.2f} s armed, {usable_s:.2f} s usable (each stretch without a "
            f"gap loses its ends to the {max(opt.window_s, opt.rate_window_s):g} s filter windows); "
            f"fit needs {MIN_USABLE_S:g} s"
        )
    drive = np.concatenate([s.drive for s in segments])
    omega = np.concatenate([s.omega_rel for s in segments])
    if np.max(np.abs(drive)) < 1e-3:
        raise FitError(f"{names}: no excitation: the applied duty is zero throughout the armed samples")
    if np.std(omega) < MIN_RATE_STD_RAD_S:
        raise FitError(
            f"{names}: no excitation: the wheels hardly turned relative to the body "
            f"(ω_rel standard deviation {np.std(omega):.3g} rad/s)"
        )


def _specs(a0: float, b0: float, params: TwipParameters, geometry: bool, n_segments: int) -> list[_Spec]:
    a_scale = a0 if a0 > 0 else 1.0  # an experiment without back-EMF (k_e = 0) has b0 = 0
    b_scale = b0 if b0 > 0 else 0.01
    specs = [
        _Spec("a", "stall torque a, per motor", "N·m", a_scale, "motor.torque_constant_Nm_per_A"),
        _Spec("b", "back-EMF damping b, per motor", "N·m·s/rad", b_scale, "motor.back_emf_V_s_per_rad"),
        _Spec("f_B", "joint Coulomb friction f_B", "N·m", 0.01, "disturbance.tau_B"),
        _Spec("c_W", "ground viscous friction c_W", "N·m·s/rad", 0.01, "disturbance.tau_W"),
    ]
    if geometry:
        specs += [
            _Spec("L", "axle to centre of gravity L", "m", params.L, "plant.params.L"),
            _Spec("J_theta", "body pitch inertia J_θp", "kg·m²", params.J_theta, "plant.params.J_theta"),
        ]
    for i in range(n_segments):
        specs += [
            _Spec(f"pitch_offset_{i + 1}", f"pitch offset δθ, segment {i + 1}", "rad", _OFFSET_SCALE, ""),
            _Spec(f"pitch_drift_{i + 1}", f"pitch drift, segment {i + 1}", "rad/s", _DRIFT_SCALE, ""),
        ]
    return specs


def _solve(problem: _Problem, names: str) -> np.ndarray:
    """Scaled estimates: linear least squares for (a, b, f_B, c_W) at zero pitch offsets as the start,
    then least_squares unweighted, with per-channel weights from its residuals, and once more."""
    z = np.zeros(len(problem.specs))
    z[: problem.n_physical] = 1.0
    r0, J0 = problem.evaluate(z)
    z[:_LINEAR] += np.linalg.lstsq(J0[:, :_LINEAR], -r0, rcond=None)[0]
    if not np.all(np.isfinite(z)):
        raise FitError(f"{names}: no excitation: the regressors are degenerate")
    for _ in range(2):
        z = least_squares(problem.residuals, z, jac=problem.jacobian, method="lm", x_scale="jac").x
        problem.set_weights(problem.channel_rms(z))
    return least_squares(problem.residuals, z, jac=problem.jacobian, method="lm", x_scale="jac").x


def _correlation(cov: np.ndarray) -> np.ndarray:
    sd = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    return cov / np.outer(sd, sd)


def _hac_covariance(
    J: np.ndarray, r: np.ndarray, lengths: Sequence[int], lags: int
) -> tuple[np.ndarray, float]:
    """Newey-West covariance of the least-squares estimate and the condition number of the
    column-normalised Jacobian. Rows of J and r: per segment, the wheel channel, then the pitch channel."""
    norms = np.linalg.norm(J, axis=0)
    sv = np.linalg.svd(J / np.where(norms > 0, norms, 1.0), compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    H = J.T @ J
    try:
        H_inv = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.full(H.shape, np.inf), math.inf
    # Bartlett-weighted sums of lagged score products = mean outer product of moving sums of lags + 1
    # scores (zero-padded so that every pair within reach is counted lags + 1 − |i − j| times)
    S = np.zeros_like(H)
    width = lags + 1
    row = 0
    for n in lengths:
        Jp, Jt = J[row : row + n], J[row + n : row + 2 * n]
        rp, rt = r[row : row + n], r[row + n : row + 2 * n]
        row += 2 * n
        scores = Jp * rp[:, None] + Jt * rt[:, None]  # per sample: both channels together
        padded = np.vstack([np.zeros((lags, J.shape[1])), scores, np.zeros((lags, J.shape[1]))])
        c = np.vstack([np.zeros((1, J.shape[1])), np.cumsum(padded, axis=0)])
        moving = c[width:] - c[:-width]
        S += moving.T @ moving / width
    return H_inv @ S @ H_inv, cond


def _experiment_friction(exp: Experiment, segments: list[_Segment], ws: float) -> tuple[float, float]:
    """The experiment's τ_B and τ_W, evaluated along the recording, as the f_B and c_W of the fitted laws
    (least squares; exact when the expressions have that form, 0 when they are 0, NaN: not comparable)."""
    dist = exp.disturbance
    out = []
    for expr, regressor in (
        (dist.tau_B_expr, lambda s: -np.tanh(s.omega_rel / ws)),
        (dist.tau_W_expr, lambda s: s.psi_rate),
    ):
        if expr is None or (not (expr.names - {"pi", "e"}) and expr(0.0, 0.0, 0.0, 0.0, 0.0) == 0.0):
            out.append(0.0)
            continue
        ys, xs = [], []
        for s in segments:
            ys.append(
                np.fromiter(
                    (
                        expr.fn(float(t), 0.0, float(w), float(th), float(q))
                        for t, w, th, q in zip(s.t, s.psi_rate, s.theta, s.theta_rate, strict=True)
                    ),
                    dtype=np.float64,
                    count=len(s.t),
                )
            )
            xs.append(regressor(s))
        y, x = np.concatenate(ys), np.concatenate(xs)
        denom = float(x @ x)
        out.append(float(x @ y) / denom if denom > 0 and np.all(np.isfinite(y)) else math.nan)
    return out[0], out[1]


def fitted_experiment_data(resolved: dict[str, Any], result: FitResult, logs: str) -> dict[str, Any]:
    """The log's resolved experiment (plain data) with the fitted values substituted."""
    data = copy.deepcopy(resolved)
    motor = dict(data.get("motor") or {})
    plant = data.setdefault("plant", {})
    plant_params = dict(plant.get("params") or {})
    for key, value in result.derived.items():
        section, *rest = key.split(".")
        if section == "motor":
            motor[rest[0]] = value
        elif section == "plant":
            plant_params[rest[-1]] = value
    data["motor"] = motor
    plant["params"] = plant_params
    dist = dict(data.get("disturbance") or {})
    dist.update(result.disturbance)
    data["disturbance"] = dist
    data["name"] = f"{data.get('name', 'experiment')}_fitted"
    desc = str(data.get("description", "")).strip()
    data["description"] = (desc + "; " if desc else "") + f"motor and friction fitted to {logs}"
    return data
