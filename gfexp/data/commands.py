"""`gfexp data generate|show|anchors|demo|navsim`."""

from __future__ import annotations

import argparse
from pathlib import Path

from gfexp.errors import UserError

DEFAULT_ROOT = "results/data"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    gen = sub.add_parser("generate", help="write a content-addressed dataset (reused if it exists)")
    gen.add_argument("--preset", default="tiny", help="tiny | paper")
    gen.add_argument("--scenes", type=int, default=16, help="number of seeded episodes")
    gen.add_argument("--split", default="train", help="train | val | test")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--samples-per-scene", type=int, default=2)
    gen.add_argument("--mix", default="", help="scenario mix, e.g. merge=2,overtake=1 (default: all equally)")
    gen.add_argument("--out", default=DEFAULT_ROOT, help="root folder of datasets")
    gen.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    gen.add_argument("--filter", default="default",
                     help="scene filter: default (the preset's: none for tiny, navsim otherwise) | none | navsim")

    show = sub.add_parser("show", help="draw a sample: three cameras, LiDAR BEV, semantic BEV + trajectory")
    show.add_argument("token")
    show.add_argument("-o", "--output", default="sample.png")
    show.add_argument("--data", default=DEFAULT_ROOT, help="a dataset folder, or a root holding several")

    anc = sub.add_parser("anchors", help="K-means trajectory vocabulary of a train split")
    anc.add_argument("dataset", nargs="?", help="train dataset folder (default: generate --preset/--scenes)")
    anc.add_argument("-k", type=int, default=20)
    anc.add_argument("--preset", default="tiny")
    anc.add_argument("--scenes", type=int, default=16)
    anc.add_argument("--seed", type=int, default=0)
    anc.add_argument("--root", default=DEFAULT_ROOT, help="root folder of datasets, when generating one")
    anc.add_argument("--out", default=None, metavar="PATH",
                     help="anchors file to write, or a folder for PATH/anchors-k<K>.npy "
                          "(default: the dataset's anchors-k<K>.npy, the one training uses)")

    _navsim_arguments(sub)

    demo = sub.add_parser("demo", help="generate a tiny dataset, compute anchors, draw its first sample")
    demo.add_argument("--scenes", type=int, default=16)
    demo.add_argument("--out", default=DEFAULT_ROOT)
    demo.add_argument("-o", "--output", default="results/demo_sample.png")


NAVSIM_HELP = """\
Convert NAVSIM scenes (OpenScene logs, sensor blobs, nuPlan maps) into a gfexp dataset folder that
training, evaluation and the scorer read like a synthetic one (docs/navsim.md). Needs the navsim
extra: pip install 'gfexp[navsim]'. Nothing is downloaded here.

How to fetch: NAVSIM's own scripts in its repository's download/ folder (docs/install.md there):
  cd download && ./download_maps && ./download_test      # maps; navtest's logs and sensor blobs
  ./download_navtrain (or ./download_trainval), ./download_mini for the other splits
and move them into OPENSCENE_DATA_ROOT as that guide shows. gfexp downloads nothing.

Expected folders (OPENSCENE_DATA_ROOT = <dataset>, NUPLAN_MAPS_ROOT = <dataset>/maps):
  <logs>/<data_split>/<log>.pkl                         OpenScene log pickles   (navsim_logs/)
  <sensor_blobs>/<data_split>/<log>/CAM_L0|CAM_F0|CAM_R0/<token>.jpg             (sensor_blobs/)
  <sensor_blobs>/<data_split>/<log>/MergedPointCloud/<token>.pcd
  <maps>/nuplan-maps-v1.0.json                          nuPlan maps v1.0        (maps/)
  <maps>/<location>/<version>/map.gpkg
  <scene_filter>.yaml   navsim/planning/script/config/common/train_test_split/scene_filter/navtest.yaml ...
  [<trusted_cache>/<log>/<token>/transfuser_feature.gz, transfuser_target.gz]  NAVSIM's training cache

data_split is the folder name NAVSIM uses (test for navtest, trainval for navtrain, mini, ...).
In an experiment config the same is the data.navsim block (data.source: navsim)."""


