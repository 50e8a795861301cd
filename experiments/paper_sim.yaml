# Section 4.1 of the paper: the regular-form SMC of eq. (40) on the nonlinear TWIP of eq. (3), with matched
# and unmatched disturbances that stay inside the bounds β, γ of eq. (34).
name: paper_sim
description: Paper Section 4.1 — SMC from θ0 = 0.4363 rad with bounded matched and unmatched disturbances

plant:
  params: {M_B: 1.008, M_W: 0.179, R: 0.06, L: 0.09, J_W: 0.00032, J_theta: 0.0027, g: 9.81}   # Table 1
  # x0 = [Ψ_W rad, Ψ̇_W rad/s, θ_p rad, θ̇_p rad/s]; the paper's x1(0) = 0.02 is read as 0.02 rad of wheel angle.
  x0: [0.02, 0.0, 0.4363, 0.0]

controller:
  type: smc
  rate_hz: 1000
  delta: [6.9, 2.2, 13.7]        # δ1, δ2, δ3 (eq. 35), satisfy Lemma 1's (22)
  rho: 5.0                       # ρ of the reaching condition (27)
  beta: "abs(x4)/40 + 7/200*sin(x4)**2"                              # β(t, x), eq. (34)
  gamma: "217.6284*(11/200*abs(x2) + 6/125*sin(x2)**2) + 5.0"        # γ(t, x), eq. (34)
  switching: sign                # the paper's σ/‖σ‖

disturbance:
  # |τ_B| ≤ 0.9 β and 217.6284·|τ_W| ≤ 217.6284·(0.5·(11/200|x2| + 6/125 sin²x2) + 0.02) < γ
  tau_B: "0.9*(x4/40 + 7/200*sin(x4)**2*sin(2*pi*t))"
  tau_W: "0.5*(11/200*x2 + 6/125*sin(x2)**2*cos(3*t)) + 0.02*sin(pi*t)"

simulation:
  duration_s: 5.0
  substeps: 1
