"""The modules compiled with C doubles (an augmenting .pxd beside the source: twiplab/sensors.pxd,
twiplab/integrate.pxd) compute what their source computes, bit for bit.

What a user relies on: the simulated board's sensor counts and the plant's RK4 step are the same whether
``pip install`` compiled them or they run from source, for ordinary inputs and for the edge cases the
loop can meet (a zero's sign, NaN, ±inf, huge values, saturation, rounding ties, a zero step): the same
values, the same types (a count stays a Python int), the same exceptions. Each case is run in two fresh
interpreters, one with ``TWIPLAB_PURE_PYTHON=1`` (the source) and one importing the compiled modules, and
their outputs are compared (floats by their hex digits: every bit, NaN and -0.0 included). Skipped, like
tests/test_compiled.py, where nothing was compiled at install (unless ``TWIPLAB_EXPECT_COMPILED=1``).
"""

from __future__ import annotations

import copy
import json
import math
import pickle
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from tests.test_compiled import COMPILED, _python, needs_compiled

TYPED = ("twiplab.sensors", "twiplab.integrate")  # the modules with an augmenting .pxd tested here

SPECIALS = [0.0, -0.0, math.nan, math.inf, -math.inf, 1e300, -1e300, 5e-324, -1e-310, 1e16]


def _encode(value: Any) -> Any:
    """A JSON-able image of ``value`` that keeps every bit and the type a caller sees: a float (numpy's
    float64 is one) by its hex digits, an int as an int (a numpy integer would be told apart)."""
    if isinstance(value, tuple | list):
        return [_encode(v) for v in value]
    if isinstance(value, bool):
        return f"bool {value}"
    if isinstance(value, int):
        return f"int {value}"
    if isinstance(value, float):
        return f"float {float(value).hex()}"
    return f"{type(value).__name__} {value!r}"


def _call(fn: Callable[..., Any], *args: Any) -> Any:
    try:
        return _encode(fn(*args))
    except (ArithmeticError, ValueError, TypeError) as exc:  # (the same error, either way)
        return f"{type(exc).__name__}: {exc}"


