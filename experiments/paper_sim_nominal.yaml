# Section 4.1 without disturbances: the same plant and SMC, sign switching, 1 kHz, 5 s.
name: paper_sim_nominal
description: Paper Section 4.1, nominal plant (no disturbances)

plant:
  params: {M_B: 1.008, M_W: 0.179, R: 0.06, L: 0.09, J_W: 0.00032, J_theta: 0.0027, g: 9.81}
  x0: [0.02, 0.0, 0.4363, 0.0]

controller:
  type: smc
  rate_hz: 1000
  delta: [6.9, 2.2, 13.7]
  rho: 5.0
  beta: "abs(x4)/40 + 7/200*sin(x4)**2"
  gamma: "217.6284*(11/200*abs(x2) + 6/125*sin(x2)**2) + 5.0"
  switching: sign

simulation:
  duration_s: 5.0
  substeps: 1
