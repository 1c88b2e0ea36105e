"""The 3D-transfer front end: ROS 2 CDR messages, PolyGen, the persistence filter, the force -> twist map."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
import shapely

from actors.bridge import ros_msgs
from actors.bridge.command import force_to_twist, unicycle_step, wrap_angle
from actors.bridge.polygen import (
    PersistenceFilter,
    PolyGenConfig,
    dilate,
    erode,
    label_components,
    polygen,
    sample_prism_cloud,
)

TS = ros_msgs.TYPESTORE
T = TS.types
PF = T["sensor_msgs/msg/PointField"]
STRUCT_CHAR = {PF.INT8: "b", PF.UINT8: "B", PF.INT16: "h", PF.UINT16: "H", PF.INT32: "i", PF.UINT32: "I",
               PF.FLOAT32: "f", PF.FLOAT64: "d"}
KIND = {PF.UINT16: "u2", PF.FLOAT32: "f4", PF.FLOAT64: "f8", PF.UINT8: "u1", PF.INT32: "i4"}


# ---------------------------------------------------------------- reference (struct, point by point) codec


def reference_cloud_bytes(points, fields, point_step, height=1, row_padding=0, big_endian=False, extra=None):
    """Pack points one by one with struct: an encoder independent of the module's numpy layout code."""
    order = ">" if big_endian else "<"
    width = len(points) // height
    row_step = width * point_step + row_padding
    data = bytearray(row_step * height)
    for index, point in enumerate(points):
        base = (index // width) * row_step + (index % width) * point_step
        for name, offset, datatype in fields:
            value = point["xyz".index(name)] if name in "xyz" else (extra or {}).get(name, [0] * len(points))[index]
            struct.pack_into(order + STRUCT_CHAR[datatype], data, base + offset, value)
    return bytes(data), row_step


def reference_cloud_points(msg):
    """Unpack x, y, z point by point with struct from a rosbags PointCloud2."""
    order = ">" if msg.is_bigendian else "<"
    layout = {f.name: (f.offset, STRUCT_CHAR[f.datatype]) for f in msg.fields}
    data = bytes(msg.data)
    out = []
    for row in range(msg.height):
        for col in range(msg.width):
            base = row * msg.row_step + col * msg.point_step
            out.append([struct.unpack_from(order + layout[a][1], data, base + layout[a][0])[0] for a in "xyz"])
    return np.array(out)


def rosbags_cloud(points, fields, point_step, height=1, row_padding=0, big_endian=False, extra=None):
    data, row_step = reference_cloud_bytes(points, fields, point_step, height, row_padding, big_endian, extra)
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=12, nanosec=5), frame_id="lidar")
    return T["sensor_msgs/msg/PointCloud2"](
        header=header, height=height, width=len(points) // height,
        fields=[PF(name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
        is_bigendian=big_endian, point_step=point_step, row_step=row_step,
        data=np.frombuffer(data, dtype=np.uint8), is_dense=True,
    )


LAYOUTS = {
    "packed": ([("x", 0, PF.FLOAT32), ("y", 4, PF.FLOAT32), ("z", 8, PF.FLOAT32)], 12),
    "pcl_xyzi_padded": ([("x", 0, PF.FLOAT32), ("y", 4, PF.FLOAT32), ("z", 8, PF.FLOAT32),
                         ("intensity", 16, PF.FLOAT32)], 32),
    "extra_before": ([("intensity", 0, PF.FLOAT32), ("ring", 4, PF.UINT16), ("x", 8, PF.FLOAT32),
                      ("y", 12, PF.FLOAT32), ("z", 16, PF.FLOAT32)], 20),
    "float64_extra_after": ([("x", 0, PF.FLOAT64), ("y", 8, PF.FLOAT64), ("z", 16, PF.FLOAT64),
                             ("intensity", 24, PF.FLOAT32), ("ring", 28, PF.UINT16)], 40),
    "shuffled_odd_step": ([("z", 1, PF.FLOAT32), ("ring", 5, PF.UINT8), ("x", 6, PF.FLOAT32),
                           ("y", 13, PF.FLOAT32)], 23),
}


def cloud_points(n, seed=0):
    return np.random.default_rng(seed).uniform(-20, 20, size=(n, 3)).astype(np.float32).astype(np.float64)


def cloud_extra(n):
    return {"intensity": np.linspace(0, 1, n), "ring": np.arange(n) % 16}


# ------------------------------------------------------------------------------------------ PointCloud2


@pytest.mark.parametrize("big_endian", [False, True], ids=["le", "be"])
@pytest.mark.parametrize("height,row_padding", [(1, 0), (4, 0), (4, 7)], ids=["flat", "organized", "row_pad"])
@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_rosbags_encoded_cloud_decodes_through_field_layout(layout, height, row_padding, big_endian):
    fields, point_step = LAYOUTS[layout]
    points = cloud_points(48)
    msg = rosbags_cloud(points, fields, point_step, height, row_padding, big_endian, cloud_extra(48))
    raw = bytes(TS.serialize_cdr(msg, ros_msgs.POINTCLOUD2))
    decoded = ros_msgs.decode_pointcloud2(raw)
    xyz = ros_msgs.pointcloud_xyz(decoded)
    assert xyz.dtype == np.float32 and xyz.shape == (48, 3)
    np.testing.assert_array_equal(xyz, points.astype(np.float32))
    assert ros_msgs.stamp_seconds(decoded) == pytest.approx(12.000000005)


@pytest.mark.parametrize("big_endian", [False, True], ids=["le", "be"])
@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_make_pointcloud2_decodes_with_rosbags_and_struct(layout, big_endian):
    fields, point_step = LAYOUTS[layout]
    points = cloud_points(60, seed=1)
    extra = cloud_extra(60)
    msg = ros_msgs.make_pointcloud2(
        points, "lidar", 3.25, layout=[(n, o, KIND[d]) for n, o, d in fields], extra=extra,
        point_step=point_step, height=3, row_padding=5, big_endian=big_endian,
    )
    back = TS.deserialize_cdr(ros_msgs.serialize(msg), ros_msgs.POINTCLOUD2)
    assert (back.height, back.width, back.point_step) == (3, 20, point_step)
    assert back.row_step == 20 * point_step + 5 and back.is_bigendian == big_endian
    assert [(f.name, f.offset, f.datatype) for f in back.fields] == [tuple(f) for f in fields]
    np.testing.assert_allclose(reference_cloud_points(back), points, rtol=1e-6)
    if "intensity" in {f[0] for f in fields}:
        offset, char = next((f[1], STRUCT_CHAR[f[2]]) for f in fields if f[0] == "intensity")
        first_row_last = struct.unpack_from((">" if big_endian else "<") + char, bytes(back.data),
                                            19 * point_step + offset)[0]
        assert first_row_last == pytest.approx(extra["intensity"][19], rel=1e-6)
    assert back.header.frame_id == "lidar" and ros_msgs.stamp_seconds(back) == pytest.approx(3.25)


def test_non_finite_points_are_dropped():
    points = cloud_points(10)
    points[2, 0] = np.nan
    points[5, 2] = np.inf
    points[7, 1] = -np.inf
    msg = ros_msgs.make_pointcloud2(points)
    assert not msg.is_dense
    xyz = ros_msgs.pointcloud_xyz(ros_msgs.decode_pointcloud2(ros_msgs.serialize(msg)))
    np.testing.assert_array_equal(xyz, np.delete(points, [2, 5, 7], axis=0).astype(np.float32))


def test_empty_cloud_decodes_to_no_points():
    msg = ros_msgs.make_pointcloud2(np.zeros((0, 3)))
    assert ros_msgs.pointcloud_xyz(ros_msgs.decode_pointcloud2(ros_msgs.serialize(msg))).shape == (0, 3)


def test_big_endian_cdr_encapsulation_decodes():
    points = cloud_points(8)
    msg = ros_msgs.make_pointcloud2(points, big_endian=True)
    raw = bytes(TS.serialize_cdr(msg, ros_msgs.POINTCLOUD2, little_endian=False))
    assert raw[:2] == b"\x00\x00"  # CDR_BE encapsulation
    np.testing.assert_array_equal(ros_msgs.pointcloud_xyz(ros_msgs.decode_pointcloud2(raw)), points.astype(np.float32))


@pytest.mark.parametrize("raw", [b"", b"\x00\x01", b"\x00\x01\x00\x00" + b"\xff" * 40, b"garbage bytes here"])
@pytest.mark.parametrize("decode", [ros_msgs.decode_pointcloud2, ros_msgs.decode_odometry, ros_msgs.decode_twist])
def test_malformed_cdr_raises_value_error(decode, raw):
    with pytest.raises(ValueError, match="malformed"):
        decode(raw)


def test_truncated_cdr_raises_value_error():
    raw = ros_msgs.serialize(ros_msgs.make_pointcloud2(cloud_points(20)))
    with pytest.raises(ValueError, match="malformed"):
        ros_msgs.decode_pointcloud2(raw[: len(raw) // 2])


def _cloud_with(**changes):
    msg = ros_msgs.make_pointcloud2(cloud_points(10))
    for key, value in changes.items():
        setattr(msg, key, value)
    return msg


@pytest.mark.parametrize(
    "changes,message",
    [
        ({"data": np.zeros(100, np.uint8)}, "data holds 100 bytes"),
        ({"fields": [PF("x", 0, PF.FLOAT32, 1), PF("y", 4, PF.FLOAT32, 1)]}, "no field"),
        ({"fields": [PF("x", 0, 99, 1), PF("y", 4, PF.FLOAT32, 1), PF("z", 8, PF.FLOAT32, 1)]}, "unknown datatype"),
        ({"fields": [PF("x", 0, PF.FLOAT32, 1), PF("y", 4, PF.FLOAT32, 1), PF("z", 10, PF.FLOAT32, 1)]},
         "does not fit"),
        ({"fields": [PF("x", 0, PF.FLOAT32, 1), PF("y", 4, PF.FLOAT32, 1), PF("z", 8, PF.FLOAT32, 1),
                     PF("x", 0, PF.FLOAT32, 1)]}, "twice"),
        ({"row_step": 100}, "row_step"),
        ({"point_step": 0}, "point_step"),
    ],
)
def test_inconsistent_cloud_layout_raises_value_error(changes, message):
    with pytest.raises(ValueError, match=message):
        ros_msgs.pointcloud_xyz(_cloud_with(**changes))


# ------------------------------------------------------------------------------------------ Odometry, Twist


def _quaternion(yaw):
    return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0, math.pi - 1e-6, -math.pi + 1e-6])
def test_rosbags_odometry_decodes_to_map_frame_pose_and_velocity(yaw):
    vec3 = T["geometry_msgs/msg/Vector3"]
    msg = T["nav_msgs/msg/Odometry"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=3.5, y=-1.25, z=0.1),
                                             orientation=_quaternion(yaw)),
            covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=vec3(x=0.8, y=0.1, z=0.0), angular=vec3(x=0.0, y=0.0, z=0.3)),
            covariance=np.zeros(36)),
    )
    for little_endian in (True, False):
        raw = bytes(TS.serialize_cdr(msg, ros_msgs.ODOMETRY, little_endian=little_endian))
        pose = ros_msgs.odometry_pose(ros_msgs.decode_odometry(raw))
        assert (pose.x, pose.y) == (3.5, -1.25)
        assert wrap_angle(pose.yaw - yaw) == pytest.approx(0.0, abs=1e-9)
        # body-frame (0.8, 0.1) rotated by yaw into the odometry frame
        assert pose.vx == pytest.approx(0.8 * math.cos(yaw) - 0.1 * math.sin(yaw))
        assert pose.vy == pytest.approx(0.8 * math.sin(yaw) + 0.1 * math.cos(yaw))


