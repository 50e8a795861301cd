# The host -> board line fails 1.0 s into the run: Commands stop reaching the firmware, its watchdog
# (100 ms) trips and disarms the motors, the daemon sees the flag and stops.
log: sil_watchdog.mcap
made_with: >-
  twiplab run experiments/paper_sil.yaml --set device.telemetry_rate_hz=500 --set run.duration_s=2.0
  --set device.sim.faults.deaf_after_s=1.0
expect:
  recording:
    outcome: device_watchdog_trip
    events: [WATCHDOG_TRIP]
    samples_at_least: 500
  controller:
    exact: true  # the host computed and sent every Command; the board just never got the last ones
  plant:
    horizon_s: 0.1
    rms_below: {pitch_rad: 0.04}
  closed_loop:
    outcome: device_watchdog_trip
