"""Example gfexp plugin package. Its backend is registered by the entry point in pyproject.toml,
so importing this package registers nothing by side effect."""
