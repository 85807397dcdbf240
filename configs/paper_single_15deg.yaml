# The paper's simulation of Fig. 12: single shot at elevation 15 deg and azimuth 15 deg.
# The rifle (calibrated) from bren2_ss109.yaml, the robot and ground of the paper's baseline from
# robot_paper.yaml (Table 1 read as stated there, NOTES 7). The paper's Figs. 12-13 do not say
# how the weapon was mounted for them; the rigid mount of the experiment (Section 4) is kept.
extends: [bren2_ss109.yaml, robot_paper.yaml]
aim:
  azimuth_deg: 15.0        # [P] Section 3
  elevation_deg: 15.0      # [P] Section 3
firing:
  rounds: 1
simulation:
  duration_s: 0.5          # the robot has settled well before 0.5 s (its modes are damped, zeta 0.6-0.9)
