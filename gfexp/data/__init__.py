"""Data sources. `synthetic` (the built-in world) is the default; each source is a DATASET entry, a
`gfexp.data.sources.base.DataSource` (`ensure`, `open`, `records`, `anchors`, `check`,
`train_samples`); code opens data only through `gfexp.data.sources.base.open_split(cfg, split)`."""

from __future__ import annotations

from gfexp.data.sources.base import DataSource
from gfexp.registry import DATASET


@DATASET.register("synthetic")
class SyntheticSource(DataSource):
    """The procedural driving world, generated on first use and cached on disk."""

    def ensure(self, cfg, split: str):
        from gfexp.data.synthetic import ensure_dataset

        return ensure_dataset(cfg, split)

    def check(self, cfg, *, file: str | None = None) -> None:
        """`data.world` and `data.sensors` against their owners' models (an unknown key gets a
        did-you-mean), and every kind of `data.scenario_mix` against the SCENARIO registry."""
        from pydantic import ValidationError

        from gfexp.config import user_error_from
        from gfexp.errors import UserError
        from gfexp.registry import SCENARIO
        from gfexp.world.sample import SensorConfig
        from gfexp.world.scenarios import WorldConfig

        for key, model, values in (("world", WorldConfig, cfg.world), ("sensors", SensorConfig, cfg.sensors)):
            try:
                model.model_validate(values)
            except ValidationError as exc:
                raise user_error_from(exc, model, file=file, prefix=["data", key]) from None
        for kind, weight in cfg.scenario_mix.items():
            if kind not in SCENARIO:
                raise UserError("unknown scenario kind", file=file, key=f"data.scenario_mix.{kind}",
                                value=kind, allowed=SCENARIO.names())
            if weight < 0:
                raise UserError("a scenario weight must be >= 0", file=file,
                                key=f"data.scenario_mix.{kind}", value=weight)
        if cfg.scenario_mix and sum(cfg.scenario_mix.values()) <= 0:
            raise UserError("scenario weights sum to zero", file=file, key="data.scenario_mix",
                            value=dict(cfg.scenario_mix))

    def train_samples(self, cfg) -> int:
        """Samples of the train split: its scenes (a filter keeps exactly that many) x tokens each."""
        from gfexp.data.synthetic import GeneratorConfig

        return cfg.train_scenes * GeneratorConfig.model_fields["samples_per_scene"].default
