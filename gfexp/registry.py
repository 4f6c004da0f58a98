"""One registry per kind of swappable component, filled by decorator registration.

    from gfexp.registry import FUSION

    @FUSION.register("gaussian")
    class GaussianFusion(FusionBackend): ...

    FUSION.get("gaussian")  # -> the class; unknown names raise a UserError listing valid names

Built-in entries live in modules listed in `Registry.builtin_modules`, imported lazily on the first
lookup (so `import gfexp` stays cheap and registration never depends on who imported what first).
Plugins come from the entry-point group `gfexp.<kind>` and from an `imports:` list in a sweep YAML.
"""

from __future__ import annotations

import importlib
import traceback
from importlib.metadata import entry_points
from typing import Callable, Generic, Iterable, TypeVar

from gfexp.errors import UserError

T = TypeVar("T")


class Registry(Generic[T]):
    def __init__(self, kind: str, builtin_modules: Iterable[str] = ()):
        self.kind = kind
        self.builtin_modules = tuple(builtin_modules)
        self._entries: dict[str, T] = {}
        self._origins: dict[str, str] = {}
        self._failed: dict[str, str] = {}  # plugin name -> one-line import error
        self._loaded = False

    # ---- registration ------------------------------------------------------------------------

    def register(self, name: str) -> Callable[[T], T]:
        def deco(obj: T) -> T:
            if name in self._entries and self._entries[name] is not obj:
                # a plugin reusing a name (a built-in's, or another plugin's): bad input, exit 2
                raise UserError(f"{self.kind} '{name}' is registered twice, by {self._origins[name]} and "
                                f"by {getattr(obj, '__module__', '?')}; a plugin needs a name of its own",
                                key=self.kind, value=name)
            self._entries[name] = obj
            self._origins.setdefault(name, getattr(obj, "__module__", "?"))
            return obj

        return deco

    # ---- lookup ------------------------------------------------------------------------------

    def _load(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        for module in self.builtin_modules:
            try:
                importlib.import_module(module)
            except ModuleNotFoundError as exc:
                # A built-in family not written yet (or an optional extra missing) must not make
                # the whole kind unusable; it is listed with its error like a broken plugin.
                if exc.name is None or not module.startswith(exc.name):
                    raise
                self._failed[f"<builtin {module}>"] = f"{type(exc).__name__}: {exc}"
        for ep in entry_points(group=f"gfexp.{self.kind}"):
            try:
                obj = ep.load()
            except Exception as exc:  # a broken plugin must not hide the others
                self._failed[ep.name] = f"{ep.value}: {type(exc).__name__}: {exc}"
                continue
            if ep.name not in self._entries:
                self._entries[ep.name] = obj
                self._origins[ep.name] = f"entry point {ep.value} ({ep.dist.name if ep.dist else '?'})"

    def names(self) -> list[str]:
        self._load()
        return sorted(self._entries)

    def origins(self) -> dict[str, str]:
        self._load()
        return dict(sorted(self._origins.items()))

    def failed(self) -> dict[str, str]:
        self._load()
        return dict(self._failed)

    def get(self, name: str, *, key: str | None = None, file: str | None = None) -> T:
        self._load()
        if name not in self._entries:
            details = "".join(f"\n  plugin '{n}' failed to import: {e}" for n, e in self._failed.items())
            raise UserError(f"unknown {self.kind}", file=file, key=key or self.kind, value=name,
                            allowed=self.names(), details=details or None)
        return self._entries[name]

    def __contains__(self, name: str) -> bool:
        self._load()
        return name in self._entries


def import_plugins(modules: Iterable[str], *, file: str | None = None) -> None:
    """Import the modules named in a sweep's `imports:` list; errors name the module."""
    for i, module in enumerate(modules):
        try:
            importlib.import_module(module)
        except UserError as exc:  # it registered a name that is taken
            raise UserError(str(exc), file=file, key=f"imports[{i}]", value=module) from None
        except (Exception, SystemExit) as exc:  # SystemExit too: a plugin may not end the command
            raise UserError(f"cannot import plugin module: {type(exc).__name__}: {exc}", file=file,
                            key=f"imports[{i}]", value=module, details=_raised_at(exc, module)) from None


def _raised_at(exc: BaseException, module: str) -> str | None:
    """Where inside a plugin its import failed ('raised at FILE:LINE: code'), None when the module
    itself was not found; a line to act on, not a traceback through importlib."""
    if isinstance(exc, ModuleNotFoundError) and exc.name == module:
        return None
    frames = traceback.extract_tb(exc.__traceback__)
    frames = [f for f in frames if "importlib" not in f.filename and not f.filename.startswith("<frozen")]
    if not frames:
        return None
    last = frames[-1]
    return f"raised at {last.filename}:{last.lineno}: {(last.line or '').strip()}"


# The registries. Built-in module lists name where each kind's entries are defined.
FUSION: Registry = Registry("fusion", ["gfexp.models.fusion"])
HEAD: Registry = Registry("head", ["gfexp.models.heads"])
BACKBONE: Registry = Registry("backbone", ["gfexp.models.backbones"])
DATASET: Registry = Registry("dataset", ["gfexp.data.sources.synthetic", "gfexp.data.sources.navsim.source"])
POSTPROC: Registry = Registry("postproc", ["gfexp.postproc"])
METRIC: Registry = Registry("metric", ["gfexp.eval"])
ENGINE: Registry = Registry("engine", ["gfexp.engine"])
SCENARIO: Registry = Registry("scenario", ["gfexp.world.scenarios"])
# A run's work: `fn(cfg: ExperimentConfig, run_dir: Path) -> dict[str, float]` (see gfexp.runner).
JOB: Registry = Registry("job", ["gfexp.runner"])
# Rule-based and learned baseline planners (`gfexp.eval.planners.BasePlanner` subclasses), chosen by
# `gfexp eval --planner NAME` or a config's `planner:` block. No built-ins: the baselines ship in the
# `gfexp_baselines` package (baselines/), registered by entry point like any plugin.
PLANNER: Registry = Registry("planner")

REGISTRIES = {r.kind: r for r in (FUSION, HEAD, BACKBONE, DATASET, POSTPROC, METRIC, ENGINE, SCENARIO,
                                  JOB, PLANNER)}
