"""The typed topics of a twiplab log — one schema for simulation, simulated device and hardware.

Time: every record's ``t_s`` is *experiment time*: t = 0 is the first controller sample of the run (in
``twiplab sim``) or the first Telemetry sample after arming (in ``twiplab run``, measured on the device's
clock). The MCAP ``log_time`` (and ``publish_time``) is wall-clock ns since the Unix epoch: the epoch of
t = 0 (``twiplab.clock`` metadata) plus experiment time. Units are part of every field name.

Topics written by every run (sim, simdevice, hardware):

========================  =====================  ===================================================
topic                     record                 what
========================  =====================  ===================================================
/twip/state               PlantState             the state the controller acted on (true state in
                                                 ``sim``, estimator output on a device)
/twip/control             ControllerState        controller internals: e, ω, σ, β, γ, gains, u
/twip/actuator            ActuatorCommand        torque and PWM duty per wheel
/twip/disturbance         Disturbance            τ_B, τ_W and their declared bounds (simulation)
/twip/event               Event                  safety events, warnings, faults (text)
========================  =====================  ===================================================

The device topics (``/wire/*`` decoded messages, ``/link/*`` raw frames and link statistics,
``/estimator/*``) are added by the daemon; their schemas come from the protocol definition.
"""

from __future__ import annotations

from twiplab.log.schema import EnumSpec, FieldSpec, RecordSpec

F = FieldSpec

CONTROLLER_CODES = {"none": 0, "smc": 1, "lqr": 2, "pid": 3, "device": 4}
CONTROLLER = EnumSpec("Controller", tuple((name.upper(), code) for name, code in CONTROLLER_CODES.items()))

PLANT_STATE = RecordSpec(
    name="PlantState",
    topic="/twip/state",
    doc="TWIP state x = [Ψ_W, Ψ̇_W, θ_p, θ̇_p] (paper eq. 3)",
    fields=(
        F("t_s", "f64", "s", "experiment time"),
        F("wheel_angle_rad", "f64", "rad", "x1 = Ψ_W, wheel angle w.r.t. the vertical"),
        F("wheel_rate_rad_s", "f64", "rad/s", "x2 = Ψ̇_W"),
        F("pitch_rad", "f64", "rad", "x3 = θ_p, body pitch, positive leaning forward"),
        F("pitch_rate_rad_s", "f64", "rad/s", "x4 = θ̇_p"),
        F("wheel_travel_m", "f64", "m", "R·Ψ_W, distance rolled"),
        F("is_estimate", "bool", "", "true when estimated from sensors, false for the simulated truth"),
    ),
)

CONTROLLER_STATE = RecordSpec(
    name="ControllerState",
    topic="/twip/control",
    doc="Controller internals at one sample (SMC quantities NaN for other controllers)",
    fields=(
        F("t_s", "f64", "s", "experiment time"),
        F("controller", "u8", "", "0 none, 1 smc, 2 lqr, 3 pid, 4 device (firmware controls)", CONTROLLER),
        F("e1_rad", "f64", "rad", "e1 = x1 − x1d (eq. 10)"),
        F("e2_rad_s", "f64", "rad/s", "e2 = x2 − x2d"),
        F("e3_rad", "f64", "rad", "e3 = x3 − x3d"),
        F("e4_rad_s", "f64", "rad/s", "e4 = x4 − x4d"),
        F("omega1", "f64", "rad", "ω1 = e1 (eq. 12)"),
        F("omega2", "f64", "rad/s", "ω2 = e2 + Θ e4"),
        F("omega3", "f64", "rad", "ω3 = e3"),
        F("omega4", "f64", "rad/s", "ω4 = e4"),
        F("sigma", "f64", "", "σ = δ1ω1 + δ2ω2 + δ3ω3 + ω4 (eq. 18)"),
        F("beta", "f64", "N·m", "β(t, x), matched bound (eq. 9)"),
        F("gamma", "f64", "", "γ(t, x), unmatched bound (eq. 9)"),
        F("switching_gain", "f64", "", "|B2|β + (|δ2|+1)(γ + ‖A‖‖x_d‖ + ‖ẋ_d‖) + ρ (eq. 28)"),
        F("u_equivalent_Nm", "f64", "N·m", "the linear part of (28)"),
        F("u_switching_Nm", "f64", "N·m", "the switching part of (28)"),
        F("u_Nm", "f64", "N·m", "commanded total torque before saturation"),
        F("u_applied_Nm", "f64", "N·m", "total torque after saturation"),
    ),
)

