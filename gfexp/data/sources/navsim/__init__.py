"""The `navsim` data source: NAVSIM / OpenScene logs, sensor blobs and nuPlan maps converted into
gfexp dataset folders (docs/navsim.md). Optional extra: `pip install 'gfexp[navsim]'`."""
