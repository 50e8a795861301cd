"""Issue 11: every number of the experiment schema has a declared domain, and no value can switch a safety
limit off. The walk below covers every numeric key of the schema, so a key added without a domain fails here
(declare one with ``setting(default, domain, doc)``, see ``twiplab/config/schema.py``)."""

from __future__ import annotations

import copy
import dataclasses
import math
import types
import typing
from typing import Any, get_args, get_origin, get_type_hints

import pytest

from tests.conftest import EXPERIMENTS
from twiplab.config import Experiment, experiment_from_data, parse_yaml
from twiplab.config.domain import OVERRIDES, field_domain
from twiplab.config.strict import settings_of
from twiplab.errors import ConfigError

U32 = r"%s: must be an integer in 0\.\.4294967295"
BASE = parse_yaml((EXPERIMENTS / "paper_sim.yaml").read_text(), "paper_sim.yaml")


def _numeric(tp: Any) -> bool:
    if tp in (int, float):
        return True
    return any(_numeric(a) for a in get_args(tp) if a is not Ellipsis)


def _shape(tp: Any) -> int | None:
    """How many numbers a --set value of this type is (None: a scalar)."""
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        shapes = [_shape(a) for a in get_args(tp) if a is not type(None) and a is not str]
        return shapes[0]
    if origin is tuple:
        args = get_args(tp)
        if args and args[-1] is Ellipsis:
            if get_origin(args[0]) is tuple:
                return None  # a matrix (controller.Q): its diagonal form is tried at lqr.Q
            return 4
        return len(args)
    return None


def numeric_keys() -> list[tuple[str, Any, dataclasses.Field, Any]]:
    out = []

    def walk(cls: type, prefix: str) -> None:
        hints = get_type_hints(cls)
        fields = (
            settings_of(cls)
            if cls is Experiment or hasattr(cls, "KEY")
            else {f.name: f for f in dataclasses.fields(cls)}
        )
        for name, f in fields.items():
            key = f"{prefix}.{name}" if prefix else name
            tp = hints[name]
            if f.metadata.get(OVERRIDES) is not None:
                target = f.metadata[OVERRIDES]
                target_hints = get_type_hints(target)
                for g in dataclasses.fields(target):
                    if _numeric(target_hints[g.name]):
                        out.append((f"{key}.{g.name}", target, g, target_hints[g.name]))
            elif dataclasses.is_dataclass(tp):
                walk(tp, key)  # type: ignore[arg-type]
            elif _numeric(tp) and tp is not bool:
                out.append((key, cls, f, tp))

    walk(Experiment, "")
    return out


KEYS = numeric_keys()


def test_the_walk_finds_the_numbers_of_every_section():
    found = {k for k, *_ in KEYS}
    for key in (
        "safety.tilt_limit_rad",
        "plant.params.M_B",
        "plant.x0",
        "motor.gear_ratio",
        "device.sim.motor.max_duty",
        "device.sim.sensors.gyro_noise_std_rad_s",
        "device.sim.faults.seed",
        "controller.lqr.Q",
        "controller.beta",
        "log.flush_interval_s",
        "estimator.encoder_signs",
    ):
        assert key in found, key
    assert len(found) > 80


def test_every_number_has_a_declared_domain():
    missing = [key for key, cls, f, _ in KEYS if field_domain(cls, f) is None]
    assert not missing, (
        "numbers without a declared domain (use setting(default, domain, doc) in twiplab/config/schema.py): "
        + ", ".join(missing)
    )


def _literal(v: float) -> str:
    if math.isnan(v):
        return ".nan"
    if math.isinf(v):
        return ".inf" if v > 0 else "-.inf"
    return repr(v) if (isinstance(v, float) and v != int(v)) or abs(v) > 1e15 else str(int(v))


def _load(override: str) -> Experiment:
    return experiment_from_data(copy.deepcopy(BASE), "paper_sim.yaml", [override])


