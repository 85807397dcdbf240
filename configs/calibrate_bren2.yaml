# Calibrates the BREN 2 model to the paper's five model values (shared/paper/NOTES.md, headline
# table). `designopt calibrate configs/calibrate_bren2.yaml` writes calibrated.yaml (a complete
# config) and a target-vs-achieved table; configs/bren2_ss109.yaml holds the result.
extends: bren2_ss109.yaml
calibration:
  parameters:
    - {path: weapon.ballistics.burn_coefficient, lower: 1.2e+5, upper: 2.2e+5}          # sets p_max
    - {path: weapon.ballistics.secondary_work_phi1, lower: 1.0, upper: 1.1}             # sets v0
    - {path: weapon.gas_system.discharge_coefficient, lower: 0.02, upper: 1.0}          # sets carrier v_max
    - {path: weapon.mechanism.rear_buffer.stiffness, lower: 1.0e+5, upper: 1.0e+9}      # sets the stroke
    - {path: weapon.mechanism.spring_preload_N, lower: 5.0, upper: 200.0}               # sets the cycle
  targets:
    p_max_Pa: 347.11e+6
    v_muzzle_m_s: 865.93
    t_cycle_s: 0.0685
    bolt_v_max_m_s: 6.286
    bolt_stroke_m: 0.1127
