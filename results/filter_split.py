"""What the scene filter does to a split: scenes tried / dropped, and the trivial planners' scores.

    python results/filter_split.py                       # tiny test split, seed 0, 50 scenes
    python results/filter_split.py --scenes 50 --json    # one JSON object instead of the table

Generates (or reuses) the split with and without each filter variant under --root, then scores
standstill and constant velocity (the data layer's own pure planners, velocity from the status
feature) with `gfexp.eval.pdm.score_split` / `aggregate`. Prints a markdown table (docs/data.md).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from gfexp.data.dataset import SampleDataset
from gfexp.data.filter import SceneFilter, constant_velocity_plan, standstill_plan
from gfexp.data.sources.synthetic import GeneratorConfig, generate
from gfexp.eval.metrics import per_scenario
from gfexp.eval.pdm import aggregate, score_split

VARIANTS = {
    "unfiltered": None,
    "`navsim` (CV, PDMS > 0.8)": SceneFilter(),
    "`metric: epdms`": SceneFilter(metric="epdms"),
    "`planner: [constant_velocity, standstill], metric: epdms`":
        SceneFilter(metric="epdms", planner=["constant_velocity", "standstill"]),
}


def measure(flt: SceneFilter | None, args) -> dict:
    cfg = GeneratorConfig(preset=args.preset, split=args.split, scenes=args.scenes, seed=args.seed, filter=flt)
    ds = SampleDataset(generate(cfg, args.root, jobs=args.jobs, quiet=True))
    records = [ds.record(t) for t in ds.tokens]
    plans = {"standstill": np.stack([standstill_plan() for _ in records]),
             "constant_velocity": np.stack([constant_velocity_plan(ds[i][0].status[4:6].numpy())
                                            for i in range(len(ds))])}
    info = ds.manifest["filter"] or {"scenes_tried": args.scenes, "scenes_dropped": 0}
    out = {"folder": ds.path.name, "scenes_tried": info["scenes_tried"], "scenes_dropped": info["scenes_dropped"],
           "scenario_counts": ds.manifest["scenario_counts"]}
    for name, p in plans.items():
        rows = score_split(records, p)
        agg = aggregate(rows)
        out[name] = {"epdms": 100 * agg["epdms"], "pdms": 100 * agg["pdms"],
                     "epdms_by_kind": {k.split("/", 1)[1]: 100 * v for k, v in per_scenario(rows).items()
                                       if k.startswith("epdms/")}}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--split", default="test")
    parser.add_argument("--scenes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--root", default="results/data")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    results = {label: measure(flt, args) for label, flt in VARIANTS.items()}
    if args.json:
        print(json.dumps(results, indent=1))
        return
    print("| split | scenes tried | dropped | standstill EPDMS / PDMS | constant velocity EPDMS / PDMS |")
    print("| --- | --- | --- | --- | --- |")
    for label, r in results.items():
        s, c = r["standstill"], r["constant_velocity"]
        print(f"| {label} | {r['scenes_tried']} | {r['scenes_dropped']} | {s['epdms']:.1f} / {s['pdms']:.1f} "
              f"| {c['epdms']:.1f} / {c['pdms']:.1f} |")


if __name__ == "__main__":
    main()
