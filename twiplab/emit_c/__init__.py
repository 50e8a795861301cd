"""``twiplab design EXP.yaml --emit-c DIR``: the experiment's design as single-precision C for the firmware.

Writes ``twip_design.h`` and ``twip_design.c`` (C99, no dynamic memory, no double): the state estimator of
:mod:`twiplab.estimation` (Mahony filter with accelerometer compensation, wheel tracking observer, the
experiment's gains), the controller of the experiment (regular-form SMC of eq. (28)/(40) with its switching
function and boundary layer, or the LQR / PID baselines; ``controller.type: none`` emits the SMC, as the
simulated board runs it in ONBOARD mode), the torque limit and the motor map (torque -> duty with back-EMF
compensation, :func:`twiplab.motor.duty_for_torque`), and β(t, x), γ(t, x) compiled from the experiment's
expression AST. The header carries the experiment's name and hash and the protocol hash it was built for.

The host's :class:`twiplab.pipeline.ControlPipeline` is the reference: the same inputs give the same
outputs to single precision (tests/test_emit_c.py runs both on recorded Telemetry).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

from twiplab import protocol as p
from twiplab.config import Experiment
from twiplab.control.factory import lqr_gain_for, smc_design_for
from twiplab.emit_c.expr_c import NotExpressible, expression_to_c, float_literal
from twiplab.errors import ConfigError
from twiplab.estimation import DEFAULT_GYRO_BIAS_LIMIT_RAD_S, DEFAULT_WHEEL_DAMPING

__all__ = ["EmittedDesign", "emit_design", "experiment_hash"]

_TEMPLATES = Path(__file__).with_name("templates")


@dataclass(frozen=True)
class EmittedDesign:
    header: Path
    source: Path
    experiment_hash: int


def experiment_hash(exp: Experiment) -> int:
    """First four bytes (big-endian) of the SHA-256 of the resolved experiment as canonical JSON."""
    text = json.dumps(exp.resolved(), sort_keys=True, separators=(",", ":"), default=str)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "big")


def _f(value: float) -> str:
    return float_literal(value)


def _expr(exp: Experiment, key: str, text: str | float) -> str:
    try:
        return expression_to_c(str(text))
    except NotExpressible as exc:
        raise ConfigError(exp.source, key, f"expression {text!r} cannot be emitted as C: {exc}") from None
    except SyntaxError as exc:
        raise ConfigError(exp.source, key, f"expression {text!r} does not parse: {exc.msg}") from None


def _controller_constants(exp: Experiment) -> dict[str, str]:
    cfg = exp.controller
    kind = "smc" if cfg.type == "none" else cfg.type
    x_d = exp.reference.x_d
    out = {"CONTROLLER_KIND": kind, "CONTROLLER_ID": str(("smc", "lqr", "pid").index(kind))}
    for i, v in enumerate(x_d):
        out[f"XD{i + 1}"] = _f(v)
    # placeholders every controller's code needs to compile (only the chosen one runs)
    smc_keys: tuple[str, ...] = ("D1", "D2", "D3", "THETA", "SCALE", "K2", "K3", "K4")
    smc_keys += ("ABS_B2", "FACTOR", "RHO", "PHI", "OFFSET")
    for k in smc_keys:
        out[k] = "0.0f"
    for k in ("LQR_K1", "LQR_K2", "LQR_K3", "LQR_K4"):
        out[k] = "0.0f"
    for k in ("PID_KP", "PID_KI", "PID_KD", "PID_WKP", "PID_WKD", "PID_MAX_REF", "PID_I_LIMIT", "PID_DT"):
        out[k] = "0.0f"
    out["SWITCHING"] = "0"
    out["BETA"] = out["GAMMA"] = "0.0f"
    if kind == "smc":
        d = smc_design_for(exp)
        d1, d2, d3 = d.delta
        offset = d.A_norm * math.sqrt(sum(v * v for v in x_d))
        out.update(
            D1=_f(d1),
            D2=_f(d2),
            D3=_f(d3),
            THETA=_f(d.Theta),
            SCALE=_f(d.scale),
            K2=_f(d.k_omega2),
            K3=_f(d.k_omega3),
            K4=_f(d.k_omega4),
            ABS_B2=_f(abs(d.B2)),
            FACTOR=_f(d.switching_gain_factor),
            RHO=_f(cfg.rho),
            PHI=_f(cfg.boundary_layer),
            OFFSET=_f(offset),
            SWITCHING=str(("sign", "sat", "tanh").index(cfg.switching)),
            BETA=_expr(exp, "controller.beta", cfg.beta),
            GAMMA=_expr(exp, "controller.gamma", cfg.gamma),
        )
    elif kind == "lqr":
        gains = [float(v) for v in lqr_gain_for(exp)]
        out.update({f"LQR_K{i + 1}": _f(v) for i, v in enumerate(gains)})
    else:
        pid = cfg.pid
        out.update(
            PID_KP=_f(pid.pitch_kp),
            PID_KI=_f(pid.pitch_ki),
            PID_KD=_f(pid.pitch_kd),
            PID_WKP=_f(pid.wheel_kp),
            PID_WKD=_f(pid.wheel_kd),
            PID_MAX_REF=_f(pid.max_pitch_ref_rad),
            PID_I_LIMIT=_f(pid.integral_limit),
            PID_DT=_f(1.0 / exp.device.telemetry_rate_hz),  # the controller runs once per Telemetry
        )
    return out


def _constants(exp: Experiment) -> dict[str, str]:
    e = exp.estimator
    m = exp.motor_params()
    lim = exp.plant.torque_limit_Nm
    out = {
        "EXPERIMENT": exp.name.replace("\\", "_").replace('"', "_"),
        "EXPERIMENT_HASH": f"0x{experiment_hash(exp):08X}",
        "PROTOCOL_HASH": f"0x{p.PROTOCOL_HASH:08X}",
        "MAHONY_KP": _f(e.mahony_kp),
        "MAHONY_KI": _f(e.mahony_ki),
        "BIAS_LIMIT": _f(DEFAULT_GYRO_BIAS_LIMIT_RAD_S),
        "USE_MAG": "1" if e.use_magnetometer else "0",
        "WHEEL_WN": _f(2.0 * math.pi * e.wheel_bandwidth_hz),
        "WHEEL_ZETA": _f(DEFAULT_WHEEL_DAMPING),
        "RESET_AFTER_GAP_US": "500000u",
        "IMU_HEIGHT": _f(e.imu_height_m),
        "WHEEL_RADIUS": _f(exp.plant.params.R),
        "ACCEL_FILTER_S": _f(e.accel_compensation_filter_s),
        "WHEEL_START": _f(exp.plant.x0[0]),
        "TORQUE_LIMIT": _f(lim if lim is not None else 0.0),
        "HAS_TORQUE_LIMIT": "1" if lim is not None else "0",
        "MOTOR_K_CURRENT": _f(1.0 / (m.gearbox_efficiency * m.gear_ratio * m.torque_constant_Nm_per_A)),
        "MOTOR_R": _f(m.armature_resistance_ohm),
        "MOTOR_G_KE": _f(m.gear_ratio * m.back_emf_V_s_per_rad),
        "MOTOR_SUPPLY": _f(m.supply_voltage_V),
        "MOTOR_MAX_DUTY": _f(m.max_duty),
    }
    out.update(_controller_constants(exp))
    return out


def _fill(template: str, values: dict[str, str]) -> str:
    text = template
    for key, value in values.items():
        text = text.replace("@" + key + "@", value)
    if "@" in text.replace("@brief", ""):
        missing = text[text.index("@") :].split("\n", 1)[0]
        raise RuntimeError(f"unfilled template placeholder near {missing!r}")
    return text


def emit_design(exp: Experiment, out_dir: Path) -> EmittedDesign:
    """Write ``twip_design.h`` and ``twip_design.c`` for ``exp`` into ``out_dir`` (created if needed).

    Everything is computed before anything is written, so a refused experiment writes nothing."""
    values = _constants(exp)
    header = _fill((_TEMPLATES / "twip_design.h.in").read_text(), values)
    source = _fill((_TEMPLATES / "twip_design.c.in").read_text(), values)
    out_dir.mkdir(parents=True, exist_ok=True)
    h, c = out_dir / "twip_design.h", out_dir / "twip_design.c"
    h.write_text(header)
    c.write_text(source)
    return EmittedDesign(h, c, experiment_hash(exp))
