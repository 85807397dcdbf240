# Design for firing stability under a 3-round burst at 15 deg elevation and azimuth (the paper's
# Fig. 13 case): IPOPT chooses the weapon mount's recoil spring and damper (which free the recoil
# DOF) and the suspension dampers to minimize the peak pitch and the peak x displacement from the
# rest state, keeping every wheel loaded.
extends: paper_burst3_15deg.yaml
robot:
  mount:
    mode: elastic                 # the design frees the recoil DOF: a spring-damper mount
    stiffness_N_m: 5.0e+4         # [A] starting value
    damping_N_s_m: 500.0          # [A] starting value
    travel_m: 0.012               # [A] free travel to the stops
simulation:
  duration_s: 0.3                 # the burst (0.204 s) and the first settling peaks
design:
  variables:
    - {path: robot.mount.stiffness_N_m, lower: 5.0e+3, upper: 5.0e+5}
    - {path: robot.mount.damping_N_s_m, lower: 50.0, upper: 5000.0}
    - {path: robot.suspension.front.damping_N_s_m, lower: 50.0, upper: 5000.0}
    - {path: robot.suspension.rear.damping_N_s_m, lower: 50.0, upper: 5000.0}
  weights: {pitch: 1.0, x: 1.0}   # each peak normalized by the baseline's
  wheel_load_margin_N: 20.0
  peak_grid_s: 5.0e-4              # peak epigraphs at every 0.5 ms: smooth where the largest peak moves between rounds
  max_iter: 40
  tol: 1.0e-3                     # the gradient is as accurate as the integration (rtol 1e-8); see README
integration:
  compile: true                   # every iterate integrates the same design DAE: compiled to C once (cached), ~8x faster
