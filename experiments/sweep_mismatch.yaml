# Issue 13: the paper's disturbed closed loop (paper_sim) when the robot is not the design model.
# The SMC is designed on Table 1's nominal parameters; the simulated plant's M_B, L and J_θ are drawn
# ±30 % (Latin hypercube), and the matched disturbance τ_B is scaled 0..2× its declared bound β.
name: sweep_mismatch
description: Design model vs plant (M_B, L, J_θ ±30 %) × matched disturbance amplitude 0-2× β
base: paper_sim.yaml
axes:
  - key: disturbance.tau_B
    name: tau_B_over_beta
    values: [0.0, 0.5, 1.0, 1.5, 2.0]
    template: "{value}*(abs(x4)/40 + 7/200*sin(x4)**2)*sin(2*pi*t)"
  - key: plant.params.M_B
    latin: {low: 0.7, high: 1.3}
    relative: true
    applies_to: plant
  - key: plant.params.L
    latin: {low: 0.7, high: 1.3}
    relative: true
    applies_to: plant
  - key: plant.params.J_theta
    latin: {low: 0.7, high: 1.3}
    relative: true
    applies_to: plant
draws: 60
seed: 13
