"""Typed, versioned messages: ROS 2 types as CDR through rosbags' typestore, plus Celebi's own.

Every payload on the wire is the CDR serialisation of a ROS 2 message, so the bytes a Zenoh
subscriber receives are the bytes the recorder writes into the bag and any ROS 2 tool can read
them. Standard types are used wherever one fits (``sensor_msgs/msg/JointState``,
``PointCloud2``, ``Image``, ``trajectory_msgs/msg/JointTrajectory``, ``tf2_msgs/msg/TFMessage``,
``geometry_msgs`` poses); the rest are the ``celebi_msgs`` definitions in ``agents/transport/msg/*.msg``,
registered into the same typestore. Each Celebi message carries ``version`` (its ``VERSION``
constant); a receiver refuses a message whose version it does not speak.
"""

from __future__ import annotations

import time
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from celebi.errors import CelebiError

MSG_DIR = Path(__file__).with_name("msg")
PACKAGE = "celebi_msgs"


class T:
    """Every message type on Celebi's wire, by one name each: Celebi's own (``agents/transport/msg``)
    and the ROS 2 types it uses. Code names a type only through this table (keys.toml's types are
    checked against it, tests/agents/test_messages.py)."""

    CALIBRATION_IMAGE = "celebi_msgs/msg/CalibrationImage"
    CAPTURE = "celebi_msgs/msg/Capture"
    CAPTURE_REQUEST = "celebi_msgs/msg/CaptureRequest"
    EXECUTE_ACK = "celebi_msgs/msg/ExecuteAck"
    EXECUTE_PROGRESS = "celebi_msgs/msg/ExecuteProgress"
    EXECUTE_REQUEST = "celebi_msgs/msg/ExecuteRequest"
    EXECUTE_RESULT = "celebi_msgs/msg/ExecuteResult"
    FEATURES = "celebi_msgs/msg/Features"
    METRICS = "celebi_msgs/msg/Metrics"
    RESERVATION = "celebi_msgs/msg/Reservation"
    RESERVE_REQUEST = "celebi_msgs/msg/ReserveRequest"
    ROBOT_STATUS = "celebi_msgs/msg/RobotStatus"
    SKILL_PARAMS = "celebi_msgs/msg/SkillParams"
    STOP_REQUEST = "celebi_msgs/msg/StopRequest"
    DURATION = "builtin_interfaces/msg/Duration"
    TIME = "builtin_interfaces/msg/Time"
    POINT = "geometry_msgs/msg/Point"
    POSE = "geometry_msgs/msg/Pose"
    POSE_ARRAY = "geometry_msgs/msg/PoseArray"
    POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
    QUATERNION = "geometry_msgs/msg/Quaternion"
    TRANSFORM = "geometry_msgs/msg/Transform"
    TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
    VECTOR3 = "geometry_msgs/msg/Vector3"
    CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
    IMAGE = "sensor_msgs/msg/Image"
    JOINT_STATE = "sensor_msgs/msg/JointState"
    POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
    POINT_FIELD = "sensor_msgs/msg/PointField"
    HEADER = "std_msgs/msg/Header"
    STRING = "std_msgs/msg/String"
    TF_MESSAGE = "tf2_msgs/msg/TFMessage"
    JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
    JOINT_TRAJECTORY_POINT = "trajectory_msgs/msg/JointTrajectoryPoint"


class MessageError(CelebiError, ValueError):
    """A payload that is not the expected message (wrong type, bytes or version)."""


