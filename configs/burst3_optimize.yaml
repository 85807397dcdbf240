# Design for firing stability under a 3-round burst at 15 deg elevation and azimuth (the paper's
# Fig. 13 case), judged against the paper's own robot (design.reference: the rigid mount and the
# Table 1 values of robot_paper.yaml). IPOPT chooses the weapon mount's spring and damper (which free
# the recoil DOF), the suspension springs and dampers, front and rear, and the tires' Hertz
# coefficient, to minimize the peak pitch, the peak x of the platform's centre of mass and the
# muzzle's pointing error at every shot exit, each over the paper's robot's value (an objective
# below 1 is better than the paper's robot in their mean), keeping every wheel loaded, the mount off
# its stops (its travel measured from its free position, the sag under gravity included) and back
# at rest before each next round.
#
# Bounds (Table 1 as the centre where it has a value):
#   [P] the source paper, Table 1 (read as in robot_paper.yaml, NOTES 7)
#   [G] A. N. Gent, "On the relation between indentation hardness and Young's modulus", Trans. IRI
#       34 (1958) 46-57: E = 0.0981 (56 + 7.66 S) / (0.137505 (254 - 2.54 S)) MPa for Shore A
#       hardness S; solid tire compounds Shore A 70-90 give E = 5.5-21 MPa. Eq. 20's k_b is
#       linear in E and gives Table 1's 1.9e7 at E = 10 MPa, so k_b spans 1.0e7-3.8e7 N/m^1.5.
#   [A] assumed, no public data found for the spread: a factor 2 either way on a suspension spring
#       (the springs one coil-over size takes) and 4 either way on its damper (an adjustable damper's
#       range from its softest to its hardest setting). The mount: stiffness from a sag of at most a
#       quarter of its 12 mm travel at 60 deg elevation (3.56 kg x 9.81 x sin 60 / 3 mm = 1.0e4 N/m)
#       to 5e5 N/m (60 Hz on the gun: rigid against the robot's 4.6-27 Hz modes); damping 100-2000
#       N s/m (damping ratio 0.1-2.4 on the gun at 5e4 N/m).
# The tire's damping is not a design variable: the paper's tire (eqs. 18-20) is a Hertz spring in
# series with the soil, whose dashpot c_z carries the vertical damping; no tire damper is modelled.
extends: paper_burst3_15deg.yaml
robot:
  mount:
    mode: elastic                 # the design frees the recoil DOF: a spring-damper mount
    stiffness_N_m: 5.0e+4         # [A] starting value
    damping_N_s_m: 500.0          # [A] starting value
    travel_m: 0.012               # [A] free travel to either stop, from the mount's free position
simulation:
  duration_s: 0.3                 # the burst (0.204 s) and the first settling peaks
design:
  reference: {name: paper_robot, set: {robot.mount.mode: rigid}}   # Table 1, the gun rigidly mounted
  variables:
    - {path: robot.mount.stiffness_N_m, lower: 1.0e+4, upper: 5.0e+5}                # [A] see above
    - {path: robot.mount.damping_N_s_m, lower: 100.0, upper: 2000.0}                 # [A]
    - {path: robot.suspension.front.stiffness_N_m, lower: 6.25e+5, upper: 2.5e+6}    # [P] 1.25e6 x/ 2 [A]
    - {path: robot.suspension.front.damping_N_s_m, lower: 81.25, upper: 1300.0}      # [P] 325 x/ 4 [A]
    - {path: robot.suspension.rear.stiffness_N_m, lower: 7.75e+5, upper: 3.1e+6}     # [P] 1.55e6 x/ 2 [A]
    - {path: robot.suspension.rear.damping_N_s_m, lower: 106.25, upper: 1700.0}      # [P] 425 x/ 4 [A]
    - {path: robot.tires.hertz_coefficient_N_m1_5, lower: 1.0e+7, upper: 3.8e+7}     # [P] 1.9e7, [G] spread
  weights: {pitch: 1.0, x: 1.0, muzzle: 1.0}   # relative; each over the paper's robot's value
  wheel_load_margin_N: 20.0
  constraints:
    mount_return_max_m: 5.0e-4    # [A] back within 0.5 mm (4 % of the travel) of rest at each next ignition
  checks:                         # the optimum re-simulated beside the reference and the start (report.md)
    - {name: elevation_0, set: {aim.elevation_deg: 0.0}}
    - {name: elevation_60, set: {aim.elevation_deg: 60.0}}
    - {name: rounds_10, set: {firing.rounds: 10, simulation.duration_s: 0.8}}   # 10 rounds end at 0.68 s
  peak_grid_s: 5.0e-4              # peak epigraphs at every 0.5 ms: smooth where the largest peak moves between rounds
  max_iter: 60
  tol: 1.0e-3                     # the gradient is as accurate as the integration (rtol 1e-8); see README
integration:
  compile: auto                   # optimize compiles the design DAE to C once per model structure (cached; ~30 s idle the first time), 2-4x faster
