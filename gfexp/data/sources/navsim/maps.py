"""nuPlan GeoPackage maps into gfexp's `MapRecord` (and, for the fixtures, gfexp maps into
nuPlan's layout). Needs the `navsim` extra (pyogrio, pyproj); no nuplan import.

Layout (nuplan-devkit `database/maps_db/gpkg_mapsdb.py`): `<maps>/nuplan-maps-v1.0.json` maps a
location to its `version`; the map is `<maps>/<location>/<version>/map.gpkg`. Every layer is read
with its fids (`fid_as_index=True`) and reprojected `to_crs` the projected (UTM) system that the
`meta` layer's row `key == "projectedCoordSystem"` names in `value`.

Layers and columns used (nuplan-devkit `common/maps/nuplan_map/{nuplan_map,lane,lane_connector}.py`):

| layer | columns | gfexp |
| --- | --- | --- |
| lanes_polygons | fid, lane_group_fid, lane_index, speed_limit_mps | Lane (polygon -> width) |
| baseline_paths | lane_fid or lane_connector_fid | the lane's / connector's centreline |
| lane_connectors | fid, exit_lane_fid (incoming lane), entry_lane_fid (outgoing lane), speed_limit_mps, lane_group_connector_fid, traffic_light_stop_line_fids ("a,b") | Lane(in_intersection=True) |
| gen_lane_connectors_scaled_width_polygons | lane_connector_fid | the connector's area (-> width) |
| lane_groups_polygons, lane_group_connectors | fid | roadblocks: drivable area |
| intersections, crosswalks, walkways, carpark_areas | fid | polygons (carparks drivable) |
| stop_polygons | fid, stop_polygon_type_fid (2 = TRAFFIC_LIGHT) | traffic-light stop lines |

Conventions pinned there: a lane's incoming connectors are those whose `entry_lane_fid` is the lane,
its outgoing ones those whose `exit_lane_fid` is; left / right neighbours are the lanes of the same
lane group with `lane_index` - 1 / + 1 (`NuPlanLane.adjacent_edges`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import shapely

from gfexp.data.records import Lane, MapRecord
from gfexp.errors import UserError

MAPS_VERSION = "nuplan-maps-v1.0"
TRAFFIC_LIGHT_STOP = 2  # nuplan maps_datatypes.StopLineType.TRAFFIC_LIGHT
LAYERS = ("lanes_polygons", "baseline_paths", "lane_connectors", "gen_lane_connectors_scaled_width_polygons",
          "lane_groups_polygons", "lane_group_connectors", "intersections", "crosswalks", "walkways",
          "carpark_areas", "stop_polygons")
REQUIRED_LAYERS = ("lanes_polygons", "baseline_paths", "lane_connectors", "meta")


def require_extra():
    """(pyogrio, pyproj), or a UserError with the pip command."""
    try:
        import pyogrio
        import pyproj
    except ImportError as exc:
        raise UserError(f"reading nuPlan maps needs the navsim extra ({exc.name} is missing): "
                        "pip install 'gfexp[navsim]'") from None
    return pyogrio, pyproj


def map_file(maps_root: str | Path, location: str) -> Path:
    root = Path(maps_root)
    version_file = root / f"{MAPS_VERSION}.json"
    try:
        meta = json.loads(version_file.read_text())
        version = meta[location]["version"]
    except FileNotFoundError:
        raise UserError("no nuPlan maps version file", file=str(version_file),
                        key="data.navsim.maps") from None
    except (KeyError, TypeError, ValueError):
        raise UserError("the maps version file has no version for this location", file=str(version_file),
                        key=location) from None
    return root / location / str(version) / "map.gpkg"


@dataclass
class Layer:
    fids: np.ndarray  # int64
    geoms: list  # shapely geometries in the projected frame
    columns: dict[str, np.ndarray] = field(default_factory=dict)

    def col(self, name: str) -> np.ndarray:
        return self.columns.get(name, np.full(len(self.fids), None, dtype=object))


def _id(value) -> int | None:
    """A fid stored as int, float or string; None for null / NaN / ''."""
    if value is None:
        return None
    if isinstance(value, (float, np.floating)):
        return None if np.isnan(value) else int(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    text = str(value).strip()
    return int(float(text)) if text else None


def _ids(value) -> list[int]:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return []
    return [int(float(v)) for v in str(value).replace(" ", "").split(",") if v]


def read_layers(path: str | Path, origin=(0.0, 0.0)) -> dict[str, Layer]:
    """Every layer of `LAYERS` present in the gpkg, reprojected to its projectedCoordSystem, then
    shifted by -origin (metres), so coordinates stay small."""
    pyogrio, pyproj = require_extra()
    from pyogrio.raw import read

    path = Path(path)
    if not path.is_file():
        raise UserError("nuPlan map file missing", file=str(path), key="data.navsim.maps")
    present = {str(name) for name, _ in pyogrio.list_layers(path)}
    lacking = [name for name in REQUIRED_LAYERS if name not in present]
    if lacking:
        raise UserError("the map lacks a layer gfexp needs", file=str(path), key=lacking[0], allowed=LAYERS)
    meta = read(path, layer="meta")
    keys, values = (list(a) for a in meta[3][:2])
    if "projectedCoordSystem" not in keys:
        raise UserError("the meta layer has no projectedCoordSystem row", file=str(path), key="meta")
    target = values[keys.index("projectedCoordSystem")]
    out = {}
    for name in LAYERS:
        if name not in present:
            continue
        info, fids, wkb, data = read(path, layer=name, return_fids=True)
        geoms = list(shapely.from_wkb(wkb)) if wkb is not None else []
        if info["crs"] and geoms:
            tf = pyproj.Transformer.from_crs(info["crs"], target, always_xy=True)
            geoms = list(shapely.transform(np.asarray(geoms, dtype=object),
                                           lambda xy: np.stack(tf.transform(xy[:, 0], xy[:, 1]), -1)
                                           - np.asarray(origin)))
        elif geoms:
            geoms = list(shapely.transform(np.asarray(geoms, dtype=object), lambda xy: xy - np.asarray(origin)))
        out[name] = Layer(np.asarray(fids, dtype=np.int64), geoms,
                          {str(f): np.asarray(v, dtype=object) for f, v in zip(info["fields"], data)})
    return out


@dataclass
class NuplanMap:
    """A nuPlan map as gfexp's MapRecord plus what scene building needs: the roadblock of every
    lane (lane group or lane group connector fid) and the stop-line groups of lights."""

    record: MapRecord
    roadblock: dict[int, int]  # lane / connector id -> lane_group_fid / lane_group_connector_fid
    light_connectors: dict[int, tuple[int, ...]]  # stop polygon fid -> connectors it governs
    origin: tuple[float, float]


def _width(poly, line) -> float:
    length = shapely.length(line)
    return float(shapely.area(poly) / length) if poly is not None and length > 0 else 3.5


def _stop_line(poly) -> np.ndarray:
    """The long mid-line [2, 2] of a stop polygon's minimum rotated rectangle."""
    rect = np.asarray(shapely.minimum_rotated_rectangle(poly).exterior.coords)[:4]
    e = [np.linalg.norm(rect[(i + 1) % 4] - rect[i]) for i in range(4)]
    i = int(np.argmin(e[:2]))  # a short edge; the mid-line joins the two short edges' midpoints
    a = (rect[i] + rect[(i + 1) % 4]) / 2
    b = (rect[(i + 2) % 4] + rect[(i + 3) % 4]) / 2
    return np.stack([a, b])


