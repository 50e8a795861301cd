# The board resets (firmware restart) 1.2 s into the run: the daemon detects it, logs it and stops.
log: sil_reset.mcap
made_with: >-
  twiplab run experiments/paper_sil.yaml --set device.telemetry_rate_hz=500 --set run.duration_s=2.0
  --set device.sim.faults.reset_at_s=1.2
expect:
  recording:
    outcome: device_reset
    events: [RESET]
    samples_at_least: 550
  controller:
    exact: true
  plant:
    horizon_s: 0.1
    rms_below: {pitch_rad: 0.04}
  closed_loop:
    outcome: device_reset  # the re-run's board resets at the same time, and the daemon stops again
