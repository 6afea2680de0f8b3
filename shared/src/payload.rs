//! Shared-memory payloads and topic names.
//!
//! Every payload is `#[repr(C)]`, `Copy`, free of pointers, `ZeroCopySend` for iceoryx2 and
//! `bytemuck::Pod` (so that the recorder can log it byte for byte). Type names carry a version:
//! a client built against an older layout fails to connect instead of reading garbage. Change a
//! layout, bump its version.
//!
//! Conventions: quaternions are **w, x, y, z**, `world_from_sensor` (node samples) or
//! `world_from_segment` (skeleton), world frame ENU; positions in metres, ENU; times are
//! nanoseconds since the Unix epoch (`CLOCK_REALTIME`, comparable between processes).

use crate::body::{SEGMENT_COUNT, Segment};
use bytemuck::{Pod, Zeroable};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use std::fmt;
use std::net::{Ipv4Addr, SocketAddrV4};

/// Most nodes one service tracks, and so the capacity of the per-node arrays.
pub const MAX_NODES: usize = 32;

/// An IPv4 node address in shared memory.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeAddr.v1")]
pub struct NodeAddr {
    /// IPv4 address, in order: `[127, 0, 1, 3]` is 127.0.1.3.
    pub ip: [u8; 4],
    /// UDP port.
    pub port: u16,
    pub _pad: u16,
}

impl NodeAddr {
    pub const UNSET: NodeAddr = NodeAddr {
        ip: [0; 4],
        port: 0,
        _pad: 0,
    };
}

impl From<SocketAddrV4> for NodeAddr {
    fn from(a: SocketAddrV4) -> NodeAddr {
        NodeAddr {
            ip: a.ip().octets(),
            port: a.port(),
            _pad: 0,
        }
    }
}

impl From<NodeAddr> for SocketAddrV4 {
    fn from(a: NodeAddr) -> SocketAddrV4 {
        SocketAddrV4::new(Ipv4Addr::from(a.ip), a.port)
    }
}

impl fmt::Display for NodeAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        SocketAddrV4::from(*self).fmt(f)
    }
}

/// Bits of [`NodeSample::flags`].
pub mod sample_flags {
    /// `quat_wxyz` holds a quaternion from frame 0x59.
    pub const HAS_QUATERNION: u32 = 1 << 0;
    /// `acc_g` holds frame 0x51.
    pub const HAS_ACCELERATION: u32 = 1 << 1;
    /// `gyro_dps` holds frame 0x52.
    pub const HAS_ANGULAR_VELOCITY: u32 = 1 << 2;
    /// `euler_deg` holds frame 0x53.
    pub const HAS_EULER: u32 = 1 << 3;
    /// The sample came from a node in auto-send mode (not an answer to a query).
    pub const UNSOLICITED: u32 = 1 << 4;
    /// Replayed from a log, not received live.
    pub const REPLAYED: u32 = 1 << 5;
    /// The node returned the same sample as last time: the sensor had no new output yet. The
    /// values are valid but are not new motion (a rate of fresh samples leaves these out).
    pub const REPEAT: u32 = 1 << 6;
    /// `sensor_time_ms` holds the sensor's clock from frame 0x50.
    pub const HAS_TIME: u32 = 1 << 7;
}

/// One reply of one node, as the service received it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeSample.v2")]
pub struct NodeSample {
    /// The node (its address as the service sees it).
    pub addr: NodeAddr,
    /// Per-node sample counter, starting at 0 when the node joins the table; a gap means lost
    /// samples downstream of the service.
    pub sequence: u64,
    /// When the reply was received (ns since the Unix epoch).
    pub receive_time_ns: u64,
    /// `world_from_sensor`, **w, x, y, z**, ENU (frame 0x59).
    pub quat_wxyz: [f32; 4],
    /// Acceleration in the sensor frame, g (frame 0x51).
    pub acc_g: [f32; 3],
    /// Angular velocity in the sensor frame, deg/s (frame 0x52).
    pub gyro_dps: [f32; 3],
    /// Roll, pitch, yaw, deg, Z-Y-X (frame 0x53).
    pub euler_deg: [f32; 3],
    /// [`sample_flags`].
    pub flags: u32,
    /// Query-to-reply time, µs; 0 when unknown (auto-send).
    pub rtt_us: u32,
    /// Slot of the node in the service's inquiry table.
    pub slot: u16,
    pub _pad: u16,
    /// The sensor's clock when it took the sample (frame 0x50): milliseconds since midnight.
    pub sensor_time_ms: u32,
    pub _reserved: u32,
}

