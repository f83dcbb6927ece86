"""Scenes: the primitive scene format (host ``SceneSpec``) and the padded device ``Scene``."""
