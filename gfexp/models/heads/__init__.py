"""Planning heads (registered in `gfexp.registry.HEAD`), the agent head and the map heads.

`mlp` (TransFuser's trajectory query) and `cascade` (GaussianFusion's anchor cascade) are registry
entries; the agent head and the map heads are Planner components switched by `model.agent_head` and
`model.map_head`.
"""

from gfexp.models.heads import cascade, mlp  # noqa: F401  (registers "cascade" and "mlp")
from gfexp.models.heads.base import Head

__all__ = ["Head"]
