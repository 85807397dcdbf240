# The rigid-mount flagship (burst3_optimize_rigid.yaml) made to hold at every elevation the weapon
# station serves: a robust design over 0, 15 and 60 deg elevation (the burst at 15 deg azimuth in
# each), minimizing the worst case of the objective, each scenario's terms over the paper's robot's
# values in that scenario, with every constraint (wheel loads, droop stops) in every scenario. At
# 0 deg the paper's own robot lifts its front-left unit 24 um onto its droop stop in round 1.
extends: burst3_optimize_rigid.yaml
design:
  scenarios:
    - {name: elevation_15, set: {}}
    - {name: elevation_0, set: {aim.elevation_deg: 0.0}}
    - {name: elevation_60, set: {aim.elevation_deg: 60.0}}
  robust: worst
  multistart: {starts: 2, seed: 0}   # the paper's robot and a Latin-hypercube point, both reported
  mu_init: 1.0e-6                 # monotone barrier, kept small: each of the 7200 epigraph rows' barrier terms pushes
                                  # its peak variable up by about mu / (its slack). IPOPT's adaptive update drove the
                                  # objective from 1 to 14 in 10 iterations (then it was stopped); mu_init 1e-3 from 1
                                  # to 2.1 and back in 16 and 19 iterations (to 0.96124); 1e-6 (below tol / 10, so it
                                  # stays) went straight down in 11 (to 0.96089), one start each (2026-12-24, README)
  checks:
    - {name: rounds_10, set: {firing.rounds: 10, simulation.duration_s: 0.8}}   # 10 rounds end at 0.68 s
