# Pitch against x displacement under the paper's 3-round burst at 15 deg elevation and azimuth:
# the design problem of burst3_optimize.yaml (the mount's spring and damper, the suspension
# dampers; every wheel kept loaded), its front sampled by the epsilon-constraint method.
#   designopt pareto configs/pareto_pitch_vs_x.yaml [--points N] [--workers W]
# Each point is one IPOPT run of that problem (minutes each on a 2-core machine).
# Measured on 2026-12-24 (11 points, 2 workers, 351 s): pitch and x do not trade off here. Both anchors
# ended at one design (pitch 0.99915, x 1.02144 of the paper's robot's, equal to 1e-5), so the front
# is that point; configs/pareto_pitch_vs_recoil.yaml traces a trade-off of this design problem.
extends: burst3_optimize.yaml
pareto:
  objectives: [pitch, x]          # minimize pitch, bound x (both peaks from rest, SI)
  points: 7                       # the two anchors and 5 points evenly spaced in x
  chains: 2                       # warm-start chains walking in from each anchor, in parallel
  executor: {kind: process}       # or {kind: dask, address: tcp://host:8786}
