"""The jitted core: parameters, physics (barriers, release), disturbance fields, risk, the pipeline."""
