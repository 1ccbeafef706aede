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
#   (0.15 -> 0.95); the other containers change much less.
# - C1..C4 differ pairwise in stiffness, bulge and texture, as do B1, B2, T1.
# - RIGID: k = 5000 N/mm, no bulge: at a 40 N grip it moves < 0.01 mm.
# - CLAY yields at 0.5 % strain and keeps 95 % of the excess.
# - C1 and C2 (paper cups) crush at 8-10 % strain: fragile.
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
    rest_height_mm: 95
    stiffness_n_per_mm: 0.6
    damping_n_s_per_mm: 0.004
    bulge_ratio: 0.30
    yield_strain: 0.04
    plastic_fraction: 0.3
    crush_strain: 0.08
    fill_levels: 5
    fill_stiffness_factor: 1.4
    fill_bulge_ratio: 0.42
    texture_contrast: 3
    texture_scale_mm: 3.0
    surface_grey: 215

  C2:
    description: printed paper coffee cup whose response changes strongly with fill, fragile
    kind: cup
    rest_width_mm: 90
    rest_height_mm: 110
    stiffness_n_per_mm: 0.5
    damping_n_s_per_mm: 0.004
    bulge_ratio: 0.15
    yield_strain: 0.05
    plastic_fraction: 0.3
    crush_strain: 0.10
    fill_levels: 5
    fill_stiffness_factor: 2.0
    fill_bulge_ratio: 0.95     # strong, monotone fill effect (Fig. 11)
    texture_contrast: 15
    texture_scale_mm: 1.5
    surface_grey: 140

  C3:
    description: soda can in a foam insulating sleeve (little deflection)
    kind: can
    rest_width_mm: 72          # 66 mm can plus a 3 mm sleeve each side
    rest_height_mm: 120
    stiffness_n_per_mm: 12
    damping_n_s_per_mm: 0.02
    bulge_ratio: 0.20
    yield_strain: 0.03
    plastic_fraction: 0.4
    crush_strain: 0.20
    fill_levels: 7
    fill_stiffness_factor: 1.5
    fill_bulge_ratio: 0.30
    texture_contrast: 12
    texture_scale_mm: 1.2
    surface_grey: 90

  C4:
    description: rigid clear plastic cup
    kind: cup
    rest_width_mm: 75
    rest_height_mm: 100
    stiffness_n_per_mm: 4.0
    damping_n_s_per_mm: 0.01
    bulge_ratio: 0.55
    yield_strain: 0.06
    plastic_fraction: 0.3
    crush_strain: 0.30
    fill_levels: 4
    fill_stiffness_factor: 1.2
    fill_bulge_ratio: 0.65
    texture_contrast: 8
    texture_scale_mm: 2.0
    surface_grey: 185

  B1:
    description: thin-walled PET water bottle (capped)
    kind: bottle
    rest_width_mm: 65
    rest_height_mm: 200
    stiffness_n_per_mm: 1.5
    stiffness_exponent: 1.2    # stiffens as the air inside compresses
    damping_n_s_per_mm: 0.01
    bulge_ratio: 0.40
    yield_strain: 0.15
    plastic_fraction: 0.2
    fill_levels: 7
    fill_stiffness_factor: 2.5
    fill_bulge_ratio: 0.70
    texture_contrast: 10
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
    bulge_ratio: 0.60
    yield_strain: 0.12
    plastic_fraction: 0.2
    fill_levels: 7
    fill_stiffness_factor: 1.8
    fill_bulge_ratio: 0.85
    texture_contrast: 6
    texture_scale_mm: 3.0
    surface_grey: 200

  T1:
    description: gel-filled rubber stress toy (nearly incompressible)
    kind: toy
    rest_width_mm: 70
    rest_height_mm: 70
    stiffness_n_per_mm: 0.4
    damping_n_s_per_mm: 0.008
    bulge_ratio: 0.90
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
