"""The experiment: frozen dataclasses, one per section of an experiment file (no YAML here; see ``load``).

An :class:`Experiment` is immutable data: change one with :func:`dataclasses.replace`. What is derived from
the settings (the parsed expressions β, γ, τ_B, τ_W) is computed on access and cached on the instance, so a
copy made by ``replace`` derives its own from its own text.

Declaring a setting
-------------------
Every field is declared with :func:`~twiplab.config.domain.setting`::

    rate_hz: float = setting(1000.0, positive(10_000), "controller rate, Hz")

* a number (``int``, ``float``, ``X | None`` of them, or a tuple of them) MUST have a domain
  (:mod:`twiplab.config.domain`: ``positive(high)``, ``nonnegative(high)``, ``between(low, high)``,
  ``integer(low, high)``, ``one_of(...)``, ...); a domain is always bounded and finite, so NaN and ±inf are
  never accepted. ``tests/test_config_domains.py`` walks this schema and fails for a number without one;
* the third argument is the documentation, used as the comment of ``twiplab init``'s template and as the
  description in the JSON Schema;
* a nested section is ``section(Cls)``; checks across fields go in the section's ``_check`` and raise
  :class:`~twiplab.errors.ConfigError` with the key from ``self._key(name)``.

Fields of the core's own dataclasses that the schema uses as they are (``plant.params``: the model's
:class:`TwipParameters`, ``motor``: :class:`DCMotorParams`, ``device.sim.sensors``: overrides of
:class:`SensorParams`) get their domains from the table at the end of this module.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar, Literal

from twiplab.config.domain import (
    DAY_S,
    OVERRIDES,
    PORT,
    PROVENANCE,
    REQUIRED,
    SEED,
    SOURCE_UNKNOWN,
    U32,
    between,
    check_fields,
    declare_foreign,
    fraction_below_one,
    integer,
    nonnegative,
    one_of,
    positive,
    section,
    setting,
    unit_interval_open_low,
)
from twiplab.errors import ConfigError
from twiplab.expr import Expression, parse_expression
from twiplab.model import TwipParameters
from twiplab.motor import DCMotorParams
from twiplab.sensors import SensorParams

Vector4 = tuple[float, float, float, float]
SignedAxis = Literal["+x", "-x", "+y", "-y", "+z", "-z"]

NAME_MAX_CHARS = 100
TEXT_MAX_CHARS = 10_000
STATE_LIMIT = 1e4  # |x| of any state component or reference (rad, rad/s): beyond is not a robot
GAIN_LIMIT = 1e6
EXPRESSION_CONSTANT = between(-1e9, 1e9)  # a bound or disturbance written as a plain number


class _Section:
    """Base of the sections: checks the declared domains (and ``_check``) on every construction."""

    KEY: ClassVar[str] = ""

    def __post_init__(self) -> None:
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}  # type: ignore[arg-type]
        check_fields(type(self), values, self.KEY)
        self._check()

    def _check(self) -> None:
        """Checks across fields (override)."""

    def _key(self, name: str) -> str:
        return f"{self.KEY}.{name}" if self.KEY else name

    def _refuse(self, name: str, problem: str) -> ConfigError:
        return ConfigError(SOURCE_UNKNOWN, self._key(name), problem)


@dataclass(frozen=True)
class PlantConfig(_Section):
    """The plant: Table 1 parameters, the initial state and actuator limits."""

    KEY: ClassVar[str] = "plant"

    params: TwipParameters = section(TwipParameters, "Table 1 of the paper (SI units) and g")
    x0: Vector4 = setting(
        (0.02, 0.0, 0.4363, 0.0),
        between(-STATE_LIMIT, STATE_LIMIT),
        "initial state [Ψ_W rad, Ψ̇_W rad/s, θ_p rad, θ̇_p rad/s]; the paper's x1(0) = 0.02 is read as "
        "0.02 rad of wheel angle (x1 is Ψ_W)",
    )
    torque_limit_Nm: float | None = setting(
        None, positive(1e4), "saturation of the total torque u, N·m (null: unlimited)"
    )


@dataclass(frozen=True)
class LqrConfig(_Section):
    """LQR on (A, B): Q as the diagonal (4 numbers) or a full 4×4 matrix; R a positive number."""

    KEY: ClassVar[str] = "controller.lqr"

    Q: tuple[float, ...] | tuple[tuple[float, ...], ...] = setting(
        (10.0, 1.0, 100.0, 1.0),
        between(-1e9, 1e9),
        "state weight: the diagonal (4 numbers ≥ 0) or a symmetric positive semi-definite 4×4 matrix",
    )
    R: float = setting(
        50.0,
        positive(1e9),
        "torque weight (> 0); with the default Q: peak |u| ≈ 1.6 N·m from θ0 = 0.4363",
    )

    def _check(self) -> None:
        q = self.Q
        if q and isinstance(q[0], tuple):
            rows: tuple[tuple[float, ...], ...] = q  # type: ignore[assignment]
            if len(rows) != 4 or any(len(r) != 4 for r in rows):
                raise self._refuse("Q", "must be 4 numbers (diagonal) or a 4×4 matrix")
            if any(rows[i][j] != rows[j][i] for i in range(4) for j in range(4)):
                raise self._refuse("Q", "a 4×4 Q must be symmetric")
            import numpy as np

            if float(np.linalg.eigvalsh(np.array(rows, dtype=float)).min()) < -1e-9:
                raise self._refuse("Q", "must be positive semi-definite (weights ≥ 0)")
        else:
            if len(q) != 4:
                raise self._refuse("Q", "must be 4 numbers (diagonal) or a 4×4 matrix")
            if any(v < 0 for v in q):  # type: ignore[operator]
                raise self._refuse("Q", f"diagonal weights must be ≥ 0, got {list(q)}")


@dataclass(frozen=True)
class PidConfig(_Section):
    """PID cascade: an inner pitch loop (PID on θ − θ_ref) and an outer wheel loop giving θ_ref (PD)."""

    KEY: ClassVar[str] = "controller.pid"

    pitch_kp: float = setting(2.0, between(-GAIN_LIMIT, GAIN_LIMIT), "N·m/rad")
    pitch_ki: float = setting(0.0, between(-GAIN_LIMIT, GAIN_LIMIT), "N·m/(rad·s)")
    pitch_kd: float = setting(0.2, between(-GAIN_LIMIT, GAIN_LIMIT), "N·m·s/rad")
    wheel_kp: float = setting(0.2, between(-GAIN_LIMIT, GAIN_LIMIT), "rad of θ_ref per rad of Ψ_W")
    wheel_kd: float = setting(0.1, between(-GAIN_LIMIT, GAIN_LIMIT), "rad of θ_ref per rad/s of Ψ̇_W")
    max_pitch_ref_rad: float = setting(0.3, positive(math.pi / 2), "limit of |θ_ref|, rad")
    integral_limit: float = setting(1.0, nonnegative(1e4), "|∫(θ − θ_ref) dt| limit (anti-windup), rad·s")


@dataclass(frozen=True)
class ControllerConfig(_Section):
    """``type`` picks the controller; the SMC's parameters (eqs. 18, 22, 25, 28) sit at this level."""

    KEY: ClassVar[str] = "controller"

    type: Literal["smc", "lqr", "pid", "none"] = setting(
        REQUIRED, doc="smc | lqr | pid | none (none: the board's own controller, ONBOARD mode); required"
    )
    rate_hz: float = setting(1000.0, positive(10_000), "controller rate, Hz")
    delta: tuple[float, float, float] = setting(
        (6.9, 2.2, 13.7),
        between(-GAIN_LIMIT, GAIN_LIMIT),
        "δ1, δ2, δ3 of the switching function (18); must satisfy Lemma 1's (22)",
    )
    rho: float = setting(5.0, positive(GAIN_LIMIT), "ρ > 0 of the reaching condition (27)")
    Q: tuple[tuple[float, ...], ...] | None = setting(
        None, between(-1e9, 1e9), "Lyapunov Q of eq. (25), a 3×3 matrix (null: I3)"
    )
    beta: str | float = setting(
        "abs(x4)/40 + 7/200*sin(x4)**2",
        EXPRESSION_CONSTANT,
        "matched uncertainty bound β(t, x), eq. (34): an expression of t, x1..x4",
    )
    gamma: str | float = setting(
        "217.6284*(11/200*abs(x2) + 6/125*sin(x2)**2) + 5.0",
        EXPRESSION_CONSTANT,
        "unmatched uncertainty bound γ(t, x), eq. (34)",
    )
    switching: Literal["sign", "sat", "tanh"] = setting(
        "sign", doc="switching function s(σ): sign (the paper's) | sat | tanh"
    )
    boundary_layer: float = setting(0.05, positive(1e3), "φ of sat / tanh")
    lqr: LqrConfig = section(LqrConfig)
    pid: PidConfig = section(PidConfig)

    def _check(self) -> None:
        if self.Q is not None and (len(self.Q) != 3 or any(len(r) != 3 for r in self.Q)):
            raise self._refuse("Q", "must be a 3×3 matrix")
        _ = self.beta_expr, self.gamma_expr  # parse now: a bad expression is refused when loaded

    @cached_property
    def beta_expr(self) -> Expression:
        return parse_expression(self.beta, SOURCE_UNKNOWN, self._key("beta"))

    @cached_property
    def gamma_expr(self) -> Expression:
        return parse_expression(self.gamma, SOURCE_UNKNOWN, self._key("gamma"))