def test_yaw_ignores_roll_and_pitch():
    # yaw 1.0 after pitch 0.2 and roll -0.3 (ZYX): the heading is still 1.0
    cy, sy, cp, sp, cr, sr = (f(a / 2) for a in (1.0, 0.2, -0.3) for f in (math.cos, math.sin))
    q = (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
         cr * cp * cy + sr * sp * sy)
    assert ros_msgs.yaw_from_quaternion(*q) == pytest.approx(1.0)


def test_make_odometry_decodes_with_rosbags_and_round_trips():
    msg = ros_msgs.make_odometry(-2.0, 4.0, 2.5, vx=0.3, vy=-0.6, omega=0.2, stamp=7.5)
    back = TS.deserialize_cdr(ros_msgs.serialize(msg), ros_msgs.ODOMETRY)
    q = back.pose.pose.orientation
    assert (q.z, q.w) == pytest.approx((math.sin(1.25), math.cos(1.25)))
    body = back.twist.twist.linear  # the body frame, per ROS convention
    assert body.x == pytest.approx(math.cos(2.5) * 0.3 + math.sin(2.5) * -0.6)
    assert body.y == pytest.approx(-math.sin(2.5) * 0.3 + math.cos(2.5) * -0.6)
    assert back.twist.twist.angular.z == pytest.approx(0.2)
    assert (back.header.frame_id, back.child_frame_id) == ("odom", "base_link")
    assert tuple(ros_msgs.odometry_pose(back)) == pytest.approx((-2.0, 4.0, 2.5, 0.3, -0.6))


