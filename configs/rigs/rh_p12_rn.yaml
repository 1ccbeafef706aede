# ROBOTIS RH-P12-RN(A) two-finger gripper (Protocol 2.0 over RS-485),
# filmed by a USB camera.
# Schema: palpate.policy.loop.rig.RigConfig; actuator.dynamixel is
# palpate.actuators.dynamixel_config.DynamixelConfig.  The driver reads the model
# number and picks the control table of the new (35074) or the old (35073)
# firmware by itself.
# Units: mm, s, mA (effort = motor current, 1 mA/unit, positive squeezing).
#
# Calibration: Goal Position 0 is fully open, 1150 fully closed; the stroke
# is taken as linear from 106 mm open to 0 mm closed (the linkage is not
# exactly linear: check with calipers at a few positions).  `palpate calibrate
# --config rh_p12_rn --set actuator.dynamixel.port=PORT` measures the stops and
# several points with calipers into a monotone map (opening_map), calibrates
# effort to N, and writes a calibrated copy of this file.
name: rh_p12_rn
clock: realtime

actuator:
  driver: dynamixel
  dynamixel:
    port: /dev/ttyUSB0
    baud: 57600
    ids: [1]
    protocol: 2.0
    model: null                 # RH-P12-RN or RH-P12-RN (old firmware): either is fine
    ticks_closed: 1150
    closed_mm: 0.0
    ticks_open: 0
    open_mm: 106.0
    opening_window_mm: [10.0, 100.0]  # also written as Min/Max Position Limit (ticks 66..1041)
    current_limit_ma: 600.0
    goal_current_ma: 350.0      # squeeze force cap, at most limits.max_effort
    operating_mode: 5
    retries: 2
    reboot_timeout_s: 2.0
    bus_watchdog_s: 1.0         # Bus Watchdog (546) on the new firmware; the old firmware has none:
                                # the driver warns at enable and runs without it
    watchdog_keepalive: true

limits:
  min_opening_mm: 10.0
  max_opening_mm: 100.0
  max_amplitude_mm: 8.0
  max_speed_mm_s: 50.0
  max_effort: 380.0             # mA; goal_current_ma (350) holds the squeeze below it; above +10 % trips
  effort_unit: mA
  max_step_mm: 2.0
  fault_margin_mm: 1.0

camera:
  source: opencv
  opencv:
    device: 0
    fps: 60.0
    size: [640, 480]
    # Locks (`palpate cameras --preview --config rh_p12_rn` shows what the camera took and refused;
    # a key left out keeps the camera's own, automatic, setting):
    # fourcc: MJPG              # pixel format; many USB cameras give 60 fps at 640x480 only in MJPG
    # exposure: 100             # manual exposure in the backend's unit (V4L2: 100 us steps, so 100 = 10 ms,
    #                           # a whole number of 100 Hz lamp periods; 167 = 16.7 ms for 60 Hz mains)
    # gain: 0                   # sensor gain, camera unit
    # focus: 0                  # manual focus (autofocus off), camera unit
    # white_balance_k: 4600     # colour temperature in K (automatic white balance off)

probe:
  contact:
    close_speed_mm_s: 5.0
    rate_hz: 100.0
    effort_threshold: 20.0      # mA
    stall_window_s: 0.2
    stall_tolerance_mm: 0.2     # 0.092 mm per tick
    settle_s: 0.3
  window:
    cycles: 4
    period_frames: 15
    settle_s: 0.2
  # spectroscopy:             # optional phase after "enough" (palpate.policy.loop.rig.SpectroscopySettings)
  #   enabled: true            # or --set probe.spectroscopy.enabled=true; off by default
  #   periods_s: [2.0, 1.0, 0.5, 0.2]   # 0.5-5 Hz at 60 fps
  #   cycles: 3
  #   amplitude_fraction: 0.25 # of the accepted window's amplitude, below a preload of
  #   preload_fraction: 0.75   # 0.75 of it past contact (a damped object stays on the jaws)

decision:
  lift_effort: 250.0            # mA

analysis:                    # palpate.perception.pipeline.AnalysisSettings
  flow: lk
  n_harmonics: 2             # the raised cosine lives at the fundamental (and a little at 2/T) ...
  filter:
    max_harmonic: 2          # ... so aliased mains flicker at higher harmonics is not amplified
  analysis_scale: 0.5        # 640x480 analysed at 320x240: about 4x faster (bench/bench_analyze.py), nu within 0.01
