"""The project's CDR codecs (actors/bridge/ros_msgs.py, rosbags underneath) against rclpy.serialization, the
serializer every ROS 2 node uses: the same message gives the same bytes both ways, and each side decodes the
other's. CDR leaves alignment padding unspecified and rclpy's Fast CDR leaves it uninitialized (seen: heap
bytes after 'base_link'), so padding positions, found by walking the type, are compared as 'ours are zero'."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", exc_type=ModuleNotFoundError)  # CI installs the ros2 extra: this runs there

from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped, Quaternion, Twist  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosbags.typesys.store import Nodetype  # noqa: E402
from sensor_msgs.msg import PointCloud2, PointField  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from actors.bridge import ros_msgs  # noqa: E402

# ------------------------------------------------------------------------------------ CDR padding walker

_SIZES = {"bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2, "int32": 4, "uint32": 4,
          "float32": 4, "int64": 8, "uint64": 8, "float64": 8}  # fmt: skip


def cdr_padding(raw: bytes, typename: str) -> np.ndarray:
    """True at each alignment-padding byte of CDR ``raw`` of ``typename`` (XCDR1: every primitive aligned to
    its size, offsets counted after the 4-byte encapsulation header)."""
    little = raw[1] == 1
    pad = np.zeros(len(raw), dtype=bool)

    def align(pos: int, size: int) -> int:
        new = -(-pos // size) * size
        pad[4 + pos : 4 + new] = True
        return new

    def count(pos: int) -> int:
        return struct.unpack_from("<I" if little else ">I", raw, 4 + pos)[0]

    def value(node: tuple, pos: int) -> int:
        kind, detail = node
        if kind == Nodetype.NAME:
            for _, field in ros_msgs.TYPESTORE.fielddefs[detail][1]:
                pos = value(field, pos)
            return pos
        if kind == Nodetype.BASE:
            if detail[0] == "string":
                pos = align(pos, 4)
                return pos + 4 + count(pos)
            pos = align(pos, _SIZES[detail[0]])
            return pos + _SIZES[detail[0]]
        sub, length = detail
        if kind == Nodetype.SEQUENCE:
            pos = align(pos, 4)
            length, pos = count(pos), pos + 4
        if sub[0] == Nodetype.BASE and sub[1][0] != "string" and length:  # primitives: aligned once, packed
            pos = align(pos, _SIZES[sub[1][0]])
            return pos + length * _SIZES[sub[1][0]]
        for _ in range(length):
            pos = value(sub, pos)
        return pos

    end = value((Nodetype.NAME, typename), 0)
    assert 4 + end <= len(raw) <= 4 + end + 3, "the walker read the whole message (up to trailing padding)"
    pad[4 + end :] = True
    return pad


def assert_same_cdr(ours: bytes, theirs: bytes, typename: str) -> None:
    assert len(ours) == len(theirs)
    pad = cdr_padding(ours, typename)
    a, b = np.frombuffer(ours, np.uint8), np.frombuffer(theirs, np.uint8)
    differ = np.flatnonzero((a != b) & ~pad)
    assert differ.size == 0, f"{typename}: {differ.size} bytes differ outside padding, first at {differ[:5]}"
    assert not a[pad].any(), "our padding is zero-filled"


# --------------------------------------------------------------------------------- rclpy-side builders


def rclpy_header(frame_id: str, stamp: float) -> Header:
    sec = math.floor(stamp)
    return Header(stamp=Time(sec=sec, nanosec=min(round((stamp - sec) * 1e9), 999_999_999)), frame_id=frame_id)


def rclpy_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}
DATATYPE = {"i1": PointField.INT8, "u1": PointField.UINT8, "i2": PointField.INT16, "u2": PointField.UINT16,
            "i4": PointField.INT32, "u4": PointField.UINT32, "f4": PointField.FLOAT32, "f8": PointField.FLOAT64}  # fmt: skip


def rclpy_cloud(points, layout, *, extra, point_step, height, row_padding, big_endian, frame_id, stamp) -> PointCloud2:
    """An rclpy PointCloud2 whose data is packed point by point with struct (independent of ros_msgs)."""
    order = ">" if big_endian else "<"
    width = len(points) // height
    row_step = width * point_step + row_padding
    data = bytearray(row_step * height)
    for i, point in enumerate(points):
        base = (i // width) * row_step + (i % width) * point_step
        for name, offset, kind in layout:
            value = point["xyz".index(name)] if name in ("x", "y", "z") else extra[name][i]
            struct.pack_into(order + STRUCT[kind], data, base + offset, int(value) if kind[0] in "iu" else float(value))
    fields = [PointField(name=name, offset=offset, datatype=DATATYPE[kind], count=1) for name, offset, kind in layout]
    return PointCloud2(
        header=rclpy_header(frame_id, stamp), height=height, width=width, fields=fields, is_bigendian=big_endian,
        point_step=point_step, row_step=row_step, data=bytes(data), is_dense=bool(np.isfinite(points).all()),
    )  # fmt: skip


# ------------------------------------------------------------------------------------------ PointCloud2

VELODYNE = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 12, "f4"), ("ring", 16, "u2"), ("time", 18, "f4")]
LAYOUTS = {
    "packed_xyz": ([("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4")], 12),
    "velodyne_unaligned": (VELODYNE, 22),
    "ouster_padded": ([("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 16, "f4"), ("ring", 20, "u2")], 32),
    "float64_fields_first": ([("intensity", 0, "f4"), ("ring", 4, "u1"), ("x", 8, "f8"), ("y", 16, "f8"), ("z", 24, "f8")], 33),
    "int_fields": ([("z", 0, "i2"), ("x", 2, "i4"), ("y", 6, "i4")], 10),
}


def cloud_case(n: int, layout: str, nan_rows: int, seed: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    if layout == "int_fields":  # integer coordinates (millimetres, say): no NaN representable
        points = rng.integers(-2000, 2000, size=(n, 3)).astype(np.float64)
    else:
        points = rng.uniform(-20, 20, size=(n, 3)).astype(np.float32).astype(np.float64)
        points[rng.choice(n, nan_rows, replace=False)] = np.nan  # no-returns, as an organized LiDAR cloud has
    extra = {"intensity": rng.uniform(0, 255, n).astype(np.float32).astype(np.float64), "ring": np.arange(n) % 16,
             "time": np.linspace(0.0, 0.1, n).astype(np.float32).astype(np.float64)}  # fmt: skip
    return points, extra


@pytest.mark.parametrize("big_endian", [False, True], ids=["le_data", "be_data"])
@pytest.mark.parametrize("height,row_padding", [(1, 0), (8, 0), (8, 5)], ids=["flat", "organized", "organized_row_pad"])
@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_pointcloud2_bytes_match_rclpy(layout, height, row_padding, big_endian) -> None:
    fields, step = LAYOUTS[layout]
    points, extra = cloud_case(64, layout, nan_rows=9, seed=height + row_padding)
    args = dict(point_step=step, height=height, row_padding=row_padding, big_endian=big_endian)
    ours = ros_msgs.serialize(
        ros_msgs.make_pointcloud2(points, "velodyne", 1712.000123, layout=fields, extra=extra, **args)
    )
    theirs = serialize_message(
        rclpy_cloud(points, fields, extra=extra, frame_id="velodyne", stamp=1712.000123, **args)
    )
    assert_same_cdr(ours, theirs, ros_msgs.POINTCLOUD2)
    # Each side reads the other's bytes.
    back = deserialize_message(ours, PointCloud2)
    assert (back.height, back.width, back.point_step, back.is_bigendian) == (height, 64 // height, step, big_endian)
    assert [(f.name, f.offset, f.datatype) for f in back.fields] == [(n, o, DATATYPE[k]) for n, o, k in fields]
    decoded = ros_msgs.decode_pointcloud2(theirs)
    xyz = ros_msgs.pointcloud_xyz(decoded)
    finite = points[np.isfinite(points).all(axis=1)]
    np.testing.assert_array_equal(xyz, finite.astype(np.float32))
    assert ros_msgs.stamp_seconds(decoded) == pytest.approx(1712.000123, abs=1e-9) and decoded.header.frame_id == "velodyne"


@pytest.mark.parametrize("height", [0, 1])
def test_empty_and_all_nan_clouds_match_rclpy(height: int) -> None:
    points = np.zeros((0, 3)) if height == 0 else np.full((5, 3), np.nan)
    ours = ros_msgs.serialize(ros_msgs.make_pointcloud2(points, "base_link", 3.5, height=max(height, 1)))
    theirs = serialize_message(
        rclpy_cloud(points, [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4")], extra={}, point_step=12,
                    height=max(height, 1), row_padding=0, big_endian=False, frame_id="base_link", stamp=3.5)
    )  # fmt: skip
    assert_same_cdr(ours, theirs, ros_msgs.POINTCLOUD2)
    assert ros_msgs.pointcloud_xyz(ros_msgs.decode_pointcloud2(theirs)).shape == (0, 3)


def test_big_endian_cdr_encapsulation_reads_the_same_on_both_sides() -> None:
    points, extra = cloud_case(32, "velodyne_unaligned", nan_rows=3, seed=7)
    msg = ros_msgs.make_pointcloud2(points, "velodyne", 9.25, layout=VELODYNE, extra=extra, height=4)
    big = bytes(ros_msgs.TYPESTORE.serialize_cdr(msg, ros_msgs.POINTCLOUD2, little_endian=False))
    assert big[:2] == b"\x00\x00"  # CDR_BE
    rclpy_read = deserialize_message(big, PointCloud2)
    assert_same_cdr(ros_msgs.serialize(msg), serialize_message(rclpy_read), ros_msgs.POINTCLOUD2)
    np.testing.assert_array_equal(
        ros_msgs.pointcloud_xyz(ros_msgs.decode_pointcloud2(big)), ros_msgs.pointcloud_xyz(msg)
    )
    odom = ros_msgs.make_odometry(1.0, -2.0, 0.7, 0.3, 0.1, 0.2, stamp=4.5)
    big_odom = bytes(ros_msgs.TYPESTORE.serialize_cdr(odom, ros_msgs.ODOMETRY, little_endian=False))
    assert ros_msgs.odometry_pose(ros_msgs.decode_odometry(big_odom)) == pytest.approx(
        ros_msgs.odometry_pose(ros_msgs.decode_odometry(serialize_message(deserialize_message(big_odom, Odometry))))
    )


# ------------------------------------------------------------------------------- Odometry, Twist, poses


@pytest.mark.parametrize("yaw", [0.0, 0.4, -2.9, math.pi])
def test_odometry_bytes_match_rclpy(yaw: float) -> None:
    x, y, vx, vy, omega, stamp = 3.25, -1.5, 0.4, -0.2, 0.7, 123.456789
    ours = ros_msgs.serialize(
        ros_msgs.make_odometry(x, y, yaw, vx, vy, omega, frame_id="odom", child_frame_id="base_link", stamp=stamp)
    )
    msg = Odometry(header=rclpy_header("odom", stamp), child_frame_id="base_link")
    msg.pose.pose = Pose(position=Point(x=x, y=y, z=0.0), orientation=rclpy_quaternion(yaw))
    c, s = math.cos(yaw), math.sin(yaw)  # ROS keeps the twist in the body frame (REP 105)
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = c * vx + s * vy, -s * vx + c * vy
    msg.twist.twist.angular.z = omega
    theirs = serialize_message(msg)
    assert_same_cdr(ours, theirs, ros_msgs.ODOMETRY)
    pose = ros_msgs.odometry_pose(ros_msgs.decode_odometry(theirs))
    assert (pose.x, pose.y, pose.vx, pose.vy) == pytest.approx((x, y, vx, vy))
    assert math.isclose(math.cos(pose.yaw - yaw), 1.0)


@pytest.mark.parametrize("v,omega", [(0.0, 0.0), (0.5, -1.25), (-0.1, 3.0)])
def test_twist_bytes_match_rclpy(v: float, omega: float) -> None:
    theirs = Twist()
    theirs.linear.x, theirs.angular.z = v, omega
    assert ros_msgs.twist_cdr(v, omega) == serialize_message(theirs)  # no padding in a Twist: every byte equal
    assert ros_msgs.decode_twist(serialize_message(theirs)) == (v, omega)
    back = deserialize_message(ros_msgs.twist_cdr(v, omega), Twist)
    assert (back.linear.x, back.angular.z, back.linear.y, back.angular.x) == (v, omega, 0.0, 0.0)


def test_goal_pose_stamped_bytes_match_rclpy() -> None:
    ours = ros_msgs.pose_stamped_cdr(14.0, 13.5, 0.25, frame_id="map", stamp=7.5)
    theirs = serialize_message(
        PoseStamped(header=rclpy_header("map", 7.5), pose=Pose(position=Point(x=14.0, y=13.5), orientation=rclpy_quaternion(0.25)))
    )
    assert_same_cdr(ours, theirs, ros_msgs.POSE_STAMPED)
    assert ros_msgs.decode_pose_stamped(theirs) == pytest.approx((14.0, 13.5, 0.25, "map", 7.5))
    bare = serialize_message(PoseStamped(pose=Pose(position=Point(x=1.0, y=2.0), orientation=Quaternion(w=0.0))))
    assert ros_msgs.decode_pose_stamped(bare)[:3] == (1.0, 2.0, 0.0)  # a goal with no heading


def test_enemy_pose_array_from_rclpy_decodes() -> None:
    poses = [(3.0, 4.0, 1.2), (-2.5, 0.5, -3.0), (10.0, 10.0, 0.0)]
    msg = PoseArray(header=rclpy_header("odom", 42.25))
    msg.poses = [Pose(position=Point(x=x, y=y, z=0.9), orientation=rclpy_quaternion(yaw)) for x, y, yaw in poses]
    decoded, frame_id, stamp = ros_msgs.decode_pose_array(serialize_message(msg))
    np.testing.assert_allclose(decoded, poses, atol=1e-12)
    assert (frame_id, stamp) == ("odom", 42.25)
    empty, _, _ = ros_msgs.decode_pose_array(serialize_message(PoseArray()))
    assert empty.shape == (0, 3)
    msg.poses[1].position.x = float("nan")
    with pytest.raises(ValueError, match="PoseArray pose 1 holds non-finite"):
        ros_msgs.decode_pose_array(serialize_message(msg))
