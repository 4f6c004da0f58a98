"""Reports computed from the store alone: comparison tables (markdown, booktabs LaTeX, CSV)."""
