//! `flextrack-calib reset`: a one-second re-alignment without re-binding (issue #13, "heading
//! that stays true"), like SlimeVR's reset.
//!
//! The subject stands still in a known pose ([`ResetPose`]: the T-pose, or the I-pose, arms
//! hanging, thumbs forward) for about a second. The tool
//!
//! 1. takes the calibration in force from the service (`calibration/current`),
//! 2. captures about a second of every bound node's `world_from_sensor` and checks that each
//!    bound node answered and held still (else it names the missing or moving nodes and changes
//!    nothing),
//! 3. works out the subject's heading: every node, through its present strapping, says where
//!    the subject faces ([`implied_heading`]); the nodes drift each on its own (and a disturbed
//!    magnetometer turns a few of them far off), so the heading is their robust consensus (the
//!    median of the trunk and limbs, refined by the mean of those close to it),
//! 4. re-computes every node's strapping from the pose: `segment_from_sensor = P⁻¹ · Rz(-h) ·
//!    world_from_sensor`, with `P` the segment's `body_from_segment` in the pose
//!    ([`flextrack_shared::pose`]) and `h` the heading (for the T-pose, `P` is the identity: the
//!    strapping of [`crate::classify`]),
//! 5. keeps the bindings (node -> segment), sends the new calibration (id: its creation time) to
//!    the service and prints the answer.
//!
//! What a reset cannot see: a turn common to every node (the consensus moves with it), and a
//! node's strap slipped by more than [`Rules::max_tilt_deg`] (it is refused: bind again with
//! `flextrack-calib run`).
//!
//! Prompts go out on the prompts topic as `run` publishes them (pose [`Gesture::TPose`] or
//! [`Gesture::ArmsDown`], one step), so that a prompt-following performer takes the pose.

use crate::features::{max_deviation_deg, mean_rotation};
use flextrack_app::{unix_ns, write_atomic};
use flextrack_ipc::{Ipc, IpcError, Publishing};
use flextrack_shared::body::{BodyModel, Segment};
use flextrack_shared::calibration::{Calibration, CalibrationError, NodeBinding};
use flextrack_shared::math::{Rotation, angle_between, quat_from_wxyz_f32, wrap_pi, yaw_rotation};
use flextrack_shared::payload::{
    CalibrationPrompt, NodeAddr, NodeSamples, Topics, prompt_state, sample_flags,
};
use flextrack_shared::pose::{BodyPose, Gesture, GestureShape, gesture_pose};
use nalgebra::Vector3;
use std::collections::{HashMap, VecDeque};
use std::f64::consts::PI;
use std::fmt;
use std::io::Write;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The pose the subject holds for a reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResetPose {
    /// Arms straight out to the sides, horizontal, thumbs forward.
    T,
    /// Arms hanging by the sides, palms in, thumbs forward ([`Gesture::ArmsDown`]).
    I,
}

impl ResetPose {
    /// The gesture a prompt names.
    pub fn gesture(self) -> Gesture {
        match self {
            ResetPose::T => Gesture::TPose,
            ResetPose::I => Gesture::ArmsDown,
        }
    }

    /// Every segment's `body_from_segment` in the pose.
    pub fn body_pose(self, body: &BodyModel) -> BodyPose {
        gesture_pose(self.gesture(), &GestureShape::default(), body)
    }

    pub fn name(self) -> &'static str {
        match self {
            ResetPose::T => "T-pose",
            ResetPose::I => "I-pose",
        }
    }

    /// What the subject is asked to do.
    pub fn instruction(self) -> &'static str {
        match self {
            ResetPose::T => {
                "Stand upright, look straight ahead, arms straight out to the sides and \
                 horizontal, thumbs forward; hold still for a second."
            }
            ResetPose::I => {
                "Stand upright, look straight ahead, arms hanging straight down by your sides, \
                 palms in, thumbs forward; hold still for a second."
            }
        }
    }
}

impl fmt::Display for ResetPose {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ResetPose {
    type Err = String;

