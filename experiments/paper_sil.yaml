# The paper's experiment (Sections 4.1/4.2) through the whole stack, without hardware: the host daemon talks
# the wire protocol to a simulated STM32 in the same process (transport: sim). The board simulates the
# nonlinear plant, two 30:1 12 V gearmotors, 1920-count encoders and a noisy 9-axis IMU; the host estimates
# the state (Mahony filter, encoder observer) and runs the SMC of eq. (40) at the telemetry rate.
name: paper_sil
description: Paper experiment through the full stack against the simulated STM32 (lockstep, 1 kHz)

plant:
  params: {M_B: 1.008, M_W: 0.179, R: 0.06, L: 0.09, J_W: 0.00032, J_theta: 0.0027, g: 9.81}
  x0: [0.02, 0.0, 0.4363, 0.0]      # held still there until the motors are armed

controller:
  type: smc
  delta: [6.9, 2.2, 13.7]
  rho: 5.0
  beta: "abs(x4)/40 + 7/200*sin(x4)**2"
  gamma: "217.6284*(11/200*abs(x2) + 6/125*sin(x2)**2) + 5.0"
  switching: sign

motor: {}                           # the 30:1 12 V gearmotor defaults of twiplab.motor

transport:
  kind: sim

device:                             # written to the board with ParamSet (real firmware too)
  telemetry_rate_hz: 1000
  watchdog_ms: 100
  sim:                              # the simulated board only
    clock: lockstep                 # deterministic; realtime runs by the wall clock
    seed: 7

safety:
  tilt_limit_rad: 0.8
  silence_timeout_ms: 50

run:
  duration_s: 5.0
