# The paper's experiment through the whole stack (simulated STM32, lockstep), no faults.
log: sil_nominal.mcap
made_with: >-
  twiplab run experiments/paper_sil.yaml --set device.telemetry_rate_hz=500 --set run.duration_s=2.0
expect:
  recording:
    outcome: end
    samples_at_least: 1000
  controller:
    exact: true  # this version's estimator and controller reproduce every Command bit for bit
  plant:
    horizon_s: 0.1  # the plant is open-loop unstable: measure the model's 0.1 s prediction error
    rms_below: {pitch_rad: 0.04, pitch_rate_rad_s: 0.3, wheel_angle_rad: 0.08, encoder_left_rad: 0.02}
    thresholds: {pitch_rad: 0.1}
    diverges_after_s: {pitch_rad: 2.0}  # |Δθ| never beyond 0.1 rad within the recording
  closed_loop:  # the same experiment re-run from the recording's estimated initial state
    outcome: end
    rms_below: {pitch_rad: 0.03, wheel_angle_rad: 0.05}
