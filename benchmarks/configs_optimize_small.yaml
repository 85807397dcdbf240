# Small design problem for benchmarks/optimize.py (the default there): the paper's single shot
# at 15 deg elevation and azimuth, the gun on an elastic mount, 0.1 s of transient, and IPOPT
# choosing the mount damper and the rear suspension damper to minimize the peak pitch and the
# peak x displacement from rest (each normalized by the baseline's), every wheel kept loaded.
# Small so that the finite-difference SLSQP peers over scipy's solve_ivp finish in minutes.
extends: ../configs/paper_single_15deg.yaml
robot:
  mount:
    mode: elastic
    stiffness_N_m: 5.0e+4
    damping_N_s_m: 500.0          # starting value
    travel_m: 0.012
simulation:
  duration_s: 0.1
design:
  variables:
    - {path: robot.mount.damping_N_s_m, lower: 50.0, upper: 5000.0}
    - {path: robot.suspension.rear.damping_N_s_m, lower: 50.0, upper: 5000.0}
  weights: {pitch: 1.0, x: 1.0}
  wheel_load_margin_N: 20.0
  max_iter: 30
  tol: 1.0e-5