@dataclass(frozen=True)
class DisturbanceConfig(_Section):
    """Matched τ_B(t, x) and unmatched τ_W(t, x) torques (N·m) acting on the plant, eq. (1)."""

    KEY: ClassVar[str] = "disturbance"

    tau_B: str | float = setting(0.0, EXPRESSION_CONSTANT, "matched torque τ_B(t, x), N·m")
    tau_W: str | float = setting(0.0, EXPRESSION_CONSTANT, "unmatched torque τ_W(t, x), N·m")

    def _check(self) -> None:
        _ = self.tau_B_expr, self.tau_W_expr

    @cached_property
    def tau_B_expr(self) -> Expression:
        return parse_expression(self.tau_B, SOURCE_UNKNOWN, self._key("tau_B"))

    @cached_property
    def tau_W_expr(self) -> Expression:
        return parse_expression(self.tau_W, SOURCE_UNKNOWN, self._key("tau_W"))

    @property
    def active(self) -> bool:
        """Whether any disturbance is non-zero somewhere (not just the constant 0)."""
        return any(
            bool(e.names - {"pi", "e"}) or e(0.0, 0.0, 0.0, 0.0, 0.0) != 0.0
            for e in (self.tau_B_expr, self.tau_W_expr)
        )


@dataclass(frozen=True)
class SimulationConfig(_Section):
    """``twiplab sim``: the simulated closed loop."""

    KEY: ClassVar[str] = "simulation"

    duration_s: float = setting(5.0, positive(DAY_S), "simulated time, s")
    substeps: int = setting(1, integer(1, 1000), "RK4 steps per controller period")
    seed: int = setting(0, SEED, "seed of the random numbers")


