//! The virtual performer: a subject of some height, facing a random heading, moving through a
//! timeline of activities with human-like transitions and per-execution variation.
//!
//! Two kinds of activity:
//! - *free* ones (held gestures, idle sway, the walk on a circle, waving, a BVH clip): body
//!   poses placed at a pelvis position; nothing keeps the feet still (the circle walk's feet
//!   slide, a clip's feet do what the file's do);
//! - *grounded* ones ([`Activity::Stand`], [`Activity::WalkPath`], [`Activity::Turn`],
//!   [`Activity::Crouch`], [`Activity::Jump`], [`Activity::Sit`], and [`Activity::Script`]
//!   of those): the feet are planned first (footsteps, contact phases) and the legs are solved
//!   by inverse kinematics on the body model from the hip joints to the planned ankles, so that
//!   forward kinematics of the orientations puts a foot in contact exactly where it was put
//!   down, on the floor (`z = 0`), for as long as it stays there. The pelvis trajectory is
//!   smooth; in a jump's flight the whole body moves as one rigid body on a parabola, so every
//!   sensor reads free fall (0 g).
//!
//! Every grounded activity starts and ends in the same relaxed stance (feet under the hips,
//! arms hanging), at the place and heading where the previous one ended: consecutive grounded
//! activities join without a slide.
//!
//! [`Performer::sample`] is a function of time, so every virtual node can ask for the pose at
//! the instant it answers a query; it does not allocate. [`WorldPose`] carries the truth a
//! benchmark needs: pelvis position, every segment's orientation, both feet (ankle, toe) and
//! whether each is in contact. The timeline can be extended while running (the calibration
//! tool's prompts do that).
//!
//! Frames and units everywhere: ENU world (`x` east, `y` north, `z` up), metres, seconds,
//! radians unless a name says degrees; the floor is the plane `z = 0`.

use crate::clip::Clip;
use flextrack_shared::body::{BodyModel, SEGMENT_COUNT, Segment};
use flextrack_shared::math::Rotation;
use flextrack_shared::pose::{BodyPose, Gesture, GestureShape};
use nalgebra::{Point3, Vector2, Vector3};
use rand_chacha::ChaCha8Rng;
use std::sync::{Arc, Mutex, RwLock};

use Segment::*;

mod poses;
mod rig;
mod timeline;
use rig::*;
mod gait;
mod grounded;
mod script;
pub use gait::*;
pub use grounded::*;
pub use poses::*;
pub use script::*;

/// Index of the left foot in [`WorldPose::feet`].
pub const LEFT: usize = 0;
/// Index of the right foot in [`WorldPose::feet`].
pub const RIGHT: usize = 1;

/// One foot of the truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootTruth {
    /// The ankle: the foot segment's origin by forward kinematics, world, metres; ankle height
    /// (`-BodyModel::tip(Foot).z`, 3.9 % of body height) above the floor when the foot is flat
    /// on it.
    pub ankle: Point3<f64>,
    /// The toe: the foot segment's bone tip (`BodyModel::tip(Foot)`: ahead of the ankle and
    /// down at sole level), the point under the toes; on the floor (`z = 0`) whenever the foot
    /// is in contact.
    pub toe: Point3<f64>,
    /// The foot is on the floor. In a grounded activity ([`WorldPose::grounded`]) its toe point
    /// does not move while this holds (the ankle does not move either while the foot is flat;
    /// it rises when the heel comes up at push-off). In a free activity this is a guess from
    /// height (toe or heel within 2 cm of the floor).
    pub contact: bool,
}

/// Where the performer is and how every segment is oriented, in the world frame (ENU).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldPose {
    /// Pelvis origin (mid-hip), metres.
    pub pelvis_position: Point3<f64>,
    /// `world_from_segment` of every segment.
    pub world_from_segment: [Rotation; SEGMENT_COUNT],
    /// Both feet, [`LEFT`] and [`RIGHT`], by forward kinematics of the two fields above
    /// (`BodyModel::forward_kinematics`, the computation a client of the skeleton does).
    pub feet: [FootTruth; 2],
    /// The pose comes from a grounded activity: the feet were planned, the contact flags are
    /// exact and a foot in contact stands still. `false` for free activities and for the
    /// blend between a free and a grounded one.
    pub grounded: bool,
}

