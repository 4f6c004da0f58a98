"""Every data source honours the `DataSource` contract; the synthetic source's cache key covers its code.

A new built-in source adds a small config to CONFORMANCE (the test below fails until it does) and so
passes the same checks as the synthetic world: folders built once and reused, the contract's tensors,
scene records in token order, anchors, a stable id, repair of a damaged file.
"""

import json
import shutil

import numpy as np
import pytest

from gfexp.data import SPLITS, ensure_split, open_split, source_of
from gfexp.data.config import DataConfig
from gfexp.data.contract import NUM_FUTURE_POSES, Preset
from gfexp.data.dataset import SampleDataset, manifest_digest
from gfexp.data.records import SceneRecord
from gfexp.data.sources import synthetic
from gfexp.data.sources.base import DataSource
from gfexp.errors import UserError
from gfexp.registry import DATASET


def synthetic_config(root) -> DataConfig:
    return DataConfig(root=str(root), train_scenes=2, val_scenes=1, test_scenes=1, seed=5, filter="none")


def navsim_config(root) -> DataConfig:
    """One scene of the world (2 tokens) written in NAVSIM's formats, every split reading it."""
    pytest.importorskip("pyogrio")  # the navsim extra
    pytest.importorskip("pyproj")
    from gfexp.data.sources.navsim.fixtures import write_fixture

    fx = write_fixture(root / "navsim", scenes=1, seed=0)
    splits = {split: {"data_split": fx.split, "scene_filter": str(fx.scene_filter)} for split in SPLITS}
    return DataConfig(source="navsim", root=str(root / "data"), navsim={
        "logs": str(fx.logs), "sensor_blobs": str(fx.sensor_blobs), "maps": str(fx.maps), "splits": splits,
        "jobs": 1})


# source name -> a config of that source small enough for a test (root: a temporary folder)
CONFORMANCE = {"synthetic": synthetic_config, "navsim": navsim_config}


def test_every_builtin_source_has_a_conformance_config():
    builtin = {name for name, origin in DATASET.origins().items() if origin.startswith("gfexp.data.sources.")}
    assert "synthetic" in builtin
    assert builtin <= set(CONFORMANCE), f"add a config for {sorted(builtin - set(CONFORMANCE))}"


@pytest.fixture(scope="module", params=sorted(CONFORMANCE))
def built(request, tmp_path_factory):
    cfg = CONFORMANCE[request.param](tmp_path_factory.mktemp(request.param))
    return request.param, cfg, {split: ensure_split(cfg, split) for split in SPLITS}


def test_source_is_a_datasource_whose_check_accepts_its_config(built):
    name, cfg, _ = built
    source = source_of(cfg)
    assert isinstance(source, DataSource) and cfg.source == name
    source.check(cfg)


def test_splits_are_built_once_and_named_by_their_manifest(built):
    name, cfg, folders = built
    assert len(set(folders.values())) == len(SPLITS)  # no two splits share a folder
    for split, folder in folders.items():
        stamp = (folder / "manifest.json").stat().st_mtime_ns
        assert ensure_split(cfg, split) == folder
        assert (folder / "manifest.json").stat().st_mtime_ns == stamp  # reused, not rebuilt
        assert json.loads((folder / "manifest.json").read_text())["source"] == name


def test_open_gives_the_contract_and_records_in_token_order(built):
    _, cfg, folders = built
    preset = Preset.get(cfg.preset)
    for split in SPLITS:
        ds = open_split(cfg, split)
        assert isinstance(ds, SampleDataset) and ds.path == folders[split] and len(ds) >= 1
        feats, targs = ds[0]
        feats.validate(preset)
        targs.validate(preset)
        assert feats.token == targs.token == ds.tokens[0]
        records = source_of(cfg).records(cfg, split)
        assert all(isinstance(r, SceneRecord) for r in records)
        assert [r.token for r in records] == ds.tokens


def test_train_samples_when_known_is_the_train_split_size(built):
    _, cfg, _ = built
    known = source_of(cfg).train_samples(cfg)
    assert known is None or known == len(open_split(cfg, "train"))


def test_anchors_cluster_the_train_trajectories(built):
    _, cfg, _ = built
    train = open_split(cfg, "train")
    anchors = source_of(cfg).anchors(cfg, 2)
    assert anchors.shape == (2, NUM_FUTURE_POSES, 2) and np.isfinite(anchors).all()
    trajs = np.stack([train[i][1].trajectory[:, :2].numpy() for i in range(len(train))])
    # cluster centres are means of trajectories: inside their per-pose bounding box
    assert (anchors >= trajs.min(axis=0) - 1e-4).all() and (anchors <= trajs.max(axis=0) + 1e-4).all()
    assert np.array_equal(anchors, source_of(cfg).anchors(cfg, 2))  # stored with the split, read back


def test_dataset_id_is_stable_and_differs_between_splits(built):
    _, cfg, _ = built
    source = source_of(cfg)
    ids = [source.dataset_id(cfg, split) for split in SPLITS]
    assert ids == [source.dataset_id(cfg.model_copy(), split) for split in SPLITS]
    assert len(set(ids)) == len(SPLITS) and all(isinstance(i, str) and i for i in ids)


