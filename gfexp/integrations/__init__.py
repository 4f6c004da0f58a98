"""Bridges to other tools. `navsim_agent` is the only gfexp module that imports navsim (it runs
inside NAVSIM's own environment); everything else here works without it."""
