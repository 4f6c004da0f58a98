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
