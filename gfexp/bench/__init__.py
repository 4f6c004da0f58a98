"""`gfexp bench NAME`: measure one thing, print a table, or with `--json` one JSON object:

    {"bench": NAME, "machine": {...}, "figures": [{"name", "value", "unit", "paper"}, ...]}

Each benchmark is a module `gfexp.bench.<name>` exposing `add_arguments(parser)` and
`run(args) -> list[Figure]`; figure names are stable (`data/tiny/samples_per_s`, `params/flatten`).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
from dataclasses import asdict, dataclass

from gfexp.allocator import keep_freed_memory
from gfexp.errors import UserError

BENCHES = {
    "data": "gfexp.bench.data",
    "params": "gfexp.bench.params",
    "flops": "gfexp.bench.flops",
    "latency": "gfexp.bench.latency",
    "train": "gfexp.bench.train",
    "score": "gfexp.bench.score",
    "orchestration": "gfexp.bench.orchestration",
    "closed_loop": "gfexp.bench.closed_loop",
}


@dataclass
class Figure:
    name: str
    value: float
    unit: str
    paper: float | None = None
    note: str = ""


CPU_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8")  # what bf16 GEMMs need


def cpu_flags(path: str = "/proc/cpuinfo") -> dict[str, bool] | None:
    """The CPU_FLAGS the first core reports (Linux /proc/cpuinfo), None where it cannot be read."""
    try:
        with open(path) as f:
            line = next((ln for ln in f if ln.startswith("flags")), "")
    except OSError:
        return None
    present = set(line.partition(":")[2].split())
    return {flag: flag in present for flag in CPU_FLAGS} if present else None


def machine_info() -> dict:
    import torch

    info = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "cpu_flags": cpu_flags(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "load_avg_1m": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "allocator": keep_freed_memory(),  # applied at the CLI's start (gfexp/allocator.py)
    }
    return info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", help=f"one of: {', '.join(BENCHES)}")
    parser.add_argument("--json", action="store_true", help="print one JSON object (bench convention)")
    parser.add_argument("rest", nargs=argparse.REMAINDER, help="the benchmark's own options")


def render_table(name: str, figures: list[Figure]) -> str:
    rows = [("figure", "value", "unit", "paper", "note")]
    for f in figures:
        paper = "" if f.paper is None else f"{f.paper:g}"
        rows.append((f.name, f"{f.value:.4g}", f.unit, paper, f.note))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return f"bench {name}\n" + "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    if args.name not in BENCHES:
        raise UserError("unknown benchmark", key="bench", value=args.name, allowed=list(BENCHES))
    module = importlib.import_module(BENCHES[args.name])
    parser = argparse.ArgumentParser(prog=f"gfexp bench {args.name}")
    module.add_arguments(parser)
    rest = [a for a in args.rest if a != "--json"]  # `gfexp bench NAME --json` works too
    bench_args = parser.parse_args(rest)
    bench_args.json = args.json = args.json or len(rest) != len(args.rest)
    figures = module.run(bench_args)
    if args.json:
        out = {"bench": args.name, "machine": machine_info(), "figures": [asdict(f) for f in figures]}
        print(json.dumps(out, indent=2))
    else:
        print(render_table(args.name, figures))
    return 0