def test_odometry_with_bad_values_raises_value_error():
    msg = ros_msgs.make_odometry(0.0, 0.0, 0.0)
    msg.pose.pose.orientation.w = 0.0
    with pytest.raises(ValueError, match="zero quaternion"):
        ros_msgs.odometry_pose(msg)
    msg = ros_msgs.make_odometry(0.0, 0.0, 0.0)
    msg.pose.pose.position.x = math.nan
    with pytest.raises(ValueError, match="non-finite"):
        ros_msgs.odometry_pose(msg)


def test_twist_round_trips_both_ways():
    raw = ros_msgs.twist_cdr(0.75, -1.2)
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR_LE, as ROS 2 publishes
    back = TS.deserialize_cdr(raw, ros_msgs.TWIST)
    assert (back.linear.x, back.linear.y, back.angular.z) == (0.75, 0.0, -1.2)
    vec3 = T["geometry_msgs/msg/Vector3"]
    theirs = T["geometry_msgs/msg/Twist"](linear=vec3(x=0.4, y=0.0, z=0.0), angular=vec3(x=0.0, y=0.0, z=0.9))
    assert ros_msgs.decode_twist(bytes(TS.serialize_cdr(theirs, ros_msgs.TWIST, little_endian=False))) == (0.4, 0.9)
    with pytest.raises(ValueError):
        ros_msgs.twist_cdr(math.nan, 0.0)