def build_map(layers: dict[str, Layer], origin=(0.0, 0.0), *, source: str = "?") -> NuplanMap:
    from gfexp.data.records import TrafficLight

    lanes_l, paths, conns = layers["lanes_polygons"], layers["baseline_paths"], layers["lane_connectors"]
    line_of_lane, line_of_conn = {}, {}
    for g, lf, cf in zip(paths.geoms, paths.col("lane_fid"), paths.col("lane_connector_fid")):
        if g is None or g.is_empty:
            continue
        if _id(lf) is not None:
            line_of_lane[_id(lf)] = g
        elif _id(cf) is not None:
            line_of_conn[_id(cf)] = g
    conn_poly = {}
    if "gen_lane_connectors_scaled_width_polygons" in layers:
        cp = layers["gen_lane_connectors_scaled_width_polygons"]
        conn_poly = {_id(c): g for g, c in zip(cp.geoms, cp.col("lane_connector_fid")) if g is not None}
    lanes: dict[int, Lane] = {}
    roadblock: dict[int, int] = {}
    group_index: dict[int, dict[int, int]] = {}
    for fid, poly, group, index, speed in zip(lanes_l.fids, lanes_l.geoms, lanes_l.col("lane_group_fid"),
                                              lanes_l.col("lane_index"), lanes_l.col("speed_limit_mps")):
        fid = int(fid)
        if fid not in line_of_lane:
            continue  # a lane without a baseline path cannot be followed
        line = line_of_lane[fid]
        g = _id(group) if _id(group) is not None else -1
        lanes[fid] = Lane(id=fid, centerline=np.asarray(line.coords)[:, :2].astype(np.float64),
                          width=_width(poly, line), speed_limit=_speed(speed), road_id=g)
        roadblock[fid] = g
        if _id(index) is not None:
            group_index.setdefault(g, {})[_id(index)] = fid
    for members in group_index.values():  # NuPlanLane.adjacent_edges: index - 1 left, + 1 right
        for idx, fid in members.items():
            lanes[fid].left, lanes[fid].right = members.get(idx - 1), members.get(idx + 1)
    light_connectors: dict[int, list[int]] = {}
    succ, pred = {}, {}
    for fid, exit_fid, entry_fid, speed, group, stops in zip(
            conns.fids, conns.col("exit_lane_fid"), conns.col("entry_lane_fid"), conns.col("speed_limit_mps"),
            conns.col("lane_group_connector_fid"), conns.col("traffic_light_stop_line_fids")):
        fid = int(fid)
        if fid in lanes:
            raise UserError("a lane connector shares its fid with a lane; gfexp keeps both in one id space",
                            file=source, key="lane_connectors.fid", value=fid)
        if fid not in line_of_conn:
            continue
        line = line_of_conn[fid]
        g = _id(group) if _id(group) is not None else -1
        lanes[fid] = Lane(id=fid, centerline=np.asarray(line.coords)[:, :2].astype(np.float64),
                          width=_width(conn_poly.get(fid), line), speed_limit=_speed(speed), road_id=g,
                          in_intersection=True)
        roadblock[fid] = g
        inc, out = _id(exit_fid), _id(entry_fid)  # exit_lane: the lane it leaves; entry_lane: the one it enters
        if inc is not None:
            pred.setdefault(fid, []).append(inc)
            succ.setdefault(inc, []).append(fid)
        if out is not None:
            succ.setdefault(fid, []).append(out)
            pred.setdefault(out, []).append(fid)
        for stop in _ids(stops):
            light_connectors.setdefault(stop, []).append(fid)
    for lid, lane in lanes.items():
        lane.successors = tuple(s for s in succ.get(lid, ()) if s in lanes)
        lane.predecessors = tuple(p for p in pred.get(lid, ()) if p in lanes)

    def polys(name):
        return [g for g in layers[name].geoms if g is not None and not g.is_empty] if name in layers else []

    surfaces = (polys("lane_groups_polygons") + polys("lane_group_connectors") + polys("lanes_polygons")
                + polys("gen_lane_connectors_scaled_width_polygons") + polys("intersections") + polys("carpark_areas"))
    drivable = shapely.union_all(surfaces) if surfaces else shapely.Polygon()
    lights = []
    if "stop_polygons" in layers:
        sp = layers["stop_polygons"]
        for fid, poly, kind in zip(sp.fids, sp.geoms, sp.col("stop_polygon_type_fid")):
            if poly is None or poly.is_empty:
                continue
            governed = tuple(c for c in light_connectors.get(int(fid), ()) if c in lanes)
            if governed and (_id(kind) in (None, TRAFFIC_LIGHT_STOP)):
                lights.append(TrafficLight(id=int(fid), stop_line=_stop_line(poly), lane_ids=governed))
                for c in governed:
                    lanes[c].light_id = int(fid)
    record = MapRecord(lanes=lanes, drivable=drivable, walkways=polys("walkways"), crosswalks=polys("crosswalks"),
                       intersections=polys("intersections"), lights=lights)
    return NuplanMap(record, roadblock, {k: tuple(v) for k, v in light_connectors.items()}, tuple(origin))


