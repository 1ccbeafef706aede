# Table I of seed 000 (Dansereau, Singh, Leitner): filter settings for the cups experiment.
# Frequencies in cycles/frame, velocities in px/frame.
n_frames: 243                 # duration 243 frames
period_frames: 15.1875        # 16/243 cycles/frame = a period of 243/16 frames
filter:
  v_max_px_per_frame: null    # max velocity: none (H_high off)
  v_min_px_per_frame: 0.0333333333333333   # min velocity 1/30 px/frame
  bw_harmonic: 0.00102880658436214         # H_n bandwidth 0.25/243
  bw_rolloff: 0.00823045267489712          # H_low, H_high bandwidth 2/243
  gain: 1.0                   # motion gain
  shape: gaussian