# ---------------------------------------------------------------------------------------------- PolyGen

POSE = (3.0, -2.0, 2.3)
BOX = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
OBSTACLES = [
    np.array([[5.0, 0.0], [6.5, 0.2], [6.0, 1.5], [4.8, 1.2]]),
    np.array([[0.0, -6.0], [1.5, -5.5], [0.5, -4.5]]),
    np.array([[-1.0, 1.0], [0.0, 1.0], [0.0, 2.5], [-1.0, 2.5]]),
    np.array([[8.0, -4.0], [9.5, -3.0], [9.0, -1.5], [7.8, -1.6], [7.4, -2.8]]),
]
HEIGHTS = [1.2, 0.8, 3.5, 1.5]  # the third is taller than z_max: only its walls are in the band
GROUND = (np.array([[-7.0, -12.0], [13.0, -12.0], [13.0, 8.0], [-7.0, 8.0]]), 0.0, 0.0)
OVERHANG = (np.array([[2.0, -9.0], [5.0, -9.0], [5.0, -7.0], [2.0, -7.0]]), 2.6, 2.7)  # a canopy over free floor


def scene_cloud(n=30_000, seed=0, noise=0.01, extra_prisms=()):
    prisms = [(p, 0.0, h) for p, h in zip(OBSTACLES, HEIGHTS, strict=True)] + [GROUND, OVERHANG, *extra_prisms]
    return sample_prism_cloud(prisms, POSE, n, np.random.default_rng(seed), noise)