def _navsim_arguments(sub) -> None:
    nav = sub.add_parser("navsim", help="convert NAVSIM scenes into a gfexp dataset (needs gfexp[navsim])",
                         description=NAVSIM_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    nsub = nav.add_subparsers(dest="navsim_action", required=True)
    conv = nsub.add_parser("convert", help="convert the scenes of a scene filter (reused if converted before)",
                           description=NAVSIM_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    conv.add_argument("--logs", required=True, help="navsim_logs folder (holds <data_split>/<log>.pkl)")
    conv.add_argument("--sensor-blobs", required=True, help="sensor_blobs folder (holds <data_split>/<log>/...)")
    conv.add_argument("--maps", required=True, help="nuPlan maps folder (holds nuplan-maps-v1.0.json)")
    conv.add_argument("--scene-filter", required=True, help="a NAVSIM SceneFilter YAML (navtest.yaml, ...)")
    conv.add_argument("--data-split", default="test", help="folder under logs/ and sensor_blobs/ (default test)")
    conv.add_argument("--split", default="test", help="gfexp split to write: train | val | test")
    conv.add_argument("--preset", default="paper", help="tiny | small | paper (default paper, NAVSIM's sizes)")
    conv.add_argument("--out", default=DEFAULT_ROOT, help="root folder of datasets")
    conv.add_argument("--trusted-cache", default=None,
                      help="NAVSIM TransFuser cache to take features from (torch pickles: only files you trust)")
    conv.add_argument("--max-missing-fraction", type=float, default=0.01)
    conv.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    fix = nsub.add_parser("fixture", help="write a few scenes of gfexp's world in NAVSIM's on-disk formats")
    fix.add_argument("out", help="folder to write navsim_logs/, sensor_blobs/, maps/, scene_filter/, cache/ into")
    fix.add_argument("--scenes", type=int, default=2, help="episodes (logs), two scenes each")
    fix.add_argument("--seed", type=int, default=0)
    fix.add_argument("--preset", default="tiny", help="render size of the world's cameras")


def _navsim(args) -> None:
    if args.navsim_action == "fixture":
        from gfexp.data.sources.navsim.source import require_extra

        require_extra()
        from gfexp.data.sources.navsim.fixtures import write_fixture

        fx = write_fixture(args.out, scenes=args.scenes, seed=args.seed, preset=args.preset)
        print(f"{fx.root}: {len(fx.records)} scenes; scene filter {fx.scene_filter}")
        return
    from gfexp.configbase import parse_block
    from gfexp.data.config import DataConfig
    from gfexp.data.sources.navsim.source import NavsimSource

    block = {"logs": args.logs, "sensor_blobs": args.sensor_blobs, "maps": args.maps,
             "splits": {args.split: {"data_split": args.data_split, "scene_filter": args.scene_filter}},
             "trusted_cache": args.trusted_cache, "max_missing_fraction": args.max_missing_fraction,
             "jobs": args.jobs}
    cfg = parse_block(DataConfig, dict(source="navsim", preset=args.preset, root=args.out, navsim=block))
    print(NavsimSource().ensure(cfg, args.split))


def parse_mix(text: str) -> dict[str, float]:
    mix = {}
    for item in filter(None, text.split(",")):
        name, _, weight = item.partition("=")
        try:
            mix[name.strip()] = float(weight) if weight else 1.0
        except ValueError:
            raise UserError("scenario weight must be a number", key=f"scenario_mix.{name}", value=weight) from None
    return mix


def _generate(args, *, root: str | None = None) -> Path:
    """The dataset `args` describe, generated under `root` (default `args.out`) unless cached."""
    from gfexp.configbase import parse_block
    from gfexp.data.sources.synthetic import GeneratorConfig, generate  # the world's generator, with its flags

    chosen = getattr(args, "filter", "default")
    flt = {} if chosen == "default" else {"filter": chosen}
    cfg = parse_block(GeneratorConfig, dict(preset=args.preset, split=args.split, scenes=args.scenes, seed=args.seed,
                                            samples_per_scene=args.samples_per_scene,
                                            scenario_mix=parse_mix(args.mix), **flt))
    return generate(cfg, root or args.out, jobs=args.jobs)


def find_token(token: str, data: str | Path):
    """The SampleDataset holding `token`: `data` is a dataset folder or a root of several."""
    from gfexp.data.dataset import MANIFEST, SampleDataset

    data = Path(data)
    folders = [data] if (data / MANIFEST).exists() else sorted(p.parent for p in data.glob(f"*/{MANIFEST}"))
    for folder in folders:
        if (folder / "samples" / f"{token}.npz").exists():
            return SampleDataset(folder)
    raise UserError(f"token not found in {len(folders)} dataset folder(s) under {data}", key="token", value=token)


def _show(token: str, data, output: str) -> None:
    from gfexp.viz.show import draw_sample

    ds = find_token(token, data)
    feats, targs = ds[ds.index_of(token)]
    Path(output).parent.mkdir(parents=True, exist_ok=True)
    draw_sample(feats, targs, output, record=ds.record(token))
    print(f"wrote {output}")


def main(args: argparse.Namespace) -> int:
    from gfexp.data.anchors import compute_anchors

    if args.action == "generate":
        print(_generate(args))
    elif args.action == "show":
        _show(args.token, args.data, args.output)
    elif args.action == "anchors":
        _anchors(args)
    elif args.action == "navsim":
        _navsim(args)
    elif args.action == "demo":
        args.preset, args.split, args.seed, args.samples_per_scene, args.mix, args.jobs = "tiny", "train", 0, 2, "", None
        folder = _generate(args)
        print(folder)
        from gfexp.data.dataset import SampleDataset

        dataset = SampleDataset(folder)
        # A demo of a few scenes has fewer futures than 20 to cluster: take as many anchors as it has.
        compute_anchors(folder, min(20, len(dataset)))
        _show(dataset.tokens[0], folder, args.output)
    return 0


def _anchors(args: argparse.Namespace) -> None:
    """`gfexp data anchors`: cluster a train split, writing to --out (else the dataset's cache)."""
    from gfexp.data.anchors import anchors_file, compute_anchors

    folder = args.dataset
    if folder is None:
        args.split, args.samples_per_scene, args.mix, args.jobs = "train", 2, "", None
        folder = _generate(args, root=args.root)
    out = Path(folder) / anchors_file(args.k) if args.out is None else Path(args.out)
    if out.is_dir():
        out = out / anchors_file(args.k)
    if not out.parent.is_dir():
        raise UserError("the folder to write the anchors into does not exist", key="--out",
                        value=str(out.parent))
    anchors = compute_anchors(folder, args.k, seed=args.seed, out=out)
    print(f"{out}: {anchors.shape[0]} anchors x {anchors.shape[1]} poses, "
          f"final x from {anchors[:, -1, 0].min():.1f} to {anchors[:, -1, 0].max():.1f} m")
