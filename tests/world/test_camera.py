import numpy as np
import pytest

from gfexp.errors import UserError
from gfexp.world.camera import (
    AMBIENT, BOX_RGB, SKY_RGB, SUN_DIR, SURFACE_RGB, CameraRig, CameraView, lidar2img, project,
    render_cameras, rig_rays,
)
from gfexp.data.contract import Grid
from gfexp.data.raster import SURFACES
from gfexp.data.records import AgentType

HW = (96, 160)
RIG = CameraRig()
GRID = RIG.texture_grid(0.1)
L0, F0, R0 = 0, 1, 2


def _texture() -> np.ndarray:
    """Road for |y| < 2 m, walkway for 2 <= y < 6 m, off-road elsewhere; a marking at x in [8, 9)."""
    x, y = np.meshgrid(*GRID.centres(), indexing="ij")
    tex = np.zeros(GRID.shape, np.uint8)
    tex[np.abs(y) < 2] = SURFACES.index("road")
    tex[(y >= 2) & (y < 6)] = SURFACES.index("walkway")
    tex[(x >= 8) & (x < 9) & (np.abs(y) < 2)] = SURFACES.index("marking")
    return tex


def _render(boxes, types):
    return render_cameras(_texture(), GRID, np.asarray(boxes, float).reshape(-1, 6), np.asarray(types), RIG, HW)


def _pixel(view: int, point) -> tuple[int, int, float]:
    u, v, d = project(np.asarray([point], float), lidar2img(RIG, HW)[view])[0]
    assert 0 <= u < HW[1] and 0 <= v < HW[0] and d > 0, "the test point must be in view"
    return int(np.floor(v)), int(np.floor(u)), d


def _fogged(rgb, depth):
    fog = 1 - np.exp(-depth / RIG.fog_distance_m)
    return np.asarray(rgb) * (1 - fog) + SKY_RGB * fog


def test_box_face_points_land_on_pixels_drawn_with_that_face():
    box = [12.0, 0.0, 0.0, 4.0, 2.0, 1.6]  # rear face at x = 10, facing the front camera
    rgb, depth = _render([box], [AgentType.VEHICLE])
    shade = AMBIENT + (1 - AMBIENT) * max(-SUN_DIR[0], 0)  # face normal (-1, 0, 0)
    for y in (-0.8, 0.0, 0.7):
        for z in (0.2, 0.8, 1.5):
            r, c, d = _pixel(F0, [10.0, y, z])
            assert d == pytest.approx(8.5)  # camera at x = 1.5, looking along +x
            assert depth[F0, r, c] == pytest.approx(d, rel=1e-6)
            np.testing.assert_allclose(rgb[F0, :, r, c], _fogged(np.multiply(BOX_RGB[AgentType.VEHICLE], shade), d),
                                       atol=1e-5)


def test_ground_points_land_on_pixels_of_their_surface_class():
    rgb, depth = _render(np.zeros((0, 6)), [])
    cases = [(F0, [6.0, 0.0, 0.0], "road"), (F0, [8.5, -1.0, 0.0], "marking"), (F0, [10.0, 4.0, 0.0], "walkway"),
             (F0, [12.0, -6.0, 0.0], "offroad"), (L0, [3.5, 5.0, 0.0], "walkway"), (R0, [6.0, -3.0, 0.0], "offroad"), (F0, [20.0, 1.0, 0.0], "road")]
    for view, point, surface in cases:
        r, c, d = _pixel(view, point)
        assert depth[view, r, c] == pytest.approx(d, rel=0.05)  # pixel centre vs the point: < 1/2 px
        np.testing.assert_allclose(rgb[view, :, r, c], _fogged(SURFACE_RGB[SURFACES.index(surface)],
                                                               depth[view, r, c]), atol=1e-5)


def test_every_drawn_pixel_projects_back_onto_itself():
    boxes = [[12.0, 0.0, 0.0, 4.0, 2.0, 1.6], [5.0, 6.0, 0.7, 4.5, 1.9, 1.6], [4.0, -5.0, 0.0, 0.6, 0.6, 1.8]]
    _, depth = _render(boxes, [AgentType.VEHICLE, AgentType.VEHICLE, AgentType.PEDESTRIAN])
    rays = rig_rays(RIG, HW, GRID)
    l2i = lidar2img(RIG, HW)
    h, w = HW
    for view in range(3):
        d = depth[view].reshape(-1).astype(np.float64)
        ok = np.isfinite(d)
        pts = rays.origins[view] + d[ok, None] * rays.dirs[view * h * w: (view + 1) * h * w][ok]
        uvd = project(pts, l2i[view])
        rows, cols = np.divmod(np.nonzero(ok)[0], w)
        np.testing.assert_allclose(uvd[:, 0], cols + 0.5, atol=1e-3)
        np.testing.assert_allclose(uvd[:, 1], rows + 0.5, atol=1e-3)
        np.testing.assert_allclose(uvd[:, 2], d[ok], rtol=1e-5)


def test_nearest_box_wins_and_side_views_look_sideways():
    near, far = [10.0, 0.0, 0.0, 4.0, 2.0, 1.6], [20.0, 0.0, 0.0, 4.0, 2.0, 1.6]
    rgb, depth = _render([far, near], [AgentType.STATIC, AgentType.VEHICLE])
    r, c, d = _pixel(F0, [8.0, 0.0, 1.0])
    assert depth[F0, r, c] == pytest.approx(6.5)
    assert rgb[F0, 2, r, c] > rgb[F0, 0, r, c]  # blue vehicle, not the orange static box behind it
    side = [2.0, 10.0, 0.0, 4.0, 2.0, 1.6]
    _, depth = _render([side], [AgentType.VEHICLE])
    r, c, _ = _pixel(L0, [2.0, 9.0, 1.0])
    assert depth[L0, r, c] < 12 and np.isinf(depth[R0, :HW[0] // 2]).all()  # r0 above the horizon: sky


def test_lidar2img_maps_to_pixels_with_depth():
    l2i = lidar2img(RIG, HW)
    assert l2i.shape == (3, 4, 4)
    # A point on f0's optical axis lands at the image centre; one on l0's axis at its centre too.
    z = RIG.views[F0].z_m
    np.testing.assert_allclose(project(np.array([[11.5, 0.0, z]]), l2i[F0])[0], [80.0, 48.0, 10.0])
    ax = np.deg2rad(55.0)
    p = np.array([[1.5 + 10 * np.cos(ax), 10 * np.sin(ax), z]])
    np.testing.assert_allclose(project(p, l2i[L0])[0], [80.0, 48.0, 10.0], atol=1e-9)
    # Higher points are higher in the image (smaller v), left points more to the left (smaller u).
    up, left = project(np.array([[11.5, 0.0, z + 1], [11.5, 1.0, z]]), l2i[F0])
    assert up[1] < 48 and left[0] < 80


def test_impossible_rigs_name_the_key():
    views = CameraRig().views
    with pytest.raises(UserError) as err:
        CameraRig(views=views[::-1])
    assert err.value.key == "cameras.views"
    bad = (views[0], CameraView(name="f0", yaw_deg=0.0, hfov_deg=0.0), views[2])
    with pytest.raises(UserError) as err:
        CameraRig(views=bad)
    assert err.value.key == "cameras.views.1.hfov_deg"
    with pytest.raises(UserError) as err:
        CameraRig(fog_distance_m=0)
    assert err.value.key == "cameras.fog_distance_m"
    assert isinstance(RIG.texture_grid(0.5), Grid)
