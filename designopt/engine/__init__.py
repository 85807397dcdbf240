"""The numerical engine: the hybrid-system integrator (phases, events, extrema, forward
sensitivities through them, compiled right-hand sides), worker processes and interrupt handling.
Knows nothing of robots or configs."""
