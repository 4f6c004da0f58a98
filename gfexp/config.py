"""The typed experiment config: one YAML file (or dict) -> `ExperimentConfig`, with clear errors.

    cfg = load_experiment("exp.yaml")          # or load_experiment({...}, file="sweep.yaml")
    cfg.model.fusion.name                      # 'gaussian'

Every error is a `UserError` naming the file, the dotted key (`model.fusion.name`), the bad value
and the allowed values or type; an unknown key gets a did-you-mean suggestion. Components
(`model.fusion: {name, params}`) are looked up by registry name (never a raw import path) and their
own `params` block is checked by the component (its pydantic `Params` model, else its
`from_config`), without building weights, so a sweep fails before launch, not an hour into training.

A file states only its delta: it is laid over the defaults mapping by mapping (`merge_defaults`),
so `model: {fusion: {params: {dim: 64}}}` keeps the default fusion name. It may also name the
configs it builds on, `base: small.yaml` or `base: [small.yaml, cascade3.yaml]` (later wins,
relative to the file; `compose`), as Hydra's defaults list does.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from gfexp.configbase import (Component, SafeName, Seed, Strict, _type_name, dotted_key,  # noqa: F401  (re-exported)
                              parse_block, user_error_from)
from gfexp.data.config import DataConfig
from gfexp.errors import UserError
from gfexp.eval.config import EvalConfig
from gfexp.models.config import PlannerConfig
from gfexp.registry import (BACKBONE, FUSION, HEAD, JOB, METRIC, PLANNER, POSTPROC, Registry,
                            import_plugins)
# The train block is the training loop's own config; importing it brings torch in (~2 s).
from gfexp.train_config import TrainConfig


class ExperimentConfig(Strict):
    """One run's full configuration. The tree mirrors the object tree (data, model, train, eval)."""

    name: SafeName = "experiment"  # `gfexp train` writes results/runs/<name> by default
    seed: Seed = 0  # 0 <= seed < 2^32
    imports: list[str] = []  # plugin modules imported before any registry lookup
    job: str = "train_eval"  # JOB registry name: what the run does (gfexp.runner)
    data: DataConfig = DataConfig()
    model: PlannerConfig = PlannerConfig()
    train: TrainConfig = TrainConfig()
    eval: EvalConfig = EvalConfig()
    # A baseline planner (PLANNER registry name + its params) for a job that evaluates one
    # (`job: baseline_eval`); absent for trained runs, and then left out of the resolved config,
    # so adding this key changed no existing run id.
    planner: Component | None = None


DEFAULTS: dict = ExperimentConfig().model_dump(mode="json")

# Where each component block is looked up. `eval.postproc` and `data.source` are plain names.
COMPONENT_KEYS: dict[str, Registry] = {
    "model.image_backbone": BACKBONE,
    "model.lidar_backbone": BACKBONE,
    "model.fusion": FUSION,
    "model.head": HEAD,
}


# ---- loading ----------------------------------------------------------------------------------


# Bounds on one YAML file. A sweep or config is a page of text: these are far above any real one
# and far below what hangs or exhausts memory (nine aliases of nine aliases expand to 10^9 nodes
# when the config is copied or hashed; 5000 nested brackets overflow PyYAML's recursive composer).
MAX_YAML_BYTES = 1_000_000
MAX_YAML_DEPTH = 64
MAX_YAML_ALIASES = 100
MAX_YAML_NODES = 100_000  # with every alias expanded; a scalar counts one node per 64 characters


def read_yaml(path: str | Path) -> Any:
    """Read one YAML file with `GuardedLoader` (safe tags only, the bounds above, no duplicate
    keys); a missing, unreadable, oversized or non-UTF-8 file or a syntax error is a UserError
    naming it (and the line)."""
    path = Path(path)
    if not path.is_file():
        raise UserError("file not found", file=str(path))
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_YAML_BYTES + 1)
    except OSError as exc:
        raise UserError(f"cannot read the file: {exc.strerror or exc}", file=str(path)) from None
    if len(data) > MAX_YAML_BYTES:
        raise UserError(f"larger than {MAX_YAML_BYTES} bytes: not a config", file=str(path))
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise UserError(f"not UTF-8 text (byte {exc.start} is {data[exc.start]:#04x})",
                        file=str(path)) from None
    return parse_yaml(text, file=str(path))


