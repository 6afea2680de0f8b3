//! One validator per payload type: what flextrack's own service would publish, checked once
//! wherever bytes enter from outside (the bridge importer, raw-log replay, request-response
//! servers and clients, the node decoders) before any client can see them.
//!
//! A payload is refused for one [`Refusal`] reason, a fixed set: [`RefusalCounts`] counts them
//! in constant memory whatever a peer sends, and [`RateLimit`] bounds the log lines. The rules:
//! - every float finite, and within what the field can hold: a JY901's ranges for its
//!   channels (±16 g, ±2000 deg/s, ±180 deg), 10 km for a position, the calibration's ranges
//!   for body height and heading;
//! - quaternions of unit norm within [`QUATERNION_NORM_TOLERANCE`] (the JY901's 16-bit components
//!   are within 1e-4; all-0x7FFF has norm 2, all-zero 0);
//! - counts within the payload's capacity (and a node-sample batch not empty);
//! - enum values known, flag bits known, and flags that agree with the fields: a field whose
//!   flag is off is all zero;
//! - times after the Unix epoch and before [`LATEST_TIME_NS`], a sensor clock within one day,
//!   text fields NUL-terminated UTF-8, node addresses set where a node is named.

use super::*;
use crate::body::SEGMENT_COUNT;
use crate::calibration::{HEADING_RANGE_DEG, HEIGHT_RANGE_M};

/// How far from 1 a quaternion's norm may be.
pub const QUATERNION_NORM_TOLERANCE: f32 = 0.05;
/// The latest time a payload may carry: 2200-01-01, ns since the Unix epoch (a flipped high
/// bit or a garbage time is far beyond it; a real clock is not).
pub const LATEST_TIME_NS: u64 = 7_258_118_400_000_000_000;
/// The largest position, metres (any room, with margin).
pub const MAX_POSITION_M: f32 = 10_000.0;
/// A JY901's ranges, with room for rounding.
pub const MAX_ACC_G: f32 = 16.01;
pub const MAX_GYRO_DPS: f32 = 2000.1;
pub const MAX_EULER_DEG: f32 = 180.01;
/// Milliseconds in a day: the sensor's clock (frame 0x50) is time of day.
pub const DAY_MS: u32 = 86_400_000;

/// Why a payload was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Refusal {
    /// The bytes are not the payload's size.
    Length,
    /// A NaN or infinite value.
    NotFinite,
    /// A quaternion whose norm is off 1 by more than [`QUATERNION_NORM_TOLERANCE`].
    NotUnit,
    /// A value outside what its field can hold.
    OutOfRange,
    /// A count beyond the payload's capacity.
    Count,
    /// An enum value this version does not know.
    UnknownValue,
    /// Flag bits this version does not know, or a field set whose flag is off.
    Flags,
    /// A time before the epoch's start or after [`LATEST_TIME_NS`], or a sensor clock beyond a
    /// day.
    Time,
    /// A text field that is not NUL-terminated UTF-8.
    Text,
    /// A node address unset where a node is named.
    Address,
}

impl Refusal {
    /// Every reason, in counter order.
    pub const ALL: [Refusal; 10] = [
        Refusal::Length,
        Refusal::NotFinite,
        Refusal::NotUnit,
        Refusal::OutOfRange,
        Refusal::Count,
        Refusal::UnknownValue,
        Refusal::Flags,
        Refusal::Time,
        Refusal::Text,
        Refusal::Address,
    ];

    pub fn index(self) -> usize {
        self as usize
    }

    /// For logs and summaries.
    pub fn describe(self) -> &'static str {
        match self {
            Refusal::Length => "wrong size",
            Refusal::NotFinite => "a value not finite (NaN or infinite)",
            Refusal::NotUnit => "a quaternion not of unit norm",
            Refusal::OutOfRange => "a value out of range",
            Refusal::Count => "a count beyond the capacity",
            Refusal::UnknownValue => "an unknown enum value",
            Refusal::Flags => "flags that disagree with the fields",
            Refusal::Time => "a time out of range",
            Refusal::Text => "text that is not NUL-terminated UTF-8",
            Refusal::Address => "no node address",
        }
    }
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.describe())
    }
}

