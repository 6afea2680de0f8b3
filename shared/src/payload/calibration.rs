//! The calibration request-response and the prompts the calibration tool publishes.

use super::*;
use bytemuck::{Pod, Zeroable};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// One binding of a calibration request.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.Binding.v2")]
pub struct Binding {
    /// The node.
    pub addr: NodeAddr,
    /// `segment_from_sensor`, **w, x, y, z**.
    pub segment_from_sensor_wxyz: [f32; 4],
    /// [`Segment`] id.
    pub segment: u8,
    /// The actor wearing the node, below [`CalibrationRequest::actor_count`]. (v1: padding.)
    pub actor: u8,
    pub _pad: [u8; 2],
}

/// One actor of a calibration request.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.ActorBody.v1")]
pub struct ActorBody {
    /// The actor's body height, metres (segment lengths scale with it).
    pub body_height_m: f32,
    /// Direction the actor faced in the T-pose, degrees counter-clockwise from north.
    pub heading_deg: f32,
}

/// A calibration sent to the running service (request-response).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.CalibrationRequest.v4")]
pub struct CalibrationRequest {
    /// When the calibration was made (ms since the Unix epoch); the service answers with the id it got.
    pub created_unix_ms: u64,
    /// Unique per request (`Ticket`): the answer carries it back, and a client takes only
    /// the answer with its own id.
    pub request_id: u64,
    /// When the client stops waiting (ns since the Unix epoch; 0: it did not say): a request
    /// the service takes up after it is dropped, not carried out.
    pub deadline_ns: u64,
    /// Actors in use at the front of `actors` (1 for one subject; v3 had one body height and
    /// heading where `actors[0]` is now).
    pub actor_count: u32,
    /// Bindings in use at the front of `bindings`.
    pub count: u32,
    /// Each actor's body and heading, `actor_count` of them, actor 0 first.
    pub actors: [ActorBody; MAX_ACTORS],
    /// Model id, UTF-8, zero padded.
    pub model_id: [u8; 60],
    /// One per node, `count` of them.
    pub bindings: [Binding; MAX_NODES],
    pub _pad: u32,
}

impl Default for CalibrationRequest {
    fn default() -> CalibrationRequest {
        CalibrationRequest::zeroed()
    }
}

/// The service's answer to a [`CalibrationRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.CalibrationResponse.v2")]
pub struct CalibrationResponse {
    /// Id the calibration got when accepted, 0 when rejected.
    pub calibration_id: u64,
    /// The [`CalibrationRequest::request_id`] this answers.
    pub request_id: u64,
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
        put_text(&mut r.reason, reason);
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
#[type_name("flextrack.CalibrationPrompt.v2")]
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
    /// The actor asked (0-based, as the calibration numbers them), or [`EVERY_ACTOR`] (255):
    /// everybody (one actor, or several taking the pose together). With several actors taking
    /// the poses one after another, the others stand still.
    pub actor: u8,
    /// Turn on the spot by this much before taking the pose, degrees counter-clockwise seen
    /// from above (180: face the other way; 0: stay as you are). Several actors taking the
    /// poses one after another turn before their T-pose, which tells their nodes from the
    /// others' (`flextrack_calib::actors`).
    pub turn_deg: i16,
    pub _reserved: u16,
}

/// [`CalibrationPrompt::actor`] of a prompt for every actor.
pub const EVERY_ACTOR: u8 = 255;
