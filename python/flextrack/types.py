"""ctypes mirrors of flextrack's shared-memory payloads (repr(C), little-endian).

Each class names its iceoryx2 type (``type_name()``), which must match the Rust side's
``#[type_name]`` exactly, version included. ``tests/test_layouts.py`` checks every size,
alignment and field offset against ``docs/payload-layouts.txt``, the listing the Rust tests pin.

Quaternions are w, x, y, z; the world frame is East-North-Up; times are nanoseconds since the
Unix epoch unless named otherwise (see docs/topics.md).
"""

import ctypes

MAX_NODES = 64
MAX_ACTORS = 4
SEGMENT_COUNT = 17
MAX_RIG_JOINTS = 128

SEGMENTS = (
    "Pelvis", "Sternum", "Head",
    "LeftShoulder", "LeftUpperArm", "LeftForearm", "LeftHand",
    "RightShoulder", "RightUpperArm", "RightForearm", "RightHand",
    "LeftUpperLeg", "LeftLowerLeg", "LeftFoot",
    "RightUpperLeg", "RightLowerLeg", "RightFoot",
)

# NodeSample.flags
HAS_QUATERNION = 1 << 0
HAS_ACCELERATION = 1 << 1
HAS_ANGULAR_VELOCITY = 1 << 2
HAS_EULER = 1 << 3
UNSOLICITED = 1 << 4
REPLAYED = 1 << 5
REPEAT = 1 << 6
HAS_TIME = 1 << 7

# TableEvent.kind
ADDED = 1
REMOVED = 2
REFUSED = 3  # a SlimeVR tracker that is not accepted (named once, never answered)
USER_ACTION = 4  # a SlimeVR tracker's button; TableEvent.detail is the action
NO_SLOT = 0xFFFF

f32 = ctypes.c_float
u8 = ctypes.c_uint8
u16 = ctypes.c_uint16
i16 = ctypes.c_int16
u32 = ctypes.c_uint32
u64 = ctypes.c_uint64


class _Payload(ctypes.Structure):
    TYPE_NAME = ""

    @classmethod
    def type_name(cls) -> str:
        return cls.TYPE_NAME


def _text(field) -> str:
    raw = bytes(field)
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


NODE_KIND_JY901 = 0
NODE_KIND_SLIMEVR = 1


class NodeAddr(_Payload):
    """A JY901 node's IPv4 address and port, or (kind 1) a SlimeVR tracker's MAC (ip, then
    port big-endian) and sensor id."""

    TYPE_NAME = "flextrack.NodeAddr.v2"
    _fields_ = [("ip", u8 * 4), ("port", u16), ("kind", u8), ("sensor", u8)]

    def __str__(self) -> str:
        if self.kind == NODE_KIND_SLIMEVR:
            mac = list(self.ip) + [self.port >> 8, self.port & 0xFF]
            return "%s/%d" % (":".join("%02X" % b for b in mac), self.sensor)
        return "%d.%d.%d.%d:%d" % (*self.ip, self.port)


class NodeSample(_Payload):
    TYPE_NAME = "flextrack.NodeSample.v3"
    _fields_ = [
        ("addr", NodeAddr),
        ("sequence", u64),
        ("receive_time_ns", u64),
        ("quat_wxyz", f32 * 4),
        ("acc_g", f32 * 3),
        ("gyro_dps", f32 * 3),
        ("euler_deg", f32 * 3),
        ("flags", u32),
        ("rtt_us", u32),
        ("slot", u16),
        ("_pad", u16),
        ("sensor_time_ms", u32),
        ("cycle", u32),
        ("sample_time_ns", u64),
    ]

    def has(self, flag: int) -> bool:
        return bool(self.flags & flag)


class NodeSamples(_Payload):
    TYPE_NAME = "flextrack.NodeSamples.v3"
    _fields_ = [
        ("batch", u64),
        ("publish_time_ns", u64),
        ("count", u32),
        ("_pad", u32),
        ("samples", NodeSample * MAX_NODES),
    ]

    def __iter__(self):
        return iter(self.samples[: min(self.count, MAX_NODES)])