def iou(a, b):
    pa, pb = shapely.Polygon(a), shapely.Polygon(b)
    return pa.intersection(pb).area / pa.union(pb).area


def best_matches(found, expected):
    return [max((iou(f, e) for f in found), default=0.0) for e in expected]


def signed_area(polygon):
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_polygen_recovers_extruded_prisms_in_map_frame():
    found = polygen(scene_cloud(), POSE)
    assert len(found) == len(OBSTACLES)  # no ground, no canopy, no noise clusters
    assert min(best_matches(found, OBSTACLES)) >= 0.9
    for polygon in found:
        assert polygon.ndim == 2 and polygon.shape[1] == 2 and len(polygon) >= 3
        assert signed_area(polygon) > 0  # counter-clockwise
        assert shapely.Polygon(polygon).convex_hull.area == pytest.approx(abs(signed_area(polygon)), rel=1e-9)
        assert not np.array_equal(polygon[0], polygon[-1])  # no repeated closing vertex


def test_polygen_pose_is_applied():
    """The same robot-frame cloud read with a wrong pose yields polygons elsewhere (the pose is not ignored)."""
    wrong = polygen(scene_cloud(), (POSE[0], POSE[1], POSE[2] + 0.5))
    assert max(best_matches(wrong, OBSTACLES)) < 0.5


def test_height_band_drops_ground_and_overhang():
    canopy = polygen(scene_cloud(), POSE, PolyGenConfig(z_max=3.0))
    assert len(canopy) == len(OBSTACLES) + 1 and max(best_matches(canopy, [OVERHANG[0]])) > 0.8
    floor = polygen(scene_cloud(), POSE, PolyGenConfig(z_min=-0.5))
    assert len(floor) == 1  # the ground joins everything into one cluster
    only_band_rejects = [GROUND, OVERHANG]
    cloud = sample_prism_cloud(only_band_rejects, POSE, 5000, np.random.default_rng(3), 0.01)
    assert polygen(cloud, POSE) == []


def test_sensor_height_shifts_the_band():
    cloud = scene_cloud()
    cloud[:, 2] -= 1.0  # the same scene in the frame of a sensor mounted 1 m up
    shifted = polygen(cloud, POSE)
    assert best_matches(shifted, OBSTACLES)[1] == 0.0  # the 0.8 m box now lies below the band
    assert max(best_matches(shifted, [OVERHANG[0]])) > 0.8  # and the canopy inside it
    corrected = polygen(cloud, POSE, PolyGenConfig(sensor_height=1.0))
    assert len(corrected) == len(OBSTACLES) and min(best_matches(corrected, OBSTACLES)) >= 0.9


