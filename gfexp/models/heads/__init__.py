"""Planning heads (registered in `gfexp.registry.HEAD`), the agent head and the map heads.

`mlp` (TransFuser's trajectory query), `cascade` (GaussianFusion's anchor cascade) and `scorer`
(proposals with predicted sub-scores: Hydra-MDP, the released code) are registry entries; the agent head and the map heads are Planner components switched by `model.agent_head` and
`model.map_head`.
"""

from gfexp.models.heads import cascade, mlp, scorer  # noqa: F401  (registers "cascade", "mlp", "scorer")
from gfexp.models.heads.base import Head

__all__ = ["Head"]