def _floats(rng: np.random.Generator, n: int, scale: float) -> Iterator[float]:
    for k in range(n):
        yield SPECIALS[k // 10 % len(SPECIALS)] if k % 10 == 0 else float(rng.normal(0.0, scale))


def sensors_outputs() -> list[Any]:
    """SensorModel.sample, encoder_counts_of and their views, for several boards, over three noise blocks."""
    from twiplab.sensors import SensorModel, SensorParams

    out: list[Any] = []
    boards: list[dict[str, Any]] = [
        {"seed": 3},
        {"seed": 5, "gyro_bias_rad_s": (0.01, -0.02, 0.03), "accel_bias_m_s2": (0.3, -0.1, 0.2)},
        {"seed": 6, "mag_bias_uT": (1.0, -2.0, 0.5), "earth_field_world_uT": (21.0, 3.0, -39.0)},
        {"seed": 7, "imu_axes": ("+x", "-y", "-z"), "encoder_signs": (1, -1)},  # remounted, mirrored
        {"seed": 8, "gyro_full_scale_dps": 250.0, "accel_full_scale_g": 2.0, "mag_noise_std_uT": 900.0},
        {"encoder_offset_left_counts": 5, "encoder_offset_right_counts": -(2**31)},
    ]
    for settings in boards:
        model = SensorModel(SensorParams(**settings))
        rng = np.random.default_rng(12)
        n = 2600  # past two blocks of pre-drawn noise
        rows = zip(
            _floats(rng, n, 0.8),
            _floats(rng, n, 5.0),
            _floats(rng, n, 60.0),
            _floats(rng, n, 90.0),
            strict=True,
        )
        for theta, pitch_rate, wheel_accel, pitch_accel in rows:
            out.append(_call(model.sample, theta, pitch_rate, wheel_accel, pitch_accel))
            out.append(_call(model.encoder_counts_of, wheel_accel, theta))
        for k in range(-3, 4):  # ints and numpy scalars are floats to the source too
            out.append(_call(model.sample, k, -k, 2 * k, np.float64(k / 7)))
            out.append(_call(model.encoder_counts_of, np.float64(k * 1e9), k))
        x, xdot = np.array([0.3, -1.0, 0.2, 0.7]), np.array([-1.0, 4.0, 0.7, -9.0])
        out.append(_call(model.imu_counts, x, xdot))
        out.append(_call(model.imu_true, list(x), tuple(xdot)))
        out.append(_call(model.encoder_counts, x))
        out.append(_encode((model._noise_index, len(model._block))))
        # a pickled or copied board goes on with the same noise
        for clone in (pickle.loads(pickle.dumps(model)), copy.deepcopy(model)):
            out.append([_call(clone.sample, 0.1, 0.2, 0.3, 0.4) for _ in range(3)])
    # rounding ties and the int16 limits, on a noise-free board (v = value / lsb exactly)
    quiet = {"gyro_noise_std_rad_s": 0.0, "accel_noise_std_m_s2": 0.0, "mag_noise_std_uT": 0.0}
    model = SensorModel(SensorParams(**quiet))
    lsb = model.scales.gyro_rad_s_per_count
    for counts in (0.5, -0.5, 1.5, -1.5, 2.5, 32766.5, 32767.0, 32767.5, -32767.5, -32768.0, -32768.5, 1e5):
        for rate in (
            counts * lsb,
            math.nextafter(counts * lsb, math.inf),
            math.nextafter(counts * lsb, -math.inf),
        ):
            out.append(_call(model.sample, 0.0, rate, 0.0, 0.0))
    return out


def integrate_outputs() -> list[Any]:
    """rk4_held_step of the paper's plant: random states, held torques and motor laws, edge cases."""
    from twiplab.integrate import ZERO, rk4_held_step
    from twiplab.model import Coefficients, TwipParameters, make_eq4_terms

    terms = make_eq4_terms(Coefficients.from_parameters(TwipParameters()))
    rng = np.random.default_rng(13)
    dampings = (ZERO, float("0.0"), -0.0, 0.31, math.nan, math.inf, np.float64(0.27), 0)
    out: list[Any] = []
    for k in range(1500):
        x = [float(v) for v in rng.uniform([-20, -20, -1.5, -20], [20, 20, 1.5, 20])]
        if k % 5 == 0:
            x[int(rng.integers(4))] = SPECIALS[int(rng.integers(len(SPECIALS)))]
        drive = float(rng.uniform(-3, 3)) if k % 7 else SPECIALS[k // 7 % len(SPECIALS)]
        h = (1e-3, 2e-3, 1e-3 / 3, 0.0, -1e-3)[k % 5]
        damping = dampings[k % len(dampings)]
        out.append(_call(rk4_held_step, terms, h, *x, drive, damping))
        try:  # the terms at x, passed in (as the board does)
            at_x = terms(x[2], x[3])
        except ValueError:  # (sin of ±inf: the step without them raises it too)
            continue
        out.append(_call(rk4_held_step, terms, h, *x, drive, damping, at_x))
    out.append(_call(rk4_held_step, terms, np.float64(1e-3), 1, 2, np.float64(0.1), 0, 1))
    return out


_SHOW = (
    "import importlib, json; from tests import test_compiled_numeric as t; "
    "print(json.dumps([importlib.import_module(m).__file__ for m in t.TYPED])); "
    "print(json.dumps(t.{what}()))"
)


@needs_compiled
@pytest.mark.parametrize("what", ["sensors_outputs", "integrate_outputs"])
def test_the_typed_compiled_modules_compute_what_their_source_computes_bit_for_bit(what: str) -> None:
    assert set(TYPED) <= set(COMPILED), COMPILED
    files_source, source = _python("-c", _SHOW.format(what=what), pure=True).splitlines()
    files_compiled, compiled = _python("-c", _SHOW.format(what=what)).splitlines()
    assert all(f.endswith(".py") for f in json.loads(files_source)), files_source
    assert not any(f.endswith(".py") for f in json.loads(files_compiled)), files_compiled
    expected, got = json.loads(source), json.loads(compiled)
    assert len(expected) > 1000
    assert any("ValueError" in str(v) for v in expected)  # (the edge cases were reached)
    different = [(k, a, b) for k, (a, b) in enumerate(zip(expected, got, strict=True)) if a != b]
    assert different == [], different[:5]
