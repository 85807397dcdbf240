# Robot and ground of the source paper's baseline (PS0), for designopt.model.robot.
# A fragment with only the `robot:` and `ground:` sections; full configs pull it in with `extends:`.
# SI units throughout (in the key names). Sources:
#   [P]  the source paper (shared/paper/): Table 1 (stiffness, damping), Table 2 (masses, inertias)
#   [N]  shared/paper/NOTES.md
#   [A]  assumed: the paper gives no value. Plausible for the photographed robot: a four-wheeled
#        robot about 1 m long and 0.7 m wide, 123 kg in all (Table 2), wheels about 0.25 m in
#        diameter, a turret on top carrying the BREN 2 (11 in barrel, ~0.59 m long without stock)
#        with the trunnion about 0.6 m above the ground. Positions are from the turret axis.
#
# Units reading of Table 1 (NOTES item 7). Read literally (N/m), the stiffnesses cannot carry the
# robot (0.79 m of sinkage, tests/test_supports.py). The reading used here:
#   * stiffnesses in kN/m, and kN/m^1.5 for the Hertz coefficients k_b, k_z (as in NOTES 7);
#   * ground dashpots c_z, c_x, c_y in kN s/m: 1-3 kN s/m per wheel is the order Lysmer's
#     eqs. 13/15 give for a tire patch (r0 = 4 cm: c_z 0.8 kN s/m on loose sand, 1.6 on dense sand);
#     in N s/m they would be 100-1000x below any soil;
#   * suspension dampers c_t, c_s in N s/m: 300-450 N s/m is a small vehicle's damper; read in
#     kN s/m (325 kN s/m, a 0.26 s time constant on these units) they would lock the units solid.
# No reading is confirmed by the text; the measured X/Z amplitudes are the data to calibrate to.
# With it the model gives at rest, 0 deg azimuth and elevation, hub masses as below
# (designopt.model.robot.static_equilibrium, linear_modes, describe_rest; tests/test_robot.py -s):
#   wheel loads 302.8 N front, 301.2 N rear; tire+ground deflection 7.94 / 7.91 mm
#   (NOTES 7: "about 8 mm"), of which ground sinkage 7.31 / 7.28 mm, tire 0.63 mm;
#   unit compression 0.23 mm front, 0.36 mm rear (NOTES 7: 0.2-0.4 mm);
#   undamped modes: roll 4.56 Hz, pitch 6.26 Hz, bounce 6.69 Hz (NOTES 7: "near 7 Hz"),
#   fore-aft x 24.1 Hz (a rocking translation about the contact line), hubs 82-107 Hz;
#   modal damping ratios: roll 0.61, pitch 0.75, bounce 0.87, x 0.64, hubs 0.61-0.71;
#   damped eigenvalues: roll 4.74 Hz zeta 0.63, bounce 7.44 Hz zeta 0.96, and pitch and x,
#   coupled by the ground dashpots, one pair at 12.7 Hz zeta 0.69 and two non-oscillating roots.
# The ground dashpots dominate. All dampers in N s/m: every robot mode has zeta <= 0.001 (it
# would ring for tens of seconds). All in kN s/m: hub roots real (units locked), robot modes
# close to the above (bounce zeta 0.94).
robot:
  gravity_m_s2: 9.81
  bodies:
    # Table 2 inertias are about each body's centre of mass in its own axes (principal).
    # Centres of mass: platform and yaw mechanism from O1 (turret axis at ground level); pitch
    # mechanism, gun body and carrier from the trunnion point, body-3 axes (x along the barrel).
    platform:
      mass_kg: 110.0                    # [P] Table 2 body 1
      Jx_kg_m2: 1.8195                  # [P]
      Jy_kg_m2: 4.6829                  # [P]
      Jz_kg_m2: 5.8973                  # [P]
      cg_m: [0.0, 0.0, 0.25]            # [A] centred between the axles (no data); 0.25 m up: chassis box between wheels of 0.125 m radius
    yaw_mechanism:
      mass_kg: 5.73                     # [P] Table 2 body 2
      Jx_kg_m2: 0.0183                  # [P]
      Jy_kg_m2: 0.0184                  # [P]
      Jz_kg_m2: 0.0144                  # [P]
      cg_m: [0.0, 0.0, 0.45]            # [A] on the turret axis, just above the deck (~0.40 m) at the slewing ring
    pitch_mechanism:
      mass_kg: 3.85                     # [P] Table 2 body 3
      Jx_kg_m2: 0.023                   # [P]
      Jy_kg_m2: 0.025                   # [P]
      Jz_kg_m2: 0.034                   # [P]
      cg_m: [0.0, 0.0, -0.04]           # [A] cradle hanging just below the trunnion
    gun_body:
      mass_kg: 3.16                     # [P] Table 2 body 4 (BREN 2, 11 in barrel, about 3 kg empty)
      Jx_kg_m2: 0.00042                 # [P] breaks the triangle inequality with Jy, Jz: flagged, kept (NOTES 8)
      Jy_kg_m2: 0.0127                  # [P]
      Jz_kg_m2: 0.0093                  # [P]
      cg_m: [0.04, 0.0, 0.03]           # [A] near the magazine well, 2 cm below the bore line; trunnion set near it (balanced cradle)
    bolt_carrier:
      mass_kg: 0.395                    # [P] Table 2 body 5
      Jx_kg_m2: 0.0088                  # [P] larger than a 0.4 kg carrier can have (~0.0008): flagged, kept (NOTES 8)
      Jy_kg_m2: 0.0089                  # [P] same remark
      Jz_kg_m2: 0.00058                 # [P]
      cg_m: [-0.04, 0.0, 0.06]          # [A] in battery, 6 cm behind the breech face, 1 cm above the bore line (piston carrier)
  geometry:
    front_axle_x_m: 0.36                # [A] wheelbase 0.72 m on a ~1 m long robot, turret at mid-wheelbase
    rear_axle_x_m: -0.36                # [A] same
    track_m: 0.62                       # [A] contact points 0.62 m apart on a ~0.7 m wide robot
    wheel_radius_m: 0.125               # [A] 0.25 m wheels; the rear beam pivots at the axle height
    trunnion_m: [0.05, 0.0, 0.60]       # [A] 5 cm ahead of the turret axis, 0.60 m above the ground
    bore_height_m: 0.05                 # [A] barrel axis 5 cm above the trunnion axis
    breech_x_m: 0.02                    # [A] breech face 2 cm ahead of the trunnion
    muzzle_x_m: 0.30                    # [A] breech face + 11 in (0.279 m) barrel
  suspension:
    front:                              # each of the two front units
      stiffness_N_m: 1.25e+6            # [P] k_t 1200-1300, read as kN/m [N 7]
      damping_N_s_m: 325.0              # [P] c_t 300-350, read as N s/m (see the header)
      inclination_deg: 20.0             # [A] phi_1: a typical inclined coil-over
      travel_m: 0.04                    # [A] compression travel of the unit
      hub_mass_kg: 3.0                  # [A] unsprung mass per front corner: 0.25 m solid-rubber wheel on an aluminium rim (~2.5 kg) and its hub
      droop_stop_stiffness_N_m1_5: 1.0e+8   # [A] rubber bump stop at full extension
    rear:                               # the single rear unit carrying the rear axle beam [N 10]
      stiffness_N_m: 1.55e+6            # [P] k_s 1500-1600, read as kN/m [N 7]
      damping_N_s_m: 425.0              # [P] c_s 400-450, read as N s/m (see the header)
      inclination_deg: 15.0             # [A] phi_2
      travel_m: 0.04                    # [A]
      hub_mass_kg: 7.0                  # [A] rear axle beam (~2 kg) with its two wheels and hubs
      droop_stop_stiffness_N_m1_5: 1.0e+8   # [A]
  tires:
    hertz_coefficient_N_m1_5: 1.9e+7    # [P] k_b 18000-20000, read as kN/m^1.5 [N 7]. Eq. 20 with E = 10 MPa rubber, b = 80 mm, r_l = 125 mm, h = 30 mm gives 1.8e7: the same reading
  mount:
    mode: rigid                         # [P] Section 4: the rifle rigidly mounted (recoil locked), as in the experiment
    stiffness_N_m: 5.0e+4               # [A] used when mode: elastic (the paper's Figs. 12-13 give no values)
    damping_N_s_m: 500.0                # [A] used when mode: elastic
    travel_m: 0.012                     # [A] used when mode: elastic: free travel to either stop
    stop_stiffness_N_m1_5: 1.0e+9       # [A] rubber-faced steel stop
  dofs:
    lateral: false                      # [P] y locked, as in the paper [N 9]
    yaw: false                          # [P] yaw locked, as in the paper [N 9]
    locked: []
ground:
  k_z_N_m1_5: 4.85e+5                   # [P] k_z 450-520, read as kN/m^1.5 [N 7]; in series with k_b (eq. 19)
  c_z_N_s_m: 2.5e+3                     # [P] c_z 2-3, read as kN s/m (see the header)
  k_x_N_m: 3.0e+5                       # [P] k_x 250-350, read as kN/m
  c_x_N_s_m: 1.25e+3                    # [P] c_x 1-1.5, read as kN s/m
  k_y_N_m: 3.0e+5                       # [P] k_y 250-350, read as kN/m (used only when y or yaw is free)
  c_y_N_s_m: 1.25e+3                    # [P] c_y 1-1.5, read as kN s/m
  contact_gate_width_m: 1.0e-3          # numerical: damping and shear fade in over the first mm of deflection
  max_static_sinkage_m: 0.05            # [A] deeper than 5 cm the robot is bogged down, not standing
  # From a soil instead (eqs. 12-15), replace the six values above by e.g.:
  #   soil: loose_sand                  # presets in designopt/model/supports.py SOIL_PRESETS, with sources
  #   contact_radius_m: 0.04            # equivalent radius of an 80 mm x 63 mm tire patch