class SegmentPose(_Payload):
    TYPE_NAME = "flextrack.SegmentPose.v2"
    _fields_ = [
        ("orientation_wxyz", f32 * 4),
        ("position_m", f32 * 3),
        ("source", NodeAddr),
        ("data_age_us", u32),
        ("valid", u8),
        ("stale", u8),
        ("_pad", u8 * 2),
    ]


class SkeletonFrame(_Payload):
    TYPE_NAME = "flextrack.SkeletonFrame.v5"
    _fields_ = [
        ("frame", u64),
        ("time_ns", u64),
        ("calibration_id", u64),
        ("body_height_m", f32),
        ("heading_deg", f32),
        ("root_position_m", f32 * 3),
        ("floor_m", f32),
        ("contacts", u8),
        ("root_phase", u8),
        ("actor", u8),  # 0-based; each actor's frames on their own topic
        ("_pad", u8),
        ("segments", SegmentPose * SEGMENT_COUNT),
    ]

    def segment(self, name: str) -> SegmentPose:
        return self.segments[SEGMENTS.index(name)]


class TableEvent(_Payload):
    TYPE_NAME = "flextrack.TableEvent.v3"
    _fields_ = [
        ("time_ns", u64),
        ("addr", NodeAddr),
        ("table_size", u32),
        ("slot", u16),
        ("kind", u8),
        ("detail", u8),
        ("actor", u8),  # under the calibration in force; 255 not bound
        ("_pad", u8 * 7),
    ]


class DeviceInfo(_Payload):
    TYPE_NAME = "flextrack.DeviceInfo.v1"
    _fields_ = [
        ("firmware", u8 * 24),
        ("board", u8),
        ("imu", u8),
        ("mcu", u8),
        ("battery_pct", u8),
        ("rssi_dbm", ctypes.c_int8),
        ("protocol_version", u8),
        ("_pad", u8 * 2),
    ]


class NodeStats(_Payload):
    TYPE_NAME = "flextrack.NodeStats.v5"
    _fields_ = [
        ("addr", NodeAddr),
        ("queries", u64),
        ("replies", u64),
        ("rejected_frames", u64),
        ("cycles_lost", u64),
        ("cycles_recovered", u64),
        ("duplicates", u64),
        ("ring_refused", u64),
        ("rate_hz", f32),
        ("fresh_hz", f32),
        ("repeat_ratio", f32),
        ("sensor_hz", f32),
        ("query_hz", f32),
        ("loss", f32),
        ("rtt_p50_us", f32),
        ("rtt_p99_us", f32),
        ("silent_ms", f32),
        ("slot", u16),
        ("segment", u8),
        ("protocol", u8),
        ("actor", u8),  # 255 when not bound
        ("_pad", u8 * 7),
        ("device", DeviceInfo),
    ]


class Statistics(_Payload):
    TYPE_NAME = "flextrack.Statistics.v6"
    _fields_ = [
        ("time_ns", u64),
        ("period_ns", u64),
        ("unknown_sender", u64),
        ("malformed", u64),
        ("published_samples", u64),
        ("published_skeletons", u64),
        ("loop_period_p50_us", f32),
        ("loop_period_p99_us", f32),
        ("loop_period_max_us", f32),
        ("loop_interval_us", f32),
        ("calibration_id", u64),
        ("count", u32),
        ("strategy", u32),
        ("query_window", u32),
        ("_pad", u32),
        ("nodes", NodeStats * MAX_NODES),
    ]

    def node_stats(self):
        return self.nodes[: min(self.count, MAX_NODES)]


class Binding(_Payload):
    TYPE_NAME = "flextrack.Binding.v2"
    _fields_ = [
        ("addr", NodeAddr),
        ("segment_from_sensor_wxyz", f32 * 4),
        ("segment", u8),
        ("actor", u8),
        ("_pad", u8 * 2),
    ]


class ActorBody(_Payload):
    TYPE_NAME = "flextrack.ActorBody.v1"
    _fields_ = [("body_height_m", f32), ("heading_deg", f32)]