@dataclass(frozen=True)
class ReferenceConfig(_Section):
    """The desired state x_d (constant here, so ẋ_d = 0)."""

    KEY: ClassVar[str] = "reference"

    x_d: Vector4 = setting(
        (0.0, 0.0, 0.0, 0.0), between(-STATE_LIMIT, STATE_LIMIT), "[Ψ_W rad, Ψ̇_W rad/s, θ_p rad, θ̇_p rad/s]"
    )


@dataclass(frozen=True)
class AnalysisConfig(_Section):
    """Figures of merit of a run."""

    KEY: ClassVar[str] = "analysis"

    sigma_threshold: float = setting(0.05, positive(1e6), "|σ| below this counts as reached (reaching time)")
    settle_fraction: float = setting(
        0.02, unit_interval_open_low(), "settled: |θ| within this fraction of |θ(0)|"
    )
    balanced_pitch_rad: float = setting(
        0.05, positive(math.pi / 2), "balanced: |θ| never beyond π/2 and |θ(end)| below this, rad"
    )


@dataclass(frozen=True)
class ViewConfig(_Section):
    """Live view through the Rerun SDK."""

    KEY: ClassVar[str] = "view"

    mode: Literal["off", "spawn", "connect", "serve", "save"] = setting(
        "off",
        doc="off | spawn (a viewer) | connect (to url) | serve (web viewer) | save (.rrd beside the log)",
    )
    url: str | None = setting(None, doc="for connect, e.g. rerun+http://127.0.0.1:9876/proxy")
    bind: str = setting("127.0.0.1", doc="address the web viewer listens on (serve)")
    web_port: int = setting(9090, PORT, "web viewer port (serve)")
    grpc_port: int = setting(9876, PORT, "gRPC port (serve)")
    # each send costs the worker process CPU inside Rerun; 10 Hz is smooth enough (every sample is still sent)
    rate_hz: float = setting(10.0, positive(1000), "how often batched data is sent to the viewer, Hz")


