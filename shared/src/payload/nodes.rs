//! The inquiry table and its nodes: table events, node-control requests and answers, the
//! 1 Hz statistics.

use super::*;
use bytemuck::{Pod, Zeroable};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Kinds of [`TableEvent`].
pub mod table_event {
    /// A node answered a probe and entered the inquiry table.
    pub const ADDED: u8 = 1;
    /// A node was silent for longer than the stale time and left the table.
    pub const REMOVED: u8 = 2;
    /// A SlimeVR tracker that is not accepted (`--slimevr-accept`) sent a handshake: named once,
    /// never answered (`addr`: its MAC, sensor 0; `slot` 0xFFFF).
    pub const REFUSED: u8 = 3;
    /// A SlimeVR tracker's user action (its button: `detail` is the action, 2 full reset, 3
    /// yaw reset, 4 mounting reset, 5 pause; `addr` its sensor 0, `slot` 0xFFFF):
    /// `flextrack-calib reset --on-tracker-action` runs a reset on the resets.
    pub const USER_ACTION: u8 = 4;
}

/// `TableEvent::slot` of an event that names no slot (refused, user action).
pub const NO_SLOT: u16 = 0xFFFF;

/// A change of the inquiry table.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.TableEvent.v3")]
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
    /// [`table_event::USER_ACTION`]: the action; 0 otherwise. (v1: padding.)
    pub detail: u8,
    /// The actor the node is bound to under the calibration in force (0-based), 255 when it
    /// is not bound (or no calibration is in force). (v2 had no actor.)
    pub actor: u8,
    pub _pad: [u8; 7],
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
    /// Let the SlimeVR tracker whose MAC the target names (`NodeAddr::slimevr(mac, 0)`) join
    /// from its next handshake (`flextrack-nodes accept MAC`).
    pub const ACCEPT_SLIMEVR: u8 = 5;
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
#[type_name("flextrack.NodeCommand.v2")]
pub struct NodeCommand {
    /// Unique per request (`Ticket`): the answer carries it back, and a client takes only
    /// the answer with its own id.
    pub request_id: u64,
    /// When the client stops waiting (ns since the Unix epoch; 0: it did not say): a request
    /// the service takes up after it is dropped, not carried out.
    pub deadline_ns: u64,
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
    pub _reserved: u32,
}

/// What one node made of a [`NodeCommand`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeResult.v2")]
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
    pub reason: [u8; 220],
}

impl Default for NodeResult {
    fn default() -> NodeResult {
        NodeResult::zeroed()
    }
}

/// The service's answer to a [`NodeCommand`]: one result per node concerned.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeCommandResponse.v3")]
pub struct NodeCommandResponse {
    /// The [`NodeCommand::request_id`] this answers.
    pub request_id: u64,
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

/// Writes `text` into a fixed text field, NUL-terminated (the validators refuse a field
/// without its NUL). A text that does not fit is cut at a character boundary and ends in
/// "..." so that a reader sees it was cut.
pub fn put_text(field: &mut [u8], text: &str) {
    field.fill(0);
    let Some(room) = field.len().checked_sub(1) else {
        return;
    };
    if text.len() <= room {
        field[..text.len()].copy_from_slice(text.as_bytes());
        return;
    }
    let mut n = room.saturating_sub(3);
    while !text.is_char_boundary(n) {
        n -= 1;
    }
    field[..n].copy_from_slice(&text.as_bytes()[..n]);
    let dots = (room - n).min(3);
    field[n..n + dots].fill(b'.');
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
#[type_name("flextrack.NodeStats.v5")]
pub struct NodeStats {
    /// The node.
    pub addr: NodeAddr,
    /// Queries sent since the node joined.
    pub queries: u64,
    /// Replies (samples) received since the node joined.
    pub replies: u64,
    /// Frames from this node the decoder rejected since it joined.
    pub rejected_frames: u64,
    /// Protocol-2 nodes (the ring), since the node joined: sensor cycles the node's ring
    /// overwrote before they were asked for, lost for good (counted exactly).
    pub cycles_lost: u64,
    /// Cycles that arrived only because the ring kept them: completed before an exchange with
    /// the node that was lost (the one-shot protocol loses these).
    pub cycles_recovered: u64,
    /// Cycles received a second time and dropped (each is published once).
    pub duplicates: u64,
    /// Ring replies refused whole (malformed, or counters the node could not have sent).
    pub ring_refused: u64,
    /// Samples per second over the last period (repeats included).
    pub rate_hz: f32,
    /// New samples per second over the last period: replies that carried a sample the node
    /// had not sent before (the rate of real data; for protocol-2 nodes, the sensor cycles
    /// delivered per second).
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
    /// What the node speaks: 0 not known yet, 1 the one-byte query (the latest cycle),
    /// 2 the ring query (every cycle), 3 SlimeVR (it pushes; never queried).
    pub protocol: u8,
    /// The actor wearing the node under the calibration in force (0-based), or 255 when
    /// it is not bound. (v4 had no field: `segment` alone.)
    pub actor: u8,
    pub _pad: [u8; 7],
    /// What the node says of itself (SlimeVR trackers: their handshake, battery and signal).
    pub device: DeviceInfo,
}

/// `NodeStats::protocol` of a SlimeVR sensor.
pub const PROTOCOL_SLIMEVR: u8 = 3;

/// A node's own description, where it gives one (zero: not known).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.DeviceInfo.v1")]
pub struct DeviceInfo {
    /// Firmware version text, NUL-padded (`0.7.2`).
    pub firmware: [u8; 24],
    /// SlimeVR's board type (22 SLIMEVR_V1_2, 3 NODEMCU, ...; docs/slimevr.md), 0 unknown.
    pub board: u8,
    /// SlimeVR's IMU type (4 BNO085, 8 BMI160, 10 ICM42688, 13 LSM6DSV, ...), 0 unknown.
    pub imu: u8,
    /// 1 ESP8266, 2 ESP32; 0 unknown.
    pub mcu: u8,
    /// Battery level, percent; 255 unknown.
    pub battery_pct: u8,
    /// Wi-Fi signal strength, dBm; 0 unknown.
    pub rssi_dbm: i8,
    /// The protocol version the node's handshake named (SlimeVR: 9-22), 0 unknown.
    pub protocol_version: u8,
    pub _pad: [u8; 2],
}

impl DeviceInfo {
    pub fn firmware(&self) -> &str {
        let n = self
            .firmware
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(self.firmware.len());
        std::str::from_utf8(&self.firmware[..n]).unwrap_or("?")
    }

    /// An IMU type's name (SlimeVR's `SensorTypeID`).
    pub fn imu_name(&self) -> &'static str {
        match self.imu {
            1 => "MPU9250",
            2 => "MPU6500",
            3 => "BNO080",
            4 => "BNO085",
            5 => "BNO055",
            6 => "MPU6050",
            7 => "BNO086",
            8 => "BMI160",
            9 => "ICM20948",
            10 => "ICM42688",
            11 => "BMI270",
            12 => "LSM6DS3TRC",
            13 => "LSM6DSV",
            14 => "LSM6DSO",
            15 => "LSM6DSR",
            16 => "ICM45686",
            17 => "ICM45605",
            _ => "unknown",
        }
    }
}

/// What the service measured over the last second.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.Statistics.v6")]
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
    /// Query strategy: 0 round-robin, 1 in-flight, 2 passive, 3 sequential, 4 adaptive, 5 ring.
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