    fn from_str(s: &str) -> Result<ResetPose, String> {
        match s.to_ascii_lowercase().as_str() {
            "t" | "t-pose" | "tpose" => Ok(ResetPose::T),
            "i" | "i-pose" | "ipose" | "arms-down" => Ok(ResetPose::I),
            _ => Err(format!(
                "unknown pose {s:?}: use t (arms out) or i (arms down)"
            )),
        }
    }
}

/// What a hold must satisfy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rules {
    /// Largest angle a node may stray from its mean during the hold, degrees.
    pub still_deg: f64,
    /// Fewest fresh samples a node must deliver during the hold.
    pub min_samples: usize,
    /// Largest tilt between the pose and what a node's present strapping says, degrees:
    /// beyond it the subject is not in the pose (or the strap slipped too far for a reset).
    pub max_tilt_deg: f64,
}

impl Default for Rules {
    fn default() -> Rules {
        Rules {
            still_deg: 2.0,
            min_samples: 10,
            max_tilt_deg: 40.0,
        }
    }
}

/// What the capture saw of one node over the hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeHold {
    pub node: NodeAddr,
    /// Mean `world_from_sensor` (w, x, y, z on the wire; ENU).
    pub world_from_sensor: Rotation,
    /// Fresh samples in the hold.
    pub samples: usize,
    /// Largest angle any sample strayed from the mean, degrees.
    pub max_deviation_deg: f64,
}

/// A bound node, as the messages name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoundNode {
    pub node: NodeAddr,
    pub segment: Segment,
}

impl fmt::Display for BoundNode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({})", self.node, self.segment)
    }
}

/// What the reset did to one binding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeChange {
    pub node: NodeAddr,
    pub segment: Segment,
    /// How far (degrees, counter-clockwise positive) the heading this node implied through its
    /// old strapping was from the consensus; `None` when its forward axis was too steep.
    pub heading_offset_deg: Option<f64>,
    /// Tilt between the pose and what the old strapping said, degrees.
    pub tilt_deg: f64,
    /// Angle between the old and the new `segment_from_sensor`, degrees.
    pub strapping_change_deg: f64,
}

/// The re-aligned calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Realignment {
    pub calibration: Calibration,
    /// The subject's heading in the pose, degrees counter-clockwise from north, `(-180, 180]`.
    pub heading_deg: f64,
    /// In the order of the calibration's bindings.
    pub nodes: Vec<NodeChange>,
}