@dataclass(frozen=True)
class SerialConfig(_Section):
    """A serial port (USB-CDC or UART)."""

    KEY: ClassVar[str] = "transport.serial"

    port: str = setting(
        "/dev/ttyACM0", doc="a device path, a pty path, or a pyserial URL (loop://, socket://HOST:PORT)"
    )
    baudrate: int = setting(921600, integer(50, 20_000_000), "baud")


@dataclass(frozen=True)
class CanConfig(_Section):
    """A CAN bus through python-can."""

    KEY: ClassVar[str] = "transport.can"

    interface: str = setting(
        "socketcan", doc="any python-can interface: socketcan, pcan, slcan, virtual, ..."
    )
    channel: str = setting("can0", doc="the interface's channel")
    bitrate: int = setting(1_000_000, integer(1_000, 10_000_000), "bit/s")


@dataclass(frozen=True)
class TransportConfig(_Section):
    """How the host reaches the robot: ``sim`` (in-process simulated STM32), ``serial`` or ``can``."""

    KEY: ClassVar[str] = "transport"

    kind: Literal["sim", "serial", "can"] = setting("sim", doc="sim | serial | can")
    serial: SerialConfig = section(SerialConfig)
    can: CanConfig = section(CanConfig)
    handshake_timeout_s: float = setting(2.0, positive(3600), "how long the host waits for the board, s")


@dataclass(frozen=True)
class FaultConfig(_Section):
    """Faults the simulated STM32 injects (tests of the daemon's safety paths)."""

    KEY: ClassVar[str] = "device.sim.faults"

    drop_fraction: float = setting(0.0, fraction_below_one(), "of device → host frames, dropped")
    corrupt_fraction: float = setting(0.0, fraction_below_one(), "of device → host frames, one bit flipped")
    latency_ms: float = setting(0.0, nonnegative(10_000), "added before each Command is applied, ms")
    silent_after_s: float | None = setting(
        None, nonnegative(DAY_S), "the device stops sending (and applying Commands) at this time, s"
    )
    reset_at_s: float | None = setting(None, nonnegative(DAY_S), "the device resets (firmware restart) at, s")
    deaf_after_s: float | None = setting(
        None,
        nonnegative(DAY_S),
        "Commands no longer reach the firmware from this time (its watchdog trips), s",
    )
    seed: int = setting(1, SEED, "seed of the fault injection")


