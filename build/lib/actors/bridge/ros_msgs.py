"""ROS 2 messages the bridge reads and writes, as CDR bytes (SPEC section 6).

``zenoh-bridge-ros2dds`` carries each ROS 2 message as its CDR serialization (4-byte encapsulation header,
then the payload). This module turns those bytes into numpy arrays and plain tuples, and back:

- ``sensor_msgs/msg/PointCloud2`` -> ``(N, 3) float32`` points, decoded through each field's name, offset and
  datatype, the point and row steps, the cloud's height and its endianness (never assuming packed x, y, z);
- ``nav_msgs/msg/Odometry`` -> ``(x, y, yaw, vx, vy)`` in the odometry (map) frame;
- ``geometry_msgs/msg/Twist`` <-> ``(v, omega)``;
- ``geometry_msgs/msg/PoseStamped`` (a goal, as RViz's "2D Goal Pose" publishes it) <-> ``(x, y, yaw)``;
- ``geometry_msgs/msg/PoseArray`` (the enemies, over the rclpy transport) -> ``(M, 3)`` x, y, yaw.

The encoders (``make_pointcloud2``, ``make_odometry``, ``twist_cdr``, ``pose_stamped_cdr``) exist for tests and the simulated robot.
Serialization is rosbags' typestore; the message layouts are the same in every ROS 2 distribution since
Foxy, so one store (Humble) serves them all. Malformed input raises ``ValueError`` with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
"""The rosbags typestore used for every (de)serialization here."""

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"

_T = TYPESTORE.types
PointField = _T["sensor_msgs/msg/PointField"]

# sensor_msgs/PointField datatype constants -> numpy scalar kinds (byte order is added per cloud).
POINTFIELD_DTYPES: dict[int, str] = {
    PointField.INT8: "i1",
    PointField.UINT8: "u1",
    PointField.INT16: "i2",
    PointField.UINT16: "u2",
    PointField.INT32: "i4",
    PointField.UINT32: "u4",
    PointField.FLOAT32: "f4",
    PointField.FLOAT64: "f8",
}
_DATATYPE_OF_KIND = {kind: code for code, kind in POINTFIELD_DTYPES.items()}


class OdometryPose(NamedTuple):
    """Planar pose and velocity from an Odometry message, all in the odometry (map) frame."""

    x: float
    y: float
    yaw: float
    vx: float
    vy: float


def deserialize(raw: bytes | bytearray | memoryview, typename: str) -> Any:
    """Decode CDR bytes into a rosbags message of ``typename``; anything malformed raises ValueError."""
    try:
        return TYPESTORE.deserialize_cdr(bytes(raw), typename)
    except Exception as exc:  # rosbags raises SerdeError, struct.error, TypeError... depending on the damage
        raise ValueError(f"malformed {typename} CDR: {exc}") from exc


def serialize(msg: Any) -> bytes:
    """Encode a rosbags message as little-endian CDR bytes (what ROS 2 nodes publish by default)."""
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def decode_pointcloud2(raw: bytes | bytearray | memoryview) -> Any:
    """CDR bytes -> rosbags ``sensor_msgs/msg/PointCloud2``."""
    return deserialize(raw, POINTCLOUD2)


def decode_odometry(raw: bytes | bytearray | memoryview) -> Any:
    """CDR bytes -> rosbags ``nav_msgs/msg/Odometry``."""
    return deserialize(raw, ODOMETRY)


def decode_twist(raw: bytes | bytearray | memoryview) -> tuple[float, float]:
    """CDR bytes of a ``geometry_msgs/msg/Twist`` -> ``(v, omega)`` = (linear.x, angular.z)."""
    msg = deserialize(raw, TWIST)
    return float(msg.linear.x), float(msg.angular.z)


def pointcloud_dtype(msg: Any) -> np.dtype:
    """The numpy structured dtype of one point of ``msg``: every field at its offset, itemsize point_step.

    Fields with ``count > 1`` become sub-arrays. Raises ValueError for an unknown datatype, a field that
    does not fit inside ``point_step``, or a repeated field name.
    """
    order = ">" if msg.is_bigendian else "<"
    point_step = int(msg.point_step)
    if point_step <= 0:
        raise ValueError(f"PointCloud2 point_step must be positive, got {point_step}")
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    for field in msg.fields:
        kind = POINTFIELD_DTYPES.get(int(field.datatype))
        if kind is None:
            raise ValueError(f"PointCloud2 field {field.name!r} has unknown datatype {field.datatype}")
        if field.name in names:
            raise ValueError(f"PointCloud2 field {field.name!r} appears twice")
        count = max(int(field.count), 1)  # count 0 is written by some drivers and means 1
        scalar = np.dtype(order + kind)
        if field.offset < 0 or field.offset + scalar.itemsize * count > point_step:
            raise ValueError(
                f"PointCloud2 field {field.name!r} (offset {field.offset}, {count} x {scalar.itemsize} B) "
                f"does not fit in point_step {point_step}"
            )
        names.append(field.name)
        formats.append(scalar if count == 1 else (scalar, (count,)))
        offsets.append(int(field.offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def pointcloud_array(msg: Any) -> np.ndarray:
    """A structured ``(height, width)`` view of the cloud's bytes, one record per point (no copy).

    Honours ``row_step`` (rows may carry trailing padding) and ``is_bigendian``. Raises ValueError when
    the layout is inconsistent or ``data`` is too short for ``height`` rows.
    """
    dtype = pointcloud_dtype(msg)
    height, width, row_step = int(msg.height), int(msg.width), int(msg.row_step)
    raw = msg.data
    data = np.frombuffer(raw, np.uint8) if isinstance(raw, (bytes, bytearray, memoryview)) else np.asarray(raw, np.uint8)
    if height < 0 or width < 0:
        raise ValueError(f"PointCloud2 has negative size {height} x {width}")
    if height == 0 or width == 0:
        return np.empty((height, width), dtype=dtype)
    if row_step < width * dtype.itemsize:
        raise ValueError(f"PointCloud2 row_step {row_step} < width {width} x point_step {dtype.itemsize}")
    needed = (height - 1) * row_step + width * dtype.itemsize
    if data.size < needed:
        raise ValueError(f"PointCloud2 data holds {data.size} bytes, the layout needs {needed}")
    return np.ndarray(
        shape=(height, width), dtype=dtype, buffer=data, offset=0, strides=(row_step, dtype.itemsize)
    )


def pointcloud_xyz(msg: Any) -> np.ndarray:
    """The cloud's points as an ``(N, 3) float32`` array in the cloud's frame; non-finite points dropped.

    x, y and z may have any numeric datatype, offset and order among other fields (intensity, ring, ...);
    organized clouds (height > 1) are flattened row by row.
    """
    names = {field.name for field in msg.fields}
    missing = [axis for axis in "xyz" if axis not in names]
    if missing:
        raise ValueError(f"PointCloud2 has no field(s) {missing}; fields: {sorted(names)}")
    records = pointcloud_array(msg).reshape(-1)
    xyz = np.empty((records.size, 3), dtype=np.float32)
    for column, axis in enumerate("xyz"):
        values = records[axis]
        xyz[:, column] = values[:, 0] if values.ndim == 2 else values  # a sub-array field: its first element
    return xyz[np.isfinite(xyz).all(axis=1)]


def _stamp(stamp: float) -> Any:
    sec = math.floor(stamp)
    nanosec = min(round((stamp - sec) * 1e9), 999_999_999)
    return _T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(nanosec))


def _header(frame_id: str, stamp: float) -> Any:
    return _T["std_msgs/msg/Header"](stamp=_stamp(stamp), frame_id=frame_id)


def stamp_seconds(msg: Any) -> float:
    """A message's ``header.stamp`` in seconds."""
    return float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)