/// Why a reset changed nothing.
#[derive(Debug, thiserror::Error)]
pub enum ResetError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("interrupted; nothing changed")]
    Interrupted,
    #[error(
        "no flextrack-service runs on topics {prefix:?}: start it first (flextrack-service --topics {prefix})"
    )]
    NoService { prefix: String },
    #[error(
        "the service on topics {prefix:?} has no calibration in force: bind the nodes first with `flextrack-calib run`"
    )]
    NoCalibration { prefix: String },
    #[error("the calibration in force is not valid: {0}")]
    Current(CalibrationError),
    #[error("{}", not_held(*.pose, missing, moving, *.still_deg))]
    NotHeld {
        pose: ResetPose,
        missing: Vec<BoundNode>,
        /// With the largest deviation, degrees.
        moving: Vec<(BoundNode, f64)>,
        still_deg: f64,
    },
    #[error("{}", not_in_pose(*.pose, nodes, *.max_tilt_deg))]
    NotInPose {
        pose: ResetPose,
        /// With the tilt, degrees.
        nodes: Vec<(BoundNode, f64)>,
        max_tilt_deg: f64,
    },
    #[error("the re-aligned calibration is not valid: {0}")]
    Calibration(#[from] CalibrationError),
    #[error("writing {}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

fn not_held(
    pose: ResetPose,
    missing: &[BoundNode],
    moving: &[(BoundNode, f64)],
    still_deg: f64,
) -> String {
    let mut parts = Vec::new();
    if !missing.is_empty() {
        parts.push(format!(
            "{} bound node{} did not answer: {}",
            missing.len(),
            if missing.len() == 1 { "" } else { "s" },
            missing
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    if !moving.is_empty() {
        parts.push(format!(
            "{} node{} moved (more than {still_deg:.1} deg): {}",
            moving.len(),
            if moving.len() == 1 { "" } else { "s" },
            moving
                .iter()
                .map(|(n, d)| format!("{n} {d:.1} deg"))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    format!(
        "nothing changed: {}; stand still in the {pose} for a second and reset again",
        parts.join("; ")
    )
}

fn not_in_pose(pose: ResetPose, nodes: &[(BoundNode, f64)], max_tilt_deg: f64) -> String {
    let other = match pose {
        ResetPose::T => "--pose i",
        ResetPose::I => "--pose t",
    };
    format!(
        "nothing changed: not in the {pose}: {} tilted more than {max_tilt_deg:.0} deg from it \
         ({}); hold the {pose} (or reset with {other}); a strap that slipped this far needs \
         `flextrack-calib run`",
        if nodes.len() == 1 {
            "1 node is".to_owned()
        } else {
            format!("{} nodes are", nodes.len())
        },
        nodes
            .iter()
            .map(|(n, d)| format!("{n} {d:.0} deg"))
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// A forward axis must be at least this horizontal for its heading to count.
const MIN_HORIZONTAL: f64 = 0.5;
/// Votes within this of the median refine it (their mean), radians.
const AGREE_RAD: f64 = 3.0 * PI / 180.0;

/// The subject's heading (radians, 0 north, counter-clockwise) that a node implies through
/// its strapping: the forward axis of `world_from_sensor · segment_from_sensor⁻¹ · P⁻¹` (the
/// body frame as this node sees it), and that frame's tilt (radians). `None` for the heading
/// when the forward axis is too steep to say.
pub fn implied_heading(
    world_from_sensor: &Rotation,
    segment_from_sensor: &Rotation,
    body_from_segment: &Rotation,
) -> (Option<f64>, f64) {
    let world_from_body =
        world_from_sensor * segment_from_sensor.inverse() * body_from_segment.inverse();
    let f = world_from_body * Vector3::y();
    let h = (f.x * f.x + f.y * f.y).sqrt();
    let up = world_from_body * Vector3::z();
    let tilt = up.z.clamp(-1.0, 1.0).acos();
    ((h >= MIN_HORIZONTAL).then(|| (-f.x).atan2(f.y)), tilt)
}

/// The robust consensus of headings (radians): the median around the circular mean, refined
/// by the mean of the votes within 3 deg of it.
fn consensus(votes: &[f64]) -> Option<f64> {
    if votes.is_empty() {
        return None;
    }
    let (s, c) = votes
        .iter()
        .fold((0.0, 0.0), |(s, c), h| (s + h.sin(), c + h.cos()));
    let centre = s.atan2(c);
    let mut d: Vec<f64> = votes.iter().map(|h| wrap_pi(h - centre)).collect();
    d.sort_by(f64::total_cmp);
    let n = d.len();
    let median = if n % 2 == 1 {
        d[n / 2]
    } else {
        0.5 * (d[n / 2 - 1] + d[n / 2])
    };
    let near: Vec<f64> = d
        .iter()
        .copied()
        .filter(|x| (x - median).abs() <= AGREE_RAD)
        .collect();
    let refined = if near.is_empty() {
        median
    } else {
        near.iter().sum::<f64>() / near.len() as f64
    };
    let h = wrap_pi(centre + refined);
    h.is_finite().then_some(h)
}

/// Segments often turned on purpose in a neutral pose: they vote only when too few others do.
fn is_extremity(s: Segment) -> bool {
    matches!(
        s,
        Segment::Head
            | Segment::LeftHand
            | Segment::RightHand
            | Segment::LeftFoot
            | Segment::RightFoot
    )
}

/// The pure part of a reset: from the calibration in force and what every node showed over
/// the hold, the re-aligned calibration (same bindings, new strapping and heading, id
/// `created_unix_ms`). Refuses (changing nothing) when a bound node has no hold or too few
/// samples, moved, or is far from the pose.
pub fn realign(
    current: &Calibration,
    holds: &[NodeHold],
    pose: ResetPose,
    rules: &Rules,
    created_unix_ms: u64,
) -> Result<Realignment, ResetError> {
    let body = BodyModel::from_height(current.body_height_m());
    let body_pose = pose.body_pose(&body);
    let mut missing = Vec::new();
    let mut moving = Vec::new();
    let mut found: Vec<(&NodeBinding, &NodeHold)> = Vec::new();
    for b in current.bindings() {
        let named = BoundNode {
            node: b.node,
            segment: b.segment,
        };
        match holds.iter().find(|h| h.node == b.node) {
            Some(h)
                if h.samples >= rules.min_samples.max(1)
                    && h.world_from_sensor.coords.iter().all(|c| c.is_finite()) =>
            {
                if h.max_deviation_deg.is_nan() || h.max_deviation_deg > rules.still_deg {
                    moving.push((named, h.max_deviation_deg));
                }
                found.push((b, h));
            }
            _ => missing.push(named),
        }
    }
    if !missing.is_empty() || !moving.is_empty() {
        return Err(ResetError::NotHeld {
            pose,
            missing,
            moving,
            still_deg: rules.still_deg,
        });
    }
    // What every node says of the subject's heading and tilt.
    let implied: Vec<(Option<f64>, f64)> = found
        .iter()
        .map(|(b, h)| {
            implied_heading(
                &h.world_from_sensor,
                &b.segment_from_sensor,
                &body_pose.get(b.segment),
            )
        })
        .collect();
    let tilted: Vec<(BoundNode, f64)> = found
        .iter()
        .zip(&implied)
        .filter(|(_, (_, tilt))| tilt.to_degrees() > rules.max_tilt_deg)
        .map(|((b, _), (_, tilt))| {
            (
                BoundNode {
                    node: b.node,
                    segment: b.segment,
                },
                tilt.to_degrees(),
            )
        })
        .collect();
    if !tilted.is_empty() {
        return Err(ResetError::NotInPose {
            pose,
            nodes: tilted,
            max_tilt_deg: rules.max_tilt_deg,
        });
    }
    let votes = |pick: &dyn Fn(Segment) -> bool| -> Vec<f64> {
        found
            .iter()
            .zip(&implied)
            .filter(|((b, _), _)| pick(b.segment))
            .filter_map(|(_, (h, _))| *h)
            .collect()
    };
    let mut v = votes(&|s| !is_extremity(s));
    if v.len() < 3 {
        v = votes(&|_| true);
    }
    // Every node too steep to say (cannot happen within the tilt limit, which keeps every
    // forward axis near the horizontal): keep the heading in force.
    let heading = consensus(&v).unwrap_or_else(|| current.heading_deg().to_radians());
    let undo = yaw_rotation(-heading);
    let mut bindings = Vec::with_capacity(found.len());
    let mut nodes = Vec::with_capacity(found.len());
    for ((b, h), (implied, tilt)) in found.iter().zip(&implied) {
        let p = body_pose.get(b.segment);
        let segment_from_sensor = p.inverse() * undo * h.world_from_sensor;
        bindings.push(NodeBinding {
            node: b.node,
            segment: b.segment,
            segment_from_sensor,
        });
        nodes.push(NodeChange {
            node: b.node,
            segment: b.segment,
            heading_offset_deg: implied.map(|i| wrap_pi(i - heading).to_degrees()),
            tilt_deg: tilt.to_degrees(),
            strapping_change_deg: angle_between(&b.segment_from_sensor, &segment_from_sensor)
                .to_degrees(),
        });
    }
    let mut heading_deg = wrap_pi(heading).to_degrees();
    if heading_deg <= -180.0 {
        heading_deg += 360.0;
    }
    let calibration = Calibration::new(
        created_unix_ms,
        current.body_height_m(),
        heading_deg,
        current.model_id(),
        bindings,
    )?;
    Ok(Realignment {
        calibration,
        heading_deg,
        nodes,
    })
}

/// What a reset needs.
#[derive(Debug, Clone)]
pub struct ResetConfig {
    pub topics: Topics,
    pub pose: ResetPose,
    /// How long every node must be still (the capture), about a second.
    pub hold: Duration,
    /// Give up when no still hold has been captured this long after the start.
    pub timeout: Duration,
    pub rules: Rules,
    /// Send the result to the service (else only print it, and write it with `out`).
    pub send: bool,
    /// Also write the new calibration to this file.
    pub out: Option<PathBuf>,
}

impl ResetConfig {
    /// The defaults of `flextrack-calib reset` on `topics`.
    pub fn new(topics: Topics, pose: ResetPose) -> ResetConfig {
        ResetConfig {
            topics,
            pose,
            hold: Duration::from_secs(1),
            timeout: Duration::from_secs(2),
            rules: Rules::default(),
            send: true,
            out: None,
        }
    }
}

/// What a finished reset produced.
#[derive(Debug, Clone)]
pub struct ResetResult {
    /// The calibration that was in force.
    pub previous: Calibration,
    pub realignment: Realignment,
    /// From the start to the service's answer (or to the result, without sending).
    pub wall_time: Duration,
    /// From the start to the end of the capture.
    pub capture_time: Duration,
    /// `None`: not sent, or no service answered.
    pub accepted: Option<bool>,
    pub service_answer: Option<String>,
    /// The id the service gave the new calibration.
    pub service_id: Option<u64>,
}

/// Whether a live flextrack-service (or a replay) has iceoryx2 nodes on `topics`.
fn service_running(topics: &Topics) -> bool {
    flextrack_ipc::nodes_of(topics).is_ok_and(|nodes| {
        nodes
            .iter()
            .any(|(name, alive)| *alive && name.starts_with("flextrack-service"))
    })
}

struct Prompter {
    out: Publishing<CalibrationPrompt>,
    seq: u64,
    gesture: Gesture,
    last: Option<Instant>,
}

impl Prompter {
    fn send(&mut self, state: u8, progress: f64, new: bool) {
        if new {
            self.seq += 1;
        }
        self.last = Some(Instant::now());
        let _ = self.out.send_copy(CalibrationPrompt {
            seq: self.seq,
            time_ns: unix_ns(),
            progress: progress.clamp(0.0, 1.0) as f32,
            step: 0,
            steps: 1,
            pose: self.gesture.id(),
            state,
            attempt: 1,
            ..CalibrationPrompt::default()
        });
    }

    /// The holding prompt, at most every 50 ms.
    fn holding(&mut self, progress: f64) {
        if self
            .last
            .is_none_or(|l| l.elapsed() >= Duration::from_millis(50))
        {
            self.send(prompt_state::HOLDING, progress, false);
        }
    }
}

/// The latest fresh samples of every node.
#[derive(Default)]
struct Recent {
    nodes: HashMap<NodeAddr, VecDeque<(Instant, Rotation)>>,
}

impl Recent {
    fn push(&mut self, batch: &NodeSamples, now: Instant, keep: Duration) {
        for s in batch.as_slice() {
            if !s.has(sample_flags::HAS_QUATERNION) || s.has(sample_flags::REPEAT) {
                continue;
            }
            let q = self.nodes.entry(s.addr).or_default();
            q.push_back((now, quat_from_wxyz_f32(s.quat_wxyz)));
            while q.front().is_some_and(|f| now.duration_since(f.0) > keep) {
                q.pop_front();
            }
        }
    }

    /// Every node's hold over the last `hold`; a node whose samples do not cover most of it
    /// has none.
    fn holds(&self, hold: Duration, now: Instant) -> Vec<NodeHold> {
        let mut out = Vec::with_capacity(self.nodes.len());
        for (node, q) in &self.nodes {
            let w: Vec<Rotation> = q
                .iter()
                .filter(|s| now.duration_since(s.0) <= hold)
                .map(|s| s.1)
                .collect();
            let Some(first) = q.iter().find(|s| now.duration_since(s.0) <= hold) else {
                continue;
            };
            if now.duration_since(first.0) < hold.mul_f64(0.7) {
                continue;
            }
            let mean = mean_rotation(&w);
            out.push(NodeHold {
                node: *node,
                world_from_sensor: mean,
                samples: w.len(),
                max_deviation_deg: max_deviation_deg(&w, &mean),
            });
        }
        out
    }
}

/// Runs a reset against the service on `cfg.topics`; progress goes to stderr.
pub fn reset(cfg: &ResetConfig, stop: &AtomicBool) -> Result<ResetResult, ResetError> {
    let started = Instant::now();
    let ipc = Ipc::new(&cfg.topics, "flextrack-calib-reset")?;
    let current_sub = ipc.calibration_current_subscriber()?;
    let samples = ipc.node_samples_subscriber()?;
    let mut prompter = Prompter {
        out: ipc.prompts_publisher()?,
        seq: 0,
        gesture: cfg.pose.gesture(),
        last: None,
    };
    let mut err = std::io::stderr();
    let _ = writeln!(err, "flextrack-calib reset: {}", cfg.pose.instruction());
    prompter.send(prompt_state::WAITING, 0.0, true);
    let outcome = capture_and_realign(cfg, stop, &current_sub, &samples, &mut prompter, started);
    let (previous, realignment, capture_time) = match outcome {
        Ok(v) => v,
        Err(e) => {
            prompter.send(prompt_state::FAILED, 0.0, true);
            return Err(e);
        }
    };
    prompter.send(prompt_state::CAPTURED, 1.0, false);
    let cal = &realignment.calibration;
    // The file first (as `run` does): a calibration in force is also on disk.
    if let Some(path) = &cfg.out
        && let Err(source) = write_atomic(path, cal.to_json().as_bytes())
    {
        prompter.send(prompt_state::FAILED, 0.0, true);
        return Err(ResetError::Write {
            path: path.clone(),
            source,
        });
    }
    let (mut accepted, mut answer, mut service_id) = (None, None, None);
    if cfg.send {
        match ipc.send_calibration(&cal.to_request(), Duration::from_secs(2)) {
            Ok(Some(r)) => {
                accepted = Some(r.accepted == 1);
                answer = Some(r.reason());
                service_id = (r.accepted == 1).then_some(r.calibration_id);
            }
            Ok(None) => {}
            Err(e) => {
                prompter.send(prompt_state::FAILED, 0.0, true);
                return Err(e.into());
            }
        }
    }
    let wall_time = started.elapsed();
    prompter.send(
        if accepted == Some(false) {
            prompt_state::FAILED
        } else {
            prompt_state::DONE
        },
        1.0,
        true,
    );
    Ok(ResetResult {
        previous,
        realignment,
        wall_time,
        capture_time,
        accepted,
        service_answer: answer,
        service_id,
    })
}

/// Waits for the calibration in force and a still hold, and re-aligns.
fn capture_and_realign(
    cfg: &ResetConfig,
    stop: &AtomicBool,
    current_sub: &flextrack_ipc::Subscribing<flextrack_shared::payload::CalibrationRequest>,
    samples: &flextrack_ipc::Subscribing<NodeSamples>,
    prompter: &mut Prompter,
    started: Instant,
) -> Result<(Calibration, Realignment, Duration), ResetError> {
    let prefix = cfg.topics.prefix().to_owned();
    let mut current: Option<Calibration> = None;
    let mut recent = Recent::default();
    let mut batches = Vec::new();
    let capture_start = Instant::now();
    let keep = cfg.hold + Duration::from_millis(200);
    let mut last_refusal: Option<ResetError> = None;
    loop {
        if stop.load(Ordering::Relaxed) {
            return Err(ResetError::Interrupted);
        }
        while let Some(req) = current_sub.try_receive()? {
            current = Some(Calibration::from_request(&req).map_err(ResetError::Current)?);
        }
        batches.clear();
        samples.receive_all(Duration::from_millis(10), &mut batches)?;
        let now = Instant::now();
        for b in &batches {
            recent.push(b, now, keep);
        }
        let elapsed = now.duration_since(capture_start);
        let Some(cal) = &current else {
            // The service republishes the calibration in force every few milliseconds to a new
            // subscriber: half a second without it means there is none (or no service).
            if elapsed > Duration::from_millis(500) {
                return Err(if service_running(&cfg.topics) {
                    ResetError::NoCalibration { prefix }
                } else {
                    ResetError::NoService { prefix }
                });
            }
            continue;
        };
        if elapsed >= cfg.hold {
            let holds = recent.holds(cfg.hold, now);
            match realign(cal, &holds, cfg.pose, &cfg.rules, unix_ns() / 1_000_000) {
                Ok(r) => return Ok((cal.clone(), r, started.elapsed())),
                Err(e @ (ResetError::NotHeld { .. } | ResetError::NotInPose { .. })) => {
                    if elapsed >= cfg.timeout {
                        if recent.nodes.is_empty() && !service_running(&cfg.topics) {
                            return Err(ResetError::NoService { prefix });
                        }
                        return Err(e);
                    }
                    last_refusal = Some(e);
                    prompter.holding(0.0);
                }
                Err(e) => return Err(e),
            }
        } else {
            prompter.holding(elapsed.as_secs_f64() / cfg.hold.as_secs_f64());
        }
        if elapsed >= cfg.timeout + Duration::from_millis(100) {
            // Unreachable in practice (the refusal above returns first); never loop forever.
            return Err(last_refusal.unwrap_or(ResetError::NoService { prefix }));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flextrack_shared::pose::{rot_x, rot_y, rot_z};
    use std::net::SocketAddrV4;

    fn addr(k: u8) -> NodeAddr {
        NodeAddr::from(SocketAddrV4::new(
            std::net::Ipv4Addr::new(127, 0, 1, k),
            9250,
        ))
    }

    /// A strapping that is no special rotation.
    fn strap(k: usize) -> Rotation {
        let a = k as f64;
        rot_z(37.0 * a) * rot_x(53.0 + 11.0 * a) * rot_y(-71.0 * a)
    }

    /// A calibration of all 17 segments, node k on segment k, made facing `heading_deg`.
    fn calibration(heading_deg: f64, strapping: impl Fn(usize) -> Rotation) -> Calibration {
        let bindings = Segment::ALL
            .iter()
            .enumerate()
            .map(|(k, s)| NodeBinding {
                node: addr(k as u8 + 1),
                segment: *s,
                segment_from_sensor: strapping(k),
            })
            .collect();
        Calibration::new(1_000, 1.8, heading_deg, "test-model", bindings).unwrap()
    }

    /// The holds of a subject facing `heading_deg` in `pose`, wearing `truth`'s strapping, each
    /// node's world turned by `drift_deg(k)` about the vertical.
    fn holds(
        pose: ResetPose,
        heading_deg: f64,
        truth: &Calibration,
        drift_deg: impl Fn(usize) -> f64,
    ) -> Vec<NodeHold> {
        let body = BodyModel::from_height(truth.body_height_m());
        let p = pose.body_pose(&body);
        truth
            .bindings()
            .iter()
            .enumerate()
            .map(|(k, b)| NodeHold {
                node: b.node,
                world_from_sensor: rot_z(drift_deg(k))
                    * rot_z(heading_deg)
                    * p.get(b.segment)
                    * b.segment_from_sensor,
                samples: 200,
                max_deviation_deg: 0.4,
            })
            .collect()
    }

    fn check_recovers(pose: ResetPose) {
        // Calibrated facing 10 deg; since then the subject turned to 85 deg, three straps
        // slipped (tilt and twist), four nodes drifted far (a disturbed magnetometer), the
        // rest a fraction of a degree; the calibration in force still says 10 deg.
        let old = calibration(10.0, strap);
        let slipped = |k: usize| match k {
            2 | 7 | 12 => strap(k) * rot_x(12.0) * rot_z(15.0),
            _ => strap(k),
        };
        let truth = calibration(85.0, slipped);
        let drift = |k: usize| match k {
            0 => 0.3,
            4 => 25.0,
            9 => -18.0,
            11 => -0.2,
            13 => 33.0,
            15 => -12.0,
            _ => 0.0,
        };
        let held = holds(pose, 85.0, &truth, drift);
        let r = realign(&old, &held, pose, &Rules::default(), 2_000).unwrap();
        let heading_error = wrap_pi((r.heading_deg - 85.0).to_radians()).to_degrees();
        assert!(
            heading_error.abs() < 0.5,
            "{pose}: heading {}",
            r.heading_deg
        );
        assert_eq!(r.calibration.created_unix_ms(), 2_000);
        assert_eq!(r.calibration.model_id(), "test-model");
        assert!((r.calibration.heading_deg() - r.heading_deg).abs() < 1e-9);
        let body = BodyModel::from_height(1.8);
        let p = pose.body_pose(&body);
        let mut worst: f64 = 0.0;
        for ((new, t), h) in r
            .calibration
            .bindings()
            .iter()
            .zip(truth.bindings())
            .zip(&held)
        {
            // Bindings unchanged.
            assert_eq!((new.node, new.segment), (t.node, t.segment));
            // Every segment is where the subject holds it, drifted nodes included.
            let world = h.world_from_sensor * new.segment_from_sensor.inverse();
            let want = rot_z(85.0) * p.get(new.segment);
            let e = angle_between(&world, &want).to_degrees();
            worst = worst.max(e);
            assert!(e < 0.5, "{pose} {}: {e} deg", new.segment);
        }
        // Nodes that did not drift (beyond 0.3 deg) get their true strapping back.
        for (k, (new, t)) in r
            .calibration
            .bindings()
            .iter()
            .zip(truth.bindings())
            .enumerate()
        {
            if drift(k).abs() <= 0.3 {
                let e = angle_between(&new.segment_from_sensor, &t.segment_from_sensor);
                assert!(
                    e.to_degrees() < 0.5,
                    "{pose} {}: {}",
                    new.segment,
                    e.to_degrees()
                );
            }
        }
        eprintln!(
            "{pose}: heading error {heading_error:.3} deg, worst segment {worst:.3} deg; \
             offsets {:?}",
            r.nodes
                .iter()
                .map(|n| (n.segment.name(), n.heading_offset_deg.map(|d| d.round())))
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn a_reset_in_the_i_pose_recovers_strapping_and_heading() {
        check_recovers(ResetPose::I);
    }

    #[test]
    fn a_reset_in_the_t_pose_recovers_strapping_and_heading() {
        check_recovers(ResetPose::T);
    }

    #[test]
    fn a_missing_node_is_named_and_nothing_changes() {
        let cal = calibration(0.0, strap);
        let mut held = holds(ResetPose::I, 0.0, &cal, |_| 0.0);
        let gone = held.remove(5);
        let e = realign(&cal, &held, ResetPose::I, &Rules::default(), 2).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(&e, ResetError::NotHeld { missing, moving, .. }
                if missing.len() == 1 && missing[0].node == gone.node && moving.is_empty()),
            "{e:?}"
        );
        assert!(text.contains(&gone.node.to_string()), "{text}");
        assert!(text.contains("LeftForearm"), "{text}");
        assert!(text.contains("did not answer"), "{text}");
        assert!(text.starts_with("nothing changed"), "{text}");
        // Too few samples count as missing too.
        let mut held = holds(ResetPose::I, 0.0, &cal, |_| 0.0);
        held[3].samples = 2;
        let e = realign(&cal, &held, ResetPose::I, &Rules::default(), 2).unwrap_err();
        assert!(e.to_string().contains("LeftShoulder"), "{e}");
    }

    #[test]
    fn a_moving_node_is_named_and_nothing_changes() {
        let cal = calibration(0.0, strap);
        let mut held = holds(ResetPose::T, 0.0, &cal, |_| 0.0);
        held[2].max_deviation_deg = 7.5;
        held[16].max_deviation_deg = f64::NAN;
        let e = realign(&cal, &held, ResetPose::T, &Rules::default(), 2).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(&e, ResetError::NotHeld { missing, moving, .. }
                if missing.is_empty() && moving.len() == 2),
            "{e:?}"
        );
        assert!(text.contains("127.0.1.3:9250 (Head) 7.5 deg"), "{text}");
        assert!(text.contains("RightFoot"), "{text}");
        assert!(text.contains("moved"), "{text}");
    }

    #[test]
    fn the_wrong_pose_is_refused() {
        let cal = calibration(0.0, strap);
        // Held the T-pose, asked for the I-pose: the arms are 80 deg off.
        let held = holds(ResetPose::T, 30.0, &cal, |_| 0.0);
        let e = realign(&cal, &held, ResetPose::I, &Rules::default(), 2).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(&e, ResetError::NotInPose { nodes, .. } if nodes.len() == 6),
            "{e:?}"
        );
        assert!(text.contains("LeftUpperArm"), "{text}");
        assert!(text.contains("--pose t"), "{text}");
    }

    #[test]
    fn poses_parse() {
        assert_eq!("i".parse::<ResetPose>(), Ok(ResetPose::I));
        assert_eq!("T".parse::<ResetPose>(), Ok(ResetPose::T));
        assert_eq!("t-pose".parse::<ResetPose>(), Ok(ResetPose::T));
        assert!("x".parse::<ResetPose>().is_err());
        assert_eq!(ResetPose::I.gesture(), Gesture::ArmsDown);
    }
}