@dataclass(frozen=True)
class SimBoardConfig(_Section):
    """What only the simulated board has: nothing here reaches real firmware.

    Used by ``twiplab simdevice``, ``transport: sim`` and the plant of ``twiplab pil`` (``--hil``)."""

    KEY: ClassVar[str] = "device.sim"

    clock: Literal["lockstep", "realtime"] = setting(
        "lockstep", doc="lockstep (one period per Command answered) | realtime (the wall clock)"
    )
    substeps: int = setting(1, integer(1, 1000), "RK4 steps per telemetry period")
    battery_voltage_V: float = setting(12.0, positive(100), "the battery voltage the board reports, V")
    # Someone holds the robot still at x0 until the first arming (as in the paper's experiment: "placed
    # stationary ... tilted"); false: it starts falling the moment the simulation starts.
    hold_until_armed: bool = setting(True, doc="the robot is held still at x0 until the first arming")
    motor: dict[str, float] = dataclasses.field(
        default_factory=dict,
        metadata={OVERRIDES: DCMotorParams, "doc": "the real motors, where unlike the host's model (motor)"},
    )
    sensors: dict[str, Any] = dataclasses.field(
        default_factory=dict,
        metadata={OVERRIDES: SensorParams, "doc": "sensor model overrides (noise, biases, mounting, ...)"},
    )
    faults: FaultConfig = section(FaultConfig)
    protocol_hash: int | None = setting(
        None, U32, "pretend to run firmware of another protocol version (tests); a u32"
    )
    seed: int = setting(0, SEED, "seed of the sensor noise")

    def _check(self) -> None:
        try:
            DCMotorParams().with_overrides(self.motor)
        except (ValueError, TypeError) as exc:
            raise self._refuse("motor", str(exc)) from None
        try:
            SensorParams(**self.sensors)
        except (ValueError, TypeError) as exc:
            raise self._refuse("sensors", str(exc)) from None


@dataclass(frozen=True)
class DeviceConfig(_Section):
    """The board's settings: the host writes them with ParamSet at session start and reads them back.

    They reach real firmware and the simulated board alike; ``sim`` holds what only the simulated board
    has."""

    KEY: ClassVar[str] = "device"
    # keys that moved: an experiment file that still uses one is refused naming the new place; the
    # experiment recorded in an older log is migrated (config.load)
    MOVED_KEYS: ClassVar[dict[str, str]] = {
        name: f"device.sim.{name}"
        for name in (
            "clock",
            "substeps",
            "battery_voltage_V",
            "hold_until_armed",
            "motor",
            "sensors",
            "faults",
            "protocol_hash",
            "seed",
        )
    }

    telemetry_rate_hz: int = setting(500, integer(1, 1000), "Telemetry rate, Hz (ParamSet)")
    watchdog_ms: int = setting(
        100, integer(1, 10_000), "the firmware disarms without a Command this long, ms (ParamSet)"
    )
    tilt_cutoff_rad: float = setting(
        1.2, positive(math.pi), "the firmware disarms beyond this |θ| of its own estimate, rad (ParamSet)"
    )
    sim: SimBoardConfig = section(SimBoardConfig)


@dataclass(frozen=True)
class EstimatorConfig(_Section):
    """The host's state estimator (Mahony attitude filter, encoder tracking observer)."""

    KEY: ClassVar[str] = "estimator"

    mahony_kp: float = setting(2.0, nonnegative(1e3), "Mahony proportional gain, 1/s")
    mahony_ki: float = setting(0.5, nonnegative(1e3), "Mahony integral gain, 1/s²")
    use_magnetometer: bool = setting(True, doc="correct heading with the magnetometer")
    wheel_bandwidth_hz: float = setting(50.0, positive(1e4), "encoder tracking observer bandwidth, Hz")
    imu_height_m: float = setting(0.05, between(-10, 10), "IMU height above the axle, m")
    accel_compensation_filter_s: float = setting(
        0.01, nonnegative(10), "time constant of the accelerometer compensation, s (0 disables it)"
    )
    imu_axes: tuple[SignedAxis, SignedAxis, SignedAxis] = setting(
        ("+x", "+y", "+z"),
        doc="for each body axis (forward, left, up) the signed sensor axis measuring it, e.g. "
        '["+x", "-y", "-z"] for an IMU mounted x-forward, y-right, z-down',
    )
    encoder_signs: tuple[int, int] = setting(
        (1, 1), one_of(-1, 1), "sign of each encoder (left, right): -1 for a mirrored motor"
    )

    def _check(self) -> None:
        letters = [a[1] for a in self.imu_axes]
        if sorted(letters) != ["x", "y", "z"]:
            raise self._refuse(
                "imu_axes", f"must name each of x, y, z once (with a sign), got {list(self.imu_axes)}"
            )


