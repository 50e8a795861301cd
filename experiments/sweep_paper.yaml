# Issue 13: where does the paper's SMC (sign switching, 1 kHz, no disturbance) keep the robot up?
# Initial pitch 0.05..1.4 rad × total torque limit {none, 1.0, 0.6, 0.4} N·m × SMC / LQR / PID.
name: sweep_paper
description: Region of attraction in initial pitch × torque limit, SMC against the LQR and PID baselines
base: paper_sim_nominal.yaml
axes:
  - key: plant.x0[2]
    range: {start: 0.05, stop: 1.4, step: 0.05}
  - key: plant.torque_limit_Nm
    values: [null, 1.0, 0.6, 0.4]
  - key: controller.type
    values: [smc, lqr, pid]