impl NodeSample {
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }

    /// The gyro's angular rate magnitude, rad/s, when the sample carries one.
    pub fn gyro_rate_rad_s(&self) -> Option<f64> {
        self.has(sample_flags::HAS_ANGULAR_VELOCITY).then(|| {
            let g = self.gyro_dps.map(f64::from);
            (g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
                .sqrt()
                .to_radians()
        })
    }
}

/// The node samples of one loop iteration, at most one batch per query tick. Several samples of
/// the same node appear in receive order.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeSamples.v2")]
pub struct NodeSamples {
    /// Batch counter of the publishing service.
    pub batch: u64,
    /// When the batch was published (ns since the Unix epoch).
    pub publish_time_ns: u64,
    /// Samples in use at the front of `samples` (at most 32).
    pub count: u32,
    pub _pad: u32,
    /// The samples, `count` of them, in receive order.
    pub samples: [NodeSample; MAX_NODES],
}

impl Default for NodeSamples {
    fn default() -> NodeSamples {
        NodeSamples::zeroed()
    }
}

impl NodeSamples {
    /// The filled part of the batch.
    pub fn as_slice(&self) -> &[NodeSample] {
        &self.samples[..(self.count as usize).min(MAX_NODES)]
    }

    /// Appends a sample; returns it back if the batch is full.
    pub fn push(&mut self, s: NodeSample) -> Result<(), NodeSample> {
        let n = self.count as usize;
        if n >= MAX_NODES {
            return Err(s);
        }
        self.samples[n] = s;
        self.count += 1;
        Ok(())
    }

    pub fn is_full(&self) -> bool {
        self.count as usize >= MAX_NODES
    }

    pub fn clear(&mut self) {
        self.count = 0;
    }
}

/// One segment of a skeleton frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.SegmentPose.v2")]
pub struct SegmentPose {
    /// `world_from_segment`, **w, x, y, z**, ENU: the node's orientation with its strapping,
    /// smoothed and drift corrected by the service unless those are turned off; the thigh and
    /// shank of a pinned foot turned to keep it where it stands.
    pub orientation_wxyz: [f32; 4],
    /// Segment origin (proximal joint), metres, ENU.
    pub position_m: [f32; 3],
    /// The node the orientation comes from; unset when none is bound.
    pub source: NodeAddr,
    /// Age of the node sample the orientation comes from, µs at the frame time.
    pub data_age_us: u32,
    /// 1 when the orientation comes from a live node sample, 0 when held at the T-pose.
    pub valid: u8,
    /// 1 when the sample is older than [`STALE_AFTER_US`]: the node has gone quiet and the
    /// segment holds its last orientation, which is not current motion.
    pub stale: u8,
    pub _pad: [u8; 2],
}

/// A segment whose sample is older than this is marked stale (at 200 Hz a sample is at most
/// about 5 ms old, plus a few lost exchanges).
pub const STALE_AFTER_US: u32 = 50_000;

