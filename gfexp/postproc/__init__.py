"""Registered post-processors (POSTPROC registry): `smooth` (cvxpy QP smoother)."""

from gfexp.postproc import smooth  # noqa: F401  (registers "smooth")
from gfexp.postproc.base import PostProcessor, build_postproc  # noqa: F401
