# Baxter's left electric gripper, through a rosbridge server on the robot,
# filmed by a USB camera.  Schema: palpate.policy.loop.rig.RigConfig.
# Units: mm, s; this gripper reports effort as force in percent of its
# maximum ("percent"), so effort limits and thresholds below are percent.
# Before a run: enable the robot, start rosbridge_server (port 9090), and
# measure closed_mm / open_mm on the fingers actually mounted.
name: baxter_left
clock: realtime

actuator:
  driver: baxter
  baxter:                    # palpate.actuators.baxter_config.BaxterConfig
    host: 192.168.0.10       # the robot (or its rosbridge host); change for your lab
    port: 9090
    side: left
    closed_mm: 40.0          # jaw opening at position 0 % (fingers in the outer slots)
    open_mm: 84.0            # jaw opening at position 100 % (44 mm of travel)
    velocity: 50.0           # percent
    moving_force: 40.0       # percent: the gripper stops closing at this force
    holding_force: 30.0      # percent
    dead_zone: 0.5           # percent (0.22 mm): well below the smallest squeeze
    calibrate_on_enable: false  # calibration moves the jaws fully: do it with nothing between them
    require_robot_enabled: true
    transport: asyncio
    sender: palpate
    connect_timeout_s: 5.0
    state_timeout_s: 2.0
    ack_timeout_s: 0.5
    calibrate_timeout_s: 15.0
    move_timeout_s: 5.0
    stale_after_s: 0.25      # state arrives at ~100 Hz; four missed messages is stale

limits:                      # palpate.actuators.limits.SafetyLimits: every limit explicit
  min_opening_mm: 42.0
  max_opening_mm: 84.0
  max_amplitude_mm: 6.0      # deepest squeeze below contact
  max_speed_mm_s: 20.0
  max_effort: 60.0
  effort_unit: percent
  max_step_mm: 1.0
  fault_margin_mm: 1.0       # position arrives in percent over the network

camera:
  source: opencv
  opencv:
    device: 0
    fps: 30.0
    size: [640, 480]
    # Locks (`palpate cameras --preview --config baxter_left` shows what the camera took and refused;
    # a key left out keeps the camera's own, automatic, setting):
    # fourcc: MJPG              # pixel format; many USB cameras give 60 fps at 640x480 only in MJPG
    # exposure: 100             # manual exposure in the backend's unit (V4L2: 100 us steps, so 100 = 10 ms,
    #                           # a whole number of 100 Hz lamp periods; 167 = 16.7 ms for 60 Hz mains)
    # gain: 0                   # sensor gain, camera unit
    # focus: 0                  # manual focus (autofocus off), camera unit
    # white_balance_k: 4600     # colour temperature in K (automatic white balance off)

probe:
  max_windows: 6
  contact:
    close_speed_mm_s: 4.0
    rate_hz: 50.0            # the bridge echoes every command: keep the rate modest
    effort_threshold: 3.0    # percent
    stall_window_s: 0.3
    stall_tolerance_mm: 0.2
    settle_s: 0.3
  window:
    cycles: 4
    period_frames: null
    period_s: 1.0            # slow enough for the gripper to follow through the bridge
    settle_s: 0.3
  ramp:
    amplitude_start_mm: 0.5
    amplitude_step_mm: 0.5
    amplitude_max_mm: 4.0
  # spectroscopy:             # optional phase after "enough" (palpate.policy.loop.rig.SpectroscopySettings)
  #   enabled: true            # or --set probe.spectroscopy.enabled=true; off by default
  #   periods_s: [10.0, 5.0, 2.0, 1.0]   # 0.1-1 Hz: the bridge follows 1 s squeezes
  #   cycles: 3
  #   amplitude_fraction: 0.25 # of the accepted window's amplitude, below a preload of
  #   preload_fraction: 0.75   # 0.75 of it past contact (a damped object stays on the jaws)

decision:
  lift_effort: 10.0          # percent of the gripper's maximum force

analysis:                    # palpate.perception.pipeline.AnalysisSettings
  flow: lk
  n_harmonics: 2             # the raised cosine lives at the fundamental (and a little at 2/T) ...
  filter:
    max_harmonic: 2          # ... so aliased mains flicker at higher harmonics is not amplified
  analysis_scale: 0.5        # 640x480 analysed at 320x240: about 4x faster (bench/bench_analyze.py), nu within 0.01