/// Refusals counted per reason: O(1) memory whatever is refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RefusalCounts {
    counts: [u64; Refusal::ALL.len()],
}

impl RefusalCounts {
    pub fn add(&mut self, r: Refusal) {
        self.counts[r.index()] = self.counts[r.index()].saturating_add(1);
    }

    pub fn get(&self, r: Refusal) -> u64 {
        self.counts[r.index()]
    }

    pub fn total(&self) -> u64 {
        self.counts.iter().fold(0u64, |a, c| a.saturating_add(*c))
    }

    /// `reason: count` for every reason seen, e.g. `a value not finite (NaN or infinite): 3`.
    pub fn summary(&self) -> String {
        let parts: Vec<String> = Refusal::ALL
            .iter()
            .filter(|r| self.get(**r) > 0)
            .map(|r| format!("{r}: {}", self.get(*r)))
            .collect();
        parts.join(", ")
    }
}

/// At most `per_window` log lines per `window_ns`; what is held back is counted and said with
/// the next line let through. Memory is constant.
#[derive(Debug, Clone, Copy)]
pub struct RateLimit {
    window_ns: u64,
    per_window: u32,
    window_start_ns: u64,
    used: u32,
    suppressed: u64,
}

impl RateLimit {
    pub fn new(per_window: u32, window_ns: u64) -> RateLimit {
        RateLimit {
            window_ns: window_ns.max(1),
            per_window,
            window_start_ns: 0,
            used: 0,
            suppressed: 0,
        }
    }

    /// Whether a line may be written at `now_ns`; `Some(n)`: yes, and `n` lines were held back
    /// since the last one written.
    pub fn allow(&mut self, now_ns: u64) -> Option<u64> {
        if now_ns.saturating_sub(self.window_start_ns) >= self.window_ns {
            self.window_start_ns = now_ns;
            self.used = 0;
        }
        if self.used < self.per_window {
            self.used += 1;
            Some(std::mem::take(&mut self.suppressed))
        } else {
            self.suppressed = self.suppressed.saturating_add(1);
            None
        }
    }
}

/// A payload's own check.
pub trait Validate {
    fn validate(&self) -> Result<(), Refusal>;
}

fn finite(values: &[f32]) -> Result<(), Refusal> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Refusal::NotFinite)
    }
}

fn within(values: &[f32], limit: f32) -> Result<(), Refusal> {
    finite(values)?;
    if values.iter().all(|v| v.abs() <= limit) {
        Ok(())
    } else {
        Err(Refusal::OutOfRange)
    }
}

/// A finite quaternion of unit norm within [`QUATERNION_NORM_TOLERANCE`].
pub fn unit_quaternion(q: &[f32; 4]) -> Result<(), Refusal> {
    finite(q)?;
    let norm = q.iter().map(|c| c * c).sum::<f32>().sqrt();
    if (norm - 1.0).abs() <= QUATERNION_NORM_TOLERANCE {
        Ok(())
    } else {
        Err(Refusal::NotUnit)
    }
}

fn zero(values: &[f32]) -> bool {
    values.iter().all(|v| v.to_bits() == 0 || *v == 0.0)
}

fn time(ns: u64) -> Result<(), Refusal> {
    if ns <= LATEST_TIME_NS {
        Ok(())
    } else {
        Err(Refusal::Time)
    }
}

fn text(field: &[u8]) -> Result<(), Refusal> {
    let end = field.iter().position(|&c| c == 0).ok_or(Refusal::Text)?;
    std::str::from_utf8(&field[..end])
        .map(|_| ())
        .map_err(|_| Refusal::Text)
}

fn count(n: u32, capacity: usize) -> Result<usize, Refusal> {
    let n = n as usize;
    if n <= capacity {
        Ok(n)
    } else {
        Err(Refusal::Count)
    }
}

/// Every flag bit of [`sample_flags`].
const KNOWN_SAMPLE_FLAGS: u32 = 0xFF;

