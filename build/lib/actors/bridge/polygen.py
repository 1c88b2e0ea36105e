"""PolyGen: a 3D point cloud -> convex obstacle polygons in the 2D map frame (SPEC section 6, paper VI-B).

Pipeline, all numpy (no scipy) plus shapely for the hulls:

1. height band: keep points with ``z_min <= z + sensor_height <= z_max`` (drops the ground and overhangs the
   robot passes under) and ``min_range <= planar range <= max_range`` (drops self-hits and sparse far rays);
2. planar projection and transform by the robot pose ``(x, y, yaw)`` into the map frame;
3. occupancy grid: a cell is occupied when it holds ``>= min_cell_points`` points;
4. morphology with a 3 x 3 element: ``closing_iterations`` of closing (joins the gaps between sparse LiDAR
   returns on one surface), then ``opening_iterations`` of opening (removes specks; off by default because
   a surface seen edge-on is one cell thick and opening would erase it);
5. 8-connected components (vectorized union-find), clusters under ``min_cluster_cells`` dropped;
6. one convex polygon per cluster: the convex hull of the mean point of each of its cells (cell corners
   would inflate every obstacle by about half a cell, raw points by the sensor noise's extremes), lightly
   simplified, counter-clockwise.

``PersistenceFilter`` then keeps only obstacles seen in enough recent frames.

The polygons are the hulls of what the sensor saw: an obstacle seen from one side yields the hull of its
visible faces. ``python bench/polygen.py`` times a 30,000-point cloud: about 3 ms median on one core of
the project's 2-core machine, against a 20 ms budget.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np
import shapely

from actors.bridge.command import Pose2D


@dataclasses.dataclass(frozen=True)
class PolyGenConfig:
    """PolyGen parameters; every length is in metres, in the robot or map frame as stated."""

    z_min: float = 0.15
    """Lowest kept point above the ground; lower points are ground returns."""
    z_max: float = 2.0
    """Highest kept point above the ground; higher points are overhangs (canopies, ceilings) the robot
    and the planar enemy sight lines pass under."""
    sensor_height: float = 0.0
    """Height of the cloud's frame origin above the ground (0 when the cloud is in base_footprint)."""
    min_range: float = 0.3
    """Points closer than this to the robot (planar) are self-hits and dropped (default: agent radius)."""
    max_range: float = 10.0
    """Points farther than this from the robot (planar) are dropped."""
    resolution: float = 0.1
    """Occupancy grid cell size."""
    window: tuple[float, float, float, float] | None = None
    """Map-frame (xmin, ymin, xmax, ymax) of the grid; None = the square of half-size max_range around the
    robot, aligned to the resolution so cell boundaries stay put as the robot moves."""
    min_cell_points: int = 1
    """Points a cell needs to count as occupied."""
    closing_iterations: int = 1
    """3 x 3 morphological closing steps (gap filling)."""
    opening_iterations: int = 0
    """3 x 3 morphological opening steps (speck removal), applied after closing."""
    min_cluster_cells: int = 3
    """Clusters with fewer occupied cells (after morphology) are noise and dropped."""
    hull_cell_fraction: float = 0.25
    """A cell enters its cluster's hull only with at least this fraction of the point count of the densest
    cell in its 3 x 3 neighbourhood (0 = every cell); sparse cells beside dense ones are noise."""
    simplify_tolerance: float = 0.02
    """Douglas-Peucker tolerance for the hulls (a vertex subset of a convex polygon stays convex)."""

    def __post_init__(self) -> None:
        if not self.z_min < self.z_max:
            raise ValueError(f"need z_min < z_max, got {self.z_min} and {self.z_max}")
        if not 0.0 <= self.min_range < self.max_range:
            raise ValueError(f"need 0 <= min_range < max_range, got {self.min_range} and {self.max_range}")
        if not self.resolution > 0.0:
            raise ValueError(f"resolution must be positive, got {self.resolution}")
        if self.window is not None:  # a TOML file gives a list
            if len(self.window) != 4:
                raise ValueError(f"window must be (xmin, ymin, xmax, ymax), got {self.window!r}")
            object.__setattr__(self, "window", tuple(float(v) for v in self.window))
        if self.window is not None and not (self.window[0] < self.window[2] and self.window[1] < self.window[3]):
            raise ValueError(f"window must be (xmin, ymin, xmax, ymax) with min < max, got {self.window}")
        for name in ("min_cell_points", "min_cluster_cells"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("closing_iterations", "opening_iterations"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.hull_cell_fraction <= 1.0:
            raise ValueError(f"hull_cell_fraction must be in [0, 1], got {self.hull_cell_fraction}")
        if self.simplify_tolerance < 0.0:
            raise ValueError(f"simplify_tolerance must be >= 0, got {self.simplify_tolerance}")


def band_and_transform(points: np.ndarray, pose: Pose2D, config: PolyGenConfig) -> np.ndarray:
    """Robot-frame ``(N, 3)`` points -> map-frame ``(M, 2)`` float64 points inside the height and range band."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got shape {points.shape}")
    x, y, yaw = (float(v) for v in pose)
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise ValueError(f"pose must be finite, got {pose}")
    z = points[:, 2] + config.sensor_height
    range_sq = points[:, 0].astype(np.float64) ** 2 + points[:, 1].astype(np.float64) ** 2
    keep = (z >= config.z_min) & (z <= config.z_max)
    keep &= (range_sq >= config.min_range**2) & (range_sq <= config.max_range**2)  # NaN compares False: dropped
    local = points[keep, :2].astype(np.float64)
    c, s = math.cos(yaw), math.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def grid_frame(pose: Pose2D, config: PolyGenConfig, margin: int) -> tuple[np.ndarray, tuple[int, int]]:
    """Origin (map coordinates of cell (0, 0)'s lower corner) and shape of the grid, ``margin`` cells of
    padding included on each side; axis 0 runs along map x, axis 1 along map y."""
    res = config.resolution
    if config.window is None:
        lo = np.floor((np.array(pose[:2], dtype=np.float64) - config.max_range) / res) - margin
        cells = 2 * math.ceil(config.max_range / res) + 1 + 2 * margin
        shape = (cells, cells)
    else:
        xmin, ymin, xmax, ymax = config.window
        lo = np.floor(np.array([xmin, ymin]) / res) - margin
        hi = np.ceil(np.array([xmax, ymax]) / res) + margin
        shape = (int(hi[0] - lo[0]), int(hi[1] - lo[1]))
    return lo * res, shape


def dilate(grid: np.ndarray, iterations: int = 1) -> np.ndarray:
    """Binary dilation by a 3 x 3 square, ``iterations`` times (separable: rows, then columns)."""
    out = grid.copy()
    for _ in range(iterations):
        rows = out.copy()
        rows[1:] |= out[:-1]
        rows[:-1] |= out[1:]
        out = rows.copy()
        out[:, 1:] |= rows[:, :-1]
        out[:, :-1] |= rows[:, 1:]
    return out


def max_filter(values: np.ndarray) -> np.ndarray:
    """Maximum over each cell's 3 x 3 neighbourhood (outside the grid ignored)."""
    rows = values.copy()
    np.maximum(rows[1:], values[:-1], out=rows[1:])
    np.maximum(rows[:-1], values[1:], out=rows[:-1])
    out = rows.copy()
    np.maximum(out[:, 1:], rows[:, :-1], out=out[:, 1:])
    np.maximum(out[:, :-1], rows[:, 1:], out=out[:, :-1])
    return out


def erode(grid: np.ndarray, iterations: int = 1) -> np.ndarray:
    """Binary erosion by a 3 x 3 square, ``iterations`` times; outside the grid counts as free."""
    out = grid.copy()
    for _ in range(iterations):
        rows = out.copy()
        rows[1:] &= out[:-1]
        rows[:-1] &= out[1:]
        rows[[0, -1]] = False
        out = rows.copy()
        out[:, 1:] &= rows[:, :-1]
        out[:, :-1] &= rows[:, 1:]
        out[:, [0, -1]] = False
    return out


def label_components(grid: np.ndarray) -> tuple[np.ndarray, int]:
    """8-connected components of a boolean grid: ``(labels, count)``, 0 = free, 1..count by first cell.

    Vectorized union-find over the occupied cells: each round hooks every root to the smallest root it
    touches (``np.minimum.at``), then compresses paths by pointer jumping; a round strictly reduces the
    number of roots while any edge still joins two, so it ends, in a handful of rounds on real grids.
    """
    grid = np.asarray(grid, dtype=bool)
    h, w = grid.shape
    padded = np.zeros((h + 2, w + 2), dtype=bool)  # a free border: neighbour offsets never wrap
    padded[1:-1, 1:-1] = grid
    stride = w + 2
    cells = np.flatnonzero(padded)
    compact = np.full(padded.size, -1, dtype=np.int64)
    compact[cells] = np.arange(cells.size)
    # Half of the 8 neighbours suffices: every edge is found from its earlier end.
    heads, tails = [], []
    for offset in (1, stride - 1, stride, stride + 1):
        neighbour = compact[cells + offset]
        joined = neighbour >= 0
        heads.append(np.flatnonzero(joined))
        tails.append(neighbour[joined])
    u, v = np.concatenate(heads), np.concatenate(tails)
    parent = np.arange(cells.size)
    while True:
        pu, pv = parent[u], parent[v]
        split = pu != pv
        if not split.any():
            break
        pu, pv = pu[split], pv[split]
        np.minimum.at(parent, np.maximum(pu, pv), np.minimum(pu, pv))
        while True:
            jumped = parent[parent]
            if np.array_equal(jumped, parent):
                break
            parent = jumped
    roots, component = np.unique(parent, return_inverse=True)
    labels = np.zeros(padded.size, dtype=np.int32)
    labels[cells] = component + 1
    return labels.reshape(h + 2, w + 2)[1:-1, 1:-1], int(roots.size)


def hull_polygons(points_xy: np.ndarray, cluster: np.ndarray, count: int, config: PolyGenConfig) -> list[np.ndarray]:
    """One counter-clockwise convex polygon ``(n, 2)`` per cluster id ``0..count-1`` (no closing vertex).

    Degenerate hulls (one point, collinear points) are thickened by half a cell so every obstacle has area.
    """
    if count == 0:
        return []
    order = np.argsort(cluster, kind="stable")  # shapely wants the points grouped by cluster id
    multipoints = shapely.multipoints(points_xy[order], indices=cluster[order])
    hulls = shapely.convex_hull(multipoints)
    flat = shapely.area(hulls) < 1e-9
    if flat.any():
        thick = shapely.buffer(hulls[flat], config.resolution / 2, quad_segs=2, join_style="mitre")
        hulls[flat] = shapely.convex_hull(thick)
    if config.simplify_tolerance > 0.0:
        simple = shapely.simplify(hulls, config.simplify_tolerance, preserve_topology=True)
        usable = shapely.area(simple) > 0.5 * shapely.area(hulls)  # never let simplification eat a thin hull
        hulls[usable] = simple[usable]
    coords, owner = shapely.get_coordinates(shapely.get_exterior_ring(hulls), return_index=True)
    cuts = np.flatnonzero(np.diff(owner)) + 1
    return [_counter_clockwise(ring[:-1]) for ring in np.split(coords, cuts)]


def _counter_clockwise(ring: np.ndarray) -> np.ndarray:
    """``ring`` (no closing vertex) in counter-clockwise order (GEOS does not promise one)."""
    x, y = ring[:, 0], ring[:, 1]
    twice_area = np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    return ring[::-1].copy() if twice_area < 0 else ring.copy()


def polygen(points: np.ndarray, pose: Pose2D, config: PolyGenConfig | None = None) -> list[np.ndarray]:
    """Robot-frame ``(N, 3)`` points + robot pose ``(x, y, yaw)`` in the map -> convex map-frame polygons.

    Returns a list of ``(n, 2)`` float64 counter-clockwise vertex arrays, one per obstacle cluster, ordered by
    grid position. Points may contain NaN or inf (dropped). See the module docstring for the stages.
    """
    config = config or PolyGenConfig()
    xy = band_and_transform(points, pose, config)
    margin = config.closing_iterations + config.opening_iterations + 1
    origin, shape = grid_frame(pose, config, margin)
    ij = np.floor((xy - origin) / config.resolution).astype(np.int64)
    inside = (ij[:, 0] >= margin) & (ij[:, 0] < shape[0] - margin)
    inside &= (ij[:, 1] >= margin) & (ij[:, 1] < shape[1] - margin)
    xy, ij = xy[inside], ij[inside]
    cell = ij[:, 0] * shape[1] + ij[:, 1]
    n_cells = shape[0] * shape[1]
    counts = np.bincount(cell, minlength=n_cells)
    grid = (counts >= config.min_cell_points).reshape(shape)
    if config.closing_iterations:
        grid = erode(dilate(grid, config.closing_iterations), config.closing_iterations)
    if config.opening_iterations:
        grid = dilate(erode(grid, config.opening_iterations), config.opening_iterations)
    labels, count = label_components(grid)
    if count == 0:
        return []
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    kept = sizes >= config.min_cluster_cells
    kept[0] = False
    renumber = np.where(kept, np.cumsum(kept) - 1, -1)  # surviving labels -> 0..K-1
    # Hull the mean point of each cell rather than the raw points: the mean sits on the sensed surface
    # with the noise averaged down, while the hull of raw points follows the noise's extremes outward.
    # Every surviving cluster owns such cells: a cell added by closing touches an original cell, and each
    # 3 x 3 square kept by opening contains one, so no cluster is made of filled cells alone.
    # Cells much sparser than their densest neighbour hold stray returns that range noise pushed off a
    # surface; they still join clusters but stay out of the hull.
    hit = np.flatnonzero(counts >= config.hull_cell_fraction * max_filter(counts.reshape(shape)).ravel())
    hit = hit[counts[hit] > 0]
    means = np.column_stack(
        [np.bincount(cell, weights=xy[:, axis], minlength=n_cells)[hit] / counts[hit] for axis in (0, 1)]
    )
    cluster = renumber[labels.ravel()[hit]]
    has_cluster = cluster >= 0
    return hull_polygons(means[has_cluster], cluster[has_cluster], int(kept.sum()), config)

def sample_prism_cloud(
    prisms: list[tuple[np.ndarray, float, float]],
    pose: Pose2D,
    n_points: int,
    rng: np.random.Generator,
    noise: float = 0.01,
) -> np.ndarray:
    """A synthetic robot-frame ``(n_points, 3) float32`` cloud sampled from extruded convex polygons.

    Each prism is ``(polygon (n, 2) in the map frame, z_bottom, z_top)``; points fall uniformly over the
    side walls and the top cap (a prism with ``z_bottom == z_top`` is a flat patch, e.g. the ground), then
    get isotropic Gaussian ``noise`` and are expressed in the frame of a robot at ``pose``. There is no
    occlusion: for tests, benchmarks and the simplest simulated sensor.
    """
    surfaces: list[tuple[float, np.ndarray, float, float, bool]] = []  # (area, polygon, z0, z1, is_cap)
    for polygon, z0, z1 in prisms:
        polygon = np.asarray(polygon, dtype=np.float64)
        perimeter = float(np.linalg.norm(np.roll(polygon, -1, axis=0) - polygon, axis=1).sum())
        surfaces.append((perimeter * (z1 - z0), polygon, z0, z1, False))
        surfaces.append((float(shapely.Polygon(polygon).area), polygon, z0, z1, True))
    areas = np.array([a for a, *_ in surfaces])
    counts = rng.multinomial(n_points, areas / areas.sum())
    chunks = []
    for (_, polygon, z0, z1, is_cap), count in zip(surfaces, counts, strict=True):
        if count == 0:
            continue
        if is_cap:  # fan triangulation of the convex cap, triangles picked by area
            a, b, c = polygon[0], polygon[1:-1], polygon[2:]
            u, w = b - a, c - a
            tri_area = 0.5 * np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])
            pick = rng.choice(tri_area.size, size=count, p=tri_area / tri_area.sum())
            r1, r2 = rng.random((2, count, 1))
            flip = (r1 + r2) > 1.0
            r1, r2 = np.where(flip, 1.0 - r1, r1), np.where(flip, 1.0 - r2, r2)
            xy = a + r1 * (b[pick] - a) + r2 * (c[pick] - a)
            z = np.full(count, z1)
        else:
            edges = np.roll(polygon, -1, axis=0) - polygon
            lengths = np.linalg.norm(edges, axis=1)
            pick = rng.choice(lengths.size, size=count, p=lengths / lengths.sum())
            xy = polygon[pick] + rng.random((count, 1)) * edges[pick]
            z = rng.uniform(z0, z1, size=count)
        chunks.append(np.column_stack([xy, z]))
    world = np.concatenate(chunks) + rng.normal(0.0, noise, size=(n_points, 3))
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    local_xy = (world[:, :2] - np.array([x, y])) @ np.array([[c, -s], [s, c]])
    return np.column_stack([local_xy, world[:, 2]]).astype(np.float32)


def _shapes(polygons: list[np.ndarray]) -> np.ndarray:
    """A 1-D object array of shapely polygons (``shapely.polygons`` needs equal vertex counts)."""
    out = np.empty(len(polygons), dtype=object)
    out[:] = [shapely.Polygon(p) for p in polygons]
    return out


def _centroid(polygon: np.ndarray) -> np.ndarray:
    return np.asarray(shapely.Polygon(polygon).centroid.coords[0])


class PersistenceFilter:
    """Keep an obstacle only once it has been seen in at least ``t_pers`` of the last ``window`` frames.

    Each frame's polygons are matched one-to-one to existing tracks, greedily by centroid distance, where a
    pair is admissible when the centroids are within ``match_distance`` or the polygons overlap with IoU
    ``>= match_iou`` (a large obstacle seen from a new side moves its centroid but still overlaps). Unmatched
    polygons start tracks; tracks unseen for ``window`` frames are forgotten. ``update`` returns the latest
    geometry of every stable track, including one missed this frame (a brief occlusion does not delete a
    wall), so a one-frame ghost never appears when ``t_pers >= 2``.
    """

    def __init__(self, t_pers: int = 3, window: int = 5, match_distance: float = 0.5, match_iou: float = 0.3):
        if not 1 <= t_pers <= window:
            raise ValueError(f"need 1 <= t_pers <= window, got t_pers={t_pers}, window={window}")
        if match_distance < 0.0 or not 0.0 < match_iou <= 1.0:
            raise ValueError(f"need match_distance >= 0 and 0 < match_iou <= 1, got {match_distance}, {match_iou}")
        self.t_pers = t_pers
        self.window = window
        self.match_distance = match_distance
        self.match_iou = match_iou
        self._next_id = 0
        self._tracks: dict[int, _Track] = {}

    def reset(self) -> None:
        """Forget every track (a new episode or a relocalization)."""
        self._tracks.clear()

    def update(self, polygons: list[np.ndarray]) -> list[np.ndarray]:
        """Add one frame's polygons; return the stable obstacles (oldest track first)."""
        detections = [np.asarray(p, dtype=np.float64) for p in polygons]
        for polygon in detections:
            if polygon.ndim != 2 or polygon.shape[0] < 3 or polygon.shape[1] != 2 or not np.isfinite(polygon).all():
                raise ValueError(f"a polygon must be a finite (n >= 3, 2) array, got shape {polygon.shape}")
        track_ids = list(self._tracks)
        matched = self._match([self._tracks[t] for t in track_ids], detections)
        for track in self._tracks.values():
            track.seen.append(False)
        for track_index, detection_index in matched:
            track = self._tracks[track_ids[track_index]]
            track.seen[-1] = True
            track.polygon = detections[detection_index]
            track.centroid = _centroid(track.polygon)
        used = {d for _, d in matched}
        for index, polygon in enumerate(detections):
            if index not in used:
                self._tracks[self._next_id] = _Track(polygon, self.window)
                self._next_id += 1
        self._tracks = {i: t for i, t in self._tracks.items() if any(t.seen)}
        return [t.polygon for t in self._tracks.values() if sum(t.seen) >= self.t_pers]

    def _match(self, tracks: list[_Track], detections: list[np.ndarray]) -> list[tuple[int, int]]:
        if not tracks or not detections:
            return []
        centroids = np.array([_centroid(d) for d in detections])
        distance = np.linalg.norm(np.array([t.centroid for t in tracks])[:, None] - centroids[None], axis=2)
        old = _shapes([t.polygon for t in tracks])[:, None]
        new = _shapes(detections)[None, :]
        inter = shapely.area(shapely.intersection(old, new))
        iou = inter / np.maximum(shapely.area(old) + shapely.area(new) - inter, 1e-12)
        admissible = (distance <= self.match_distance) | (iou >= self.match_iou)
        pairs: list[tuple[int, int]] = []
        taken_t: set[int] = set()
        taken_d: set[int] = set()
        for flat in np.argsort(distance, axis=None, kind="stable"):
            ti, di = divmod(int(flat), len(detections))
            if admissible[ti, di] and ti not in taken_t and di not in taken_d:
                pairs.append((ti, di))
                taken_t.add(ti)
                taken_d.add(di)
        return pairs


class _Track:
    """One obstacle's latest geometry and its seen/missed history over the filter's window."""

    def __init__(self, polygon: np.ndarray, window: int):
        self.polygon = polygon
        self.centroid = _centroid(polygon)
        self.seen: deque[bool] = deque([True], maxlen=window)
