"""The human field: walkable floor, soft shortest paths, body kernels from motion capture."""
