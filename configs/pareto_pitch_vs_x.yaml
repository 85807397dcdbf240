# Pitch against x displacement under the paper's 3-round burst at 15 deg elevation and azimuth:
# the design problem of burst3_optimize.yaml (the mount's spring and damper, the suspension
# dampers; every wheel kept loaded), its front sampled by the epsilon-constraint method.
#   designopt pareto configs/pareto_pitch_vs_x.yaml [--points N] [--workers W]
# Each point is one IPOPT run of the flagship problem (minutes each on a 2-core machine).
extends: burst3_optimize.yaml
pareto:
  objectives: [pitch, x]          # minimize pitch, bound x (both peaks from rest, SI)
  points: 7                       # the two anchors and 5 points evenly spaced in x
  chains: 2                       # warm-start chains walking in from each anchor, in parallel
  executor: {kind: process}       # or {kind: dask, address: tcp://host:8786}
