"""Many inputs: discovery (files, folders, list files), buckets of padded shapes, the streaming runner (a
host process pool beside the device, chunks of ``--batch-size``), its outputs (per-input risk.json,
``summary.csv``, ``errors.jsonl``), the persistent compilation cache, and the Dask client (``cluster``)."""