class CalibrationRequest(_Payload):
    TYPE_NAME = "flextrack.CalibrationRequest.v4"
    _fields_ = [
        ("created_unix_ms", u64),
        ("request_id", u64),
        ("deadline_ns", u64),
        ("actor_count", u32),
        ("count", u32),
        ("actors", ActorBody * MAX_ACTORS),
        ("model_id", u8 * 60),
        ("bindings", Binding * MAX_NODES),
        ("_pad", u32),
    ]


class CalibrationResponse(_Payload):
    TYPE_NAME = "flextrack.CalibrationResponse.v2"
    _fields_ = [
        ("calibration_id", u64),
        ("request_id", u64),
        ("accepted", u32),
        ("reason", u8 * 244),
    ]

    def reason_text(self) -> str:
        return _text(self.reason)


class CalibrationPrompt(_Payload):
    TYPE_NAME = "flextrack.CalibrationPrompt.v2"
    _fields_ = [
        ("seq", u64),
        ("time_ns", u64),
        ("progress", f32),
        ("step", u16),
        ("steps", u16),
        ("pose", u8),
        ("state", u8),
        ("attempt", u8),
        ("actor", u8),  # 0-based, or 255: every actor
        ("turn_deg", i16),  # turn on the spot by this much before the pose
        ("_reserved", u16),
    ]


class RigFrame(_Payload):
    TYPE_NAME = "flextrack.RigFrame.v1"
    _fields_ = [
        ("frame", u64),
        ("time_ns", u64),
        ("count", u32),
        ("_pad", u32),
        ("root_position", f32 * 3),
        ("_pad2", f32),
        ("local_wxyz", (f32 * 4) * MAX_RIG_JOINTS),
    ]


class NodeCommand(_Payload):
    TYPE_NAME = "flextrack.NodeCommand.v2"
    _fields_ = [
        ("request_id", u64),
        ("deadline_ns", u64),
        ("target", NodeAddr),
        ("op", u8),
        ("set", u8),
        ("save", u8),
        ("identify_s", u8),
        ("rsw", u16),
        ("rrate", u16),
        ("baud", u16),
        ("_pad", u16),
        ("_reserved", u32),
    ]


class NodeResult(_Payload):
    TYPE_NAME = "flextrack.NodeResult.v2"
    _fields_ = [
        ("addr", NodeAddr),
        ("ok", u8),
        ("_pad", u8 * 3),
        ("rsw", u16),
        ("rrate", u16),
        ("baud", u16),
        ("_pad2", u16),
        ("reason", u8 * 220),
    ]


class NodeCommandResponse(_Payload):
    TYPE_NAME = "flextrack.NodeCommandResponse.v3"
    _fields_ = [
        ("request_id", u64),
        ("count", u32),
        ("refused", u32),
        ("message", u8 * 120),
        ("results", NodeResult * MAX_NODES),
    ]


MAX_LISTED_TAKES = 16


class TakeRequest(_Payload):
    TYPE_NAME = "flextrack.TakeRequest.v1"
    _fields_ = [
        ("request_id", u64),
        ("deadline_ns", u64),
        ("op", u8),
        ("_pad", u8 * 7),
        ("name", u8 * 48),
    ]


class TakeEntry(_Payload):
    TYPE_NAME = "flextrack.TakeEntry.v1"
    _fields_ = [
        ("start_ns", u64),
        ("duration_ns", u64),
        ("frames", u64),
        ("recording", u8),
        ("_pad", u8 * 7),
        ("name", u8 * 56),
        ("timecode", u8 * 16),
    ]


class TakeResponse(_Payload):
    TYPE_NAME = "flextrack.TakeResponse.v1"
    _fields_ = [
        ("request_id", u64),
        ("refused", u32),
        ("count", u32),
        ("message", u8 * 240),
        ("takes", TakeEntry * MAX_LISTED_TAKES),
    ]


ALL = (
    NodeAddr, NodeSample, NodeSamples, SegmentPose, SkeletonFrame, TableEvent, DeviceInfo, NodeStats,
    Statistics, Binding, ActorBody, CalibrationRequest, CalibrationResponse, CalibrationPrompt, RigFrame,
    NodeCommand, NodeResult, NodeCommandResponse, TakeRequest, TakeEntry, TakeResponse,
)
