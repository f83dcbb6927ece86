"""fallrisk_jax."""