/// A node named where one must be: set, of a known [`node_kind`], a JY901 node without a
/// sensor id.
fn address(a: &NodeAddr) -> Result<(), Refusal> {
    if *a == NodeAddr::UNSET {
        return Err(Refusal::Address);
    }
    match a.kind {
        node_kind::JY901 if a.sensor != 0 => Err(Refusal::Address),
        node_kind::JY901 | node_kind::SLIMEVR => Ok(()),
        _ => Err(Refusal::UnknownValue),
    }
}

impl Validate for NodeSample {
    fn validate(&self) -> Result<(), Refusal> {
        use sample_flags::*;
        if self.flags & !KNOWN_SAMPLE_FLAGS != 0 {
            return Err(Refusal::Flags);
        }
        address(&self.addr)?;
        time(self.receive_time_ns)?;
        if usize::from(self.slot) >= MAX_NODES {
            return Err(Refusal::OutOfRange);
        }
        let fields: [(u32, &[f32], f32); 3] = [
            (HAS_ACCELERATION, &self.acc_g, MAX_ACC_G),
            (HAS_ANGULAR_VELOCITY, &self.gyro_dps, MAX_GYRO_DPS),
            (HAS_EULER, &self.euler_deg, MAX_EULER_DEG),
        ];
        for (flag, values, limit) in fields {
            if self.has(flag) {
                within(values, limit)?;
            } else if !zero(values) {
                return Err(Refusal::Flags);
            }
        }
        if self.has(HAS_QUATERNION) {
            unit_quaternion(&self.quat_wxyz)?;
        } else if !zero(&self.quat_wxyz) {
            return Err(Refusal::Flags);
        }
        if self.has(HAS_TIME) {
            if self.sensor_time_ms >= DAY_MS {
                return Err(Refusal::Time);
            }
        } else if self.sensor_time_ms != 0 {
            return Err(Refusal::Flags);
        }
        // The sample was taken before it was received, by at most what a node's ring can
        // hold back (its cycle ages count to 65.5 s) and a trip.
        time(self.sample_time_ns)?;
        if self.sample_time_ns > self.receive_time_ns.saturating_add(MAX_SAMPLE_LEAD_NS)
            || self.sample_time_ns < self.receive_time_ns.saturating_sub(MAX_SAMPLE_AGE_NS)
        {
            return Err(Refusal::Time);
        }
        Ok(())
    }
}

/// A sample's time may lie this far after its receive time (the service's estimate of a
/// trip can overshoot): 100 ms.
pub const MAX_SAMPLE_LEAD_NS: u64 = 100_000_000;
/// And this far before it: 70 s (the ring's cycle ages count to 65.535 s).
pub const MAX_SAMPLE_AGE_NS: u64 = 70_000_000_000;

impl Validate for NodeSamples {
    fn validate(&self) -> Result<(), Refusal> {
        time(self.publish_time_ns)?;
        let n = count(self.count, MAX_NODES)?;
        // The service never publishes an empty batch.
        if n == 0 {
            return Err(Refusal::Count);
        }
        self.samples[..n].iter().try_for_each(Validate::validate)
    }
}

/// Every bit of [`contact`].
const KNOWN_CONTACTS: u8 = contact::LEFT_FOOT | contact::RIGHT_FOOT;

impl Validate for SkeletonFrame {
    fn validate(&self) -> Result<(), Refusal> {
        time(self.time_ns)?;
        finite(&[self.body_height_m, self.heading_deg, self.floor_m])?;
        if !HEIGHT_RANGE_M.contains(&f64::from(self.body_height_m)) {
            return Err(Refusal::OutOfRange);
        }
        if !HEADING_RANGE_DEG.contains(&f64::from(self.heading_deg)) {
            return Err(Refusal::OutOfRange);
        }
        within(&self.root_position_m, MAX_POSITION_M)?;
        within(&[self.floor_m], MAX_POSITION_M)?;
        if self.contacts & !KNOWN_CONTACTS != 0 {
            return Err(Refusal::Flags);
        }
        if self.root_phase > root_phase::FLIGHT {
            return Err(Refusal::UnknownValue);
        }
        if usize::from(self.actor) >= MAX_ACTORS {
            return Err(Refusal::OutOfRange);
        }
        for s in &self.segments[..SEGMENT_COUNT] {
            // Every segment carries an orientation, live or held at the T-pose.
            unit_quaternion(&s.orientation_wxyz)?;
            within(&s.position_m, MAX_POSITION_M)?;
            if s.valid > 1 || s.stale > 1 || (s.valid == 0 && s.stale == 1) {
                return Err(Refusal::Flags);
            }
        }
        Ok(())
    }
}

