"""Fitting and analysis: judgments and rankings, losses and optax fits, metrics, sensitivity."""
