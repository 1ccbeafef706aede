# The mock rig: a simulated gripper squeezing a simulated object, filmed by
# a synthetic camera, on a simulated clock (runs as fast as the machine).
# Schema: palpate.policy.loop.rig.RigConfig.  Units: mm, s, N (this gripper
# reports effort in N), frames; amplitudes are squeeze depths below contact.
name: mock
clock: simulated

actuator:
  driver: mock
  mock:                      # palpate.mocks.gripper_config.MockGripperConfig
    tau_s: 0.03
    max_speed_mm_s: 150.0
    min_opening_mm: 0.0
    max_opening_mm: 110.0
    initial_opening_mm: 100.0 # power-up opening, inside the limits
    max_force_n: 30.0          # N: the motor's current limit holds the squeeze to limits.max_effort
    jaw_stiffness_n_per_mm: 5.0   # finger compliance: stiff objects see part of the squeeze

limits:                      # palpate.actuators.limits.SafetyLimits: every limit explicit
  min_opening_mm: 5.0
  max_opening_mm: 105.0
  max_amplitude_mm: 15.0     # deepest squeeze below contact (grip check included)
  max_speed_mm_s: 80.0
  max_effort: 30.0
  effort_unit: N
  max_step_mm: 2.0
  fault_margin_mm: 0.5

camera:
  source: synthetic
  synthetic:                 # the simulated scene (also the object the mock squeezes)
    object: F1
    fill: null
    fps: 60.0
    scene:                   # palpate.mocks.scene_config.SceneConfig
      size: [128, 96]        # width, height in px
      frame_fill: 0.8        # the object fills most of the frame
      noise_sigma: 2.0
      seed: 0
      # flicker: 0.003          # simulated lamp flicker, relative amplitude (the default), at
      # flicker_hz: 100.0       # 100 Hz (50 Hz mains): `palpate cameras --preview --config mock` finds it

probe:
  max_windows: 6
  contact:
    close_speed_mm_s: 5.0
    rate_hz: 100.0
    effort_threshold: 0.05   # N
    stall_window_s: 0.2
    stall_tolerance_mm: 0.02
    settle_s: 0.2
  window:
    cycles: 4
    period_frames: 15        # 4 Hz at 60 fps, as in seed 000
    settle_s: 0.3
  ramp:
    amplitude_start_mm: 0.25
    amplitude_step_mm: 1.15
    amplitude_max_mm: 6.0    # the speed limit allows pi A / T <= 80 mm/s: A <= 6.4 mm at 4 Hz
    gain_start: 1.0
    gain_factor: 4.0
    gain_max: 16.0
    energy_threshold: 0.02   # px^2/frame^2 of the amplified flow
    snr_threshold: 1.0       # perception's harmonic / non-harmonic flow energy
    null_ratio: 5.0          # E over E of the still reference window at the same gain
    saturation_scaling: 0.6
    clip_fraction: 0.01
  damage:
    effort_tolerance: 0.01   # N
    rest_opening_drift_mm: 0.05
    rest_effort_drop: 0.5
    peak_effort_drop: 0.3
    confirm_readings: 3      # a collapse of effort while pressing must last 3 readings
    recovery_hold_s: 1.0     # a fall of the rest effort is read again after this hold (relaxation recovers)
  convergence:
    tolerance: 0.04          # nu and normalized statistics agree within this between windows
    min_windows: 2
    process_noise: 1.0e-5
    measurement_noise: 2.5e-4
  grip_check:                # prove the grasp before recommending it
    enabled: true
    proof_factor: 3.0        # squeeze up to 3 x decision.lift_effort
    step_mm: 1.0
    speed_mm_s: 10.0
    hold_s: 0.1
    rest_s: 0.3
  release_clearance_mm: 10.0
  spectroscopy:              # optional phase after "enough", before the grip check (off: runs unchanged)
    enabled: false           # --set probe.spectroscopy.enabled=true
    periods_s: [2.0, 1.0, 0.5, 0.2]  # a decade, 0.5-5 Hz; each at least 5 frames (0.083 s at 60 fps)
    cycles: 3                # per period; the first is left out of the lock-in (a transient)
    amplitude_fraction: 0.25 # squeeze amplitude, of the accepted window's (clipped to the limits at each speed)
    preload_fraction: 0.75   # squeezes start this far past contact (of the window's amplitude): a damped
                             # object stays on the jaws; preload + amplitude <= 1: never deeper than the window
    move_speed_mm_s: 5.0     # to the preload and back
    settle_s: 0.5            # rest at the preload before and after each period, and at contact at the end
    visual: true             # also the visible strain per mm of squeeze, from the frames

decision:
  lift_effort: 2.0           # N needed to hold the object for lifting
  max_closing_fraction: 0.25 # of the object's width
  rigid_closing_mm: 0.5      # used only without effort sensing
  fragile_margin: 0.5

analysis:                    # palpate.perception.pipeline.AnalysisSettings
  flow: lk
  n_harmonics: 2             # the raised cosine lives at the fundamental (and a little at 2/T) ...
  filter:
    max_harmonic: 2          # ... so aliased mains flicker at higher harmonics is not amplified

model: null