impl Validate for TableEvent {
    fn validate(&self) -> Result<(), Refusal> {
        time(self.time_ns)?;
        use table_event::*;
        if !matches!(self.kind, ADDED | REMOVED | REFUSED | USER_ACTION) {
            return Err(Refusal::UnknownValue);
        }
        address(&self.addr)?;
        let slot_ok = match self.kind {
            REFUSED | USER_ACTION => self.slot == NO_SLOT,
            _ => usize::from(self.slot) < MAX_NODES,
        };
        if !slot_ok || self.table_size as usize > MAX_NODES {
            return Err(Refusal::OutOfRange);
        }
        if self.detail != 0 && self.kind != USER_ACTION {
            return Err(Refusal::Flags);
        }
        if self.actor != u8::MAX && usize::from(self.actor) >= MAX_ACTORS {
            return Err(Refusal::OutOfRange);
        }
        Ok(())
    }
}

impl Validate for NodeStats {
    fn validate(&self) -> Result<(), Refusal> {
        address(&self.addr)?;
        let rates = [
            self.rate_hz,
            self.fresh_hz,
            self.repeat_ratio,
            self.sensor_hz,
            self.query_hz,
            self.loss,
            self.rtt_p50_us,
            self.rtt_p99_us,
            self.silent_ms,
        ];
        finite(&rates)?;
        if rates.iter().any(|r| *r < 0.0) || self.loss > 1.0 || self.repeat_ratio > 1.0 {
            return Err(Refusal::OutOfRange);
        }
        if usize::from(self.slot) >= MAX_NODES
            || (self.segment != u8::MAX && usize::from(self.segment) >= SEGMENT_COUNT)
        {
            return Err(Refusal::OutOfRange);
        }
        if self.protocol > PROTOCOL_SLIMEVR {
            return Err(Refusal::UnknownValue);
        }
        // An actor exactly when a segment is bound.
        if (self.segment == u8::MAX) != (self.actor == u8::MAX)
            || (self.actor != u8::MAX && usize::from(self.actor) >= MAX_ACTORS)
        {
            return Err(Refusal::OutOfRange);
        }
        if self.device.battery_pct > 100 && self.device.battery_pct != u8::MAX {
            return Err(Refusal::OutOfRange);
        }
        // The firmware text: UTF-8 up to its first NUL, only NULs after it.
        let f = &self.device.firmware;
        let n = f.iter().position(|&b| b == 0).unwrap_or(f.len());
        if std::str::from_utf8(&f[..n]).is_err() || f[n..].iter().any(|&b| b != 0) {
            return Err(Refusal::Text);
        }
        Ok(())
    }
}

impl Validate for Statistics {
    fn validate(&self) -> Result<(), Refusal> {
        time(self.time_ns)?;
        let loop_times = [
            self.loop_period_p50_us,
            self.loop_period_p99_us,
            self.loop_period_max_us,
            self.loop_interval_us,
        ];
        finite(&loop_times)?;
        if loop_times.iter().any(|t| *t < 0.0) {
            return Err(Refusal::OutOfRange);
        }
        let n = count(self.count, MAX_NODES)?;
        if self.query_window as usize > MAX_NODES {
            return Err(Refusal::OutOfRange);
        }
        self.nodes[..n].iter().try_for_each(Validate::validate)
    }
}

