"""Regenerate every figure committed under results/ from the code at HEAD.

    python results/collect.py            # all benches + the smoke sweep's table
    python results/collect.py --only score,params

Each bench's JSON goes to results/bench/<name>.json; results/README.md lists every figure with the
command that produced it, the machine, the wall time and the commit, and keeps the "Agreement with
the paper" section that results/collect_tables.py writes there. The tree must be clean (no
uncommitted change to tracked files), so the commit named is the code that ran.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results"
BENCHES = {
    "data": ["data"],
    "params": ["params", "--preset", "paper"],
    "flops": ["flops", "--preset", "paper"],
    "latency": ["latency", "--preset", "tiny"],
    "latency_paper": ["latency", "--preset", "paper"],  # issue 8's aims: vs_floor, vs_flatten
    "train_tiny": ["train", "--preset", "tiny"],  # issue 8's aim: vs_flatten <= 2.5 at every preset
    "train_small": ["train", "--preset", "small"],
    "score": ["score"],
    "orchestration": ["orchestration"],
}


def sh(*cmd: str) -> str:
    return subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()


def timed(cmd: list[str]) -> tuple[str, float]:
    start = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True).stdout
    return out, time.perf_counter() - start


def machine() -> str:
    load = Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() else ["?"]
    cpu = platform.processor() or platform.machine()
    return f"{platform.system()} {cpu}, {os.cpu_count()} cores, load {' '.join(load)} at start"


def kept_agreement(readme: Path) -> str:
    """The "Agreement with the paper" section results/collect_tables.py wrote (from the run store,
    which this script does not read), so that rewriting the figures keeps it."""
    from collect_tables import AGREEMENT_BEGIN, AGREEMENT_END

    text = readme.read_text() if readme.is_file() else ""
    if AGREEMENT_BEGIN not in text or AGREEMENT_END not in text:
        return ""
    return "\n" + AGREEMENT_BEGIN + text.split(AGREEMENT_BEGIN, 1)[1].split(AGREEMENT_END, 1)[0] + AGREEMENT_END + "\n"


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--only", default=",".join([*BENCHES, "smoke"]))
    args = parser.parse_args()
    if sh("git", "status", "--porcelain", "--untracked-files=no"):
        print("commit first: results must come from committed code", file=sys.stderr)
        return 2
    commit = sh("git", "rev-parse", "--short", "HEAD")
    (OUT / "bench").mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.only.split(","):
        if name == "smoke":
            continue
        cmd = ["gfexp", "bench", *BENCHES[name], "--json"]
        out, wall = timed(cmd)
        (OUT / "bench" / f"{name}.json").write_text(out)
        for fig in json.loads(out)["figures"]:
            rows.append((" ".join(cmd), fig, wall))
    lines = [f"| `{cmd}` | {f['name']} | {f['value']:.4g} {f['unit']} | "
             f"{'' if f['paper'] is None else f['paper']} | {f['note']} | {wall:.0f} s |" for cmd, f, wall in rows]
    smoke = ""
    if "smoke" in args.only.split(","):
        store = tempfile.mkdtemp(prefix="gfexp-smoke-")  # a fresh store: every run really trains
        _, wall = timed(["gfexp", "run", "sweeps/smoke.yaml", "--no-table", "--store", store])
        table, _ = timed(["gfexp", "table", "sweeps/smoke.yaml", "--format", "md", "--store", store])
        (OUT / "smoke.md").write_text(table)
        smoke = (f"\n## The smoke sweep\n\n`gfexp run sweeps/smoke.yaml` on a fresh store (wall {wall:.0f} s, "
                 f"commit {commit}, dataset generation included unless cached), then `gfexp table sweeps/smoke.yaml`:"
                 f"\n\n{table}\n")
    text = (f"# Measured figures\n\nCommit {commit}; machine: {machine()}; written by `python results/collect.py`."
            f"\n\n| command | figure | value | paper | note | wall |\n| --- | --- | --- | --- | --- | --- |\n"
            + "\n".join(lines) + "\n" + smoke)
    (OUT / "README.md").write_text(text + kept_agreement(OUT / "README.md"))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
