# The real robot over USB-CDC / UART. Check the port (`ls /dev/ttyACM*`) and that your user may open it
# (group dialout). The firmware must speak the protocol in protocols/ (the handshake checks its hash).
name: lab_serial
description: SMC on the lab TWIP over serial (921600 baud)

plant:
  params: {M_B: 1.008, M_W: 0.179, R: 0.06, L: 0.09, J_W: 0.00032, J_theta: 0.0027, g: 9.81}
  x0: [0.0, 0.0, 0.0, 0.0]          # wheel angle is counted from the start of the run
  torque_limit_Nm: 2.5

controller:
  type: smc
  delta: [6.9, 2.2, 13.7]
  rho: 5.0
  beta: "abs(x4)/40 + 7/200*sin(x4)**2"
  gamma: "217.6284*(11/200*abs(x2) + 6/125*sin(x2)**2) + 5.0"
  switching: sat                    # a boundary layer spares the gearboxes; `sign` is the paper's
  boundary_layer: 0.05

motor: {}                           # measure yours: `twiplab fit` on a recording

transport:
  kind: serial
  serial: {port: /dev/ttyACM0, baudrate: 921600}
  handshake_timeout_s: 2.0

estimator: {mahony_kp: 2.0, mahony_ki: 0.5, imu_height_m: 0.05}

safety:
  tilt_limit_rad: 0.6
  silence_timeout_ms: 50
  crc_burst_count: 20
  crc_burst_window_ms: 100

run:
  duration_s: 30.0

view:
  mode: spawn