def test_range_limits():
    near, far = BOX + [POSE[0] + 1.5, POSE[1]], BOX + [POSE[0] - 8.0, POSE[1] + 1.0]  # 1.5-2.9 m, 7-8.1 m away
    cloud = sample_prism_cloud([(near, 0.0, 1.0), (far, 0.0, 1.0)], POSE, 6000, np.random.default_rng(2), 0.01)
    near_only = best_matches(polygen(cloud, POSE, PolyGenConfig(max_range=5.0)), [near, far])
    assert near_only[0] >= 0.9 and near_only[1] == 0.0
    assert min(best_matches(polygen(cloud, POSE), [near, far])) >= 0.9
    body = np.array([[2.8, -2.2], [3.2, -2.2], [3.2, -1.8], [2.8, -1.8]])  # returns from the robot's own body
    self_hits = sample_prism_cloud([(body, 0.0, 0.5)], POSE, 2000, np.random.default_rng(1), 0.0)
    assert polygen(self_hits, POSE) == []
    assert len(polygen(self_hits, POSE, PolyGenConfig(min_range=0.0))) == 1


def test_specks_and_gaps():
    rng = np.random.default_rng(4)
    speck = np.array([[8.0, -6.0], [8.05, -6.0], [8.05, -5.95]])
    cloud = sample_prism_cloud([(speck, 0.0, 1.0)], POSE, 40, rng, 0.0)
    assert polygen(cloud, POSE) == []  # one or two cells: below min_cluster_cells
    assert len(polygen(cloud, POSE, PolyGenConfig(min_cluster_cells=1))) == 1
    # Two wall segments with a one-cell gap: closing bridges them, no closing leaves two obstacles.
    walls = [(np.array([[0.0, 3.02], [1.98, 3.02], [1.98, 3.08], [0.0, 3.08]]), 0.0, 1.0),
             (np.array([[2.12, 3.02], [4.0, 3.02], [4.0, 3.08], [2.12, 3.08]]), 0.0, 1.0)]
    cloud = sample_prism_cloud(walls, POSE, 4000, rng, 0.0)
    assert len(polygen(cloud, POSE, PolyGenConfig(window=(-5, -5, 15, 15)))) == 1
    assert len(polygen(cloud, POSE, PolyGenConfig(window=(-5, -5, 15, 15), closing_iterations=0))) == 2