/// The 17-segment skeleton, once per query cycle after calibration.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.SkeletonFrame.v4")]
pub struct SkeletonFrame {
    /// Frame counter, from 0 when the service starts; a gap means lost frames.
    pub frame: u64,
    /// Frame time (ns since the Unix epoch).
    pub time_ns: u64,
    /// Id of the calibration in force (its creation time in ms since the Unix epoch).
    pub calibration_id: u64,
    /// Body height of the calibration, metres.
    pub body_height_m: f32,
    /// Direction the subject faced in the calibration's T-pose, degrees counter-clockwise from
    /// north: a viewer turns the skeleton by minus this to show it from the front.
    pub heading_deg: f32,
    /// The root (pelvis origin, mid-hip) in the world, metres, ENU: carried by the stance
    /// foot's leg chain from where tracking started (x = y = 0 on the floor), so the body walks
    /// through the room; equals `segments[Pelvis].position_m`.
    pub root_position_m: [f32; 3],
    /// Height (world z) of the floor the feet stand on, metres, learned from the feet.
    pub floor_m: f32,
    /// Feet on the floor: bit 0 left, bit 1 right ([`contact`]).
    pub contacts: u8,
    /// What the root estimate is doing: [`root_phase`].
    pub root_phase: u8,
    pub _pad: [u8; 2],
    /// Segments in [`Segment`] id order.
    pub segments: [SegmentPose; SEGMENT_COUNT],
}

impl Default for SkeletonFrame {
    fn default() -> SkeletonFrame {
        SkeletonFrame::zeroed()
    }
}

/// Bits of [`SkeletonFrame::contacts`].
pub mod contact {
    pub const LEFT_FOOT: u8 = 1;
    pub const RIGHT_FOOT: u8 = 1 << 1;
}

/// Values of [`SkeletonFrame::root_phase`].
pub mod root_phase {
    /// No estimate (no calibration yet, or both legs without nodes): the pelvis stands at its
    /// standing height above the start point.
    pub const PINNED: u8 = 0;
    /// On the floor, the pelvis not moving horizontally.
    pub const STANDING: u8 = 1;
    /// On the floor, moving.
    pub const WALKING: u8 = 2;
    /// On the floor, the pelvis well below its standing height (crouch, squat, sitting).
    pub const CROUCH: u8 = 3;
    /// Both feet off the floor (a jump): a ballistic estimate.
    pub const FLIGHT: u8 = 4;
}

/// A skeleton frame turned so that the subject faces north (`+y`, ENU): every segment's
/// origin and `world_from_segment` rotated by minus the calibration heading. What a file or
/// an avatar shows, where the subject should face forward whichever way they stood.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FacingPose {
    pub origins: [nalgebra::Point3<f64>; SEGMENT_COUNT],
    pub world_from_segment: [crate::math::Rotation; SEGMENT_COUNT],
}

impl FacingPose {
    pub fn origin(&self, s: Segment) -> nalgebra::Point3<f64> {
        self.origins[s.index()]
    }

    pub fn rotation(&self, s: Segment) -> crate::math::Rotation {
        self.world_from_segment[s.index()]
    }
}

impl SkeletonFrame {
    pub fn segment(&self, s: Segment) -> &SegmentPose {
        &self.segments[s.index()]
    }

    /// The frame turned by minus its heading ([`FacingPose`]).
    pub fn facing_north(&self) -> FacingPose {
        let face = crate::math::yaw_rotation(-f64::from(self.heading_deg).to_radians());
        let mut pose = FacingPose {
            origins: [nalgebra::Point3::origin(); SEGMENT_COUNT],
            world_from_segment: [crate::math::Rotation::identity(); SEGMENT_COUNT],
        };
        for (i, s) in self.segments.iter().enumerate() {
            let o = s.position_m.map(f64::from);
            pose.origins[i] = nalgebra::Point3::from(face * nalgebra::Vector3::from(o));
            pose.world_from_segment[i] = face * crate::math::quat_from_wxyz_f32(s.orientation_wxyz);
        }
        pose
    }
}

/// Kinds of [`TableEvent`].
pub mod table_event {
    /// A node answered a probe and entered the inquiry table.
    pub const ADDED: u8 = 1;
    /// A node was silent for longer than the stale time and left the table.
    pub const REMOVED: u8 = 2;
}

/// A change of the inquiry table.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.TableEvent.v1")]
pub struct TableEvent {
    /// When the table changed.
    pub time_ns: u64,
    /// The node that joined or left.
    pub addr: NodeAddr,
    /// Nodes in the table after the change.
    pub table_size: u32,
    /// Its slot in the inquiry table.
    pub slot: u16,
    /// [`table_event`].
    pub kind: u8,
    pub _pad: u8,
}

