"""Topics the daemon adds to the common schema when it talks to a device (simulated or real).

The decoded wire messages are logged on ``/wire/<message>`` with schemas generated from the protocol
definition (:mod:`twiplab.log.wire_records`). The records here are the daemon's own:

=====================  ==================  ==========================================================
topic                  record              what
=====================  ==================  ==========================================================
/link/rx               LinkBytes           every chunk of bytes received, as read (re-decodable)
/link/tx               LinkBytes           every frame sent, as written
/link/stats            LinkStats           decoder counters, frames lost, host latency, loop rate
/estimator/state       EstimatorState      Mahony quaternion, gyro bias, encoder observer
/sim/truth             PlantState          the simulated plant's true state (``transport: sim`` only)
=====================  ==================  ==========================================================

On CAN, a LinkBytes ``data`` holds the frames as ``id (u16 LE) | dlc (u8) | data`` each.
"""

from __future__ import annotations

from dataclasses import replace

from twiplab.log.records import PLANT_STATE
from twiplab.log.schema import FieldSpec, RecordSpec

F = FieldSpec

LINK_RX = RecordSpec(
    name="LinkBytes",
    topic="/link/rx",
    doc="Raw bytes on the link, exactly as read or written",
    fields=(
        F("t_s", "f64", "s", "experiment time of the newest Telemetry decoded before these bytes"),
        F("host_time_ns", "i64", "ns", "host monotonic clock when the bytes were read or written"),
        F("transport", "string", "", "serial or can"),
        F(
            "data",
            "bytes",
            "",
            "serial: bytes as read (COBS frames, 0x00-delimited); can: id|dlc|data frames",
        ),
    ),
)
LINK_TX = replace(LINK_RX, topic="/link/tx")

LINK_STATS = RecordSpec(
    name="LinkStats",
    topic="/link/stats",
    doc="Link health over the last reporting interval and since the start",
    fields=(
        F("t_s", "f64", "s", "experiment time"),
        F("frames_ok", "u32", "", "frames decoded since the start"),
        F("crc_errors", "u32", "", "frames rejected for their CRC"),
        F("framing_errors", "u32", "", "invalid COBS / too short"),
        F("unknown_ids", "u32", "", "valid frames of an unknown message id"),
        F("oversize_frames", "u32", "", "frames longer than the maximum"),
        F("length_errors", "u32", "", "valid CRC, payload length wrong for the id"),
        F("torn_samples", "u32", "", "CAN: samples with missing parts"),
        F("sequence_gaps", "u32", "", "frames missing by sequence number"),
        F("bytes_discarded", "u32", "", "bytes of rejected frames"),
        F("telemetry_received", "u32", "", "Telemetry samples received"),
        F("telemetry_lost", "u32", "", "Telemetry samples lost (by device time)"),
        F("commands_sent", "u32", "", "Commands sent"),
        F("loop_rate_Hz", "f64", "Hz", "Telemetry → Command cycles per second over the interval"),
        F("latency_p50_us", "f64", "µs", "host latency, last Telemetry byte read → Command written, median"),
        F("latency_p99_us", "f64", "µs", "host latency, 99th percentile over the interval"),
        F("latency_max_us", "f64", "µs", "host latency, maximum over the interval"),
        F(
            "round_trip_us",
            "f64",
            "µs",
            "device-side round trip reported in the latest Heartbeat (NaN: none)",
        ),
    ),
)

ESTIMATOR_STATE = RecordSpec(
    name="EstimatorState",
    topic="/estimator/state",
    doc="Internals of the host's state estimator (Mahony filter + encoder tracking observer)",
    fields=(
        F("t_s", "f64", "s", "experiment time"),
        F("q_w", "f64", "", "attitude quaternion (body → world), w"),
        F("q_x", "f64", "", "quaternion x"),
        F("q_y", "f64", "", "quaternion y"),
        F("q_z", "f64", "", "quaternion z"),
        F("gyro_bias_x_rad_s", "f64", "rad/s", "estimated gyro bias x"),
        F("gyro_bias_y_rad_s", "f64", "rad/s", "estimated gyro bias y"),
        F("gyro_bias_z_rad_s", "f64", "rad/s", "estimated gyro bias z"),
        F("encoder_angle_rad", "f64", "rad", "wheel angle relative to the body, φ = Ψ_W − θ_p"),
        F("encoder_rate_rad_s", "f64", "rad/s", "φ̇ from the tracking observer"),
        F("dt_s", "f64", "s", "time since the previous sample (device clock)"),
    ),
)

SIM_TRUTH = replace(PLANT_STATE, topic="/sim/truth", doc="True state of the simulated plant")

DEVICE_RECORDS: tuple[RecordSpec, ...] = (LINK_RX, LINK_TX, LINK_STATS, ESTIMATOR_STATE, SIM_TRUTH)
