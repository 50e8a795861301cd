"""The Rerun blueprint shipped with twiplab, built in code from the entities a log (or a live run) holds.

Layout: on the left the 3D robot, σ with its boundary layer and the event log; on the right one tab per
group of time series:

* **Fig. 2 states** — x1..x4 (``/twip/state``) each with its desired value x_d (the paper's Figure 2), and
  the simulated plant's true state (``/sim/truth``) when a simulated device was run;
* **Fig. 3 errors** — e1..e4 = x − x_d (``/twip/control``) (Figure 3);
* **Fig. 4 control** — total and per-motor torque, PWM duty per wheel (Figure 4; the duty as logged on
  ``/twip/actuator`` (−1..1) and, on a device, in its own panel as applied or commanded on ``/wire/*``
  (basis points));
* **SMC** — u = u_eq + u_sw (u with u_eq, and u_sw apart), β, γ and the switching gain;
* **Disturbance** — τ_B, τ_W and their declared bounds (simulation);
* **IMU (raw)**, **Encoders** (``/wire/telemetry`` counts), **Link** (``/link/stats``, one panel per
  unit), **Estimator** (one panel per quantity) — device topics, when present;
* **Other topics** — one inner tab for each topic not placed above (what a developer opens one at a time).

What a control engineer reads at a glance: every series is drawn with min/max aggregation (the chattering
of u and σ and every peak stay visible when many samples share a pixel); a quantity has one colour in
every panel (x1 and e1 alike, :mod:`twiplab.quantities`), the simulated truth a paler shade of its
estimate, left blue and right red; panels of one quantity have no legend (their title says what is
drawn), the others a legend in the top corner above headroom left over the data (when the data's range is
known: a whole log); labels have no combining characters (the viewer drops them).

Panels are only included when the log has data for them; :func:`layout` returns the plain description
(tests read the entity paths from it), :func:`build_blueprint` the ``rerun.blueprint.Blueprint``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import rerun.blueprint as rrb
import rerun.blueprint.archetypes as rrba

from twiplab.quantities import (
    BETA,
    DUTY_LEFT,
    ERRORS,
    GAMMA,
    SIGMA,
    STATES,
    SWITCHING_GAIN,
    TORQUE_LEFT,
    TORQUE_RIGHT,
    U_APPLIED,
    U_EQUIVALENT,
    U_SWITCHING,
    U_TOTAL,
)
from twiplab.view.entities import (
    ACTUATOR_TOPIC,
    CONTROL_TOPIC,
    EVENT_TOPIC,
    GROUND,
    ROBOT,
    SIGMA_LOWER,
    SIGMA_UPPER,
    STATE_TOPIC,
    TRUTH_TOPIC,
    WORLD,
    field_entity,
    reference_entity,
    topic_entity,
)

TELEMETRY = "/wire/telemetry/"  # Telemetry fields (twiplab.log.wire_records): raw counts
# The legend's corner, with headroom above the data when the range is known (see layout)
LEGEND_CORNER = rrb.components.Corner2D.RightTop
HEADROOM = 0.45  # of the data's span, added above it for the legend


@dataclass
class Panel:
    """One view: ``kind`` is timeseries, spatial3d or textlog; ``contents`` are exact entity paths.

    ``legend``: the legend's corner, None for no legend (the title then says what is drawn).
    """

    title: str
    kind: str
    contents: list[str]
    origin: str = "/"
    legend: rrb.components.Corner2D | None = LEGEND_CORNER
    y_range: tuple[float, float] | None = None


@dataclass
class Tab:
    title: str
    panels: list[Panel]
    columns: int = 1
    nested: bool = False  # one inner tab per panel (many panels a developer opens one at a time)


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


Ranges = Mapping[str, tuple[float, float]]


def _present(entities: set[str], paths: Iterable[str]) -> list[str]:
    return [p for p in paths if p in entities]


def _ts(
    title: str,
    entities: set[str],
    paths: Iterable[str],
    legend: rrb.components.Corner2D | None = LEGEND_CORNER,
) -> Panel | None:
    have = _present(entities, paths)
    return Panel(title, "timeseries", have, legend=legend) if have else None


def _matching(entities: set[str], prefix: str, pattern: str) -> list[str]:
    rx = re.compile(pattern)
    return sorted(e for e in entities if e.startswith(prefix) and rx.search(e[len(prefix) :]))


def _c(q: object) -> str:
    return field_entity(CONTROL_TOPIC, q.field)  # type: ignore[attr-defined]


def _a(q: object) -> str:
    return field_entity(ACTUATOR_TOPIC, q.field)  # type: ignore[attr-defined]


def _field_units() -> dict[str, str]:
    """Entity path → unit, from the log package's field tables (every record twiplab logs)."""
    from twiplab.log.catalog import all_specs

    return {field_entity(s.topic, f.name): f.unit for s in all_specs() for f in s.fields}


_COUNTER_STEMS = ("frames_ok", "telemetry_received", "commands_sent")  # growing totals, not error counts