/// Operations of [`NodeCommand`].
pub mod node_op {
    /// Write RSW / RRATE / BAUD (those selected by `set`), optionally save; read back.
    pub const CONFIGURE: u8 = 1;
    /// Zero the sensor's yaw (CALSW 4).
    pub const ZERO_YAW: u8 = 2;
    /// Blink the node's LED for `identify_s` seconds (a node-level command of the firmware).
    pub const IDENTIFY: u8 = 3;
    /// Read RSW, RRATE and BAUD back.
    pub const READ: u8 = 4;
}

/// Bits of [`NodeCommand::set`].
pub mod node_set {
    pub const FRAMES: u8 = 1 << 0;
    pub const RATE: u8 = 1 << 1;
    pub const BAUD: u8 = 1 << 2;
}

/// A request to the service's node-control service (`<prefix>/nodes/control`): only the
/// service talks to nodes, so a tool asks it to.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeCommand.v1")]
pub struct NodeCommand {
    /// The node, or [`NodeAddr::UNSET`] for every node in the table.
    pub target: NodeAddr,
    /// [`node_op`].
    pub op: u8,
    /// [`node_set`]: which of `rsw`, `rrate`, `baud` to write.
    pub set: u8,
    /// 1: save the settings to the sensor's flash after writing them.
    pub save: u8,
    /// [`node_op::IDENTIFY`]: seconds to blink.
    pub identify_s: u8,
    /// RSW register value (frames output), RRATE code, BAUD code.
    pub rsw: u16,
    /// RRATE code (0x0B: 200 Hz; see the JY901 protocol).
    pub rrate: u16,
    /// BAUD code (6: 115200).
    pub baud: u16,
    pub _pad: u16,
}

/// What one node made of a [`NodeCommand`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeResult.v1")]
pub struct NodeResult {
    /// The node.
    pub addr: NodeAddr,
    /// 1 done and confirmed (read back), 0 not.
    pub ok: u8,
    pub _pad: [u8; 3],
    /// The registers as read back (RSW, RRATE code, BAUD code); 0 when not read.
    pub rsw: u16,
    /// RRATE code read back.
    pub rrate: u16,
    /// BAUD code read back.
    pub baud: u16,
    pub _pad2: u16,
    /// Why it failed, or a note; UTF-8, zero padded.
    pub reason: [u8; 100],
}

impl Default for NodeResult {
    fn default() -> NodeResult {
        NodeResult::zeroed()
    }
}

/// The service's answer to a [`NodeCommand`]: one result per node concerned.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeCommandResponse.v1")]
pub struct NodeCommandResponse {
    /// Results in use at the front of `results`.
    pub count: u32,
    /// 1: the request itself was refused (`message` says why), nothing was sent.
    pub refused: u32,
    /// Why the request was refused, UTF-8, zero padded.
    pub message: [u8; 120],
    /// One per node concerned, `count` of them.
    pub results: [NodeResult; MAX_NODES],
}

impl Default for NodeCommandResponse {
    fn default() -> NodeCommandResponse {
        NodeCommandResponse::zeroed()
    }
}

/// Copies `text` into a zero-padded byte field, cut at a character boundary that fits.
pub fn put_text(field: &mut [u8], text: &str) {
    field.fill(0);
    let mut n = text.len().min(field.len());
    while !text.is_char_boundary(n) {
        n -= 1;
    }
    field[..n].copy_from_slice(&text.as_bytes()[..n]);
}

/// The text of a zero-padded byte field.
pub fn get_text(field: &[u8]) -> String {
    let end = field.iter().position(|&c| c == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end]).into_owned()
}

impl NodeResult {
    pub fn reason(&self) -> String {
        get_text(&self.reason)
    }
}

impl NodeCommandResponse {
    pub fn results(&self) -> &[NodeResult] {
        &self.results[..(self.count as usize).min(MAX_NODES)]
    }

    pub fn message(&self) -> String {
        get_text(&self.message)
    }
}

