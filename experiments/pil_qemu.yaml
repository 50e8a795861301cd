# Processor in the loop: the paper's SMC against the real Cortex-M4F firmware binary in QEMU (netduinoplus2,
# STM32F405), the plant in Python over the HIL link. `twiplab pil experiments/pil_qemu.yaml` runs the SMC on
# the host; add `--set controller.type=none` to run the design emitted as C ONBOARD the emulated board.
# The firmware steps in lockstep (one control period per Command), so the run does not depend on how fast the
# emulator is; QEMU's UART model moves about one byte per millisecond, so a second of experiment takes
# tens of seconds of wall time.
name: pil_qemu
description: Paper SMC from 0.1 rad against the firmware in QEMU (host-side SMC or ONBOARD)

plant:
  params: {M_B: 1.008, M_W: 0.179, R: 0.06, L: 0.09, J_W: 0.00032, J_theta: 0.0027, g: 9.81}
  x0: [0.0, 0.0, 0.1, 0.0]          # held still there until the motors are armed

controller:
  type: smc
  delta: [6.9, 2.2, 13.7]
  rho: 5.0
  beta: "abs(x4)/40 + 7/200*sin(x4)**2"
  gamma: "217.6284*(11/200*abs(x2) + 6/125*sin(x2)**2) + 5.0"
  switching: sign

motor: {}

transport:
  kind: serial                      # twiplab pil sets the port to QEMU's pty
  serial: {port: /dev/null, baudrate: 921600}

device:
  telemetry_rate_hz: 500            # the firmware's default rate
  sim:                              # the HIL plant's settings (sensors, seed)
    seed: 7

safety:
  tilt_limit_rad: 0.8
  silence_timeout_ms: 3000          # wall clock: the emulated UARTs are slow, not silent

run:
  duration_s: 1.0

view:
  mode: "off"
