"""The plant for a firmware in the loop: ``twiplab simdevice EXP --hil``.

A firmware's simulation port (``firmware/ports/posix``, ``firmware/ports/qemu``) runs the real device
contract and reads its sensors and writes its PWM over a second channel, the HIL link (messages
HilActuation and HilSensors of ``protocols/twip.toml``). This module answers that link with the plant of
the simulated board — :class:`~twiplab.device.simstm32.SimulatedStm32`'s nonlinear plant, DC-motor model and
sensor models, one copy of the physics — and nothing of its protocol behaviour:

* each HilActuation carries the duties and whether the H-bridges are enabled for the next ``period_us``;
  the plant advances exactly that long (RK4, the board's ``device.sim.substeps``) and answers with HilSensors:
  encoder counts and raw IMU counts at the end of the period, echoing the request's ``step``;
* one control period per exchange: the plant's time is the sum of the periods the firmware asked for, so a
  run is deterministic however fast the firmware (or its emulator) runs;
* as on the simulated board, the robot is held still at ``plant.x0`` until the motors are first enabled
  (``device.sim.hold_until_armed``).
"""

from __future__ import annotations

import socket

from twiplab import protocol as p
from twiplab.config import Experiment
from twiplab.device.simstm32 import SimulatedStm32
from twiplab.link import SerialLink
from twiplab.transport import TransportError

__all__ = ["HilPlant", "serve_hil"]


class HilPlant:
    """The simulated board's plant, motors and sensors, stepped by HilActuation requests."""

    def __init__(self, exp: Experiment) -> None:
        self.board = SimulatedStm32(exp)
        self.board.take_outbox()  # its protocol side stays silent: the firmware speaks for itself
        self.exchanges = 0

    @property
    def state(self) -> list[float]:
        """The plant's true state (Ψ_W, Ψ̇_W, θ_p, θ̇_p)."""
        return list(self.board.x)

    def exchange(self, act: p.HilActuation) -> p.HilSensors:
        board = self.board
        board.mode = p.Mode.ARMED if act.armed else p.Mode.DISARMED  # H-bridges driven or coasting
        limit = board.motor.max_duty
        board.duty = (
            max(-limit, min(limit, act.duty_left_bp * 1e-4)) if act.armed else 0.0,
            max(-limit, min(limit, act.duty_right_bp * 1e-4)) if act.armed else 0.0,
        )
        if act.armed:
            board.held = False
        period_s = act.period_us * 1e-6
        if period_s > 0.0:
            if not board.held:
                board._integrate(period_s)
            board.t += period_s
        tel = board.telemetry()  # the sensor models at the new instant
        self.exchanges += 1
        return p.HilSensors(
            step=act.step,
            encoder_left=tel.encoder_left,
            encoder_right=tel.encoder_right,
            gyro_x=tel.gyro_x,
            gyro_y=tel.gyro_y,
            gyro_z=tel.gyro_z,
            accel_x=tel.accel_x,
            accel_y=tel.accel_y,
            accel_z=tel.accel_z,
            mag_x=tel.mag_x,
            mag_y=tel.mag_y,
            mag_z=tel.mag_z,
            battery_voltage_mV=tel.battery_voltage_mV,
            imu_temperature_cdegC=tel.imu_temperature_cdegC,
        )


def serve_hil(exp: Experiment, conn: socket.socket, name: str) -> HilPlant:
    """Answer one firmware's HIL link on an accepted connection until it closes; returns the plant."""
    from twiplab.transport import SocketTransport

    plant = HilPlant(exp)
    link = SerialLink(SocketTransport(conn, name))
    try:
        while True:
            for item in link.receive(1.0):
                if isinstance(item.message, p.HilActuation):
                    link.send(plant.exchange(item.message))
    except TransportError:
        pass  # the firmware closed the link (it stopped, or its emulator did)
    finally:
        link.close()
    return plant
