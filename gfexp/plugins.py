"""`gfexp plugins`: every registered component, per kind, with where it came from.

    gfexp plugins                      # all kinds
    gfexp plugins --kind fusion        # one kind
    gfexp plugins --imports my_mod     # as a sweep with `imports: [my_mod]` would see them

Plugins that failed to import are listed with their error, so a missing name is explained.
"""

from __future__ import annotations

import argparse

from gfexp.registry import REGISTRIES, import_plugins


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--kind", choices=sorted(REGISTRIES), help="list only this kind")
    parser.add_argument("--imports", nargs="*", default=[], metavar="MODULE",
                        help="plugin modules to import first (as a sweep's `imports:` list)")


def listing(kinds: list[str]) -> str:
    """One block per kind: `name  origin` lines, then `! name  error` for failed plugins."""
    lines = []
    for kind in kinds:
        registry = REGISTRIES[kind]
        origins, failed = registry.origins(), registry.failed()
        lines.append(f"{kind} ({len(origins)})")
        width = max([len(n) for n in list(origins) + list(failed)] or [0])
        lines += [f"  {name:<{width}}  {_where(registry, o)}" for name, o in origins.items()]
        lines += [f"! {name:<{width}}  failed to import: {err}" for name, err in failed.items()]
    return "\n".join(lines) + "\n"


def _where(registry, origin: str) -> str:
    if origin.startswith("entry point"):
        return origin
    if any(origin == m or origin.startswith(m + ".") for m in registry.builtin_modules):
        return f"built-in ({origin})"
    return f"imported module {origin}"


def main(args: argparse.Namespace) -> int:
    import_plugins(args.imports, file="--imports")
    print(listing([args.kind] if args.kind else sorted(REGISTRIES)), end="")
    return 0
