"""Experiment files: one YAML document describing plant, controller, disturbances and run settings.

Loading is strict (see :mod:`twiplab.schema_load`): an unknown or mistyped key, a missing required key, a
wrong type, an unknown controller type or an expression that does not parse is refused with one line
naming the file and the dotted key. ``--set key.path=value`` overrides are applied before validation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from twiplab.errors import ConfigError
from twiplab.expr import Expression, parse_expression
from twiplab.model import TwipParameters
from twiplab.schema_load import dump_dataclass, load_dataclass

Vector4 = tuple[float, float, float, float]


@dataclass
class PlantConfig:
    """The plant: Table 1 parameters, the initial state and actuator limits."""

    params: TwipParameters = field(default_factory=TwipParameters)
    # x0 = [Ψ_W rad, Ψ̇_W rad/s, θ_p rad, θ̇_p rad/s]. The paper's "x1(0) = 0.02 metre" is read as 0.02 rad
    # of wheel angle, because x1 is defined as Ψ_W (see README, "Reading the paper").
    x0: Vector4 = (0.02, 0.0, 0.4363, 0.0)
    torque_limit_Nm: float | None = None  # saturation of the total torque u, None = unlimited

    def validate(self, source: str, prefix: str) -> None:
        for name, value in self.params.as_dict().items():
            if value <= 0:
                raise ConfigError(source, f"{prefix}.params.{name}", f"must be positive, got {value}")
        if self.torque_limit_Nm is not None and self.torque_limit_Nm <= 0:
            raise ConfigError(source, f"{prefix}.torque_limit_Nm", "must be positive")


@dataclass
class LqrConfig:
    """LQR on (A, B): Q as the diagonal (4 numbers) or a full 4×4 matrix; R a positive number."""

    Q: list[float] | list[list[float]] = field(default_factory=lambda: [10.0, 1.0, 100.0, 1.0])
    R: float = 50.0  # with the default Q: peak |u| ≈ 1.6 N·m from θ0 = 0.4363 (two 30:1 gearmotors give ~2.8)

    def validate(self, source: str, prefix: str) -> None:
        q = self.Q
        if q and isinstance(q[0], list):
            if len(q) != 4 or any(len(r) != 4 for r in q):  # type: ignore[arg-type]
                raise ConfigError(source, f"{prefix}.Q", "must be 4 numbers (diagonal) or a 4×4 matrix")
        elif len(q) != 4:
            raise ConfigError(source, f"{prefix}.Q", "must be 4 numbers (diagonal) or a 4×4 matrix")
        if self.R <= 0:
            raise ConfigError(source, f"{prefix}.R", "must be positive")


@dataclass
class PidConfig:
    """PID cascade: an inner pitch loop (PID on θ − θ_ref) and an outer wheel loop giving θ_ref (PD)."""

    pitch_kp: float = 2.0  # N·m/rad
    pitch_ki: float = 0.0  # N·m/(rad·s)
    pitch_kd: float = 0.2  # N·m·s/rad
    wheel_kp: float = 0.2  # rad of θ_ref per rad of Ψ_W
    wheel_kd: float = 0.1  # rad of θ_ref per rad/s of Ψ̇_W
    max_pitch_ref_rad: float = 0.3
    integral_limit: float = 1.0  # |∫(θ − θ_ref) dt| limit (anti-windup), rad·s


@dataclass
class ControllerConfig:
    """``type`` picks the controller; the SMC's parameters (eqs. 18, 22, 25, 28) sit at this level."""

    type: Literal["smc", "lqr", "pid", "none"]  # required: an experiment says which controller it runs
    rate_hz: float = 1000.0
    # Sliding mode controller, eqs. (18)-(28)
    delta: tuple[float, float, float] = (6.9, 2.2, 13.7)
    rho: float = 5.0
    Q: list[list[float]] | None = None  # Lyapunov Q of eq. (25), default I3
    beta: str | float = "abs(x4)/40 + 7/200*sin(x4)**2"  # matched bound β(t, x), eq. (34)
    gamma: str | float = "217.6284*(11/200*abs(x2) + 6/125*sin(x2)**2) + 5.0"  # unmatched bound γ(t, x)
    switching: Literal["sign", "sat", "tanh"] = "sign"
    boundary_layer: float = 0.05  # φ for sat / tanh
    lqr: LqrConfig = field(default_factory=LqrConfig)
    pid: PidConfig = field(default_factory=PidConfig)
    beta_expr: Expression | None = field(init=False, default=None, repr=False)
    gamma_expr: Expression | None = field(init=False, default=None, repr=False)

    def validate(self, source: str, prefix: str) -> None:
        if self.rate_hz <= 0:
            raise ConfigError(source, f"{prefix}.rate_hz", "must be positive")
        if self.rho <= 0:
            raise ConfigError(source, f"{prefix}.rho", "must be positive (reaching condition (27))")
        if self.boundary_layer <= 0:
            raise ConfigError(source, f"{prefix}.boundary_layer", "must be positive")
        if self.Q is not None and (len(self.Q) != 3 or any(len(r) != 3 for r in self.Q)):
            raise ConfigError(source, f"{prefix}.Q", "must be a 3×3 matrix")
        self.beta_expr = parse_expression(self.beta, source, f"{prefix}.beta")
        self.gamma_expr = parse_expression(self.gamma, source, f"{prefix}.gamma")