def make_pointcloud2(
    points: np.ndarray,
    frame_id: str = "base_link",
    stamp: float = 0.0,
    *,
    layout: Sequence[tuple[str, int, str]] | None = None,
    extra: Mapping[str, np.ndarray] | None = None,
    point_step: int | None = None,
    height: int = 1,
    row_padding: int = 0,
    big_endian: bool = False,
) -> Any:
    """Build a rosbags ``PointCloud2`` from ``(N, 3)`` points (for tests and the simulated robot).

    ``layout`` lists ``(name, offset, numpy kind)`` per field, e.g. ``[("intensity", 0, "f4"), ("x", 4, "f8"),
    ...]``; the default is packed float32 x, y, z at offsets 0, 4, 8. Fields other than x, y, z take their
    values from ``extra[name]`` (zeros when absent). ``point_step`` defaults to the end of the last field
    (larger values pad each point); ``height > 1`` makes an organized cloud of ``N / height`` columns and
    ``row_padding`` appends that many bytes to each row.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got shape {points.shape}")
    if layout is None:
        layout = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4")]
    if height < 1 or points.shape[0] % height:
        raise ValueError(f"{points.shape[0]} points do not fill {height} rows")
    width = points.shape[0] // height
    order = ">" if big_endian else "<"
    unknown = [kind for _, _, kind in layout if np.dtype(kind).str[1:] not in _DATATYPE_OF_KIND]
    if unknown:
        raise ValueError(f"layout kinds {unknown} have no PointField datatype; use one of {sorted(_DATATYPE_OF_KIND)}")
    end = max(offset + np.dtype(kind).itemsize for _, offset, kind in layout)
    step = end if point_step is None else point_step
    dtype = np.dtype(
        {
            "names": [name for name, _, _ in layout],
            "formats": [order + kind for _, _, kind in layout],
            "offsets": [offset for _, offset, _ in layout],
            "itemsize": step,
        }
    )
    row_step = width * step + row_padding
    buffer = np.zeros(height * row_step, dtype=np.uint8)
    records = np.ndarray(shape=(height, width), dtype=dtype, buffer=buffer, strides=(row_step, step))
    extra = extra or {}
    for name, _, _ in layout:
        if name in ("x", "y", "z"):
            records[name] = points[:, "xyz".index(name)].reshape(height, width)
        elif name in extra:
            records[name] = np.asarray(extra[name]).reshape(height, width)
    fields = [
        PointField(name=name, offset=offset, datatype=_DATATYPE_OF_KIND[np.dtype(kind).str[1:]], count=1)
        for name, offset, kind in layout
    ]
    return _T[POINTCLOUD2](
        header=_header(frame_id, stamp),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=big_endian,
        point_step=step,
        row_step=row_step,
        data=buffer,
        is_dense=bool(np.isfinite(points).all()),
    )


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about z) of a quaternion, in (-pi, pi]; roll and pitch are ignored."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def odometry_pose(msg: Any) -> OdometryPose:
    """``nav_msgs/Odometry`` -> ``(x, y, yaw, vx, vy)`` in the odometry frame.

    By ROS convention (REP 105 / nav_msgs) the twist is expressed in ``child_frame_id`` (the robot body);
    it is rotated by the yaw into the odometry frame so (vx, vy) match the 2D world's velocity convention.
    Raises ValueError for a non-finite pose or a zero quaternion.
    """
    position = msg.pose.pose.position
    q = msg.pose.pose.orientation
    linear = msg.twist.twist.linear
    values = [position.x, position.y, q.x, q.y, q.z, q.w, linear.x, linear.y]
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"Odometry holds non-finite values: {values}")
    if q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w < 1e-12:
        raise ValueError("Odometry orientation is a zero quaternion")
    yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
    c, s = math.cos(yaw), math.sin(yaw)
    vx = c * linear.x - s * linear.y
    vy = s * linear.x + c * linear.y
    return OdometryPose(float(position.x), float(position.y), yaw, vx, vy)


def make_odometry(
    x: float,
    y: float,
    yaw: float,
    vx: float = 0.0,
    vy: float = 0.0,
    omega: float = 0.0,
    *,
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
    stamp: float = 0.0,
) -> Any:
    """Build a rosbags ``Odometry`` (for the simulated robot); (vx, vy) are given in the odometry frame.

    The velocity is stored in the body frame as ROS expects, so ``odometry_pose`` returns it unchanged.
    """
    vec3, point = _T["geometry_msgs/msg/Vector3"], _T["geometry_msgs/msg/Point"]
    c, s = math.cos(yaw), math.sin(yaw)
    pose = _T["geometry_msgs/msg/Pose"](
        position=point(x=float(x), y=float(y), z=0.0),
        orientation=_T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )
    twist = _T["geometry_msgs/msg/Twist"](
        linear=vec3(x=c * vx + s * vy, y=-s * vx + c * vy, z=0.0), angular=vec3(x=0.0, y=0.0, z=float(omega))
    )
    return _T[ODOMETRY](
        header=_header(frame_id, stamp),
        child_frame_id=child_frame_id,
        pose=_T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=_T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )


def make_twist(v: float, omega: float) -> Any:
    """A rosbags ``Twist`` with forward speed ``v`` (linear.x, m/s) and yaw rate ``omega`` (angular.z, rad/s)."""
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise ValueError(f"Twist needs finite values, got v={v}, omega={omega}")
    vec3 = _T["geometry_msgs/msg/Vector3"]
    return _T[TWIST](linear=vec3(x=float(v), y=0.0, z=0.0), angular=vec3(x=0.0, y=0.0, z=float(omega)))


def twist_cdr(v: float, omega: float) -> bytes:
    """CDR bytes of a ``geometry_msgs/msg/Twist`` command ``(v, omega)``, ready to publish."""
    return serialize(make_twist(v, omega))


class StampedPose(NamedTuple):
    """A planar pose from a ``PoseStamped`` and its header."""

    x: float
    y: float
    yaw: float
    frame_id: str
    stamp: float


def _planar(pose: Any, what: str) -> tuple[float, float, float]:
    position, q = pose.position, pose.orientation
    values = [position.x, position.y, q.x, q.y, q.z, q.w]
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{what} holds non-finite values: {values}")
    if q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w < 1e-12:
        return float(position.x), float(position.y), 0.0  # a bare position: no heading
    return float(position.x), float(position.y), yaw_from_quaternion(q.x, q.y, q.z, q.w)


def decode_pose_stamped(raw: bytes | bytearray | memoryview) -> StampedPose:
    """CDR bytes of a ``geometry_msgs/msg/PoseStamped`` -> planar ``(x, y, yaw, frame_id, stamp)``; ValueError
    if not finite."""
    msg = deserialize(raw, POSE_STAMPED)
    return StampedPose(*_planar(msg.pose, "PoseStamped"), msg.header.frame_id, stamp_seconds(msg))


def decode_pose_array(raw: bytes | bytearray | memoryview) -> tuple[np.ndarray, str, float]:
    """CDR bytes of a ``geometry_msgs/msg/PoseArray`` -> ``((M, 3) x, y, yaw, frame_id, stamp)``; ValueError
    if any pose is not finite (a zero quaternion gives yaw 0)."""
    msg = deserialize(raw, POSE_ARRAY)
    poses = np.array([_planar(pose, f"PoseArray pose {i}") for i, pose in enumerate(msg.poses)], dtype=float)
    return poses.reshape(-1, 3), msg.header.frame_id, stamp_seconds(msg)


def pose_stamped_cdr(x: float, y: float, yaw: float = 0.0, *, frame_id: str = "odom", stamp: float = 0.0) -> bytes:
    """CDR bytes of a ``geometry_msgs/msg/PoseStamped`` at ``(x, y)`` with heading ``yaw`` (a goal)."""
    pose = _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=_T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )
    return serialize(_T[POSE_STAMPED](header=_header(frame_id, stamp), pose=pose))
