"""JAX's persistent compilation cache for ``fallrisk score``: compiled programs are kept on disk, so a later
run (or another process: pool workers, Dask workers) skips their compile.

The folder is ``$FALLRISK_JAX_CACHE_DIR`` when set (``off`` or empty: no cache), else
``$XDG_CACHE_HOME/fallrisk_jax/jax`` (``~/.cache/fallrisk_jax/jax``). ``--no-cache`` skips it.
"""
from __future__ import annotations

import os
from pathlib import Path

ENV = "FALLRISK_JAX_CACHE_DIR"
MIN_COMPILE_S = 0.5  # programs that compile faster than this are not worth a disk entry


def cache_dir() -> Path | None:
    """The cache folder, or ``None`` when the environment turns it off."""
    if ENV in os.environ:
        v = os.environ[ENV].strip()
        return None if v.lower() in ("", "off", "0", "none") else Path(v).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fallrisk_jax" / "jax"


def enable(folder: Path | None = None) -> Path | None:
    """Turn the cache on (``folder``, or ``cache_dir()``); returns the folder in use (``None``: off). A
    folder that cannot be made leaves the cache off (it only saves time)."""
    import jax

    folder = cache_dir() if folder is None else folder
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    return folder