impl Validate for CalibrationRequest {
    fn validate(&self) -> Result<(), Refusal> {
        let actors = count(self.actor_count, MAX_ACTORS)?;
        if actors == 0 {
            return Err(Refusal::Count);
        }
        for a in &self.actors[..actors] {
            finite(&[a.body_height_m, a.heading_deg])?;
            if !HEIGHT_RANGE_M.contains(&f64::from(a.body_height_m))
                || !HEADING_RANGE_DEG.contains(&f64::from(a.heading_deg))
            {
                return Err(Refusal::OutOfRange);
            }
        }
        text(&self.model_id)?;
        let n = count(self.count, MAX_NODES)?;
        for b in &self.bindings[..n] {
            address(&b.addr)?;
            if usize::from(b.segment) >= SEGMENT_COUNT {
                return Err(Refusal::UnknownValue);
            }
            if usize::from(b.actor) >= actors {
                return Err(Refusal::OutOfRange);
            }
            unit_quaternion(&b.segment_from_sensor_wxyz)?;
        }
        Ok(())
    }
}

impl Validate for CalibrationResponse {
    fn validate(&self) -> Result<(), Refusal> {
        if self.accepted > 1 {
            return Err(Refusal::UnknownValue);
        }
        text(&self.reason)
    }
}

impl Validate for CalibrationPrompt {
    fn validate(&self) -> Result<(), Refusal> {
        time(self.time_ns)?;
        finite(&[self.progress])?;
        if !(0.0..=1.0).contains(&self.progress) || self.step > self.steps {
            return Err(Refusal::OutOfRange);
        }
        if !(prompt_state::WAITING..=prompt_state::FAILED).contains(&self.state) {
            return Err(Refusal::UnknownValue);
        }
        if self.pose != WALK_PROMPT_POSE && crate::pose::Gesture::from_id(self.pose).is_none() {
            return Err(Refusal::UnknownValue);
        }
        if self.actor != EVERY_ACTOR && usize::from(self.actor) >= MAX_ACTORS {
            return Err(Refusal::OutOfRange);
        }
        if !(-180..=180).contains(&self.turn_deg) {
            return Err(Refusal::OutOfRange);
        }
        Ok(())
    }
}

/// Every bit of [`node_set`].
const KNOWN_NODE_SET: u8 = node_set::FRAMES | node_set::RATE | node_set::BAUD;

impl Validate for NodeCommand {
    fn validate(&self) -> Result<(), Refusal> {
        if !(node_op::CONFIGURE..=node_op::ACCEPT_SLIMEVR).contains(&self.op) {
            return Err(Refusal::UnknownValue);
        }
        if self.op == node_op::ACCEPT_SLIMEVR && self.target.kind != node_kind::SLIMEVR {
            return Err(Refusal::Address);
        }
        if self.set & !KNOWN_NODE_SET != 0 || self.save > 1 {
            return Err(Refusal::Flags);
        }
        Ok(())
    }
}

impl Validate for NodeCommandResponse {
    fn validate(&self) -> Result<(), Refusal> {
        text(&self.message)?;
        let n = count(self.count, MAX_NODES)?;
        if self.refused > 1 {
            return Err(Refusal::UnknownValue);
        }
        for r in &self.results[..n] {
            address(&r.addr)?;
            if r.ok > 1 {
                return Err(Refusal::UnknownValue);
            }
            text(&r.reason)?;
        }
        Ok(())
    }
}

impl Validate for TakeRequest {
    fn validate(&self) -> Result<(), Refusal> {
        time(self.deadline_ns)?;
        if !(take_op::START..=take_op::LIST).contains(&self.op) {
            return Err(Refusal::UnknownValue);
        }
        text(&self.name)
    }
}

impl Validate for TakeResponse {
    fn validate(&self) -> Result<(), Refusal> {
        text(&self.message)?;
        if self.refused > 1 {
            return Err(Refusal::UnknownValue);
        }
        let n = count(self.count, MAX_LISTED_TAKES)?;
        for t in &self.takes[..n] {
            time(t.start_ns)?;
            time(t.start_ns.saturating_add(t.duration_ns))?;
            if t.recording > 1 {
                return Err(Refusal::UnknownValue);
            }
            text(&t.name)?;
            text(&t.timecode)?;
        }
        Ok(())
    }
}

