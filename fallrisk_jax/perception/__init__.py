"""Perception: point clouds, meshes and RGB-D frames in; a ``SceneSpec`` of supports and objects out."""
