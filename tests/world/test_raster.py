import numpy as np
import shapely

from gfexp.data.contract import Grid, Preset, bev_grid
from gfexp.data.records import AgentType
from gfexp.data.raster import (
    CLASS, EgoScene, expand_rects, polygon_edges, polyline_mask, segments,
    semantic_bev, winding_mask,
)
from gfexp.data.targets import BOX_CLASS

PAPER = Preset.get("paper")


def _scene(**kw) -> EgoScene:
    base = dict(drivable=[], walkways=[], crosswalks=[], centerlines=segments([]), boundaries=segments([]),
                boxes=np.zeros((0, 6)), box_types=np.zeros(0, np.int64))
    base.update(kw)
    return EgoScene(**base)


def _centres(grid: Grid):
    xs, ys = grid.centres()
    return np.meshgrid(xs, ys, indexing="ij")


def test_polygon_fill_matches_shapely_on_cell_centres_with_holes_and_overlaps():
    grid = Grid(0.0, -32.0, 0.25, (128, 256))
    ring = shapely.Point(10, 3).buffer(8).difference(shapely.Point(10, 3).buffer(3))
    geoms = [ring, shapely.box(0, 0, 5, 5), shapely.box(2, 2, 6, 6), shapely.box(20.1, -30.3, 25.7, 31)]
    got = winding_mask(grid, *polygon_edges(geoms))
    x, y = _centres(grid)
    want = shapely.contains_xy(shapely.union_all(geoms), x, y)
    assert got.sum() > 3000
    np.testing.assert_array_equal(got, want)  # overlapping boxes do not cancel, the hole stays empty


def test_polyline_mask_is_the_band_of_square_capped_segments():
    grid = Grid(0.0, -32.0, 0.25, (128, 256))
    lines = [np.array([[0.0, -10.0], [30.0, 20.0]]), np.array([[5.0, 5.0], [5.0, 25.0], [30.0, 25.0]])]
    got = polyline_mask(grid, segments(lines), half_width=0.3)
    x, y = _centres(grid)
    band = shapely.union_all([shapely.LineString(s).buffer(0.3, cap_style="square", join_style="mitre")
                              for s in segments(lines)])
    want = shapely.contains_xy(band, x, y)
    assert want.sum() > 300
    np.testing.assert_array_equal(got, want)
    # Within the straight parts this is the distance band: no cell nearer than 0.3 m is missed.
    dist = shapely.distance(shapely.MultiLineString(lines), shapely.points(x, y))
    assert got[dist <= 0.3].all()


def test_thin_lines_stay_connected_on_coarse_grids():
    grid = Grid(0.0, -32.0, 1.0, (32, 64))
    got = polyline_mask(grid, segments([np.array([[0.0, 0.3], [32.0, 0.3]])]), half_width=0.25)
    assert got[:, 32].all() and got.sum() == 32  # one cell per row, never a gap


def test_expand_rects_enumerates_every_cell_once():
    owner, r, c = expand_rects(np.array([0, 5, 2]), np.array([2, 5, 3]), np.array([1, 0, 4]), np.array([4, 9, 6]))
    assert list(zip(owner, r, c)) == [(0, 0, 1), (0, 0, 2), (0, 0, 3), (0, 1, 1), (0, 1, 2), (0, 1, 3),
                                      (2, 2, 4), (2, 2, 5)]


def test_semantic_bev_cell_mapping_and_column_direction():
    grid = bev_grid(PAPER)
    assert (grid.x0, grid.y0, grid.cell, grid.shape) == (0.0, -32.0, 0.25, (128, 256))
    # A walkway on the left (y in [4, 6]) lands in columns 144..151, a road ahead in rows 0..127.
    sem = semantic_bev(_scene(walkways=[shapely.box(0, 4, 32, 6)]), grid, BOX_CLASS)
    cols = np.nonzero(sem[10] == CLASS["walkway"])[0]
    assert (cols.min(), cols.max()) == (144, 151)
    # A 0.6 m box centred at x = 10, y = -5 (right of the ego) covers the centres of rows 39, 40
    # (x = 9.875, 10.125) and columns 107, 108 (y = -5.125, -4.875).
    box = np.array([[10.0, -5.0, 0.0, 0.6, 0.6, 1.0]])
    sem = semantic_bev(_scene(boxes=box, box_types=np.array([AgentType.STATIC])), grid, BOX_CLASS)
    assert np.argwhere(sem == CLASS["static_object"]).tolist() == [[39, 107], [39, 108], [40, 107], [40, 108]]
    # A box smaller than a cell still paints the cell holding its centre.
    tiny = Grid(0.0, -32.0, 1.0, (32, 64))
    ped = np.array([[12.3, 6.6, 0.0, 0.5, 0.5, 1.8]])
    sem = semantic_bev(_scene(boxes=ped, box_types=np.array([AgentType.PEDESTRIAN])), tiny, BOX_CLASS)
    assert np.argwhere(sem == CLASS["pedestrian"]).tolist() == [[12, 38]]


def test_painting_order_later_classes_over_earlier():
    grid = bev_grid(PAPER)
    road = shapely.box(0, -5, 32, 5)
    line = np.array([[0.0, 0.0], [32.0, 0.0]])
    boxes = np.array([[10.0, 0.0, 0.0, 4.5, 2.0, 1.6],   # vehicle on the road, over the centreline
                      [10.0, 0.5, 0.0, 0.6, 0.6, 1.8],   # pedestrian over that vehicle
                      [20.0, 0.0, 0.0, 1.0, 1.0, 1.0]])  # static object over the centreline
    types = np.array([AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.STATIC])
    sem = semantic_bev(_scene(drivable=[road], walkways=[shapely.box(0, 4, 32, 8)], centerlines=segments([line]),
                              boxes=boxes, box_types=types), grid, BOX_CLASS)
    i, j = int(10 / 0.25), int(32 / 0.25)  # the cell just left of the centreline at x = 10
    assert sem[i - 6, j] == CLASS["vehicle"]  # x = 8.5: vehicle over road and centreline
    assert sem[i, j + 2] == CLASS["pedestrian"]  # y = 0.6: pedestrian over the vehicle
    assert sem[80, j] == CLASS["static_object"]  # x = 20
    assert sem[100, j] == CLASS["centerline"] and sem[100, j - 1] == CLASS["centerline"]  # 2 px wide
    assert sem[100, j + 1] == CLASS["road"] and sem[100, j - 2] == CLASS["road"]
    assert sem[100, int(36 / 0.25) + 4] == CLASS["walkway"]  # y = 5: walkway over the road
    assert sem[100, int(45 / 0.25)] == CLASS["background"]
