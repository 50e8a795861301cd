# 5 % of the device's frames corrupted and 2 % dropped: the daemon keeps balancing, the replay re-decodes
# the same bytes, rejects the same frames and reproduces every Command.
log: sil_corrupted.mcap
made_with: >-
  twiplab run experiments/paper_sil.yaml --set device.telemetry_rate_hz=500 --set run.duration_s=2.0
  --set device.sim.faults.corrupt_fraction=0.05 --set device.sim.faults.drop_fraction=0.02
expect:
  recording:
    outcome: end
    rx_errors_at_least: 20
    samples_at_least: 900
  controller:
    exact: true
  plant:
    horizon_s: 0.1
    rms_below: {pitch_rad: 0.04, wheel_angle_rad: 0.08}
  closed_loop:  # re-run with the same faults (they are part of the recorded experiment)
    outcome: end
    rms_below: {pitch_rad: 0.05}