/// What the performer does during one step of the timeline.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)] // a handful per session; boxing buys nothing
pub enum Activity {
    /// Hold a gesture, with this execution's own shape and joint errors (`pose`, computed once),
    /// swaying slightly.
    Hold {
        gesture: Gesture,
        shape: GestureShape,
        pose: BodyPose,
        sway_phase: f64,
    },
    /// Stand with arms hanging, swaying and looking around.
    Idle,
    /// Walk a circle of 2.5 m radius at 1.1 m/s, arms swinging (free: the feet slide).
    Walk,
    /// Wave the right hand above the head.
    Wave,
    /// Play a BVH clip, looping.
    Clip(Arc<Clip>),
    /// Grounded: stand relaxed on both planted feet, the pelvis swaying over them, arms
    /// hanging, the head looking around. Endless (in a script: for the seconds given).
    Stand,
    /// Grounded: walk a path of straight legs joined by turns, heading along the path, arms
    /// swinging, feet planted at every step; starts and stops standing.
    WalkPath(Arc<Gait>),
    /// Grounded: turn on the spot, stepping round.
    Turn(Arc<Gait>),
    /// Grounded: squat down and back up, feet flat on the floor.
    Crouch(Crouch),
    /// Grounded: jump (countermovement, push-off on the toes, ballistic flight, landing).
    Jump(Jump),
    /// Grounded: sit down on a chair (thighs horizontal), stay, stand up.
    Sit(Sit),
    /// Grounded: a sequence of grounded activities, each starting where the previous ended,
    /// optionally looping (each loop starting where the last one ended).
    Script(Arc<Script>),
}

impl Activity {
    /// A short name for logs and status lines.
    pub fn label(&self) -> String {
        match self {
            Activity::Hold { gesture, .. } => gesture.name().to_owned(),
            Activity::Idle => "idle".into(),
            Activity::Walk => "walk".into(),
            Activity::Wave => "wave".into(),
            Activity::Clip(c) => format!("clip {}", c.name),
            Activity::Stand => "stand".into(),
            Activity::WalkPath(_) => "walk-path".into(),
            Activity::Turn(_) => "turn".into(),
            Activity::Crouch(_) => "crouch".into(),
            Activity::Jump(_) => "jump".into(),
            Activity::Sit(_) => "sit".into(),
            Activity::Script(_) => "script".into(),
        }
    }

    /// Whether the feet are planned (see the module documentation).
    pub fn is_grounded(&self) -> bool {
        matches!(
            self,
            Activity::Stand
                | Activity::WalkPath(_)
                | Activity::Turn(_)
                | Activity::Crouch(_)
                | Activity::Jump(_)
                | Activity::Sit(_)
                | Activity::Script(_)
        )
    }

    /// How long the activity lasts, seconds, if it ends by itself (after that the performer
    /// stands still in the relaxed stance where it ended); `None` for endless ones.
    pub fn duration(&self) -> Option<f64> {
        match self {
            Activity::WalkPath(g) | Activity::Turn(g) => Some(g.duration),
            Activity::Crouch(c) => Some(c.duration()),
            Activity::Jump(j) => Some(j.duration()),
            Activity::Sit(s) => Some(s.duration()),
            Activity::Script(s) => (!s.looping).then_some(s.cycle),
            _ => None,
        }
    }

    /// The label of what the activity does `t` seconds after it began (inside a script: the
    /// script's current item).
    pub fn label_at(&self, t: f64) -> String {
        match self {
            Activity::Script(s) => s
                .item_at(t)
                .map_or_else(|| "script".into(), |(i, _, _)| s.items[i].activity.label()),
            a => a.label(),
        }
    }

    /// The grounded rig `t` seconds into the activity, in the activity's own frame (origin on
    /// the floor at the start stance, `y` the starting heading); `None` for free activities.
    /// `until`: in a script, when the item ends (a stand fades its sway out by then).
    fn rig(&self, d: &Dims, t: f64, until: Option<f64>) -> Option<Rig> {
        Some(match self {
            Activity::Stand => stand(d, t, until),
            Activity::WalkPath(g) | Activity::Turn(g) => g.rig(d, t),
            Activity::Crouch(c) => c.rig(d, t),
            Activity::Jump(j) => j.rig(d, t),
            Activity::Sit(s) => s.rig(d, t),
            Activity::Script(s) => s.rig(d, t),
            _ => return None,
        })
    }