def _by_unit(paths: list[str], units: Mapping[str, str]) -> dict[str, list[str]]:
    """Group ``paths`` by unit: growing totals apart from error counts, so each axis holds one kind."""
    groups: dict[str, list[str]] = {}
    for e in paths:
        name = e.rsplit("/", 1)[1]
        unit = units.get(e, "")
        if unit:
            key = f"[{unit}]"
        elif name in _COUNTER_STEMS:
            key = "totals [count]"
        else:
            key = "errors and losses [count]"
        groups.setdefault(key, []).append(e)
    return groups


_AXIS = re.compile(r"_(?:[xyzw]|left|right)(?=_|$)")
_UNIT_SUFFIX = re.compile(r"_(?:rad_s|rad|s|Nm|m|Hz|us|ns)$")


def _by_quantity(paths: list[str]) -> dict[str, list[str]]:
    """Group ``paths`` by the quantity they name: axes (x, y, z, w) and sides (left, right) together."""
    groups: dict[str, list[str]] = {}
    for e in paths:
        name = _UNIT_SUFFIX.sub("", e.rsplit("/", 1)[1])
        groups.setdefault(_AXIS.sub("", name) or name, []).append(e)
    return groups


def layout(entities: Iterable[str], ranges: Ranges | None = None) -> Layout:
    """The panels for the entities present (see the module docstring).

    ``ranges`` (entity → finite min, max; known when a whole log is converted) gives panels with a legend
    headroom above the data, so the legend in the top corner covers none of it.
    """
    ents = set(entities)
    out = Layout()
    placed: set[str] = set()

    def add_tab(title: str, panels: list[Panel | None], columns: int = 1, nested: bool = False) -> None:
        have = [p for p in panels if p is not None]
        if have:
            out.tabs.append(Tab(title, have, columns, nested))
            for p in have:
                placed.update(p.contents)

    # Left column: robot, σ, events
    robot = [e for e in sorted(ents) if e in (ROBOT, GROUND) or e.startswith(ROBOT + "/")]
    if robot:
        out.left.append(Panel("Robot (body colour: sign of σ)", "spatial3d", robot, origin=WORLD))
        placed.update(robot)
    band = SIGMA_UPPER in ents
    sig = _ts(
        "σ and boundary layer ±φ" if band else "σ (eq. 18)",
        ents,
        [_c(SIGMA), SIGMA_UPPER, SIGMA_LOWER],
        legend=None,
    )
    if sig is not None:
        out.left.append(sig)
        placed.update(sig.contents)
    ev = topic_entity(EVENT_TOPIC)
    if ev in ents:
        out.left.append(Panel("Events", "textlog", [ev], origin=ev, legend=None))
        placed.add(ev)

    def state_panel(i: int) -> Panel | None:
        q = STATES[i]
        est, truth = field_entity(STATE_TOPIC, q.field), field_entity(TRUTH_TOPIC, q.field)
        title = f"{q.label} · pale: truth" if truth in ents else q.label
        return _ts(title, ents, [truth, est, reference_entity(i)], legend=None)

    add_tab("Fig. 2 states", [state_panel(i) for i in range(4)], columns=2)
    add_tab("Fig. 3 errors", [_ts(q.label, ents, [_c(q)], legend=None) for q in ERRORS], columns=2)
    torque = [_c(U_APPLIED), _c(U_TOTAL), _a(TORQUE_LEFT), _a(TORQUE_RIGHT)]
    duty = [_a(DUTY_LEFT), field_entity(ACTUATOR_TOPIC, "duty_right")]
    wire_duty = _matching(ents, "/wire/", r"duty")
    add_tab(
        "Fig. 4 control",
        [
            _ts("torque u and per motor [N·m]", ents, torque),
            _ts("PWM duty per wheel (−1..1 of 12 V)", ents, duty),
            _ts("PWM duty on the wire [bp, ±10000]", ents, wire_duty),
        ],
    )
    add_tab(
        "SMC",
        [
            # the chattering u_sw on its own axis: on one with u and u_eq it would cover them
            _ts("u and its equivalent part u_eq [N·m]", ents, [_c(U_EQUIVALENT), _c(U_TOTAL)]),
            _ts("switching part u_sw [N·m]", ents, [_c(U_SWITCHING)], legend=None),
            _ts("bounds β, γ and switching gain", ents, [_c(BETA), _c(GAMMA), _c(SWITCHING_GAIN)]),
        ],
    )
    matched = [field_entity("/twip/disturbance", n) for n in ("tau_B_Nm", "f_m_norm", "beta_bound")]
    unmatched = [field_entity("/twip/disturbance", n) for n in ("tau_W_Nm", "f_u2_norm", "gamma_bound")]
    add_tab(
        "Disturbance",
        [_ts("matched τ_B vs β [N·m]", ents, matched), _ts("unmatched ‖f_u2‖ vs γ", ents, unmatched)],
    )
    add_tab(
        "IMU (raw)",
        [
            _ts("gyro x, y, z [counts]", ents, _matching(ents, TELEMETRY, r"^gyro_[xyz]")),
            _ts("accelerometer x, y, z [counts]", ents, _matching(ents, TELEMETRY, r"^accel_[xyz]")),
            _ts("magnetometer x, y, z [counts]", ents, _matching(ents, TELEMETRY, r"^mag_[xyz]")),
        ],
    )
    add_tab(
        "Encoders",
        [_ts("encoder counts, left and right", ents, _matching(ents, TELEMETRY, r"^encoder_(left|right)"))],
    )
    units = _field_units()
    link = sorted(e for e in ents if e.startswith("/link/stats/") and e not in placed)
    add_tab("Link", [_ts(f"link {k}", ents, v) for k, v in sorted(_by_unit(link, units).items())], columns=2)
    est = sorted(e for e in ents if e.startswith("/estimator/") and e not in placed)
    add_tab(
        "Estimator",
        [_ts(_quantity_title(k, v, units), ents, v) for k, v in _by_quantity(est).items()],
        columns=2,
    )
    # Everything else, one panel per topic (the parent path of each scalar entity), one inner tab each.
    rest = sorted(e for e in ents if e not in placed and not e.startswith(("/scene", "/derived")))
    groups: dict[str, list[str]] = {}
    for e in rest:
        groups.setdefault(e.rsplit("/", 1)[0] or "/", []).append(e)
    add_tab(
        "Other topics",
        [Panel(topic, "timeseries", paths) for topic, paths in sorted(groups.items())],
        nested=True,
    )
    if ranges:
        for p in out.panels():
            if p.kind == "timeseries" and p.legend is not None:
                p.y_range = _with_headroom([ranges[e] for e in p.contents if e in ranges])
    return out


