# A parallel-jaw gripper driven by one Dynamixel XM430-W350 (Protocol 2.0,
# U2D2 or any USB-TTL adapter), filmed by a USB camera.
# Schema: palpate.policy.loop.rig.RigConfig; actuator.dynamixel is
# palpate.actuators.dynamixel_config.DynamixelConfig.
# Units: mm, s, mA (this driver reports effort as motor current in mA,
# positive squeezing), frames.  Amplitudes are squeeze depths below contact.
#
# The calibration below is an example (a quarter turn of the horn opens the
# jaws by 80 mm).  Measure yours: read Present Position with the jaws closed
# and fully open (`palpate find-port` finds the port, ID and baud rate), or let
# `palpate calibrate --config dynamixel_xm430 --set actuator.dynamixel.port=PORT`
# find the stops, measure a monotone tick->mm map (opening_map) and effort in N
# against a spring, weight or force gauge, and write a calibrated copy of this file.
name: dynamixel_xm430
clock: realtime

actuator:
  driver: dynamixel
  dynamixel:
    port: /dev/ttyUSB0
    baud: 57600                 # factory setting; the SDK accepts only its fixed list
    ids: [1]
    protocol: 2.0
    model: XM430-W350           # refuse any other model at connect
    ticks_closed: 2048          # Present Position with the jaws touching
    closed_mm: 0.0
    ticks_open: 3072            # Present Position fully open
    open_mm: 80.0
    opening_window_mm: [5.0, 75.0]   # also written as Min/Max Position Limit (ticks 2112..3008)
    current_limit_ma: 800.0     # written to Current Limit (2.69 mA/unit -> 297)
    goal_current_ma: 600.0      # current-based position mode: squeeze force cap, at most limits.max_effort
    operating_mode: 5           # current-based position
    retries: 2                  # a lost reply is retried twice, then CommunicationError
    reboot_timeout_s: 1.0
    bus_watchdog_s: 1.0         # Bus Watchdog while torque is on: the servo stops by itself 1 s after the
                                # host goes silent (killed, crashed, cable pulled); null = off
    watchdog_keepalive: true    # the driver feeds it while the loop analyses a window

limits:                         # palpate.actuators.limits.SafetyLimits: every limit explicit
  min_opening_mm: 5.0
  max_opening_mm: 75.0
  max_amplitude_mm: 6.0
  max_speed_mm_s: 60.0
  max_effort: 650.0             # mA; goal_current_ma (600) holds the squeeze below it; above +10 % trips
  effort_unit: mA
  max_step_mm: 2.0
  fault_margin_mm: 0.5

camera:
  source: opencv
  opencv:
    device: 0
    fps: 60.0
    size: [640, 480]
    # Locks (`palpate cameras --preview --config dynamixel_xm430` shows what the camera took and refused;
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
    effort_threshold: 25.0      # mA above the free-running current
    stall_window_s: 0.2
    stall_tolerance_mm: 0.1     # 0.078 mm per tick
    settle_s: 0.3
  window:
    cycles: 4
    period_frames: 15           # 4 Hz at 60 fps
    settle_s: 0.2
  # spectroscopy:             # optional phase after "enough" (palpate.policy.loop.rig.SpectroscopySettings)
  #   enabled: true            # or --set probe.spectroscopy.enabled=true; off by default
  #   periods_s: [2.0, 1.0, 0.5, 0.2]   # 0.5-5 Hz at 60 fps
  #   cycles: 3
  #   amplitude_fraction: 0.25 # of the accepted window's amplitude, below a preload of
  #   preload_fraction: 0.75   # 0.75 of it past contact (a damped object stays on the jaws)

decision:
  lift_effort: 300.0            # mA

analysis:                    # palpate.perception.pipeline.AnalysisSettings
  flow: lk
  n_harmonics: 2             # the raised cosine lives at the fundamental (and a little at 2/T) ...
  filter:
    max_harmonic: 2          # ... so aliased mains flicker at higher harmonics is not amplified
  analysis_scale: 0.5        # 640x480 analysed at 320x240: about 4x faster (bench/bench_analyze.py), nu within 0.01
