"""`gfexp viz RUN --scenes N`: the model's view of test scenes, read back with rerun's own reader.

The run is an untrained tiny Gaussian + cascade planner saved as a checkpoint (the weights do not
matter to what is logged, only that the file holds what the model computed): every number below
is recomputed independently (the model called directly, the sample and the rig read from the
dataset and the sensor config) and compared with what the .rrd holds.
"""

from collections import defaultdict

import numpy as np
import pytest
import torch
from rerun.chunk import RrdReader

from gfexp.cli import main as cli
from gfexp.config import ExperimentConfig, dump_yaml
from gfexp.configbase import Component
from gfexp.data.config import DataConfig
from gfexp.data.contract import VIEWS, Features, Preset, random_sample
from gfexp.data import open_split
from gfexp.eval.commands import load_planner
from gfexp.models.config import PlannerConfig
from gfexp.models.fusion import TINY_PARAMS
from gfexp.models.planner import build_planner
from gfexp.viz.model import model_view
from gfexp.viz.rerun import CLASS_COLORS
from gfexp.world.camera import CameraRig, cam_to_ego_rotation, intrinsics
from gfexp.world.lidar import lidar_histogram

SCENES = 3
CASCADE = {"dim": 32, "ffn_dim": 64, "num_heads": 4, "num_anchors": 4, "ego_layers": 1, "stages": 2}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("viz")
    cfg = ExperimentConfig(
        data=DataConfig(root=str(root / "data"), test_scenes=2),  # 2 episodes x 2 samples = 4 tokens
        model=PlannerConfig(fusion=Component(name="gaussian", params=dict(TINY_PARAMS["gaussian"])),
                            head=Component(name="cascade", params=CASCADE)),
    )
    run = root / "run"
    run.mkdir()
    (run / "config.yaml").write_text(dump_yaml(cfg))
    torch.manual_seed(0)
    torch.save({"model": build_planner(cfg.model, Preset.get("tiny")).state_dict()}, run / "checkpoint.pt")
    ds = open_split(cfg.data, "test")
    planner = load_planner(cfg.model, run / "checkpoint.pt", ds.preset, torch.device("cpu"))
    return run, ds, planner