_STEM_TITLES = {"q": "attitude quaternion q", "dt": "sample interval dt"}


def _quantity_title(stem: str, paths: list[str], units: Mapping[str, str]) -> str:
    unit = units.get(paths[0], "")
    name = _STEM_TITLES.get(stem, stem.replace("_", " "))
    return f"{name} [{unit}]" if unit else name


def _with_headroom(spans: list[tuple[float, float]]) -> tuple[float, float] | None:
    if not spans:
        return None
    lo, hi = min(s[0] for s in spans), max(s[1] for s in spans)
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    return (lo - 0.05 * span, hi + HEADROOM * span)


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
        return rrb.TextLogView(
            name=p.title,
            origin=p.origin,
            contents=[f"+ {c}" for c in p.contents],
            columns=rrba.TextLogColumns(  # the entity column is the same on every row: its width goes to text
                text_log_columns=[
                    rrb.encodings.TextLogColumn("LogLevel"),
                    rrb.encodings.TextLogColumn("EntityPath", visible=False),
                    rrb.encodings.TextLogColumn("Body"),
                ]
            ),
        )
    legend = (
        rrb.PlotLegend(visible=False) if p.legend is None else rrb.PlotLegend(corner=p.legend, visible=True)
    )
    return rrb.TimeSeriesView(
        name=p.title,
        origin="/",
        contents=[f"+ {c}" for c in p.contents],
        plot_legend=legend,
        axis_y=rrb.ScalarAxis(range=p.y_range) if p.y_range is not None else None,
    )


def _tab(t: Tab) -> rrb.Container:
    views = [_view(p) for p in t.panels]
    if t.nested and len(views) > 1:
        return rrb.Tabs(*views, name=t.title)
    if t.columns > 1 and len(views) > 1:
        return rrb.Grid(*views, grid_columns=t.columns, name=t.title)
    return rrb.Vertical(*views, name=t.title)


def build_blueprint(
    entities: Iterable[str] | Layout, active_tab: str | None = None, collapse_panels: bool = False
) -> rrb.Blueprint:
    """The blueprint for ``entities`` (or a :func:`layout`); ``active_tab`` the title of the tab opened
    (default the first), ``collapse_panels`` hides the viewer's side panels (screenshots)."""
    lay = entities if isinstance(entities, Layout) else layout(entities)
    tabs = [_tab(t) for t in lay.tabs]
    titles = [t.title for t in lay.tabs]
    active = titles.index(active_tab) if active_tab in titles else 0
    right = rrb.Tabs(*tabs, active_tab=active) if tabs else None
    left = (
        rrb.Vertical(*[_view(p) for p in lay.left], row_shares=_left_shares(lay.left)) if lay.left else None
    )
    if left is not None and right is not None:
        root: rrb.Container = rrb.Horizontal(left, right, column_shares=[2, 3])
    else:
        root = left or right or rrb.Vertical(rrb.TimeSeriesView(origin="/", name="all series"))
    # The time cursor follows the newest data: a whole log opens at its end (every panel drawn in full)
    # and a live run keeps up with the loop.
    time_panel = rrb.TimePanel(
        timeline="time", play_state="following", state="collapsed" if collapse_panels else None
    )
    return rrb.Blueprint(root, time_panel, collapse_panels=collapse_panels)


def _left_shares(panels: list[Panel]) -> list[float]:
    """Robot 3, σ 3, events 2: enough rows for the events of a run and a readable σ."""
    return [3.0 if p.kind in ("spatial3d", "timeseries") else 2.0 for p in panels]