@cache
def typestore():
    """The ROS 2 Humble typestore with every ``celebi_msgs`` type registered."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for path in sorted(MSG_DIR.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{PACKAGE}/msg/{path.stem}"))
    ts.register(types)
    return ts


def generate_codecs(msgtypes) -> int:
    """Generate now the CDR codecs of ``msgtypes`` and of every type they contain; returns how many
    types that is. rosbags generates a type's (de)serialisers on its first use and compiles them
    (`compile` of generated source: one C call that holds the GIL throughout, milliseconds per type);
    a serving thread meeting a type for the first time stalled the 500 Hz publisher for up to 3 ms
    waiting for the GIL (measured with py-spy). An agent calls this before its real-time threads start."""
    ts, seen, todo = typestore(), set(), [t for t in msgtypes if t]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        ts.get_msgdef(name)
        for _, (node, detail) in ts.fielddefs[name][1]:
            while node in (Nodetype.ARRAY, Nodetype.SEQUENCE):  # (element desc, length)
                node, detail = detail[0]
            if node == Nodetype.NAME:
                todo.append(detail)
    return len(seen)


def msg_class(msgtype: str):
    """The message class of ``msgtype`` (e.g. ``sensor_msgs/msg/JointState``)."""
    try:
        return typestore().types[msgtype]
    except KeyError:
        raise MessageError(f"unknown message type {msgtype!r}") from None


def make(msgtype: str, **fields):
    """A message of ``msgtype``. A field not given gets its zero value, as ROS 2 message constructors
    do (0, "", False, empty sequences, zero nested messages); Celebi messages get their ``version``."""
    cls = msg_class(msgtype)
    if "version" in cls.__dataclass_fields__ and "version" not in fields:
        fields["version"] = cls.VERSION
    for name, (node, desc) in typestore().fielddefs[msgtype][1]:
        if name not in fields:
            fields[name] = _zero(node, desc)
    return cls(**fields)


_NUMPY = {"float64": "f8", "float32": "f4", "bool": "?", "byte": "u1", "char": "u1", "octet": "u1",
          **{f"{s}int{b}": f"{'u' if s else 'i'}{b // 8}" for s in ("", "u") for b in (8, 16, 32, 64)}}


def _zero(node, desc):
    """The zero value of a field of rosbags' field definition ``(node, desc)``."""
    if node == Nodetype.NAME:
        return make(desc)
    if node == Nodetype.BASE:
        kind = desc[0]
        if kind in ("string", "wstring"):
            return ""
        return False if kind == "bool" else 0.0 if "float" in kind else 0
    (inner, inner_desc), length = desc  # ARRAY (fixed length) or SEQUENCE (length 0)
    n = length if node == Nodetype.ARRAY else 0
    if inner == Nodetype.BASE and inner_desc[0] in _NUMPY:
        return np.zeros(n, dtype=_NUMPY[inner_desc[0]])
    return [_zero(inner, inner_desc) for _ in range(n)]


def serialize(msg) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes | bytearray | memoryview, msgtype: str, check_version: bool = True):
    """The message of ``msgtype`` in ``data``; raises `MessageError` on bad bytes or a foreign version."""
    try:
        msg = typestore().deserialize_cdr(bytes(data), msgtype)
    except Exception as e:  # rosbags raises assorted errors on malformed CDR
        raise MessageError(f"payload is not a valid {msgtype}: {e}") from e
    if check_version:
        check_version_of(msg)
    return msg


def check_version_of(msg) -> None:
    """Raise `MessageError` unless a Celebi message carries the version this code speaks."""
    if hasattr(type(msg), "VERSION") and hasattr(msg, "version") and msg.version != type(msg).VERSION:
        raise MessageError(
            f"{msg.__msgtype__} version {msg.version} is not supported (this agent speaks "
            f"version {type(msg).VERSION})"
        )


# ------------------------------------------------------------------------- common building blocks