/// Per-node figures of one statistics period.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeStats.v2")]
pub struct NodeStats {
    /// The node.
    pub addr: NodeAddr,
    /// Queries sent since the node joined.
    pub queries: u64,
    /// Replies (samples) received since the node joined.
    pub replies: u64,
    /// Frames from this node the decoder rejected since it joined.
    pub rejected_frames: u64,
    /// Samples per second over the last period (repeats included).
    pub rate_hz: f32,
    /// New samples per second over the last period: replies that carried a sample the node
    /// had not sent before (the rate of real data).
    pub fresh_hz: f32,
    /// Share of the period's samples that were repeats, 0..1.
    pub repeat_ratio: f32,
    /// The sensor's output rate as the service knows it (register RRATE read back at join,
    /// else measured from the fresh samples), Hz; 0 when not known yet.
    pub sensor_hz: f32,
    /// How often the service asks this node, Hz (queries over the last period).
    pub query_hz: f32,
    /// Share of the period's queries that got no reply, 0..1.
    pub loss: f32,
    /// Median query-to-reply time of the period, µs.
    pub rtt_p50_us: f32,
    /// 99th percentile query-to-reply time of the period, µs.
    pub rtt_p99_us: f32,
    /// Time since the node's last reply, ms.
    pub silent_ms: f32,
    /// Its slot in the inquiry table.
    pub slot: u16,
    /// Segment bound by the calibration in force, or 255.
    pub segment: u8,
    pub _pad: u8,
}

/// What the service measured over the last second.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.Statistics.v3")]
pub struct Statistics {
    /// End of the period.
    pub time_ns: u64,
    /// Length of the period these figures cover, ns.
    pub period_ns: u64,
    /// Datagrams from addresses not in the table (spoofed, stray, or probe answers).
    pub unknown_sender: u64,
    /// Datagrams that held no valid frame.
    pub malformed: u64,
    /// Node samples published since start.
    pub published_samples: u64,
    /// Skeleton frames published since start.
    pub published_skeletons: u64,
    /// Query-loop period: median, 99th percentile and maximum over the period, µs.
    pub loop_period_p50_us: f32,
    /// 99th percentile of the query loop period, µs.
    pub loop_period_p99_us: f32,
    /// Longest query loop period, µs.
    pub loop_period_max_us: f32,
    /// Nominal loop period, µs (0 for strategies without a fixed period).
    pub loop_interval_us: f32,
    /// Id of the calibration in force, 0 when none.
    pub calibration_id: u64,
    /// Nodes in use at the front of `nodes`.
    pub count: u32,
    /// Query strategy: 0 round-robin, 1 in-flight, 2 passive, 3 sequential, 4 adaptive.
    pub strategy: u32,
    /// Queries the loop allows on the air at once now (sequential 1; adaptive: the window it
    /// measured best or is measuring; 0 for the others).
    pub query_window: u32,
    pub _pad: u32,
    /// Per-node figures, `count` of them.
    pub nodes: [NodeStats; MAX_NODES],
}

impl Default for Statistics {
    fn default() -> Statistics {
        Statistics::zeroed()
    }
}

impl Statistics {
    pub fn nodes(&self) -> &[NodeStats] {
        &self.nodes[..(self.count as usize).min(MAX_NODES)]
    }
}

/// One binding of a calibration request.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.Binding.v1")]
pub struct Binding {
    /// The node.
    pub addr: NodeAddr,
    /// `segment_from_sensor`, **w, x, y, z**.
    pub segment_from_sensor_wxyz: [f32; 4],
    /// [`Segment`] id.
    pub segment: u8,
    pub _pad: [u8; 3],
}

/// A calibration sent to the running service (request-response).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.CalibrationRequest.v1")]
pub struct CalibrationRequest {
    /// When the calibration was made (ms since the Unix epoch); the service answers with the id it got.
    pub created_unix_ms: u64,
    /// The subject's body height, metres (segment lengths scale with it).
    pub body_height_m: f32,
    /// Direction the subject faced in the T-pose, degrees counter-clockwise from north.
    pub heading_deg: f32,
    /// Bindings in use at the front of `bindings`.
    pub count: u32,
    /// Model id, UTF-8, zero padded.
    pub model_id: [u8; 60],
    /// One per node, `count` of them.
    pub bindings: [Binding; MAX_NODES],
}

