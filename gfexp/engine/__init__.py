"""Where runs execute: `local` (default, subprocess pool) and `ray` (extra). ENGINE registry entries.

Both modules are cheap to import (`ray` itself is imported only when the ray engine starts).
"""

from gfexp.engine.base import Engine, Monitor, RunResult
from gfexp.engine.local import LocalEngine
from gfexp.engine.ray import RayEngine

__all__ = ["Engine", "LocalEngine", "Monitor", "RayEngine", "RunResult"]