@pytest.fixture(scope="module")
def recording(run, tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "out.rrd"
    assert cli(["viz", str(run[0]), "--scenes", str(SCENES), "-o", str(path), "--device", "cpu"]) == 0
    return read_rrd(path)


def read_rrd(path):
    """{entity path: {"archetypes": {name}, "steps": {scene step or None (static): {component: value}}}}."""
    out = defaultdict(lambda: {"archetypes": set(), "steps": defaultdict(dict)})
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        steps = batch.column("scene").to_pylist() if "scene" in batch.schema.names else [None] * batch.num_rows
        entity = out[chunk.entity_path]
        for field in batch.schema:
            if (field.metadata or {}).get(b"rerun:kind") != b"data":
                continue
            entity["archetypes"].add(field.metadata[b"rerun:archetype"].decode().rsplit(".", 1)[-1])
            for step, value in zip(steps, batch.column(field.name).to_pylist()):
                entity["steps"][step][field.name] = value
    return out


def _mat(flat):
    return np.asarray(flat).reshape(3, 3).T  # rerun stores 3x3 matrices column-major


def _rgba(packed):
    return [((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255, c & 255) for c in packed]


def _strips(rec, entity, step):
    return [np.asarray(s) for s in rec[entity]["steps"][step]["LineStrips2D:strips"]]


def _screen_to_ego(uv):
    return np.stack([-uv[:, 1], -uv[:, 0]], -1)  # inverse of bev_screen: (u, v) = (-y, -x)


EXPECTED = {
    "/info": {"TextDocument"},
    "/world": {"ViewCoordinates"},
    "/world/lidar": {"Points3D"},
    **{f"/world/cameras/{v}": {"Transform3D"} for v in VIEWS},
    **{f"/world/cameras/{v}/image": {"Pinhole", "Image"} for v in VIEWS},
    "/lidar_bev": {"Image"},
    "/bev_map": {"AnnotationContext"},
    "/bev_map/gt": {"SegmentationImage"},
    "/bev_map/pred": {"SegmentationImage"},
    "/bev/map/lanes": {"LineStrips2D"},
    "/bev/agents": {"LineStrips2D"},
    "/bev/plans/expert": {"LineStrips2D"},
    "/bev/plans/chosen": {"LineStrips2D"},
    "/bev/gaussians": {"AnnotationContext"},
    "/bev/gaussians/init": {"LineStrips2D"},
    "/bev/gaussians/block1": {"LineStrips2D"},
    "/bev/gaussians/block2": {"LineStrips2D"},
    "/bev/cascade/anchors": {"LineStrips2D"},
    "/bev/cascade/stage1": {"LineStrips2D"},
    "/bev/cascade/stage2": {"LineStrips2D"},
}
STATIC = {"/world", "/bev_map", "/bev/gaussians"}


def test_recording_has_every_entity_with_its_archetypes_one_step_per_scene(recording):
    for path, archetypes in EXPECTED.items():
        assert archetypes <= recording[path]["archetypes"], (path, recording[path]["archetypes"])
    # the tiny backend has 2 blocks: the initial Gaussians and one set per block, no more
    assert sorted(p for p in recording if p.startswith("/bev/gaussians/")) == [
        "/bev/gaussians/block1", "/bev/gaussians/block2", "/bev/gaussians/init"]
    for path in EXPECTED:
        want = {None} if path in STATIC else set(range(SCENES))
        assert set(recording[path]["steps"]) == want, path


def test_pinholes_are_the_rigs_intrinsics_and_mounts(recording):
    rig = CameraRig()
    for view in rig.views:
        pinhole = recording[f"/world/cameras/{view.name}/image"]["steps"][0]
        np.testing.assert_allclose(_mat(pinhole["Pinhole:image_from_camera"][0]), intrinsics(view, (64, 112)),
                                   atol=1e-3)  # lidar2img is float32 in the contract
        assert pinhole["Pinhole:resolution"] == [[112.0, 64.0]]
        pose = recording[f"/world/cameras/{view.name}"]["steps"][0]
        np.testing.assert_allclose(pose["Transform3D:translation"][0], [view.x_m, view.y_m, view.z_m], atol=1e-4)
        np.testing.assert_allclose(_mat(pose["Transform3D:mat3x3"][0]), cam_to_ego_rotation(view), atol=1e-5)


def test_lidar_points_are_the_ones_behind_each_samples_histogram(recording, run):
    _, ds, _ = run
    for step in range(SCENES):
        points = np.asarray(recording["/world/lidar"]["steps"][step]["Points3D:positions"])
        assert len(points) > 100
        np.testing.assert_array_equal(lidar_histogram(points, ds.preset.lidar_grid), ds[step][0].lidar_bev.numpy())


def test_maps_plans_and_cascade_are_what_the_model_computes(recording, run):
    _, ds, planner = run
    for step in range(SCENES):
        feats, targs = ds[step]
        with torch.no_grad():
            out = planner(Features.collate([feats]), build_map=True)
        hb, wb = ds.preset.bev_hw
        for path, want in (("/bev_map/gt", targs.bev_semantic.numpy()),
                           ("/bev_map/pred", out.bev_probs[0].argmax(0).numpy())):
            got = np.asarray(recording[path]["steps"][step]["SegmentationImage:buffer"][0]).reshape(hb, wb)
            np.testing.assert_array_equal(got, np.flip(want, (0, 1)))  # forward up, left on the left
        for name, traj in (("expert", targs.trajectory), ("chosen", out.trajectory[0])):
            (strip,) = _strips(recording, f"/bev/plans/{name}", step)
            np.testing.assert_allclose(_screen_to_ego(strip), np.vstack([[0, 0], traj[:, :2].numpy()]), atol=1e-5)
        anchors = _strips(recording, "/bev/cascade/anchors", step)
        np.testing.assert_allclose([_screen_to_ego(a)[1:] for a in anchors], planner.head.anchors.numpy(), atol=1e-5)
        for s, (tau, score) in enumerate(out.stages, start=1):
            strips = _strips(recording, f"/bev/cascade/stage{s}", step)
            np.testing.assert_allclose([_screen_to_ego(c)[1:] for c in strips], tau[0, :, :, :2].numpy(), atol=1e-5)
            alphas = [a for *_, a in _rgba(recording[f"/bev/cascade/stage{s}"]["steps"][step]["LineStrips2D:colors"])]
            assert int(np.argmax(alphas)) == int(score[0].argmax()) and max(alphas) == 255
        # the chosen plan is the last stage's best-scored candidate
        np.testing.assert_allclose(out.trajectory[0], tau[0, score[0].argmax()])


def test_last_blocks_gaussians_are_the_ones_the_head_reads(recording, run):
    """Block 2's outlines are centred on the means of the GaussianSet the backend hands the head,
    and coloured by its most likely class; the initial Gaussians are the same for every scene."""
    _, ds, planner = run
    for step in range(SCENES):
        feats = Features.collate([ds[step][0]])
        with torch.no_grad():
            g = planner.fusion(feats, planner.image_backbone, planner.lidar_backbone).gaussians
        outlines = _strips(recording, "/bev/gaussians/block2", step)
        assert len(outlines) == TINY_PARAMS["gaussian"]["num_gaussians"]
        centres = np.stack([_screen_to_ego(o[:-1]).mean(0) for o in outlines])  # closed: last point = first
        np.testing.assert_allclose(centres, g.means[0].numpy(), atol=1e-4)
        colors = _rgba(recording["/bev/gaussians/block2"]["steps"][step]["LineStrips2D:colors"])
        labels = g.logits[0].argmax(-1).numpy() + 1
        assert [c[:3] for c in colors] == [CLASS_COLORS[k] for k in labels]
        assert recording["/bev/gaussians/block2"]["steps"][step]["LineStrips2D:class_ids"] == labels.tolist()
    first, second = (_strips(recording, "/bev/gaussians/init", s) for s in (0, 1))
    np.testing.assert_array_equal(np.stack(first), np.stack(second))
    assert not np.allclose(np.stack(first), np.stack(_strips(recording, "/bev/gaussians/block2", 0)))


def test_a_token_alone_is_the_dataset_sample_and_with_run_adds_the_model(run, tmp_path):
    run_dir, ds, _ = run
    token = ds.tokens[1]
    alone, with_run = tmp_path / "alone.rrd", tmp_path / "with_run.rrd"
    assert cli(["viz", token, "--data", str(ds.path), "-o", str(alone)]) == 0
    assert cli(["viz", token, "--data", str(ds.path), "--run", str(run_dir), "-o", str(with_run),
                "--device", "cpu"]) == 0
    sample = read_rrd(alone)
    for path in ("/world/lidar", "/world/cameras/f0/image", "/bev_map/gt", "/bev/plans/expert", "/bev/agents"):
        assert set(sample[path]["steps"]) == {0}, path
    assert token in sample["/info"]["steps"][0]["TextDocument:text"][0]
    assert not any(p.startswith(("/bev/gaussians/", "/bev/cascade", "/bev_map/pred")) for p in sample)
    assert "/bev/plans/chosen" not in sample
    model = read_rrd(with_run)
    assert {"/bev/plans/chosen", "/bev_map/pred", "/bev/gaussians/block2", "/bev/cascade/stage2"} <= set(model)


def test_model_view_of_a_backend_without_gaussians_and_a_head_without_stages():
    cfg = PlannerConfig(fusion=Component(name="flatten", params=dict(TINY_PARAMS["flatten"])),
                        head=Component(name="mlp"))
    torch.manual_seed(0)
    planner = build_planner(cfg, Preset.get("tiny")).eval()
    feats, _ = random_sample(Preset.get("tiny"))
    view = model_view(planner, feats)
    assert view.gaussians == [] and view.anchors is None and view.stages == []
    with torch.no_grad():
        np.testing.assert_allclose(view.trajectory, planner(Features.collate([feats])).trajectory[0].numpy())
    assert view.bev_classes.shape == Preset.get("tiny").bev_hw


@pytest.mark.parametrize("argv, key, allowed", [
    (["--scenes", "0"], "--scenes", "allowed: 1 or more"),
    (["--scenes", "5"], "--scenes", "allowed: 1..4"),  # the test split holds 4 samples
    (["--split", "dev"], "--split", "allowed: train, val, test"),
    (["--run", "x"], "--run", None),
])
def test_bad_flags_with_a_run_exit_2_naming_the_flag(run, tmp_path, capsys, argv, key, allowed):
    out = tmp_path / "x.rrd"
    assert cli(["viz", str(run[0]), *argv, "-o", str(out), "--device", "cpu"]) == 2
    err = capsys.readouterr().err
    assert f"key '{key}'" in err and (allowed is None or allowed in err), err
    assert not out.exists()


def test_bad_targets_exit_2_naming_what_was_wrong(run, tmp_path, capsys):
    _, ds, _ = run
    out = tmp_path / "x.rrd"
    assert cli(["viz", str(tmp_path / "no_such_run"), "-o", str(out)]) == 2
    assert "key 'RUN_OR_TOKEN'" in capsys.readouterr().err
    assert cli(["viz", ds.tokens[0], "--data", str(ds.path), "--run", str(tmp_path / "nope"), "-o", str(out)]) == 2
    assert "key '--run'" in capsys.readouterr().err
    assert cli(["viz", ds.tokens[0], "--data", str(ds.path), "--scenes", "2", "-o", str(out)]) == 2
    assert "key '--scenes'" in capsys.readouterr().err
    assert cli(["viz", "free_driving-999999-0", "--data", str(ds.path), "-o", str(out)]) == 2
    assert "key 'token'" in capsys.readouterr().err
    assert not out.exists()
