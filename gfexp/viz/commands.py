"""`gfexp viz TOKEN -o sample.rrd`: a rerun recording of one sample (and, with --run, its plan)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("token")
    parser.add_argument("-o", "--output", default="sample.rrd")
    parser.add_argument("--data", default="results/data", help="a dataset folder, or a root holding several")


def main(args: argparse.Namespace) -> int:
    from gfexp.data.commands import find_token
    from gfexp.viz.rerun import log_sample, log_scene, open_recording

    ds = find_token(args.token, args.data)
    feats, targs = ds[ds.index_of(args.token)]
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    stream = open_recording(args.output, f"gfexp {args.token}")
    log_sample(stream, feats, targs)
    log_scene(stream, ds.record(args.token))
    stream.flush()
    print(f"wrote {args.output} (open with: rerun {args.output})")
    return 0
