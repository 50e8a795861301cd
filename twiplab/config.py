"""Experiment files: one YAML document describing plant, controller, disturbances and run settings.

Loading is strict (see :mod:`twiplab.schema_load`): an unknown or mistyped key, a missing required key, a
wrong type, an unknown controller type or an expression that does not parse is refused with one line
naming the file and the dotted key. ``--set key.path=value`` overrides are applied before validation.
"""

from __future__ import annotations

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
    rate_hz: float = 50.0  # how often batched data is sent to the viewer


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
    source: str = field(init=False, default="<experiment>")
    text: str = field(init=False, default="")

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
