# Reference design: a REPRESENTATIVE residential scroll compressor (synthetic, not a real
# product and not the paper's UTRC compressor, whose design data are not published).
# Sized like a ~3-4 ton R410A residential unit: ~60 cm^3 displacement, cast-iron orbiter,
# two backchamber seals. Its undamped natural frequencies (orbiter on its seals) fall in the
# paper's band (192-266 Hz; paper §4.1): run `orbiter modes`.
# SI units throughout (m, kg, N, s, rad). Frames: docs/model.md.
name: reference-residential-scroll
description: Representative residential scroll compressor (synthetic reference design)

wrap:                              # involute wraps, Bell et al. (2014) convention; symmetric
  base_circle_radius_m: 0.0030     # r_b
  phi_i0_rad: 0.0                  # initial angle of the inner involute
  phi_is_rad: 2.0                  # starting angle of the inner involute (straight inner-end closure to phi_os: docs/model.md)
  phi_ie_rad: 19.0                 # ending angle of the inner involute (and of the outer)
  phi_o0_rad: -1.4                 # initial angle of the outer involute -> t = r_b (phi_i0 - phi_o0) = 4.2 mm
  phi_os_rad: 0.3                  # starting angle of the outer involute
  height_m: 0.022                  # wrap height h

orbiter:
  baseplate_radius_m: 0.068        # r_bp (also the scaling length of paper eq. 18)
  baseplate_thickness_m: 0.008
  hub_outer_radius_m: 0.020
  hub_inner_radius_m: 0.015        # drive (hub) bearing bore
  hub_length_m: 0.030              # hub extends below O_o to z = -hub_length_m
  density_kg_m3: 7100.0            # grey cast iron: mass properties computed from the geometry
  # mass_properties:               # ...or give them directly (about O_o, I_xy = ∫ x y dm):
  #   mass_kg: 1.2
  #   cg_m: [0.0, 0.0, 0.006]
  #   inertia_kgm2: {I_xx: 1.6e-3, I_yy: 1.6e-3, I_xy: 0.0}

seals:                             # backchamber seal rings centred on O_o (paper eq. 4-5)
  - radius_m: 0.032
    stiffness_N_per_m2: 6.0e6      # k_i per unit circumferential length
    damping_Ns_per_m2: 450.0       # c_i per unit circumferential length
  - radius_m: 0.052
    stiffness_N_per_m2: 6.0e6
    damping_Ns_per_m2: 450.0

contacts:                          # paper §2.2-2.3; q = 0 is the orbiter seated at its nominal axial position
  tip:                             # lambda_1: wrap tips vs the mating baseplate (eq. 16 generalised)
    samples_per_turn: 8            # contact points per involute turn, per wrap
    orbiting_relief_inner_m: 20.0e-6   # cold height of the orbiting wrap tip below the thrust pad, inner end
    orbiting_relief_outer_m: 15.0e-6
    fixed_relief_inner_m: 22.0e-6
    fixed_relief_outer_m: 15.0e-6
    thermal_growth_inner_m: 35.56e-6   # 0.0014 in at the inner tip (paper §4.2)
    thermal_growth_outer_m: 0.0
  flank:                           # lambda_2..5: tilt-induced radial contact of the flanks at the tips
    clearance_m: 15.0e-6
  thrust:                          # lambda_6: orbiter baseplate top vs the fixed scroll thrust pad
    radius_m: 0.064
    points: 24
    clearance_m: 0.0               # Delta z_ts at q = 0 before the eq. 16 correction
  crank_case:                      # lambda_7: orbiter baseplate bottom vs the crank case thrust face
    radius_m: 0.060
    points: 24
    clearance_m: 60.0e-6           # z_ac - z_bp: crank-case clearance when seated on the thrust pad
  hub:                             # lambda_8: hub vs the drive bearing (radial, at the hub's lower end)
    radius_m: 0.015
    points: 24
    clearance_m: 20.0e-6           # radial bearing clearance Delta r_br

gravity:
  acceleration_m_s2: [0.0, 0.0, -9.80665]   # vertical compressor: gravity along -z

operating:
  shaft_speed_hz: 60.0

instrumentation:                   # positions in the fixed-scroll frame (m)
  transducers:                     # pressure transducers in the fixed scroll baseplate
    - {name: t1, x_m: 0.0,    y_m: 0.021}
    - {name: t2, x_m: 0.022,  y_m: 0.0}
    - {name: t3, x_m: 0.0,    y_m: -0.031}
    - {name: t4, x_m: -0.040, y_m: 0.0}
    - {name: t5, x_m: 0.0,    y_m: 0.040}
  probes:                          # proximity probes in the crank case, looking at the baseplate bottom
    - {name: p1, x_m: 0.055,   y_m: 0.0}
    - {name: p2, x_m: -0.0275, y_m: 0.04763}
    - {name: p3, x_m: -0.0275, y_m: -0.04763}

# gas_loads:                      # optional (docs/model.md, gas loads): pressure on the baseplate bottom
#   inside_inner_seal: discharge   # discharge | suction | backchamber (default: discharge with >= 2 seals)
#   outside_outer_seal: suction    # suction (low-side shell) | discharge | backchamber

solver:
  scheme: stabilised               # or 'paper' (position-level Newmark, for comparison only)
  step_deg: 1.0                    # nominal step: 1 degree of crank at the current speed
  max_step_s: 1.0e-4               # never step longer than this (slow or stopped shaft)
  penetration_tol_m: 1.0e-9
  locate_impacts: true             # split a step at a contact family's closing time (second-order impacts)
