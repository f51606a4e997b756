"""Dataset generation: heuristic grasp sampler, floating-hand lift trials, rendered views."""