@dataclass
class DisturbanceConfig:
    """Matched τ_B(t, x) and unmatched τ_W(t, x) torques (N·m) acting on the plant, eq. (1)."""

    tau_B: str | float = 0.0
    tau_W: str | float = 0.0
    tau_B_expr: Expression | None = field(init=False, default=None, repr=False)
    tau_W_expr: Expression | None = field(init=False, default=None, repr=False)

    def validate(self, source: str, prefix: str) -> None:
        self.tau_B_expr = parse_expression(self.tau_B, source, f"{prefix}.tau_B")
        self.tau_W_expr = parse_expression(self.tau_W, source, f"{prefix}.tau_W")

    @property
    def active(self) -> bool:
        """Whether any disturbance is non-zero somewhere (not just the constant 0)."""
        return any(
            e is not None and (bool(e.names - {"pi", "e"}) or e(0.0, 0.0, 0.0, 0.0, 0.0) != 0.0)
            for e in (self.tau_B_expr, self.tau_W_expr)
        )


@dataclass
class SimulationConfig:
    duration_s: float = 5.0
    substeps: int = 1  # RK4 steps per controller period
    seed: int = 0

    def validate(self, source: str, prefix: str) -> None:
        if self.duration_s <= 0:
            raise ConfigError(source, f"{prefix}.duration_s", "must be positive")
        if self.substeps < 1:
            raise ConfigError(source, f"{prefix}.substeps", "must be at least 1")


@dataclass
class ReferenceConfig:
    """The desired state x_d (constant here, so ẋ_d = 0)."""

    x_d: Vector4 = (0.0, 0.0, 0.0, 0.0)


@dataclass
class AnalysisConfig:
    sigma_threshold: float = 0.05  # |σ| below this counts as reached (reaching time)
    settle_fraction: float = 0.02  # settling: |θ| within this fraction of |θ(0)|


@dataclass
class ViewConfig:
    """Live view through the Rerun SDK."""

    mode: Literal["off", "spawn", "connect", "serve", "save"] = "off"
    url: str | None = None  # for connect, e.g. rerun+http://127.0.0.1:9876/proxy
    bind: str = "127.0.0.1"  # for serve
    web_port: int = 9090
    grpc_port: int = 9876
    # how often batched data is sent to the viewer: each send costs the worker process CPU inside Rerun,
    # and 10 Hz is smooth enough to watch (every sample is still sent; only the batching changes)
    rate_hz: float = 10.0