@pytest.mark.parametrize("key, cls, f, tp", KEYS, ids=[k for k, *_ in KEYS])
def test_no_key_takes_nan_inf_or_an_absurd_value(key, cls, f, tp):
    domain = field_domain(cls, f)
    assert domain is not None, f"{key}: no declared domain"
    n = _shape(tp)
    for value in (math.nan, math.inf, -math.inf, 1e300, 0, -1):
        item = _literal(value)
        text = f"{key}={item}" if n is None else f"{key}=[{', '.join([item] * n)}]"
        # NaN, ±inf and 1e300 are never a setting; 0 and -1 are refused where the domain excludes them
        if value in (0, -1) and domain.contains(value):
            try:
                _load(text)
            except ConfigError as exc:  # a check across fields may still refuse it, naming the key
                assert exc.key.startswith(key.rsplit(".", 1)[0]), (text, str(exc))
            continue
        with pytest.raises(ConfigError) as err:
            _load(text)
        assert err.value.source == "--set" and err.value.key.startswith(key), (text, str(err.value))
        assert len(str(err.value)) < 300


@pytest.mark.parametrize(
    "key",
    [
        "safety.tilt_limit_rad",
        "safety.silence_timeout_ms",
        "safety.crc_burst_window_ms",
        "device.tilt_cutoff_rad",
        "controller.boundary_layer",
        "plant.torque_limit_Nm",
        "run.duration_s",
        "simulation.duration_s",
        "transport.handshake_timeout_s",
        "controller.rho",
        "controller.rate_hz",
        "controller.lqr.R",
        "plant.params.M_B",
        "plant.params.g",
        "estimator.mahony_kp",
        "estimator.mahony_ki",
        "estimator.wheel_bandwidth_hz",
        "view.rate_hz",
        "log.flush_interval_s",
    ],
)
def test_safety_limits_refuse_nan_and_inf_with_key_and_domain(key):
    for item in (".nan", ".inf", "-.inf"):
        with pytest.raises(ConfigError) as err:
            _load(f"{key}={item}")
        msg = str(err.value)
        assert msg.startswith(f"--set: {key}: must be a finite number in "), msg
    for item in ("-1", "0"):
        if key in ("estimator.mahony_kp", "estimator.mahony_ki"):
            continue  # 0 is a valid gain for these
        with pytest.raises(ConfigError, match="must be a finite number in"):
            _load(f"{key}={item}")


@pytest.mark.parametrize(
    "override, why",
    [
        ("controller.rate_hz=10001", r"controller\.rate_hz: must be a finite number in \(0, 10000\]"),
        ("simulation.substeps=1001", r"simulation\.substeps: must be an integer in 1\.\.1000"),
        ("device.sim.substeps=1000000000", r"device\.sim\.substeps: must be an integer in 1\.\.1000"),
        ("run.duration_s=86401", r"run\.duration_s: must be a finite number in \(0, 86400\]"),
        ("device.watchdog_ms=100000", r"device\.watchdog_ms: must be an integer in 1\.\.10000"),
        (
            "device.sim.protocol_hash=1099511627776",
            U32 % "device.sim.protocol_hash",
        ),
        ("device.sim.protocol_hash=-1", U32 % "device.sim.protocol_hash"),
        ("simulation.seed=-1", U32 % "simulation.seed"),
        ("device.sim.seed=4294967296", U32 % "device.sim.seed"),
        ("plant.x0=[0, 0, .nan, 0]", r"plant\.x0\[2\]: must be a finite number"),
        ("controller.lqr.Q=[1, -1, 1, 1]", r"controller\.lqr\.Q: diagonal weights must be ≥ 0"),
        ("controller.lqr.R=0", r"controller\.lqr\.R: must be a finite number in \(0, "),
        (
            "device.sim.faults.drop_fraction=1",
            r"faults\.drop_fraction: must be a finite number in \[0, 1\)",
        ),
        ("view.web_port=99999", r"view\.web_port: must be an integer in 1\.\.65535"),
        (
            "device.sim.sensors.mag_noise_std_uT=-1",
            r"device\.sim\.sensors\.mag_noise_std_uT: must be a finite number",
        ),
    ],
)
def test_out_of_range_values_are_refused_with_the_domain(override, why):
    with pytest.raises(ConfigError, match=why):
        _load(override)


def test_the_same_domains_apply_to_files():
    text = (EXPERIMENTS / "paper_sim.yaml").read_text() + "\nsafety:\n  tilt_limit_rad: .nan\n"
    from twiplab.config import load_experiment_text

    with pytest.raises(ConfigError) as err:
        load_experiment_text(text, "exp.yaml")
    assert (
        str(err.value) == "exp.yaml: safety.tilt_limit_rad: must be a finite number in (0, 3.14159], got nan"
    )
