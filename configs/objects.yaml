# palpate object catalogue: the simulated objects of seed 000 (Dansereau et al.)
# plus a rigid block and a plastic clay.  Schema: palpate.mocks.objects.ObjectSpec.
#
# Units: sizes in mm (width = along the squeeze axis, height = across it),
# force in N.  Elastic force F = k * x**n, x = compression in mm, so
# stiffness_n_per_mm (k) is the force at 1 mm.  Damping in N s/mm.
# bulge_ratio = lateral strain / axial strain (Poisson-like; ~1 is
# area-preserving, fluid-filled).  Strains are relative to the rest width.
# Texture: std in grey levels (0..255) and correlation length in mm.
# Containers: fill level 0 is empty, each level adds fill_step_ml (94 mL, as
# in the paper); fill scales stiffness up to fill_stiffness_factor and moves
# the bulge to fill_bulge_ratio when full (shape: fill_exponent).
# fragile is derived (crush_strain < 0.12) unless given.
#
# Facts from the paper that these numbers keep (tests check them):
# - F1 deflects far more than F2 under the same squeeze (k 0.15 vs 40 N/mm:
#   through a 5 N/mm gripper drive 97 % vs 11 % of the jaw travel reaches
#   the foam) yet F1 bulges more, so its compressibility ratio nu is lower.
# - C2's bulge, hence nu, changes monotonically and strongly with fill
#   (0.15 -> 0.70); the other containers change much less (<= 0.05).
# - C1..C4 differ pairwise in stiffness, bulge and texture, as do B1, B2, T1.
# - The seven types of Sect. VI-B (C1-C4, B1, B2, T1) are linearly separable
#   on the paper's normalized statistics alone (Fig. 10).  For the uniform
#   (affine) deformation these ratios depend on two numbers only: beta =
#   bulge * height / width (nu and the perp_a share depend on beta alone)
#   and the proportions height / width (the par_p, perp_p shares); near
#   beta ~ 0.9 the proportions hardly matter.  So each type gets its own
#   proportions (height / width) and a narrow nu band; where two bands
#   meet, the proportions differ:  B1 3.1, nu 1.00 -> 0.97;  C2 0.76 (the
#   only squat one), sweeps nu 0.98 -> 0.83 with fill;  C3 1.7, 0.86 -> 0.83;
#   B2 2.0, 0.72 -> 0.69;  T1 1.0, 0.65;  C1 1.2, 0.58 -> 0.56;  C4 1.9,
#   0.43 -> 0.42 (true nu over the object at rest; empty -> full).
# - The seven types' surfaces are exposed with headroom (grey <= 160) and the
#   small-deflection bottles carry a printed label (texture), so the
#   brightest lighting of a dataset (level 1.3, gradient +20 %) does not
#   saturate them and their flow can be measured at 128x96.
# - RIGID: k = 5000 N/mm, no bulge: at a 40 N grip it moves < 0.01 mm.
# - CLAY yields at 0.5 % strain and keeps 95 % of the excess.
# - C1 and C2 (paper cups) crush at 8-10 % strain: fragile.
# - V1..V3 are viscoelastic (a standard linear solid: the spring k in
#   parallel with a Maxwell arm, spring relaxation_stiffness_n_per_mm k1 in
#   series with a dashpot, relaxation_time_s tau = eta1 / k1), with loss
#   tangents over 0.25-2.5 Hz of 0.32-0.56 (V1 gel), 0.83-1.45 (V2 dough,
#   fluid-like) and 0.03-0.09 (V3 rubber ball, nearly elastic).  They keep
#   no set, so the probe ends "enough" on them like on the foams.
objects:
  F1:
    description: soft, well-textured foam block (polyurethane, E ~ 2 kPa)
    kind: foam
    rest_width_mm: 60
    rest_height_mm: 80
    stiffness_n_per_mm: 0.15
    damping_n_s_per_mm: 0.002
    bulge_ratio: 0.45
    yield_strain: 0.6          # foam recovers from deep squeezes
    plastic_fraction: 0.05
    texture_contrast: 25
    texture_scale_mm: 1.0
    surface_grey: 150

  F2:
    description: stiff foam block with little texture (sub-mm deflection, E ~ 0.5 MPa)
    kind: foam
    rest_width_mm: 60
    rest_height_mm: 80
    stiffness_n_per_mm: 40
    damping_n_s_per_mm: 0.05
    bulge_ratio: 0.12
    yield_strain: 0.3
    plastic_fraction: 0.1
    texture_contrast: 3
    texture_scale_mm: 2.5
    surface_grey: 170

  C1:
    description: plain white paper coffee cup, little texture, fragile
    kind: cup
    rest_width_mm: 80          # diameter where the jaws grip
    rest_height_mm: 96         # proportions 1.2
    stiffness_n_per_mm: 0.6
    damping_n_s_per_mm: 0.004
    bulge_ratio: 1.05          # thin wall ovalizes: beta 1.26 -> 1.32, nu 0.58 -> 0.56
    yield_strain: 0.04
    plastic_fraction: 0.3
    crush_strain: 0.08
    fill_levels: 5
    fill_stiffness_factor: 1.4
    fill_bulge_ratio: 1.10
    texture_contrast: 5        # little texture (plain white)
    texture_scale_mm: 3.0
    surface_grey: 160          # white, exposed with headroom for the brightest lighting

  C2:
    description: printed paper coffee cup whose response changes strongly with fill, fragile
    kind: cup
    rest_width_mm: 90
    rest_height_mm: 68         # squat (0.76): its fill sweep stays apart from the other cups
    stiffness_n_per_mm: 0.5
    damping_n_s_per_mm: 0.004
    bulge_ratio: 0.15
    yield_strain: 0.05
    plastic_fraction: 0.3
    crush_strain: 0.10
    fill_levels: 5
    fill_stiffness_factor: 2.0
    fill_bulge_ratio: 0.70     # strong, monotone fill effect (Fig. 11): beta 0.11 -> 0.53, nu ~0.98 -> 0.83
    texture_contrast: 15
    texture_scale_mm: 1.5
    surface_grey: 140

  C3:
    description: soda can in a foam insulating sleeve (little deflection)
    kind: can
    rest_width_mm: 72          # 66 mm can plus a 3 mm sleeve each side
    rest_height_mm: 120        # proportions 1.67
    stiffness_n_per_mm: 12
    damping_n_s_per_mm: 0.02
    bulge_ratio: 0.28          # the sleeve's foam takes the squeeze: beta 0.47 -> 0.55, nu 0.86 -> 0.83
    yield_strain: 0.03
    plastic_fraction: 0.4
    crush_strain: 0.20
    fill_levels: 7
    fill_stiffness_factor: 1.5
    fill_bulge_ratio: 0.33
    texture_contrast: 12
    texture_scale_mm: 1.2
    surface_grey: 90

  C4:
    description: rigid clear plastic cup
    kind: cup
    rest_width_mm: 75
    rest_height_mm: 140        # tall tumbler (1.87)
    stiffness_n_per_mm: 4.0
    damping_n_s_per_mm: 0.01
    bulge_ratio: 1.05          # wall ovalizes: beta 1.96 -> 2.05, nu 0.43 -> 0.42
    yield_strain: 0.06
    plastic_fraction: 0.3
    crush_strain: 0.30
    fill_levels: 4
    fill_stiffness_factor: 1.2
    fill_bulge_ratio: 1.10
    texture_contrast: 10
    texture_scale_mm: 2.0
    surface_grey: 150          # exposed with headroom for the brightest lighting

  B1:
    description: thin-walled PET water bottle (capped)
    kind: bottle
    rest_width_mm: 65
    rest_height_mm: 200
    stiffness_n_per_mm: 1.5
    stiffness_exponent: 1.2    # stiffens as the air inside compresses
    damping_n_s_per_mm: 0.01
    bulge_ratio: 0.0           # seen side-on the squeeze does not lengthen it (3.1): beta 0 -> 0.15, nu 1.0 -> 0.97
    yield_strain: 0.15
    plastic_fraction: 0.2
    fill_levels: 7
    fill_stiffness_factor: 2.5
    fill_bulge_ratio: 0.05
    texture_contrast: 16       # printed label: enough texture for its small deflection
    texture_scale_mm: 2.0
    surface_grey: 120

  B2:
    description: HDPE plastic milk bottle
    kind: bottle
    rest_width_mm: 100
    rest_height_mm: 200
    stiffness_n_per_mm: 2.5
    stiffness_exponent: 1.1
    damping_n_s_per_mm: 0.015
    bulge_ratio: 0.41          # proportions 2.0: beta 0.82 -> 0.90, nu 0.72 -> 0.69
    yield_strain: 0.12
    plastic_fraction: 0.2
    fill_levels: 7
    fill_stiffness_factor: 1.8
    fill_bulge_ratio: 0.45
    texture_contrast: 14       # printed label: enough texture for its small deflection
    texture_scale_mm: 3.0
    surface_grey: 150          # exposed with headroom for the brightest lighting

  T1:
    description: gel-filled rubber stress toy (nearly incompressible)
    kind: toy
    rest_width_mm: 70
    rest_height_mm: 70
    stiffness_n_per_mm: 0.4
    damping_n_s_per_mm: 0.008
    bulge_ratio: 1.00          # proportions 1.0: beta 1.0, nu 0.65, between B2 and C1
    texture_contrast: 20
    texture_scale_mm: 0.8
    surface_grey: 100

  RIGID:
    description: hardwood block (does not deform)
    kind: block
    rest_width_mm: 50
    rest_height_mm: 60
    stiffness_n_per_mm: 5000
    bulge_ratio: 0.0
    texture_contrast: 20
    texture_scale_mm: 1.5
    surface_grey: 110

  CLAY:
    description: plastic modelling clay (keeps a permanent set at small strain)
    kind: clay
    rest_width_mm: 50
    rest_height_mm: 50
    stiffness_n_per_mm: 1.0
    damping_n_s_per_mm: 0.05
    bulge_ratio: 0.90
    yield_strain: 0.005
    plastic_fraction: 0.95
    texture_contrast: 10
    texture_scale_mm: 1.0
    surface_grey: 130

  V1:
    description: gelatin block (viscoelastic, loss tangent 0.3-0.6 at 0.25-2.5 Hz, E ~ 10 kPa)
    kind: gel
    rest_width_mm: 60
    rest_height_mm: 60
    stiffness_n_per_mm: 0.3
    relaxation_stiffness_n_per_mm: 0.6
    relaxation_time_s: 0.12
    bulge_ratio: 0.9           # nearly incompressible
    texture_contrast: 18
    texture_scale_mm: 1.2
    surface_grey: 140

  V2:
    description: bread dough ball (strongly damped, fluid-like, loss tangent 0.8-1.5 at 0.25-2.5 Hz)
    kind: dough
    rest_width_mm: 70
    rest_height_mm: 55
    stiffness_n_per_mm: 0.4
    relaxation_stiffness_n_per_mm: 4.0   # fast squeezes meet a far stiffer dough than slow ones
    relaxation_time_s: 0.064
    bulge_ratio: 0.95
    texture_contrast: 14
    texture_scale_mm: 1.5
    surface_grey: 150

  V3:
    description: solid rubber ball (nearly elastic, loss tangent < 0.1)
    kind: toy
    rest_width_mm: 65
    rest_height_mm: 65
    stiffness_n_per_mm: 1.0
    relaxation_stiffness_n_per_mm: 0.2
    relaxation_time_s: 0.1
    bulge_ratio: 0.5
    texture_contrast: 20
    texture_scale_mm: 1.0
    surface_grey: 110