def _check_overrides(cls_name: str, build: Any, values: dict, source: str, key: str) -> None:
    try:
        build(values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(source, key, str(exc)) from None


@dataclass
class SerialConfig:
    port: str = "/dev/ttyACM0"  # a device path, a pty path, or a pyserial URL (loop://, socket://HOST:PORT)
    baudrate: int = 921600


@dataclass
class CanConfig:
    interface: str = "socketcan"  # any python-can interface: socketcan, pcan, slcan, virtual, ...
    channel: str = "can0"
    bitrate: int = 1_000_000


@dataclass
class TransportConfig:
    """How the host reaches the robot: ``sim`` (in-process simulated STM32), ``serial`` or ``can``."""

    kind: Literal["sim", "serial", "can"] = "sim"
    serial: SerialConfig = field(default_factory=SerialConfig)
    can: CanConfig = field(default_factory=CanConfig)
    handshake_timeout_s: float = 2.0

    def validate(self, source: str, prefix: str) -> None:
        if self.handshake_timeout_s <= 0:
            raise ConfigError(source, f"{prefix}.handshake_timeout_s", "must be positive")


@dataclass
class FaultConfig:
    """Faults the simulated STM32 injects (tests of the daemon's safety paths)."""

    drop_fraction: float = 0.0  # of device → host frames, dropped
    corrupt_fraction: float = 0.0  # of device → host frames, one bit flipped
    latency_ms: float = 0.0  # added before each Command is applied
    silent_after_s: float | None = None  # the device stops sending (and applying Commands) at this time
    reset_at_s: float | None = None  # the device resets (firmware restart) at this time
    # the host → device line fails at this time: Commands no longer reach the firmware (its watchdog trips)
    deaf_after_s: float | None = None
    seed: int = 1

    def validate(self, source: str, prefix: str) -> None:
        for name in ("drop_fraction", "corrupt_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ConfigError(source, f"{prefix}.{name}", f"must be in [0, 1), got {v}")
        if self.latency_ms < 0:
            raise ConfigError(source, f"{prefix}.latency_ms", "must be >= 0")


@dataclass
class DeviceConfig:
    """The simulated STM32 (``twiplab simdevice`` and ``transport: sim``)."""

    telemetry_rate_hz: int = 500
    clock: Literal["lockstep", "realtime"] = "lockstep"
    watchdog_ms: int = 100
    tilt_cutoff_rad: float = 1.2
    substeps: int = 1  # RK4 steps per telemetry period
    battery_voltage_V: float = 12.0
    # Someone holds the robot still at x0 until the first arming (as in the paper's experiment: "placed
    # stationary ... tilted"); false: it starts falling the moment the simulation starts.
    hold_until_armed: bool = True
    motor: dict[str, float] = field(default_factory=dict)  # the real motors, if unlike the host's model
    sensors: dict[str, Any] = field(default_factory=dict)  # SensorParams overrides (noise, biases, ...)
    faults: FaultConfig = field(default_factory=FaultConfig)
    protocol_hash: int | None = None  # pretend to run firmware of another protocol version (tests)
    seed: int = 0

    def validate(self, source: str, prefix: str) -> None:
        if not 1 <= self.telemetry_rate_hz <= 1000:
            raise ConfigError(source, f"{prefix}.telemetry_rate_hz", "must be 1..1000 Hz")
        if self.watchdog_ms < 1:
            raise ConfigError(source, f"{prefix}.watchdog_ms", "must be at least 1 ms")
        if self.substeps < 1:
            raise ConfigError(source, f"{prefix}.substeps", "must be at least 1")
        from twiplab.motor import DCMotorParams
        from twiplab.sensors import SensorParams

        _check_overrides("motor", DCMotorParams.from_dict, self.motor, source, f"{prefix}.motor")
        known = set(SensorParams.__dataclass_fields__)
        for k in self.sensors:
            if k not in known:
                raise ConfigError(
                    source, f"{prefix}.sensors.{k}", f"unknown key (known: {', '.join(sorted(known))})"
                )
        try:
            SensorParams(**self.sensors)
        except (ValueError, TypeError) as exc:
            raise ConfigError(source, f"{prefix}.sensors", str(exc)) from None


@dataclass
class EstimatorConfig:
    """The host's state estimator (Mahony attitude filter, encoder tracking observer)."""

    mahony_kp: float = 2.0
    mahony_ki: float = 0.5
    use_magnetometer: bool = True
    wheel_bandwidth_hz: float = 50.0
    imu_height_m: float = 0.05
    accel_compensation_filter_s: float = 0.01
    # IMU mounting: for each body axis (forward, left, up) the signed sensor axis measuring it
    # (["+x", "-y", "-z"] for an IMU mounted x forward, y right, z down)
    imu_axes: tuple[str, str, str] = ("+x", "+y", "+z")
    encoder_signs: tuple[int, int] = (1, 1)  # (left, right): -1 for a counter that counts backwards

    def validate(self, source: str, prefix: str) -> None:
        from twiplab.sensors import ImuMounting

        try:
            ImuMounting(tuple(self.imu_axes))  # type: ignore[arg-type]
        except ValueError as exc:
            raise ConfigError(source, f"{prefix}.imu_axes", str(exc).removeprefix("imu_axes: ")) from None
        if len(self.encoder_signs) != 2 or any(v not in (1, -1) for v in self.encoder_signs):
            raise ConfigError(source, f"{prefix}.encoder_signs", "must be [1 or -1, 1 or -1] (left, right)")


@dataclass
class SafetyConfig:
    """Every way out of the loop disarms; these are the reasons the host stops by itself."""

    tilt_limit_rad: float = 0.8  # |θ| beyond this disarms
    silence_timeout_ms: float = 50.0  # no Telemetry for this long disarms
    crc_burst_count: int = 20  # this many rejected frames ...
    crc_burst_window_ms: float = 100.0  # ... within this window disarms
    arm_timeout_ms: float = 200.0  # the board must report the commanded mode within this (device time)

    def validate(self, source: str, prefix: str) -> None:
        if not (math.isfinite(self.arm_timeout_ms) and 0 < self.arm_timeout_ms <= 10_000):
            raise ConfigError(source, f"{prefix}.arm_timeout_ms", "must be in (0, 10000] ms")

    on_device_reset: Literal["stop", "continue"] = "stop"


@dataclass
class RunConfig:
    """``twiplab run``: how long, and what to show."""

    duration_s: float = 10.0
    status_rate_hz: float = 5.0
    arm: bool = True  # false: connect, handshake and log, never arm

    def validate(self, source: str, prefix: str) -> None:
        if self.duration_s <= 0:
            raise ConfigError(source, f"{prefix}.duration_s", "must be positive")


@dataclass
class Experiment:
    name: str = "experiment"
    description: str = ""
    plant: PlantConfig = field(default_factory=PlantConfig)
    controller: ControllerConfig = field(default_factory=lambda: ControllerConfig(type="smc"))
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    analysis: AnalysisConfig = field(default_factory=AnalysisConfig)
    view: ViewConfig = field(default_factory=ViewConfig)
    motor: dict[str, float] = field(default_factory=dict)  # DC motor model (twiplab.motor.DCMotorParams)
    transport: TransportConfig = field(default_factory=TransportConfig)
    device: DeviceConfig = field(default_factory=DeviceConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    run: RunConfig = field(default_factory=RunConfig)
    source: str = field(init=False, default="<experiment>")
    text: str = field(init=False, default="")

    def validate(self, source: str, prefix: str) -> None:
        from twiplab.motor import DCMotorParams

        _check_overrides("motor", DCMotorParams.from_dict, self.motor, source, "motor")

    def motor_params(self) -> Any:
        """The host's model of one drive motor."""
        from twiplab.motor import DCMotorParams

        return DCMotorParams.from_dict(self.motor)

    def device_motor_params(self) -> Any:
        """The simulated device's motors: the host's model with ``device.motor`` overrides."""
        return self.motor_params().with_overrides(self.device.motor)

    def resolved(self) -> dict[str, Any]:
        """Every setting with defaults filled in, as plain data."""
        return dump_dataclass(self)


def parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise ConfigError("--set", item, "expected KEY=VALUE, e.g. controller.rho=3.0")
    key, _, raw = item.partition("=")
    path = [p for p in key.strip().split(".") if p]
    if not path:
        raise ConfigError("--set", item, "empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return path, value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    for item in overrides:
        path, value = parse_override(item)
        node = data
        for p in path[:-1]:
            nxt = node.get(p)
            if nxt is None:
                nxt = node[p] = {}
            if not isinstance(nxt, dict):
                raise ConfigError("--set", ".".join(path), f"{p!r} is not a mapping")
            node = nxt
        node[path[-1]] = value
    return data


def load_experiment_text(text: str, source: str, overrides: list[str] | None = None) -> Experiment:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(source, "", f"not valid YAML{where}: {problem}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(source, "(top level)", "expected a mapping of sections")
    apply_overrides(data, overrides or [])
    exp = load_dataclass(Experiment, data, source)
    exp.source = source
    exp.text = text
    return exp


def load_experiment(path: str | Path, overrides: list[str] | None = None) -> Experiment:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(p), "", "no such file") from None
    except IsADirectoryError:
        raise ConfigError(str(p), "", "is a directory, expected an experiment YAML file") from None
    except PermissionError:
        raise ConfigError(str(p), "", "permission denied") from None
    except UnicodeDecodeError:
        raise ConfigError(str(p), "", "not a text file (UTF-8 YAML expected)") from None
    return load_experiment_text(text, str(p), overrides)