def test_a_damaged_file_is_written_again_by_its_source(built, tmp_path):
    _, cfg, folders = built
    folder = shutil.copytree(folders["test"], tmp_path / folders["test"].name)
    ds = SampleDataset(folder)
    path = folder / "samples" / f"{ds.tokens[0]}.npz"
    good = path.read_bytes()
    path.write_bytes(good[:-7] + b"garbage")  # same size: only the sha256 tells
    feats, _ = SampleDataset(folder)[0]
    assert path.read_bytes() == good and feats.token == ds.tokens[0]


def test_a_manifest_naming_an_unknown_source_cannot_be_repaired(built, tmp_path):
    _, _, folders = built
    folder = shutil.copytree(folders["test"], tmp_path / "other")
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest = {**manifest, "source": "nowhere"}
    (folder / "manifest.json").write_text(json.dumps({**manifest, "digest": manifest_digest(manifest)}))
    ds = SampleDataset(folder)
    path = folder / "samples" / f"{ds.tokens[0]}.npz"
    path.write_bytes(path.read_bytes()[:-7] + b"garbage")
    with pytest.raises(UserError) as err:
        ds[0]
    assert err.value.key == "source" and err.value.value == "nowhere" and "synthetic" in err.value.allowed


def test_a_source_without_repair_says_to_rebuild(tmp_path):
    class Folders(DataSource):  # a source that only points at folders it cannot rewrite
        def ensure(self, cfg, split):
            return tmp_path

    with pytest.raises(UserError, match="cannot write it again") as err:
        Folders().repair(tmp_path, {"source": "folders"}, 3)
    assert err.value.file == str(tmp_path / "manifest.json") and "scene 3" in str(err.value)


# ---- synthetic specifics -------------------------------------------------------------------------


def test_synthetic_lidar_points_are_the_points_behind_the_histogram(built):
    name, cfg, _ = built
    if name != "synthetic":
        pytest.skip("synthetic source only")
    ds = open_split(cfg, "test")
    points = source_of(cfg).lidar_points(ds, ds.tokens[0])
    assert points.ndim == 2 and points.shape[1] >= 3 and len(points) > 100
    assert np.allclose(points, source_of(cfg).lidar_points(ds, ds.tokens[0]))  # seeded: the same rays


def test_synthetic_check_refuses_a_navsim_block(tmp_path):
    cfg = synthetic_config(tmp_path).model_copy(update={"navsim": {"root": "/data/navsim"}})
    with pytest.raises(UserError) as err:
        source_of(cfg).check(cfg, file="exp.yaml")
    assert err.value.key == "data.navsim" and err.value.file == "exp.yaml"


def test_synthetic_cache_key_covers_the_code_that_decides_the_bytes():
    files = synthetic.fingerprinted_files()
    for pattern in synthetic._CODE_GLOBS:  # a pattern that matches nothing would hash nothing
        assert synthetic.fingerprinted_files((pattern,)), pattern
    rel = {f.relative_to(synthetic.PACKAGE).as_posix() for f in files}
    assert "data/sources/synthetic.py" in rel and "data/contract.py" in rel and "data/records.py" in rel
    world = {f"world/{p.name}" for p in (synthetic.PACKAGE / "world").glob("*.py")}
    assert world and world <= rel
    assert "viz/show.py" not in rel  # drawing decides no dataset byte


def test_an_edit_of_the_source_module_changes_the_cache_key(tmp_path):
    for file in synthetic.fingerprinted_files():
        dest = tmp_path / file.relative_to(synthetic.PACKAGE)
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes(file.read_bytes())
    before = synthetic.code_fingerprint(package=tmp_path)
    assert before == synthetic.code_fingerprint()  # the copy hashes as the package
    moved = tmp_path / "data" / "sources" / "synthetic.py"
    moved.write_text(moved.read_text() + "\n# a change\n")
    assert synthetic.code_fingerprint(package=tmp_path) != before


# ---- the data block's source switch --------------------------------------------------------------


def test_an_empty_navsim_block_leaves_run_ids_as_they_were():
    from gfexp.config import load_experiment, resolved_dict
    from gfexp.sweep import run_id

    plain = resolved_dict(load_experiment({}, check_components=False))
    assert "navsim" not in plain["data"]
    given = load_experiment({"data": {"source": "navsim", "navsim": {"root": "/data/openscene"}}},
                            check_components=False)
    tree = resolved_dict(given)
    assert tree["data"]["source"] == "navsim" and tree["data"]["navsim"] == {"root": "/data/openscene"}
    assert run_id(tree) != run_id(plain)
    # the same block spelled out empty is the plain config, id and all
    assert run_id(resolved_dict(load_experiment({"data": {"navsim": {}}}, check_components=False))) == run_id(plain)


def test_a_navsim_block_under_the_synthetic_source_is_refused_before_launch(tmp_path):
    from gfexp.config import load_experiment

    with pytest.raises(UserError) as err:
        load_experiment({"data": {"navsim": {"root": str(tmp_path)}}}, file="exp.yaml")
    assert err.value.key == "data.navsim" and err.value.file == "exp.yaml"