def test_polygen_bad_and_empty_input():
    assert polygen(np.zeros((0, 3), np.float32), POSE) == []
    assert polygen(np.full((10, 3), np.nan, np.float32), POSE) == []
    with pytest.raises(ValueError, match="shape"):
        polygen(np.zeros((10, 2)), POSE)
    with pytest.raises(ValueError, match="pose"):
        polygen(np.zeros((10, 3)), (0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match="z_min"):
        PolyGenConfig(z_min=1.0, z_max=0.5)


def test_cdr_cloud_through_polygen():
    """Simulator path: an organized, padded cloud with extra fields survives CDR and PolyGen end to end."""
    cloud = scene_cloud(n=24_000, seed=5)
    layout = [("intensity", 0, "f4"), ("x", 4, "f4"), ("y", 8, "f4"), ("z", 12, "f4"), ("ring", 16, "u2")]
    msg = ros_msgs.make_pointcloud2(cloud, "base_link", 1.0, layout=layout, point_step=32, height=16)
    xyz = ros_msgs.pointcloud_xyz(ros_msgs.decode_pointcloud2(ros_msgs.serialize(msg)))
    assert min(best_matches(polygen(xyz, POSE), OBSTACLES)) >= 0.9


def bfs_components(grid):
    """Reference 8-connected labelling, one cell at a time."""
    labels = np.zeros(grid.shape, int)
    count = 0
    for start in zip(*np.nonzero(grid), strict=True):
        if labels[start]:
            continue
        count += 1
        labels[start] = count
        stack = [start]
        while stack:
            i, j = stack.pop()
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if 0 <= a < grid.shape[0] and 0 <= b < grid.shape[1] and grid[a, b] and not labels[a, b]:
                        labels[a, b] = count
                        stack.append((a, b))
    return labels, count


def spiral(n):
    grid = np.zeros((n, n), bool)
    lo, hi = 0, n - 1
    while lo <= hi:
        grid[lo, lo:hi + 1] = grid[lo:hi + 1, hi] = grid[hi, lo:hi + 1] = True
        grid[lo + 2:hi + 1, lo] = True
        if lo + 2 <= hi:
            grid[lo + 2, lo:lo + 3] = True
        lo, hi = lo + 4, hi - 4
    return grid


@pytest.mark.parametrize("density", [0.0, 0.1, 0.35, 0.45, 0.6, 1.0])
def test_label_components_matches_bfs(density):
    grid = np.random.default_rng(int(density * 100)).random((40, 57)) < density
    for case in (grid, spiral(41)):
        labels, count = label_components(case)
        expected, expected_count = bfs_components(case)
        assert count == expected_count
        np.testing.assert_array_equal(labels, expected)  # same ids: both number by first cell in raster order


def test_dilate_and_erode_match_window_reference():
    grid = np.random.default_rng(7).random((30, 31)) < 0.3
    padded = np.pad(grid, 1)
    windows = np.lib.stride_tricks.sliding_window_view(padded, (3, 3))
    np.testing.assert_array_equal(dilate(grid), windows.any(axis=(2, 3)))
    np.testing.assert_array_equal(erode(grid), windows.all(axis=(2, 3)))
    np.testing.assert_array_equal(dilate(grid, 2), dilate(dilate(grid)))
    np.testing.assert_array_equal(erode(grid, 2), erode(erode(grid)))


# ------------------------------------------------------------------------------------- persistence filter

def test_persistence_keeps_steady_obstacle_and_drops_one_frame_ghost():
    flt = PersistenceFilter(t_pers=3, window=5)
    ghost = BOX + [6.0, 6.0]
    outputs = []
    for frame in range(6):
        steady = BOX + 0.03 * frame  # small jitter: still the same track
        outputs.append(flt.update([steady, ghost] if frame == 1 else [steady]))
    assert [len(o) for o in outputs] == [0, 0, 1, 1, 1, 1]
    for frame in range(2, 6):
        np.testing.assert_array_equal(outputs[frame][0], BOX + 0.03 * frame)  # the latest geometry


def test_persistence_bridges_short_occlusion_then_forgets():
    flt = PersistenceFilter(t_pers=3, window=5)
    seen = [flt.update([BOX]) for _ in range(5)]
    missing = [flt.update([]) for _ in range(4)]
    assert [len(o) for o in seen] == [0, 0, 1, 1, 1]
    assert [len(o) for o in missing] == [1, 1, 0, 0]  # 4 then 3 of the last 5 frames, then too few
    assert [len(flt.update([BOX])) for _ in range(3)] == [0, 0, 1]  # a returning obstacle must re-earn it


def test_persistence_matches_by_overlap_and_one_to_one():
    flt = PersistenceFilter(t_pers=3, window=5, match_distance=0.5, match_iou=0.3)
    growing = [np.array([[0.0, 0.0], [w, 0.0], [w, 1.0], [0.0, 1.0]]) for w in (4.0, 5.5, 7.0)]
    outputs = [flt.update([g]) for g in growing]  # centroid moves 0.75 m a frame, IoU stays >= 0.72
    assert [len(o) for o in outputs] == [0, 0, 1]
    flt = PersistenceFilter(t_pers=2, window=3)
    pair = [BOX, BOX + [1.2, 0.0]]
    flt.update(pair)
    kept = flt.update([p + 0.05 for p in pair])
    assert len(kept) == 2
    np.testing.assert_array_equal(kept[0], BOX + 0.05)
    np.testing.assert_array_equal(kept[1], BOX + [1.25, 0.05])


def test_persistence_matches_polygons_of_different_vertex_counts():
    triangle = np.array([[5.0, 5.0], [6.0, 5.0], [5.5, 6.0]])
    pentagon = 3.0 + np.column_stack([np.cos(np.arange(5) * 1.2566), np.sin(np.arange(5) * 1.2566)])
    flt = PersistenceFilter(t_pers=2, window=3)
    flt.update([BOX, triangle])
    kept = flt.update([BOX + 0.02, triangle + 0.02, pentagon])
    assert len(kept) == 2
    np.testing.assert_array_equal(kept[1], triangle + 0.02)


def test_persistence_rejects_bad_input():
    with pytest.raises(ValueError):
        PersistenceFilter(t_pers=4, window=3)
    with pytest.raises(ValueError, match="polygon"):
        PersistenceFilter().update([np.zeros((2, 2))])


# ---------------------------------------------------------------------------------------------- commands


@pytest.mark.parametrize("angle", [0.0, 1.0, math.pi - 0.1, math.pi + 0.1, -math.pi - 0.1, 7.5, -20.0])
def test_wrap_angle(angle):
    wrapped = wrap_angle(angle)
    assert -math.pi <= wrapped < math.pi
    assert wrapped == pytest.approx(math.atan2(math.sin(angle), math.cos(angle)), abs=1e-12)


def test_force_to_twist_turns_the_short_way_across_pi():
    # heading 3.0 rad, force at -3.0 rad: 0.28 rad counter-clockwise, not 6 rad clockwise
    v, omega = force_to_twist(np.array([math.cos(-3.0), math.sin(-3.0)]) * 0.5, 3.0, dt=0.25, omega_max=2.0)
    assert v == pytest.approx(0.5)
    assert omega == pytest.approx((2 * math.pi - 6.0) / 0.25)
    v, omega = force_to_twist(np.array([math.cos(3.0), math.sin(3.0)]), -3.0, dt=0.25, omega_max=2.0)
    assert omega == pytest.approx(-(2 * math.pi - 6.0) / 0.25)


def test_force_to_twist_saturates():
    v, omega = force_to_twist(np.array([0.0, 5.0]), 0.0, dt=0.25, v_max=1.0, omega_max=1.5)
    assert (v, omega) == (1.0, 1.5)
    v, omega = force_to_twist(np.array([0.0, -5.0]), 0.0, dt=0.25, v_max=1.0, omega_max=1.5)
    assert (v, omega) == (1.0, -1.5)
    assert force_to_twist(np.zeros(2), 1.0) == (0.0, 0.0)


def test_force_to_twist_heading_scaling():
    behind = np.array([-1.0, 0.0])
    assert force_to_twist(behind, 0.0)[0] == 1.0  # the paper's v = |F|
    assert force_to_twist(behind, 0.0, heading_scaling=True)[0] == 0.0
    at_60 = np.array([math.cos(math.pi / 3), math.sin(math.pi / 3)])
    assert force_to_twist(at_60, 0.0, heading_scaling=True)[0] == pytest.approx(0.5)
    with pytest.raises(ValueError):
        force_to_twist(np.array([math.nan, 0.0]), 0.0)


def test_unicycle_step_line_and_arc():
    assert unicycle_step((1.0, 2.0, math.pi / 2), 2.0, 0.0, 0.5) == pytest.approx((1.0, 3.0, math.pi / 2))
    # a quarter circle of radius 2 from the origin heading +x ends at (2, 2) heading +y
    assert unicycle_step((0.0, 0.0, 0.0), math.pi, math.pi / 2, 1.0) == pytest.approx((2.0, 2.0, math.pi / 2))
    pose = (0.0, 0.0, 0.0)
    for _ in range(40):
        pose = unicycle_step(pose, 1.0, 2 * math.pi / 10.0, 0.25)
    assert pose == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)  # a full circle closes


def test_force_to_twist_drives_a_unicycle_to_a_point():
    target = np.array([4.0, -3.0])
    pose = (0.0, 0.0, 2.5)  # facing away from the target
    for _ in range(80):
        v, omega = force_to_twist(target - np.array(pose[:2]), pose[2], dt=0.25, v_max=1.0, omega_max=1.5,
                                  heading_scaling=True)
        pose = unicycle_step(pose, v, omega, 0.25)
    assert np.linalg.norm(target - np.array(pose[:2])) < 0.1