def stamp(t_s: float | None = None):
    """``builtin_interfaces/msg/Time`` for ``t_s`` (default: now, host clock)."""
    t_ns = int((time.time() if t_s is None else t_s) * 1e9)
    return msg_class(T.TIME)(sec=t_ns // 10**9, nanosec=t_ns % 10**9)


def stamp_s(t) -> float:
    return t.sec + t.nanosec * 1e-9


def header(frame_id: str = "", t_s: float | None = None):
    return msg_class(T.HEADER)(stamp=stamp(t_s), frame_id=frame_id)


def pose_msg(matrix: np.ndarray):
    """``geometry_msgs/msg/Pose`` of a 4×4 homogeneous transform."""
    from scipy.spatial.transform import Rotation

    M = np.asarray(matrix, dtype=float)
    qx, qy, qz, qw = Rotation.from_matrix(M[:3, :3]).as_quat()
    return msg_class(T.POSE)(
        position=msg_class(T.POINT)(x=M[0, 3], y=M[1, 3], z=M[2, 3]),
        orientation=msg_class(T.QUATERNION)(x=qx, y=qy, z=qz, w=qw),
    )


QUATERNION_NORM_TOLERANCE = 1e-2  # a unit quaternion as a sender rounds it; anything else is not a rotation


def pose_matrix(pose, what: str = "pose") -> np.ndarray:
    """4×4 homogeneous transform of a ``geometry_msgs/msg/Pose``; a position that is not finite or an
    orientation that is not a unit quaternion (zero, NaN, far from norm 1) is a `MessageError` naming
    ``what``."""
    from scipy.spatial.transform import Rotation

    q, p = pose.orientation, pose.position
    values = np.array([q.x, q.y, q.z, q.w, p.x, p.y, p.z], dtype=float)
    if not np.all(np.isfinite(values)):
        raise MessageError(f"{what} must be finite, got position ({p.x}, {p.y}, {p.z}), "
                           f"orientation ({q.x}, {q.y}, {q.z}, {q.w})")
    norm = float(np.linalg.norm(values[:4]))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise MessageError(f"{what}.orientation must be a unit quaternion (norm 1 ± "
                           f"{QUATERNION_NORM_TOLERANCE:g}), got norm {norm:.6g}")
    M = np.eye(4)
    M[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    M[:3, 3] = (pose.position.x, pose.position.y, pose.position.z)
    return M


def transform_stamped(parent: str, child: str, matrix: np.ndarray, t_s: float | None = None):
    """``geometry_msgs/msg/TransformStamped`` parent ← child."""
    p = pose_msg(matrix)
    return msg_class(T.TRANSFORM_STAMPED)(
        header=header(parent, t_s),
        child_frame_id=child,
        transform=msg_class(T.TRANSFORM)(
            translation=msg_class(T.VECTOR3)(x=p.position.x, y=p.position.y, z=p.position.z),
            rotation=p.orientation,
        ),
    )


def transform_matrix(transform, what: str = "transform") -> np.ndarray:
    """4×4 homogeneous transform of a ``geometry_msgs/msg/Transform`` (`transform_stamped`'s inverse),
    validated as `pose_matrix` validates a pose."""
    t = transform.translation
    pose = msg_class(T.POSE)(position=msg_class(T.POINT)(x=t.x, y=t.y, z=t.z), orientation=transform.rotation)
    return pose_matrix(pose, what)


def tf_message(transforms: list):
    return make(T.TF_MESSAGE, transforms=transforms)


def point_cloud(points: np.ndarray, frame_id: str, t_s: float | None = None):
    """``sensor_msgs/msg/PointCloud2`` of (N, 3) float32 xyz points."""
    xyz = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    PointField = msg_class(T.POINT_FIELD)
    fields = [
        PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, n in enumerate("xyz")
    ]
    return make(
        T.POINT_CLOUD2,
        header=header(frame_id, t_s),
        height=1,
        width=len(xyz),
        fields=fields,
        is_bigendian=False,
        point_step=12,
        row_step=12 * len(xyz),
        data=xyz.view(np.uint8).reshape(-1),
        is_dense=True,
    )


def cloud_points(msg) -> np.ndarray:
    """(N, 3) float32 points of a PointCloud2 written by `point_cloud`."""
    names = [f.name for f in msg.fields[:3]]
    if names != ["x", "y", "z"] or msg.point_step != 12:
        raise MessageError(f"point cloud must be packed float32 x, y, z; got fields {names}")
    return np.frombuffer(bytes(msg.data), dtype=np.float32).reshape(-1, 3)


def height_image(heights: np.ndarray, t_s: float | None = None):
    """``sensor_msgs/msg/Image`` (32FC1, frame ``container``) of a height map indexed [ix, iy]:
    row = iy, column = ix, so the image shows the container from above with x to the right."""
    h = np.ascontiguousarray(np.asarray(heights, dtype=np.float32).T)
    ny, nx = h.shape
    return make(
        T.IMAGE,
        header=header("container", t_s),
        height=ny,
        width=nx,
        encoding="32FC1",
        is_bigendian=0,
        step=4 * nx,
        data=h.view(np.uint8).reshape(-1),
    )


def image_heights(msg) -> np.ndarray:
    """The [ix, iy] height map of an image written by `height_image`."""
    if msg.encoding != "32FC1":
        raise MessageError(f"height map image must be 32FC1, got {msg.encoding!r}")
    return np.frombuffer(bytes(msg.data), dtype=np.float32).reshape(msg.height, msg.width).T.astype(float)


def mono_image(pixels: np.ndarray, frame_id: str, t_s: float | None = None):
    """``sensor_msgs/msg/Image`` (mono8) of a grey image (H, W) uint8."""
    px = np.ascontiguousarray(np.asarray(pixels, dtype=np.uint8))
    h, w = px.shape
    return make(T.IMAGE, header=header(frame_id, t_s), height=h, width=w, encoding="mono8", is_bigendian=0,
                step=w, data=px.reshape(-1))


def image_pixels(msg) -> np.ndarray:
    """The (H, W) uint8 array of a mono8 image written by `mono_image`."""
    if msg.encoding != "mono8" or msg.step != msg.width or len(msg.data) != msg.height * msg.width:
        raise MessageError(f"image must be mono8 of {msg.height}×{msg.width} with step {msg.width}, got "
                           f"{msg.encoding!r}, step {msg.step}, {len(msg.data)} bytes")
    return np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.width).copy()


def camera_info(intrinsics, frame_id: str, t_s: float | None = None):
    """``sensor_msgs/msg/CameraInfo`` of `hw.protocols.CameraIntrinsics` (plumb_bob distortion)."""
    k = intrinsics
    K = np.array([k.fx_px, 0.0, k.cx_px, 0.0, k.fy_px, k.cy_px, 0.0, 0.0, 1.0])
    P = np.array([k.fx_px, 0.0, k.cx_px, 0.0, 0.0, k.fy_px, k.cy_px, 0.0, 0.0, 0.0, 1.0, 0.0])
    return make(T.CAMERA_INFO, header=header(frame_id, t_s), height=k.height_px, width=k.width_px,
                distortion_model="plumb_bob", d=np.asarray(k.distortion, dtype=float), k=K,
                r=np.eye(3).reshape(-1), p=P)


def info_intrinsics(msg):
    """`hw.protocols.CameraIntrinsics` of a ``CameraInfo``."""
    from hw.protocols import CameraIntrinsics

    K = np.asarray(msg.k, dtype=float)
    if not (np.all(np.isfinite(K)) and K[0] > 0 and K[4] > 0 and msg.width > 0 and msg.height > 0):
        raise MessageError(f"camera info must have positive focal lengths and size, got k={K.tolist()}, "
                           f"{msg.width}×{msg.height}")
    return CameraIntrinsics(float(K[0]), float(K[4]), float(K[2]), float(K[5]), int(msg.width),
                            int(msg.height), tuple(float(x) for x in msg.d))


def features_msg(features, kind: str):
    """``celebi_msgs/msg/Features`` of an `ExcavationFeatures` / `LevellingFeatures`."""
    d = features.to_dict()
    flags = [k for k, v in d.items() if isinstance(v, bool)]
    names = [k for k in d if k not in flags]
    values = np.array([np.nan if d[k] is None else float(d[k]) for k in names], dtype=float)
    return make(
        T.FEATURES,
        kind=kind,
        names=names,
        values=values,
        flag_names=flags,
        flags=np.array([d[k] for k in flags], dtype=bool),
    )


def no_features(kind: str):
    """An empty ``celebi_msgs/msg/Features`` (e.g. the target features where there is no target)."""
    return make(
        T.FEATURES,
        kind=kind,
        names=[],
        values=np.zeros(0),
        flag_names=[],
        flags=np.zeros(0, dtype=bool),
    )


def features_dict(msg) -> dict:
    """The features of a ``celebi_msgs/msg/Features`` as a JSON-ready dict (NaN → None)."""
    out: dict = {n: (None if np.isnan(v) else float(v)) for n, v in zip(msg.names, msg.values, strict=True)}
    out.update({n: bool(f) for n, f in zip(msg.flag_names, msg.flags, strict=True)})
    return out


# ------------------------------------------------------------------------- fast streams

_PROBE_STAMP = (1_234_567_891, 987_654_321)  # a header stamp no real message carries


class CdrTemplate:
    """The CDR bytes of a message whose layout is fixed (same strings, same array lengths), with its
    header stamp and some float64 fields patched in place: the very bytes `serialize` gives for
    the same values, without building and serialising a message per sample (500 Hz streams).

    ``msg`` carries `probe_header` and, in each named slot, distinct probe values (``slots``:
    name → those values); their offsets are found in its bytes.
    """

    def __init__(self, msg, slots: dict[str, np.ndarray]):
        self._buf = bytearray(serialize(msg))
        raw = bytes(self._buf)
        self._stamps = _offsets(raw, np.array(_PROBE_STAMP, dtype="<u4").tobytes(), "header stamp")
        self._slots = {}
        for name, values in slots.items():
            probe = np.ascontiguousarray(values, dtype="<f8")
            (offset,) = _offsets(raw, probe.tobytes(), name, once=True)
            self._slots[name] = (offset, probe.size)

    def encode(self, t_s: float, **values) -> bytes:
        """The message's bytes with every header stamp at ``t_s`` and the named slots' values."""
        t_ns = int(t_s * 1e9)
        stamp = np.array([t_ns // 10**9, t_ns % 10**9], dtype="<i4").tobytes()
        for off in self._stamps:
            self._buf[off : off + 8] = stamp
        for name, value in values.items():
            off, n = self._slots[name]
            v = np.ascontiguousarray(value, dtype="<f8")
            if v.size != n:
                raise MessageError(f"{name} must have {n} values, got {v.size}")
            self._buf[off : off + 8 * n] = v.tobytes()
        return bytes(self._buf)


def probe_header(frame_id: str):
    """A header whose stamp `CdrTemplate` finds and patches."""
    t = msg_class(T.TIME)(sec=_PROBE_STAMP[0], nanosec=_PROBE_STAMP[1])
    return msg_class(T.HEADER)(stamp=t, frame_id=frame_id)


def _offsets(raw: bytes, probe: bytes, what: str, once: bool = False) -> list[int]:
    found, at = [], raw.find(probe)
    while at >= 0:
        found.append(at)
        at = raw.find(probe, at + 1)
    if not found or (once and len(found) > 1):
        need = "once" if once else "at least once"
        raise MessageError(f"{what}: the probe occurs {len(found)} times in the template, needed {need}")
    return found


def joint_state_template(names: list[str], frame_id: str = "base") -> CdrTemplate:
    """``sensor_msgs/msg/JointState`` of ``names`` with slots ``position`` and ``velocity`` (no effort)."""
    n = len(names)
    pos, vel = np.linspace(1.1, 1.9, n) + 0.123456789, np.linspace(2.1, 2.9, n) + 0.987654321
    msg = make(
        T.JOINT_STATE,
        header=probe_header(frame_id),
        name=list(names),
        position=pos,
        velocity=vel,
        effort=np.zeros(0),
    )
    return CdrTemplate(msg, {"position": pos, "velocity": vel})


def transform_template(parent: str, child: str) -> CdrTemplate:
    """``tf2_msgs/msg/TFMessage`` of one transform parent ← child with slots ``translation`` (x, y, z)
    and ``rotation`` (quaternion x, y, z, w)."""
    t, r = np.array([0.3141592, 0.2718281, 0.1414213]), np.array([0.5772156, 0.6180339, 0.7071067, 0.8660254])
    tf = msg_class(T.TRANSFORM_STAMPED)(
        header=probe_header(parent),
        child_frame_id=child,
        transform=msg_class(T.TRANSFORM)(
            translation=msg_class(T.VECTOR3)(x=t[0], y=t[1], z=t[2]),
            rotation=msg_class(T.QUATERNION)(x=r[0], y=r[1], z=r[2], w=r[3]),
        ),
    )
    return CdrTemplate(tf_message([tf]), {"translation": t, "rotation": r})