@dataclass(frozen=True)
class SafetyConfig(_Section):
    """Every way out of the loop disarms; these are the reasons the host stops by itself."""

    KEY: ClassVar[str] = "safety"

    tilt_limit_rad: float = setting(0.8, positive(math.pi), "|θ| beyond this disarms, rad")
    silence_timeout_ms: float = setting(50.0, positive(60_000), "no Telemetry for this long disarms, ms")
    crc_burst_count: int = setting(20, integer(1, 1_000_000), "this many rejected frames ...")
    crc_burst_window_ms: float = setting(100.0, positive(60_000), "... within this window disarms, ms")
    on_device_reset: Literal["stop", "continue"] = setting("stop", doc="stop | continue")
    arm_timeout_ms: int = setting(
        200, integer(1, 10_000), "the board must report the commanded mode within this time, ms"
    )


@dataclass(frozen=True)
class RealtimeConfig(_Section):
    """Real-time scheduling of ``twiplab run``'s loop (Linux); each request is reported granted or refused."""

    KEY: ClassVar[str] = "run.realtime"

    priority: int | None = setting(
        None, integer(1, 99), "SCHED_FIFO priority of the loop (null: not real-time)"
    )
    cpu: int | None = setting(None, integer(0, 4095), "pin the loop to this CPU (null: any)")
    lock_memory: bool = setting(False, doc="mlockall: no page of the process is swapped out")


@dataclass(frozen=True)
class RunConfig(_Section):
    """``twiplab run``: how long, and what to show."""

    KEY: ClassVar[str] = "run"

    duration_s: float = setting(10.0, positive(DAY_S), "s")
    status_rate_hz: float = setting(5.0, positive(1000), "status line updates, Hz")
    arm: bool = setting(True, doc="false: connect, handshake and log, never arm")
    realtime: RealtimeConfig = section(RealtimeConfig)


@dataclass(frozen=True)
class LogConfig(_Section):
    """The MCAP log."""

    KEY: ClassVar[str] = "log"

    flush_interval_s: float = setting(
        0.5, positive(60), "at most this much data is lost when the process dies, s"
    )


def _provenance(default: str) -> Any:
    return dataclasses.field(default=default, compare=False, repr=False, metadata={PROVENANCE: True})


@dataclass(frozen=True)
class Experiment(_Section):
    """One experiment: plant, controller, disturbances and run settings."""

    name: str = setting("experiment", doc="names the default log file: a file name (no /, no ..)")
    description: str = setting("", doc="free text")
    plant: PlantConfig = section(PlantConfig)
    controller: ControllerConfig = dataclasses.field(
        default_factory=lambda: ControllerConfig(type="smc"), metadata={"doc": ControllerConfig.__doc__}
    )
    disturbance: DisturbanceConfig = section(DisturbanceConfig)
    simulation: SimulationConfig = section(SimulationConfig)
    reference: ReferenceConfig = section(ReferenceConfig)
    analysis: AnalysisConfig = section(AnalysisConfig)
    view: ViewConfig = section(ViewConfig)
    motor: DCMotorParams = section(DCMotorParams, "the host's model of one DC drive motor")
    transport: TransportConfig = section(TransportConfig)
    device: DeviceConfig = section(DeviceConfig)
    estimator: EstimatorConfig = section(EstimatorConfig)
    safety: SafetyConfig = section(SafetyConfig)
    run: RunConfig = section(RunConfig)
    log: LogConfig = section(LogConfig)
    # where it came from: the file (or log) and its text as written, recorded in every log
    source: str = _provenance(SOURCE_UNKNOWN)
    text: str = _provenance("")

    def _check(self) -> None:
        problem = file_name_problem(self.name)
        if problem:
            raise self._refuse("name", problem)
        if len(self.description) > TEXT_MAX_CHARS:
            raise self._refuse("description", f"longer than {TEXT_MAX_CHARS} characters")

    def motor_params(self) -> DCMotorParams:
        """The host's model of one drive motor."""
        return self.motor

    def device_motor_params(self) -> DCMotorParams:
        """The simulated device's motors: the host's model with ``device.sim.motor`` overrides."""
        return self.motor.with_overrides(self.device.sim.motor)

    def resolved(self) -> dict[str, Any]:
        """Every setting with defaults filled in, as plain data."""
        from twiplab.config.strict import dump_dataclass

        out: dict[str, Any] = dump_dataclass(self)
        return out


