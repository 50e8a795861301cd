"""The Rerun blueprint shipped with twiplab, built in code from the entities a log (or a live run) holds.

Layout: on the left the 3D robot, σ with its boundary layer and the event log; on the right one tab per
group of time series:

* **Fig. 2 states** — x1..x4 (``/twip/state``) each with its desired value x_d (the paper's Figure 2), and
  the simulated plant's true state (``/sim/truth``) when a simulated device was run;
* **Fig. 3 errors** — e1..e4 = x − x_d (``/twip/control``) (Figure 3);
* **Fig. 4 control** — total and per-motor torque, PWM duty per wheel (Figure 4; the duty as logged on
  ``/twip/actuator`` and, on a device, as applied or commanded on ``/wire/*``);
* **SMC** — β, γ, switching gain, equivalent and switching parts of u;
* **Disturbance** — τ_B, τ_W and their declared bounds (simulation);
* **IMU (raw)**, **Encoders** (``/wire/telemetry`` counts), **Link** (``/link/stats``), **Estimator** —
  device topics, when present;
* **Other topics** — one panel for each topic not placed above (every numeric field is a series).

Panels are only included when the log has data for them; :func:`layout` returns the plain description
(tests read the entity paths from it), :func:`build_blueprint` the ``rerun.blueprint.Blueprint``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass, field

import rerun.blueprint as rrb

from twiplab.view.entities import (
    CONTROL_TOPIC,
    ERROR_FIELDS,
    ERROR_LABELS,
    EVENT_TOPIC,
    GROUND,
    ROBOT,
    SIGMA_LOWER,
    SIGMA_UPPER,
    STATE_FIELDS,
    STATE_LABELS,
    STATE_TOPIC,
    WORLD,
    field_entity,
    reference_entity,
    topic_entity,
)

TELEMETRY = "/wire/telemetry/"  # Telemetry fields (twiplab.log.wire_records): raw counts


@dataclass
class Panel:
    """One view: ``kind`` is timeseries, spatial3d or textlog; ``contents`` are exact entity paths."""

    title: str
    kind: str
    contents: list[str]
    origin: str = "/"


@dataclass
class Tab:
    title: str
    panels: list[Panel]
    columns: int = 1


@dataclass
class Layout:
    left: list[Panel] = field(default_factory=list)
    tabs: list[Tab] = field(default_factory=list)

    def panels(self) -> list[Panel]:
        return [*self.left, *(p for t in self.tabs for p in t.panels)]

    def entity_paths(self) -> set[str]:
        return {e for p in self.panels() for e in p.contents}

    def signature(self) -> tuple:
        return tuple((p.title, tuple(p.contents)) for p in self.panels())


def _present(entities: set[str], paths: Iterable[str]) -> list[str]:
    return [p for p in paths if p in entities]


def _ts(title: str, entities: set[str], paths: Iterable[str]) -> Panel | None:
    have = _present(entities, paths)
    return Panel(title, "timeseries", have) if have else None


def _matching(entities: set[str], prefix: str, pattern: str) -> list[str]:
    rx = re.compile(pattern)
    return sorted(e for e in entities if e.startswith(prefix) and rx.search(e[len(prefix) :]))


def layout(entities: Iterable[str]) -> Layout:
    """The panels for the entities present (see the module docstring)."""
    ents = set(entities)
    out = Layout()
    placed: set[str] = set()

    def add_tab(title: str, panels: list[Panel | None], columns: int = 1) -> None:
        have = [p for p in panels if p is not None]
        if have:
            out.tabs.append(Tab(title, have, columns))
            for p in have:
                placed.update(p.contents)

    # Left column: robot, σ, events
    robot = [e for e in sorted(ents) if e in (ROBOT, GROUND) or e.startswith(ROBOT + "/")]
    if robot:
        out.left.append(Panel("Robot (body colour: sign of σ)", "spatial3d", robot, origin=WORLD))
        placed.update(robot)
    sig = _ts(
        "σ and boundary layer ±φ", ents, [field_entity(CONTROL_TOPIC, "sigma"), SIGMA_UPPER, SIGMA_LOWER]
    )
    if sig is not None:
        out.left.append(sig)
        placed.update(sig.contents)
    ev = topic_entity(EVENT_TOPIC)
    if ev in ents:
        out.left.append(Panel("Events", "textlog", [ev], origin=ev))
        placed.add(ev)

    add_tab(
        "Fig. 2 states",
        [
            _ts(
                label,
                ents,
                [field_entity(STATE_TOPIC, f), field_entity("/sim/truth", f), reference_entity(i)],
            )
            for i, (f, label) in enumerate(zip(STATE_FIELDS, STATE_LABELS, strict=True))
        ],
        columns=2,
    )
    add_tab(
        "Fig. 3 errors",
        [
            _ts(f"{label} (e = x − x_d)", ents, [field_entity(CONTROL_TOPIC, f)])
            for f, label in zip(ERROR_FIELDS, ERROR_LABELS, strict=True)
        ],
        columns=2,
    )
    torque = [
        field_entity(CONTROL_TOPIC, "u_Nm"),
        field_entity(CONTROL_TOPIC, "u_applied_Nm"),
        field_entity("/twip/actuator", "torque_left_Nm"),
        field_entity("/twip/actuator", "torque_right_Nm"),
    ]
    duty = [field_entity("/twip/actuator", "duty_left"), field_entity("/twip/actuator", "duty_right")]
    duty += _matching(ents, "/wire/", r"duty")
    add_tab("Fig. 4 control", [_ts("torque u [N·m]", ents, torque), _ts("PWM duty per wheel", ents, duty)])
    add_tab(
        "SMC",
        [
            _ts("bounds β, γ and switching gain", ents,
                [field_entity(CONTROL_TOPIC, n) for n in ("beta", "gamma", "switching_gain")]),
            _ts("u = u_eq + u_sw [N·m]", ents,
                [field_entity(CONTROL_TOPIC, n) for n in ("u_equivalent_Nm", "u_switching_Nm", "u_Nm")]),
        ],
    )  # fmt: skip
    matched = [field_entity("/twip/disturbance", n) for n in ("tau_B_Nm", "f_m_norm", "beta_bound")]
    unmatched = [field_entity("/twip/disturbance", n) for n in ("tau_W_Nm", "f_u2_norm", "gamma_bound")]
    add_tab(
        "Disturbance",
        [_ts("matched τ_B vs β [N·m]", ents, matched), _ts("unmatched ‖f_u2‖ vs γ", ents, unmatched)],
    )
    add_tab(
        "IMU (raw)",
        [
            _ts("gyro [counts]", ents, _matching(ents, TELEMETRY, r"^gyro_[xyz]")),
            _ts("accelerometer [counts]", ents, _matching(ents, TELEMETRY, r"^accel_[xyz]")),
            _ts("magnetometer [counts]", ents, _matching(ents, TELEMETRY, r"^mag_[xyz]")),
        ],
    )
    add_tab("Encoders", [_ts("encoder counts", ents, _matching(ents, TELEMETRY, r"^encoder_(left|right)"))])
    link = sorted(e for e in ents if e.startswith("/link/stats/") and e not in placed)
    add_tab("Link", [_ts(topic, ents, [e for e in link if e.rsplit("/", 1)[0] == topic])
                     for topic in sorted({e.rsplit("/", 1)[0] for e in link})])  # fmt: skip
    est = sorted(e for e in ents if e.startswith("/estimator/") and e not in placed)
    add_tab("Estimator", [_ts(topic, ents, [e for e in est if e.rsplit("/", 1)[0] == topic])
                          for topic in sorted({e.rsplit("/", 1)[0] for e in est})])  # fmt: skip
    # Everything else, one panel per topic (the parent path of each scalar entity).
    rest = sorted(e for e in ents if e not in placed and not e.startswith(("/scene", "/derived")))
    groups: dict[str, list[str]] = {}
    for e in rest:
        groups.setdefault(e.rsplit("/", 1)[0] or "/", []).append(e)
    add_tab("Other topics", [Panel(topic, "timeseries", paths) for topic, paths in sorted(groups.items())])
    return out


def _view(p: Panel) -> rrb.View:
    if p.kind == "spatial3d":
        return rrb.Spatial3DView(
            name=p.title,
            origin=p.origin,
            contents=[f"+ {c}" for c in p.contents],
            eye_controls=rrb.EyeControls3D(
                position=[0.15, -0.9, 0.35], look_target=[0.0, 0.0, 0.1], tracking_entity=ROBOT
            ),
        )
    if p.kind == "textlog":
        return rrb.TextLogView(name=p.title, origin=p.origin, contents=[f"+ {c}" for c in p.contents])
    return rrb.TimeSeriesView(
        name=p.title,
        origin="/",
        contents=[f"+ {c}" for c in p.contents],
        plot_legend=rrb.PlotLegend(visible=True),
    )


def build_blueprint(entities: Iterable[str] | Layout) -> rrb.Blueprint:
    lay = entities if isinstance(entities, Layout) else layout(entities)
    tabs = []
    for t in lay.tabs:
        views = [_view(p) for p in t.panels]
        if t.columns > 1 and len(views) > 1:
            tabs.append(rrb.Grid(*views, grid_columns=t.columns, name=t.title))
        else:
            tabs.append(rrb.Vertical(*views, name=t.title))
    right = rrb.Tabs(*tabs, active_tab=0) if tabs else None
    left = (
        rrb.Vertical(*[_view(p) for p in lay.left], row_shares=_left_shares(lay.left)) if lay.left else None
    )
    if left is not None and right is not None:
        root: rrb.Container = rrb.Horizontal(left, right, column_shares=[2, 3])
    else:
        root = left or right or rrb.Vertical(rrb.TimeSeriesView(origin="/", name="all series"))
    return rrb.Blueprint(root, rrb.TimePanel(timeline="time"), collapse_panels=False)


def _left_shares(panels: list[Panel]) -> list[float]:
    return [3.0 if p.kind == "spatial3d" else (2.0 if p.kind == "timeseries" else 1.0) for p in panels]