def parse_yaml(text: str, *, file: str | None, key: str | None = None,
               loader_class: type[GuardedLoader] | None = None) -> Any:
    """One YAML document parsed by `GuardedLoader` (or a subclass) within the bounds above; a syntax
    error or a refused document is a UserError naming `file` (and `key`, for a command-line value)."""
    try:
        size = len(text.encode())
    except UnicodeEncodeError as exc:  # a lone surrogate (an undecodable byte of a command line)
        raise UserError(f"not valid text (character {exc.start} cannot be encoded)", file=file,
                        key=key) from None
    if size > MAX_YAML_BYTES:
        raise UserError(f"larger than {MAX_YAML_BYTES} bytes: not a config", file=file, key=key)
    loader = None
    try:
        loader = (loader_class or GuardedLoader)(text, file=file, key=key)  # reads: may refuse a character
        return loader.get_single_data()
    except yaml.reader.ReaderError as exc:
        raise UserError(f"invalid YAML: character #x{exc.character:04x} at position {exc.position} is "
                        "not allowed (a control character)", file=file, key=key) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise UserError(f"invalid YAML{where}: {getattr(exc, 'problem', exc)}", file=file,
                        key=key) from exc
    finally:
        if loader is not None:
            loader.dispose()


class GuardedLoader(yaml.SafeLoader):
    """`yaml.SafeLoader` that refuses, as a UserError naming the file and line: a key repeated in
    one mapping (PyYAML keeps the last silently), nesting deeper than MAX_YAML_DEPTH, more than
    MAX_YAML_ALIASES aliases, a recursive alias, and a document over MAX_YAML_NODES expanded."""

    def __init__(self, text: str, *, file: str | None = None, key: str | None = None):
        super().__init__(text)
        self.file, self.key, self._depth, self._aliases = file, key, 0, 0

    def refuse(self, message: str, mark: Any, key: str | None = None, note: str = "") -> None:
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise UserError(f"{message}{where}{note}", file=self.file, key=key or self.key)

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_YAML_ALIASES:
                self.refuse(f"more than {MAX_YAML_ALIASES} aliases (*name)", event.start_mark)
            return super().compose_node(parent, index)
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                self.refuse(f"nested deeper than {MAX_YAML_DEPTH} levels", event.start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def compose_mapping_node(self, anchor: Any) -> Any:
        node = super().compose_mapping_node(anchor)
        seen: dict[tuple[str, str], Any] = {}
        for key, _ in node.value:
            if not isinstance(key, yaml.ScalarNode) or key.tag == "tag:yaml.org,2002:merge":
                continue  # `<<: *base` keys may repeat, and what they merge may be overridden
            first = seen.setdefault((key.tag, key.value), key)
            if first is not key:
                self.refuse("duplicate key", key.start_mark, key=key.value,
                            note=f" (first at line {first.start_mark.line + 1})")
        return node

    def get_single_node(self) -> Any:
        node = super().get_single_node()
        if node is not None:
            self._expanded(node, {}, set(), 1)
        return node

    def _expanded(self, node: Any, done: dict[int, tuple[int, int]], path: set[int],
                  depth: int) -> tuple[int, int]:
        """(nodes, height) of `node` with every alias expanded, refused past the bounds."""
        if id(node) in done:
            size, height = done[id(node)]
        elif id(node) in path:
            self.refuse("a recursive alias (a node that contains itself)", node.start_mark)
        elif isinstance(node, yaml.ScalarNode):
            size, height = 1 + len(node.value) // 64, 1
        else:
            path.add(id(node))
            children = [c for pair in node.value for c in pair] if isinstance(
                node, yaml.MappingNode) else node.value
            size, height = 1, 1
            for child in children:
                s, h = self._expanded(child, done, path, depth + 1)
                size, height = size + s, max(height, h + 1)
                if size > MAX_YAML_NODES:
                    break
            path.discard(id(node))
            done[id(node)] = size, height
        if size > MAX_YAML_NODES:
            self.refuse(f"expands to more than {MAX_YAML_NODES} nodes (aliases of aliases?)",
                        node.start_mark)
        if depth + height - 1 > MAX_YAML_DEPTH:
            self.refuse(f"nested deeper than {MAX_YAML_DEPTH} levels once aliases are expanded",
                        node.start_mark)
        return size, height


def load_experiment(src: str | Path | dict, *, file: str | None = None,
                    check_components: bool = True) -> ExperimentConfig:
    """Load and validate one experiment config.

    Args:
        src: a YAML file path or an already-parsed mapping.
        file: the file named in errors when `src` is a mapping (e.g. the sweep it came from).
        check_components: look component names up in their registries and let each component
            check its `params` (off only where no run will start, e.g. rendering a table).

    Returns:
        The frozen, fully-defaulted `ExperimentConfig`.

    Raises:
        UserError: naming file, dotted key, bad value and allowed values or type.
    """
    if not isinstance(src, dict):
        file = file or str(src)
        src = read_yaml(src)
    if not isinstance(src, dict):
        raise UserError("an experiment config must be a mapping", file=file, value=type(src).__name__)
    src = compose(src, file=file)
    imports = src.get("imports", [])
    if not isinstance(imports, list) or not all(isinstance(m, str) for m in imports):
        raise UserError("must be a list of module names", file=file, key="imports", value=imports)
    import_plugins(imports, file=file)
    try:
        cfg = ExperimentConfig.model_validate(merge_defaults(DEFAULTS, src))
    except ValidationError as exc:
        raise user_error_from(exc, ExperimentConfig, file=file) from None
    if check_components:
        check_registry_names(cfg, file=file)
    return cfg


def read_config(path: str | Path) -> dict:
    """One experiment config file with its `base:` files laid under it (`compose`), `base` removed."""
    return compose(read_yaml(path) or {}, file=str(path))


def merge_defaults(defaults: Any, given: Any) -> Any:
    """`given` laid over `defaults`, mapping by mapping, so a file states only its delta.

    A component block that names another component does not inherit the default's params
    (they belong to the default component).
    """
    if not (isinstance(defaults, dict) and isinstance(given, dict)):
        return given
    if {"name", "params"} <= defaults.keys() and given.get("name", defaults["name"]) != defaults["name"]:
        return given
    out = dict(defaults)
    for key, value in given.items():
        out[key] = merge_defaults(defaults[key], value) if key in defaults else value
    return out


# ---- composition: `base:` ---------------------------------------------------------------------

# Files one config may be composed of (its bases, theirs, ...), counted with repeats: far above any
# real layering, and a bound on diamond-shaped includes, which otherwise multiply (ten bases that
# each name the same ten bases read 10^depth files).
MAX_BASE_FILES = 64


def compose(src: dict, *, file: str | None) -> dict:
    """`src` laid over its `base:`: one config file or a list of them, later files winning, each
    path relative to `file` (the file `src` came from; else the working directory). A base may name
    its own bases. Layers merge mapping by mapping (`merge_defaults`); `imports` are joined, since a
    base's components need its plugins.

    Each file is validated alone (keys and types, no component checks) as it is read, so an error
    names the file that holds the bad key. A missing file, a base that is not a mapping, a cycle, or
    more than MAX_BASE_FILES files is a UserError naming the file whose `base:` is at fault.
    """
    return _compose(src, file, chain=(Path(file).resolve(),) if file else (), read=[0])


def _compose(src: dict, file: str | None, *, chain: tuple[Path, ...], read: list[int]) -> dict:
    """`src` over its bases; `chain` holds the files being composed (this one last), `read[0]`
    counts every base file read so far."""
    if "base" not in src:
        return src
    merged: dict = {}
    for entry in included_entries(src["base"], file, key="base", noun="config"):
        path = included_file(entry, file, chain, read, key="base", what="base config")
        raw = read_yaml(path) or {}
        if not isinstance(raw, dict):
            raise UserError("a base config must be a mapping", file=str(path), value=type(raw).__name__)
        layer = _compose(raw, str(path), chain=chain + (path.resolve(),), read=read)
        load_experiment(layer, file=str(path), check_components=False)  # its own bad keys name it
        merged = overlay(merged, layer)
    return overlay(merged, {k: v for k, v in src.items() if k != "base"})


def included_entries(value: Any, file: str | None, *, key: str, noun: str) -> list[str]:
    """The file names under `key` (`base`, a sweep's `extends`): one name or a non-empty list."""
    entries = [value] if isinstance(value, str) else value
    if not isinstance(entries, list) or not entries or not all(isinstance(e, str) and e for e in entries):
        raise UserError(f"must be a {noun} file or a non-empty list of {noun} files", file=file,
                        key=key, value=value)
    return entries


def included_file(entry: str, file: str | None, chain: tuple[Path, ...], read: list[int], *,
                  key: str, what: str) -> Path:
    """The file `entry` names under `key` (`base`, a sweep's `extends`), relative to `file`; refused
    when missing, when it closes a cycle of the files in `chain`, or past MAX_BASE_FILES files read
    (`read[0]` counts them)."""
    path = Path(entry)
    if not path.is_absolute() and file:
        path = Path(file).parent / path
    if not path.is_file():
        raise UserError(f"{what} file not found", file=file, key=key, value=entry)
    if path.resolve() in chain:
        loop = " -> ".join(str(p) for p in (*chain, path.resolve()))
        raise UserError(f"the {what} files form a cycle: {loop}", file=file, key=key, value=entry)
    read[0] += 1
    if read[0] > MAX_BASE_FILES:
        raise UserError(f"more than {MAX_BASE_FILES} {what} files in one composition (files naming files?)",
                        file=file, key=key, value=entry)
    return path


def overlay(below: dict, above: dict) -> dict:
    """`above` laid over `below` (later wins), with both layers' `imports` kept, in order. (Imports
    that are not lists of names are left to the validation to report.)"""
    out = merge_defaults(below, above)
    lists = [below.get("imports", []), above.get("imports", [])]
    if all(isinstance(x, list) and all(isinstance(m, str) for m in x) for x in lists) and any(lists):
        out["imports"] = list(dict.fromkeys(lists[0] + lists[1]))
    return out


def resolved_dict(cfg: ExperimentConfig) -> dict:
    """The canonical, fully-defaulted plain form of a config (what is hashed and written).

    An absent `planner` block (and `eval.closed_loop`, and an empty `data.navsim`) is left out, so
    configs without one hash as they did before it existed.
    """
    out = cfg.model_dump(mode="json")
    if out.get("planner") is None:
        out.pop("planner", None)
    if not out["data"].get("navsim"):
        out["data"].pop("navsim", None)
    from gfexp.eval.config import eval_dump

    out["eval"] = eval_dump(cfg.eval)
    return out


def dump_yaml(cfg: ExperimentConfig) -> str:
    return yaml.safe_dump(resolved_dict(cfg), sort_keys=False)


# ---- registry checks ---------------------------------------------------------------------------


def check_registry_names(cfg: ExperimentConfig, *, file: str | None = None) -> None:
    """Check every name against its registry and every component's params (`check_params`)."""
    job = JOB.get(cfg.job, key="job", file=file)
    check_planner_block(cfg, job, file=file)
    if not getattr(job, "uses_components", True):
        return  # a job that builds nothing from the config (a test job) needs no component
    from gfexp.data.sources.base import source_of

    source = source_of(cfg.data, file=file)
    source.check(cfg.data, file=file)  # its own keys (the world's, the sensors', scenario kinds), before any data
    if cfg.eval.postproc is not None:
        check_postproc(cfg.eval.postproc, key="eval.postproc", file=file)
    for i, name in enumerate(cfg.eval.metrics):
        METRIC.get(name, key=f"eval.metrics[{i}]", file=file)
    if not getattr(job, "uses_model", True):
        return  # a baseline job builds no model: its planner was checked above
    for key, registry in COMPONENT_KEYS.items():
        block: Component = _get_dotted(cfg, key)
        entry = registry.get(block.name, key=f"{key}.name", file=file)
        check_params(entry, block.params, key=f"{key}.params", file=file)
    check_model_params(cfg, file=file)
    check_anchors(cfg, source, file=file)


def check_model_params(cfg: ExperimentConfig, *, file: str | None) -> None:
    """`model.map_params` and `model.agent_params`: the map and agent heads' own Params models."""
    from gfexp.models.heads.agents import AgentHeadParams
    from gfexp.models.heads.bev_map import MapLossParams

    for key, model, params in (("model.map_params", MapLossParams, cfg.model.map_params),
                               ("model.agent_params", AgentHeadParams, cfg.model.agent_params)):
        parse_block(model, params, key=key, file=file)


def check_anchors(cfg: ExperimentConfig, source: Any, *, file: str | None) -> None:
    """A head's `num_anchors`, where the config sets it, cannot exceed the train split's samples
    (K-means needs one per anchor), where the data source can say how many there will be
    (`train_samples(data)`). A default left alone is not checked here: a sweep may list a variant
    that never trains at that scale (the trainer's `Head.anchor_count` still refuses it then)."""
    k = cfg.model.head.params.get("num_anchors")
    n = source.train_samples(cfg.data)
    if not isinstance(k, int) or n is None:
        return
    if k > n:
        raise UserError(f"more anchors than the train split's {n} samples ({cfg.data.train_scenes} scenes) "
                        "to cluster them from", file=file, key="model.head.params.num_anchors", value=k,
                        allowed=f"1..{n}")


def check_postproc(spec, *, key: str, file: str | None = None) -> None:
    """An `eval.postproc` value (a name or a {name, params} block): a registered name, valid params."""
    from gfexp.eval.config import postproc_spec

    name, params = postproc_spec(spec)
    entry = POSTPROC.get(name, key=key if isinstance(spec, str) else f"{key}.name", file=file)
    try:
        entry.from_config(params)  # a post-processor is cheap to build and checks its own params
    except UserError as exc:
        raise UserError(str(exc), file=file, details=exc.details) from None


def check_planner_block(cfg: ExperimentConfig, job: Any, *, file: str | None = None) -> None:
    """A job that evaluates a baseline (`fn.uses_planner = True`) needs a valid `planner:` block,
    and only such a job may have one (elsewhere it would be silently ignored)."""
    uses = getattr(job, "uses_planner", False)
    if cfg.planner is None:
        if uses:
            raise UserError(f"job '{cfg.job}' needs a `planner: {{name, params}}` block", file=file,
                            key="planner", allowed=PLANNER.names())
        return
    if not uses:
        jobs = [n for n in JOB.names() if getattr(JOB.get(n), "uses_planner", False)]
        raise UserError(f"a `planner:` block is used only by a baseline job, not by job '{cfg.job}'",
                        file=file, key="job", value=cfg.job, allowed=jobs)
    entry = PLANNER.get(cfg.planner.name, key="planner.name", file=file)
    check_params(entry, cfg.planner.params, key="planner.params", file=file)


def check_params(entry: Any, params: dict, *, key: str, file: str | None) -> None:
    """Let the component validate its own params, without building weights where it can.

    A component with a pydantic `Params` model (the convention of gfexp's backbones, backends and
    heads) is checked against it; otherwise its `from_config(params)` is called when it takes the
    params alone; otherwise only its name was checked.
    """
    params_model = getattr(entry, "Params", None)
    if isinstance(params_model, type) and issubclass(params_model, BaseModel):
        parse_block(params_model, params, key=key, file=file)
        return
    from_config = getattr(entry, "from_config", None)
    if from_config is None or not _takes_params_alone(from_config):
        return
    try:
        from_config(params)
    except UserError as exc:
        if exc.key is None or exc.file is None:
            raise UserError(str(exc), file=file, key=key if exc.key is None else f"{key}.{exc.key}",
                            details=exc.details) from exc
        raise
    except ValidationError as exc:
        raise user_error_from(exc, None, file=file, prefix=key.split(".")) from None


def _takes_params_alone(fn: Any) -> bool:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return False
    required = [p for p in sig.parameters.values() if p.default is p.empty
                and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    return len(required) == 1


def _get_dotted(obj: Any, key: str) -> Any:
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj
