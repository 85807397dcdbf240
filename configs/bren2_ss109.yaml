# BREN 2 rifle, 5.56x45 mm SS109, 11-inch barrel, on a rigid mount (the paper's test bench).
# SI units throughout (in the key names). Sources:
#   [B]  shared/reference/ballistics.md (public ammunition and powder data, section A.1-A.5)
#   [P]  the source paper (shared/paper/), Table 2 and Section 2.4
#   [N]  shared/paper/NOTES.md
#   [A]  assumed: the paper gives no value; plausible for a short-stroke piston 5.56 mm rifle
#   [C]  calibrated by `designopt calibrate configs/calibrate_bren2.yaml` (IPOPT, exact
#        derivatives) to the paper's five model values: p_max 347.11 MPa, v0 865.93 m/s,
#        cycle 0.0685 s, carrier v_max 6.286 m/s, stroke 0.1127 m (NOTES.md headline table).
#        Five parameters fitted to five targets; the fit is exact to 1e-6.
weapon:
  ballistics:
    projectile_mass_kg: 4.0e-3          # [B] A.1 row 1: SS109 62 gr
    charge_mass_kg: 1.70e-3             # [B] A.1 rows 8-9: ~26 gr WC844, lot-dependent
    bore_area_m2: 2.50e-5               # [B] A.1 derived: between land and groove areas
    chamber_volume_m3: 1.65e-6          # [B] A.1 derived: case capacity less the seated bullet
    travel_to_muzzle_m: 0.245           # [B] A.1 derived: 11 in barrel less 34.4 mm to the bullet base
    propellant_force_J_kg: 1.011e+6     # [B] A.1 row 11: WC846 (proxy for WC844)
    adiabatic_index: 1.246              # [B] A.1 row 11: WC846
    covolume_m3_kg: 1.048e-3            # [B] A.1 row 11: WC846
    propellant_density_kg_m3: 1513.0    # [B] A.1 row 11: WC846
    flame_temperature_K: 2855.0         # [B] A.1 row 11: WC846 (reported only)
    burn_exponent: 1.0                  # [B] A.3: classical linear law
    burn_coefficient: 157796.4029   # [C] (B A.3 found 1.577e5)
    form_kappa: 0.5                     # [B] A.3 effective progressive form (calibrated there)
    form_lambda: 1.0                    # [B] A.3
    form_mu: 0.0                        # [B] A.3
    secondary_work_phi1: 1.049123301     # [C] (B A.3 found 1.048)
    shot_start_pressure_Pa: 3.0e+7      # [B] A.3 (same order as A.1 row 12); very sensitive (A.5)
    ignition_pressure_Pa: null          # classical start at p_0 (B A.3); give a value for a pre-start phase
  after_effect:
    gas_velocity_coefficient: 1.75      # [B] A.1 row 19: SAAMI rifle factor, gas momentum = 1.75 omega v0
    end_pressure_Pa: 1.8e+5             # [B] A.4: the after-effect taken to end at ~0.18 MPa
  gas_system:
    port_travel_m: 0.15                 # [A] from the bullet base; [B] A.4 tabulates 0.10-0.18 m
    port_diameter_m: 1.0e-3             # [A] short-barrel port, smaller than an AR carbine's 1.6 mm (0.0625 in)
    discharge_coefficient: 0.4674969998   # [C] from a start of 0.5 [A]
    piston_area_m2: 1.131e-4            # [A] 12 mm piston
    dead_volume_m3: 1.5e-6              # [A] gas block volume with the piston home
    piston_stroke_m: 0.008              # [A] short-stroke piston
    vent_area_m2: 3.0e-5                # [A] exhaust ports uncovered at the end of the piston stroke
    smoothing_m: 5.0e-4                 # numerical: travel over which drive and vent switch
    atmospheric_pressure_Pa: 101325.0
  mechanism:
    carrier_mass_kg: 0.395              # [P] Section 2.4 / Table 2 body 5
    driven_parts:                       # [A] reduced masses m' = m K^2 / eta (paper Section 2.1)
      - {name: piston, mass_kg: 0.040, transmission_ratio: 1.0, efficiency: 0.95, engaged_from_m: 0.0, engaged_to_m: 0.008}
      - {name: bolt unlocking (rotation), mass_kg: 0.070, transmission_ratio: 0.6, efficiency: 0.7, engaged_from_m: 0.004, engaged_to_m: 0.010, motion: rotation}
      - {name: bolt (translation), mass_kg: 0.070, transmission_ratio: 1.0, efficiency: 0.95, engaged_from_m: 0.010, engaged_to_m: 0.200}
      - {name: hammer (cocking), mass_kg: 0.030, transmission_ratio: 0.5, efficiency: 0.8, engaged_from_m: 0.020, engaged_to_m: 0.060, resisting_force_N: 20.0, resists: rearward}
      - {name: "cartridge (stripping, chambering)", mass_kg: 0.012, transmission_ratio: 1.0, efficiency: 0.8, engaged_from_m: 0.0, engaged_to_m: 0.090, resisting_force_N: 10.0, resists: forward}
    spring_preload_N: 42.91759464       # [C] return spring P0 (eq. 31), from a start of 50 N [A]
    spring_rate_N_m: 300.0              # [A] return spring k0 (eq. 31)
    buffer_travel_m: 0.105              # [A] carrier travel at the rear buffer
    rear_buffer: {stiffness: 347343.597, exponent: 1.5, restitution: 0.4, reference_speed_m_s: 4.0}   # stiffness [C] (a polymer buffer); rest [A]
    front_stop: {stiffness: 1.0e+9, exponent: 1.5, restitution: 0.05, reference_speed_m_s: 4.0}   # [A] steel on steel; the bolt locking absorbs the rebound (no bolt bounce)
    friction_N: 5.0                     # [A] guide friction
    friction_speed_m_s: 0.05            # numerical smoothing of friction
    smoothing_m: 5.0e-4                 # numerical smoothing of part engagement
    lock_time_s: 0.003                  # [A] battery to ignition: bolt locking, auto-sear release, hammer fall, primer
firing:
  rounds: 1
integration:
  method: cvodes
  rtol: 1.0e-8
  atol: 1.0e-9