impl Default for CalibrationRequest {
    fn default() -> CalibrationRequest {
        CalibrationRequest::zeroed()
    }
}

/// The service's answer to a [`CalibrationRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.CalibrationResponse.v1")]
pub struct CalibrationResponse {
    /// Id the calibration got when accepted, 0 when rejected.
    pub calibration_id: u64,
    /// 1 accepted, 0 rejected.
    pub accepted: u32,
    /// Reason of a rejection (or a note), UTF-8, zero padded.
    pub reason: [u8; 244],
}

impl Default for CalibrationResponse {
    fn default() -> CalibrationResponse {
        CalibrationResponse::zeroed()
    }
}

impl CalibrationResponse {
    pub fn new(accepted: bool, calibration_id: u64, reason: &str) -> CalibrationResponse {
        let mut r = CalibrationResponse {
            calibration_id,
            accepted: u32::from(accepted),
            ..CalibrationResponse::default()
        };
        // Cut at a character boundary that fits.
        let mut n = reason.len().min(r.reason.len());
        while !reason.is_char_boundary(n) {
            n -= 1;
        }
        r.reason[..n].copy_from_slice(&reason.as_bytes()[..n]);
        r
    }

    pub fn reason(&self) -> String {
        let end = self
            .reason
            .iter()
            .position(|&c| c == 0)
            .unwrap_or(self.reason.len());
        String::from_utf8_lossy(&self.reason[..end]).into_owned()
    }
}

/// States of a [`CalibrationPrompt`].
pub mod prompt_state {
    /// The subject is asked to take the pose.
    pub const WAITING: u8 = 1;
    /// The subject holds still in the pose; `progress` grows to 1.
    pub const HOLDING: u8 = 2;
    /// The pose was captured.
    pub const CAPTURED: u8 = 3;
    /// The calibration is finished (accepted or written).
    pub const DONE: u8 = 4;
    /// The calibration gave up.
    pub const FAILED: u8 = 5;
}

/// The [`CalibrationPrompt::pose`] of the walk that binding from motion records
/// (`flextrack-calib run --from-motion`): walk about, arms swinging, with a few turns;
/// `progress` is the share of the walk recorded so far.
pub const WALK_PROMPT_POSE: u8 = 64;

/// What the calibration tool is waiting for, published whenever it changes (so that a virtual
/// performer, or a display, can follow).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.CalibrationPrompt.v1")]
pub struct CalibrationPrompt {
    /// Increases with every prompt.
    pub seq: u64,
    /// When the prompt was published.
    pub time_ns: u64,
    /// Hold progress, 0..1.
    pub progress: f32,
    /// Pose index in the procedure and number of poses.
    pub step: u16,
    /// Number of poses in the procedure.
    pub steps: u16,
    /// Pose id ([`crate::pose::Gesture::id`]: 0 T-pose, 1 upper limbs, 2 left leg,
    /// 3 right leg, 4 arms down, 5 bow, 6 left-leg-reach, 7 right-leg-bow;
    /// [`WALK_PROMPT_POSE`] (64): walk about).
    pub pose: u8,
    /// [`prompt_state`].
    pub state: u8,
    /// 1 for the first time a pose is asked for, 2 and more for repeats.
    pub attempt: u8,
    pub _pad: u8,
    pub _reserved: u32,
}

/// Most joints a retargeted rig frame carries.
pub const MAX_RIG_JOINTS: usize = 128;

/// One frame of the retargeted rig (`flextrack-retarget --live`): every joint's local rotation
/// in the rig file's own axes, in the rig file's joint order (clients read the joint names from
/// the same rig file).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.RigFrame.v1")]
pub struct RigFrame {
    /// Frame counter.
    pub frame: u64,
    /// Time of the skeleton frame it was made from.
    pub time_ns: u64,
    /// Joints in use at the front of `local_wxyz` (the rig's joints in file order).
    pub count: u32,
    pub _pad: u32,
    /// Root position, rig units, rig axes.
    pub root_position: [f32; 3],
    pub _pad2: f32,
    /// `parent_from_joint`, **w, x, y, z**, rig axes.
    pub local_wxyz: [[f32; 4]; MAX_RIG_JOINTS],
}

