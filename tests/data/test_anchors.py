import numpy as np
import pytest

from gfexp.data.anchors import kmeans_anchors
from gfexp.errors import UserError


def test_kmeans_recovers_three_trajectory_clusters():
    t = np.arange(1, 9)[:, None] * 0.5
    straight = np.c_[5 * t, 0 * t]
    left = np.c_[4 * t, 0.4 * t**2]
    right = np.c_[4 * t, -0.4 * t**2]
    rng = np.random.default_rng(0)
    trajs = np.concatenate([c + rng.normal(scale=0.05, size=(30, 8, 2)) for c in (straight, left, right)])
    anchors = kmeans_anchors(trajs, 3, seed=0)
    assert anchors.shape == (3, 8, 2) and anchors.dtype == np.float32
    # sorted by final x then final y: left/right share final x = 16, straight ends at 20
    for got, want in zip(anchors, (right, left, straight)):
        np.testing.assert_allclose(got, want, atol=0.05)
    np.testing.assert_array_equal(anchors, kmeans_anchors(trajs, 3, seed=0))  # deterministic


def test_too_few_trajectories_names_the_key():
    with pytest.raises(UserError, match="anchors.k"):
        kmeans_anchors(np.zeros((5, 8, 2)), 20)


# ---- `gfexp data demo` and `gfexp data anchors` on a two-scene dataset ---------------------------


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """`gfexp data demo --scenes 2`: 4 samples, fewer than the 20 anchors a run clusters."""
    from gfexp.cli import main as cli

    root = tmp_path_factory.mktemp("demo")
    assert cli(["data", "demo", "--scenes", "2", "--out", str(root / "data"), "-o", str(root / "s.png")]) == 0
    (folder,) = (root / "data").iterdir()
    return root, folder


def test_the_demo_of_a_few_scenes_clusters_as_many_anchors_as_it_has_futures(demo):
    root, folder = demo
    assert (root / "s.png").stat().st_size > 1000
    assert np.load(folder / "anchors-k4.npy").shape == (4, 8, 2)


def test_two_vocabulary_sizes_on_one_dataset_keep_a_file_each(demo):
    """A cascade (k 20) and a scorer (k 64) trained on one dataset each read their own cache: a
    single file would be recomputed by every run that wants the other k."""
    from gfexp.data.anchors import anchors_file, load_anchors

    _, folder = demo
    two, three = load_anchors(folder, 2), load_anchors(folder, 3)
    assert two.shape == (2, 8, 2) and three.shape == (3, 8, 2)
    written = {k: (folder / anchors_file(k)).stat().st_mtime_ns for k in (2, 3)}
    assert np.array_equal(load_anchors(folder, 2), two) and np.array_equal(load_anchors(folder, 3), three)
    assert {k: (folder / anchors_file(k)).stat().st_mtime_ns for k in (2, 3)} == written  # read, not recomputed


def test_anchors_out_writes_there_and_leaves_the_datasets_cache_alone(demo, capsys):
    from gfexp.cli import main as cli

    root, folder = demo
    cache = (folder / "anchors-k4.npy").read_bytes()
    assert cli(["data", "anchors", str(folder), "-k", "3", "--out", str(root / "mine.npy")]) == 0
    assert np.load(root / "mine.npy").shape == (3, 8, 2)
    assert (folder / "anchors-k4.npy").read_bytes() == cache
    (root / "dir").mkdir()
    assert cli(["data", "anchors", str(folder), "-k", "2", "--out", str(root / "dir")]) == 0
    assert np.load(root / "dir" / "anchors-k2.npy").shape == (2, 8, 2)
    assert capsys.readouterr().out.splitlines()[-1].startswith(f"{root / 'dir' / 'anchors-k2.npy'}: 2 anchors")
    assert (folder / "anchors-k4.npy").read_bytes() == cache


def test_anchors_out_into_a_missing_folder_is_refused(demo, capsys):
    from gfexp.cli import main as cli

    root, folder = demo
    assert cli(["data", "anchors", str(folder), "--out", str(root / "nope" / "a.npy")]) == 2
    assert "key '--out': the folder to write the anchors into does not exist" in capsys.readouterr().err
