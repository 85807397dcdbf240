# The paper's experiment (Section 4, Figs. 15-16): single shot at 0 deg elevation and azimuth,
# the rifle rigidly mounted on the robot (recoil locked). Measured: X and Z of the robot, which
# the paper's model matched within 4.73 % and 6.79 %.
extends: [bren2_ss109.yaml, robot_paper.yaml]
aim:
  azimuth_deg: 0.0         # [P] Section 4
  elevation_deg: 0.0       # [P] Section 4
firing:
  rounds: 1
robot:
  mount:
    mode: rigid            # [P] Section 4: "rigidly mounted ... without any recoil attenuation mechanism"
simulation:
  duration_s: 0.5