    /// Where a grounded activity leaves the performer, in its own frame: floor position of the
    /// final stance and heading change.
    fn end_frame(&self) -> (Vector2<f64>, f64) {
        match self {
            Activity::WalkPath(g) | Activity::Turn(g) => g.end,
            Activity::Jump(j) => (Vector2::new(0.0, j.distance_m), 0.0),
            Activity::Script(s) => s.net,
            _ => (Vector2::zeros(), 0.0),
        }
    }
}

/// A grounded activity that is not [`Activity::Stand`] or [`Activity::Script`] was asked for
/// where only grounded ones can go, or a script was empty.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScriptError {
    #[error(
        "{0} is not a grounded activity: a script holds stand, walk-path, turn, crouch, jump and sit"
    )]
    NotGrounded(String),
    #[error("a script needs at least one activity")]
    Empty,
}

/// A local pose: the body pose and where the pelvis is relative to the step's origin.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LocalPose {
    pub(crate) body: BodyPose,
    /// Pelvis displacement on the floor, in the step's heading frame (x right, y forward).
    pub(crate) displacement: Vector3<f64>,
    /// Heading change since the step began, radians.
    pub(crate) turn: f64,
    /// Pelvis height above the floor.
    pub(crate) pelvis_height: f64,
}

/// One step of the timeline.
#[derive(Debug, Clone)]
pub struct Step {
    pub start: f64,
    pub activity: Activity,
    /// Seconds to blend from the previous step.
    pub transition: f64,
    /// Where the step starts: floor position and heading.
    origin: Vector3<f64>,
    heading: f64,
}

impl Step {
    pub fn start(&self) -> f64 {
        self.start
    }
}

/// How much a subject varies from one execution of a gesture to the next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Execution {
    /// Standard deviation of the gesture's shape angles (elbow, head, thigh), degrees.
    pub shape_sd_deg: f64,
    /// Standard deviation of the extra error of every joint about a random axis, degrees.
    pub joint_sd_deg: f64,
    /// Amplitude of the sway while holding a pose, degrees.
    pub sway_deg: f64,
}

impl Default for Execution {
    fn default() -> Execution {
        Execution {
            shape_sd_deg: 4.0,
            joint_sd_deg: 3.0,
            sway_deg: 0.4,
        }
    }
}

/// The virtual performer.
pub struct Performer {
    pub body: BodyModel,
    dims: Dims,
    execution: Execution,
    steps: RwLock<Vec<Step>>,
    rng: Mutex<ChaCha8Rng>,
}

/// The parts of a pose before the legs are solved.
#[derive(Debug, Clone, Copy)]
enum Parts {
    /// A free activity's pose in its heading frame, and where it stands.
    Free {
        body: BodyPose,
        pos: Vector3<f64>,
        heading: f64,
        height: f64,
    },
    /// A grounded rig, in the world frame.
    Rig(Rig),
    /// World orientations and pelvis (a blend of a free and a grounded pose).
    World {
        world: [Rotation; SEGMENT_COUNT],
        pelvis: Vector3<f64>,
    },
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic elsewhere while holding the lock leaves consistent data (plain values).
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn read<T>(m: &RwLock<T>) -> std::sync::RwLockReadGuard<'_, T> {
    m.read().unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn write<T>(m: &RwLock<T>) -> std::sync::RwLockWriteGuard<'_, T> {
    m.write().unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn current(steps: &[Step], t: f64) -> usize {
    // Steps are in start order: the last one started at or before `t`.
    steps.partition_point(|s| s.start <= t).saturating_sub(1)
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// The quintic ease (zero velocity and acceleration at both ends).
fn smoother(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * x * (x * (6.0 * x - 15.0) + 10.0)
}

/// `x`, or `default` when it is not a finite number.
fn finite(x: f64, default: f64) -> f64 {
    if x.is_finite() { x } else { default }
}

// ---------------------------------------------------------------------------------------------
// Grounded activities: planned feet, legs by inverse kinematics.
// ---------------------------------------------------------------------------------------------