impl Default for RigFrame {
    fn default() -> RigFrame {
        RigFrame::zeroed()
    }
}

/// Names of every iceoryx2 service flextrack opens, under one prefix so that parallel tests and
/// several installations never cross-talk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    prefix: String,
}

impl Default for Topics {
    fn default() -> Topics {
        Topics::new(Topics::DEFAULT_PREFIX)
    }
}

impl Topics {
    pub const DEFAULT_PREFIX: &'static str = "flextrack";

    pub fn new(prefix: &str) -> Topics {
        Topics {
            prefix: prefix.trim_end_matches('/').to_owned(),
        }
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Publish-subscribe [`NodeSamples`], and the event service of the same name.
    pub fn node_samples(&self) -> String {
        format!("{}/nodes/samples", self.prefix)
    }

    /// Publish-subscribe [`SkeletonFrame`], and the event service of the same name.
    pub fn skeleton(&self) -> String {
        format!("{}/skeleton", self.prefix)
    }

    /// Publish-subscribe inquiry-table changes.
    pub fn table_events(&self) -> String {
        format!("{}/nodes/events", self.prefix)
    }

    /// Publish-subscribe service statistics, 1 Hz.
    pub fn statistics(&self) -> String {
        format!("{}/stats", self.prefix)
    }

    /// Request-response [`NodeCommand`] -> [`NodeCommandResponse`]: configure, zero or
    /// identify nodes through the service.
    pub fn node_control(&self) -> String {
        format!("{}/nodes/control", self.prefix)
    }

    /// Request-response: a new calibration for the running service.
    pub fn calibration(&self) -> String {
        format!("{}/calibration", self.prefix)
    }

    /// Publish-subscribe [`CalibrationRequest`]: the calibration in force, republished by the
    /// service whenever it changes (history 1: a late subscriber gets the current one).
    pub fn calibration_current(&self) -> String {
        format!("{}/calibration/current", self.prefix)
    }

    /// Publish-subscribe [`RigFrame`]: the retargeted rig, from `flextrack-retarget --live`.
    pub fn rig(&self) -> String {
        format!("{}/rig", self.prefix)
    }

    /// Publish-subscribe: the calibration tool's prompts (which pose it waits for).
    pub fn calibration_prompts(&self) -> String {
        format!("{}/calibration/prompts", self.prefix)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_are_versioned() {
        // SAFETY-free: type_name is an unsafe fn only because iceoryx2 trusts its result.
        #[allow(unsafe_code)]
        let names = unsafe {
            [
                NodeSample::type_name(),
                NodeSamples::type_name(),
                SkeletonFrame::type_name(),
            ]
        };
        assert_eq!(
            names,
            [
                "flextrack.NodeSample.v2",
                "flextrack.NodeSamples.v2",
                "flextrack.SkeletonFrame.v4"
            ]
        );
    }

    #[test]
    fn batch_holds_at_least_32_nodes() {
        let mut b = NodeSamples::default();
        for i in 0..MAX_NODES {
            assert!(
                b.push(NodeSample {
                    slot: i as u16,
                    ..NodeSample::default()
                })
                .is_ok()
            );
        }
        assert!(b.is_full());
        assert!(b.push(NodeSample::default()).is_err());
        assert_eq!(b.as_slice().len(), 32);
    }

    #[test]
    fn addresses_round_trip() {
        let a: SocketAddrV4 = "127.0.1.3:9250".parse().expect("addr");
        let n = NodeAddr::from(a);
        assert_eq!(SocketAddrV4::from(n), a);
        assert_eq!(n.to_string(), "127.0.1.3:9250");
    }

    #[test]
    fn topics_share_one_prefix() {
        let t = Topics::new("test-42/");
        assert_eq!(t.node_samples(), "test-42/nodes/samples");
        assert!(t.skeleton().starts_with("test-42/"));
    }
}
