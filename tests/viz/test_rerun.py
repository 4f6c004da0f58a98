import numpy as np
from rerun.chunk import RrdReader

from gfexp.data.contract import Preset, random_sample
from gfexp.viz.rerun import gaussian_outlines, log_gaussians, log_sample, log_scene, open_recording
from tests.world.test_records import _record


def test_gaussian_outline_is_the_rotated_one_sigma_ellipse():
    out = gaussian_outlines(np.array([[1.0, 2.0]]), np.array([[3.0, 1.0]]), np.array([[1.0, 0.0]]), n=4)
    # rotated by 90 degrees: the 3 m axis points along y
    np.testing.assert_allclose(out[0, 0], [1.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(out[0, 1], [0.0, 2.0], atol=1e-12)


def test_recording_holds_every_layer(tmp_path):
    path = tmp_path / "s.rrd"
    stream = open_recording(path)
    feats, targs = random_sample(Preset.get("tiny"))
    log_sample(stream, feats, targs)
    rec = _record()
    rec.agent_boxes[:, :, 3:] = np.abs(rec.agent_boxes[:, :, 3:]) + 0.5
    log_scene(stream, rec)
    blocks = [dict(means=np.zeros((5, 2)), scales=np.ones((5, 2)), rotations=np.tile([0.0, 1.0], (5, 1)))] * 2
    log_gaussians(stream, blocks)
    stream.flush()
    del stream
    paths = {chunk.entity_path for chunk in RrdReader(path).stream()}
    for want in ("/camera/f0", "/lidar_bev", "/semantic", "/bev/map/lanes", "/bev/agents",
                 "/bev/plans/expert", "/bev/gaussians"):
        assert want in paths, (want, sorted(paths))
