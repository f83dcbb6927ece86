"""Host-side outputs: risk.json, tables, figures, coloured clouds, meshes."""
