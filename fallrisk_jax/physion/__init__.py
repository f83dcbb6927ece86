"""The Physion towers experiment: a client of the engine (stimuli, push field, fit)."""
