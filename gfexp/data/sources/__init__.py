"""Data sources: each turns some data (the built-in world, NAVSIM/OpenScene files, a plugin's) into
gfexp's content-addressed dataset folders (`gfexp.data.dataset`), behind `DataSource`."""