def _speed(value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return 15.0
    return 15.0 if np.isnan(v) or v <= 0 else v  # nuPlan leaves some speed limits empty: 15 m/s (gfexp default)


@lru_cache(maxsize=4)
def load_map(maps_root: str, location: str) -> NuplanMap:
    """The whole map of a location in its UTM frame, read once per process (scenes crop it)."""
    path = map_file(maps_root, location)
    return build_map(read_layers(path), source=str(path))


# ---- writing (fixtures) --------------------------------------------------------------------------


def write_gpkg(path: str | Path, layers: dict[str, dict], *, crs: str, projected: str) -> None:
    """Write `layers` {name: {"geoms": [...], "fid": [...], column: [...]}} and the `meta` layer.
    Geometries are given in `projected` and stored in `crs` (reprojected here)."""
    pyogrio, pyproj = require_extra()
    from pyogrio.raw import write

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)
    tf = pyproj.Transformer.from_crs(projected, crs, always_xy=True)
    write(path, None, [np.array(["projectedCoordSystem", "version"], dtype=object),
                       np.array([projected, "gfexp-fixture"], dtype=object)],
          fields=["key", "value"], layer="meta", driver="GPKG")
    for name, spec in layers.items():
        geoms = shapely.transform(np.asarray(spec["geoms"], dtype=object),
                                  lambda xy: np.stack(tf.transform(xy[:, 0], xy[:, 1]), -1))
        cols = [k for k in spec if k != "geoms"]
        kinds = {shapely.get_type_id(g) for g in geoms}
        gtype = "LineString" if kinds <= {1} else ("Polygon" if kinds <= {3} else "Unknown")
        write(path, np.array([shapely.to_wkb(g) for g in geoms], dtype=object),
              [np.asarray(spec[c]) for c in cols], fields=cols, layer=name, driver="GPKG",
              geometry_type=gtype, crs=crs, append=True)