ACTUATOR = RecordSpec(
    name="ActuatorCommand",
    topic="/twip/actuator",
    doc="What was sent to the motors",
    fields=(
        F("t_s", "f64", "s", "experiment time"),
        F("torque_total_Nm", "f64", "N·m", "u applied, both motors"),
        F("torque_left_Nm", "f64", "N·m", "left motor output torque"),
        F("torque_right_Nm", "f64", "N·m", "right motor output torque"),
        F("duty_left", "f64", "1", "PWM duty −1..1 (12 V supply), left"),
        F("duty_right", "f64", "1", "PWM duty −1..1, right"),
        F("saturated", "bool", "", "torque or duty limited"),
        F("armed", "bool", "", "motors enabled"),
    ),
)

DISTURBANCE = RecordSpec(
    name="Disturbance",
    topic="/twip/disturbance",
    doc="Disturbances applied to the simulated plant and their declared bounds (eqs. 9, 34)",
    fields=(
        F("t_s", "f64", "s", "experiment time"),
        F("tau_B_Nm", "f64", "N·m", "matched torque τ_B = f_m"),
        F("tau_W_Nm", "f64", "N·m", "unmatched torque τ_W"),
        F("f_m_norm", "f64", "N·m", "‖f_m‖ = |τ_B|"),
        F("f_u2_norm", "f64", "", "‖f_u2‖ = ‖f_u2/τ_W‖·|τ_W| (eq. 8)"),
        F("beta_bound", "f64", "N·m", "β(t, x)"),
        F("gamma_bound", "f64", "", "γ(t, x)"),
        F("matched_within_bound", "bool", "", "‖f_m‖ ≤ β"),
        F("unmatched_within_bound", "bool", "", "‖f_u2‖ ≤ γ"),
    ),
)

EVENT = RecordSpec(
    name="Event",
    topic="/twip/event",
    doc="Something that happened: safety trips, warnings, faults, mode changes",
    fields=(
        F("t_s", "f64", "s", "experiment time"),
        F("severity", "string", "", "info, warning, error"),
        F("code", "string", "", "machine-readable code, e.g. tilt_limit, telemetry_silence"),
        F("message", "string", "", "human-readable description"),
    ),
)

CORE_RECORDS: tuple[RecordSpec, ...] = (PLANT_STATE, CONTROLLER_STATE, ACTUATOR, DISTURBANCE, EVENT)

# The field tables users look up by meaning (names and units come from the records above, once)
STATE_FIELDS: tuple[str, ...] = PLANT_STATE.field_names[1:5]  # x1..x4 = Ψ_W, Ψ̇_W, θ_p, θ̇_p (eq. 3)
ERROR_FIELDS: tuple[str, ...] = CONTROLLER_STATE.field_names[2:6]  # e1..e4 = x − x_d (eq. 10)

# Metadata record names (MCAP metadata, string → string maps)
META_CLOCK = "twiplab.clock"  # {"log_time_epoch_ns", "clock": wall|fixed}: the first record of every log
META_EXPERIMENT = "twiplab.experiment"  # {"name", "source", "yaml", "resolved" (JSON)}
META_RUN = "twiplab.run"  # {"kind": sim|device|replay, "twiplab_version", "start_unix_ns", "epoch", ...}
META_SUMMARY = "twiplab.summary"  # {"json": summary JSON}, written at the end