impl Validate for RigFrame {
    fn validate(&self) -> Result<(), Refusal> {
        time(self.time_ns)?;
        within(&self.root_position, MAX_POSITION_M)?;
        let n = count(self.count, MAX_RIG_JOINTS)?;
        self.local_wxyz[..n].iter().try_for_each(unit_quaternion)
    }
}

/// A per-source sequence number (a node's samples, a publisher's batches) followed without
/// arithmetic that can overflow or be steered: the next number is one more than the last; a
/// number behind the last, or further ahead than `max_ahead` (more than the source could have
/// produced since), is a reset of the source, counted as such, never a loss of 10^19.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequenceCheck {
    last: Option<u64>,
    max_ahead: u64,
}

/// What one sequence number says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SequenceStep {
    /// The first number seen, or the next one.
    InOrder,
    /// `n` numbers were skipped (lost on the way), `n <= max_ahead`.
    Gap(u64),
    /// The same number again (a duplicate: not to be counted twice).
    Repeat,
    /// Behind the last, or further ahead than the source could be: the source restarted (or
    /// lies); following starts afresh from this number.
    Reset,
}

impl SequenceCheck {
    pub fn new(max_ahead: u64) -> SequenceCheck {
        SequenceCheck {
            last: None,
            max_ahead,
        }
    }

    pub fn step(&mut self, seq: u64) -> SequenceStep {
        let Some(last) = self.last else {
            self.last = Some(seq);
            return SequenceStep::InOrder;
        };
        if seq == last {
            return SequenceStep::Repeat;
        }
        self.last = Some(seq);
        match seq.checked_sub(last) {
            Some(1) => SequenceStep::InOrder,
            Some(d) if d - 1 <= self.max_ahead => SequenceStep::Gap(d - 1),
            _ => SequenceStep::Reset,
        }
    }

    /// Forget the last number (the source is known to have restarted).
    pub fn clear(&mut self) {
        self.last = None;
    }
}

/// A node's samples arrive at most this much ahead of the last one seen (10 s at the loop's
/// 1 kHz): beyond it a sequence number is a reset, not a loss.
pub const MAX_SEQUENCE_AHEAD: u64 = 10_000;

/// The nodes whose sequence numbers are followed at most (a source naming more addresses
/// starts the table afresh, counted in [`NodeSequences::resets`]).
pub const MAX_FOLLOWED_NODES: usize = 4 * MAX_NODES;

/// Per-node sequence numbers of node samples ([`SequenceCheck`] each), in bounded memory.
#[derive(Debug, Clone, Default)]
pub struct NodeSequences {
    nodes: Vec<(NodeAddr, SequenceCheck)>,
    /// Sequence numbers taken as a reset of their node (or the table started afresh).
    pub resets: u64,
}

impl NodeSequences {
    /// The samples missing before `s` (0 in order, for a repeat or a reset).
    pub fn missing_before(&mut self, s: &NodeSample) -> u64 {
        let i = match self.nodes.iter().position(|(a, _)| *a == s.addr) {
            Some(i) => i,
            None => {
                if self.nodes.len() >= MAX_FOLLOWED_NODES {
                    self.nodes.clear();
                    self.resets = self.resets.saturating_add(1);
                }
                self.nodes
                    .push((s.addr, SequenceCheck::new(MAX_SEQUENCE_AHEAD)));
                self.nodes.len() - 1
            }
        };
        match self.nodes[i].1.step(s.sequence) {
            SequenceStep::Gap(n) => n,
            SequenceStep::Reset => {
                self.resets = self.resets.saturating_add(1);
                0
            }
            SequenceStep::InOrder | SequenceStep::Repeat => 0,
        }
    }

    /// Forget every node (their publisher restarted).
    pub fn clear(&mut self) {
        self.nodes.clear();
    }
}

#[cfg(test)]
#[path = "validate_tests.rs"]
mod tests;