def file_name_problem(name: str) -> str | None:
    """Why ``name`` cannot be used as a file name (None: it can)."""
    if not name:
        return "must not be empty (it names the log file)"
    if len(name) > NAME_MAX_CHARS:
        return f"must be at most {NAME_MAX_CHARS} characters (it names the log file), got {len(name)}"
    if "/" in name or "\\" in name or ".." in name or name.startswith("."):
        return f"must be a plain file name (no '/', '\\', '..' or leading '.'), got {name[:80]!r}"
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        return "must not contain control characters (NUL, newline, ...)"
    return None


# -- the domains of the core dataclasses the schema uses as they are ----------------------------------------

declare_foreign(
    TwipParameters,
    {
        "M_B": (positive(1e3), "body mass, kg"),
        "M_W": (positive(1e3), "wheel mass, kg"),
        "R": (positive(10), "wheel radius, m"),
        "L": (positive(10), "axle to body centre of gravity, m"),
        "J_W": (positive(1e3), "wheel inertia, kg·m²"),
        "J_theta": (positive(1e3), "body pitch inertia about the axle's y axis J_θp, kg·m²"),
        "g": (positive(100), "gravity, m/s²"),
    },
)
declare_foreign(
    DCMotorParams,
    {
        "supply_voltage_V": (positive(1e3), "motor driver supply, V"),
        "gear_ratio": (positive(1e4), "gearbox ratio (motor turns per wheel turn)"),
        "torque_constant_Nm_per_A": (positive(100), "motor-shaft torque constant, N·m/A"),
        "back_emf_V_s_per_rad": (nonnegative(100), "motor-shaft back-EMF constant, V·s/rad"),
        "armature_resistance_ohm": (positive(1e4), "Ω"),
        "gearbox_efficiency": (unit_interval_open_low(), "in (0, 1]"),
        "max_duty": (unit_interval_open_low(), "the driver's duty limit, in (0, 1]"),
    },
)
declare_foreign(
    SensorParams,
    {
        "counts_per_rev": (integer(1, 2**31 - 1), "encoder counts per wheel revolution"),
        "gyro_full_scale_dps": (positive(1e5), "°/s"),
        "accel_full_scale_g": (positive(1e3), "g"),
        "mag_full_scale_uT": (positive(1e6), "µT"),
        "gyro_noise_std_rad_s": (nonnegative(1e3), "rad/s"),
        "accel_noise_std_m_s2": (nonnegative(1e3), "m/s²"),
        "mag_noise_std_uT": (nonnegative(1e5), "µT"),
        "gyro_bias_rad_s": (between(-1e3, 1e3), "body frame (x, y, z), rad/s"),
        "accel_bias_m_s2": (between(-1e3, 1e3), "body frame (x, y, z), m/s²"),
        "mag_bias_uT": (between(-1e5, 1e5), "body frame (x, y, z), µT"),
        "encoder_offset_left_counts": (integer(-(2**31), 2**31 - 1), "counts"),
        "encoder_offset_right_counts": (integer(-(2**31), 2**31 - 1), "counts"),
        "imu_height_m": (between(-10, 10), "m"),
        "wheel_radius_m": (positive(10), "m"),
        "gravity_m_s2": (positive(100), "m/s²"),
        "earth_field_world_uT": (between(-1e5, 1e5), "world frame (heading, left, up), µT"),
        "encoder_signs": (one_of(-1, 1), "sign of each counter (left, right): -1 for a mirrored motor"),
        "seed": (SEED, "seed of the sensor noise"),
    },
)
