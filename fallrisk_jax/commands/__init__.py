"""The ``fallrisk`` subcommands beside ``score`` (``fit``, ``sensitivity``, ``validate``) and what they share:
the ``--field`` syntax (``fieldspec``) and the CLI's output helpers (``output``).  ``fallrisk_jax.cli`` holds
``main`` and ``score``."""
