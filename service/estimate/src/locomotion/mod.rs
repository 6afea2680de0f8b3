//! Root translation from foot contact: where the pelvis is in the world, from the segments'
//! orientations alone (and, for jumps, the specific force of the pelvis or feet nodes).
//!
//! The feet are the only link to the world. While a foot is on the floor one point of its sole
//! (its *pivot*) does not move, and the leg chain from that point up gives the pelvis:
//! `pelvis = pivot_world - pivot_relative_to_pelvis(current orientations)`.
//!
//! - **Pivot.** Each foot's sole is the line from the heel (under and behind the ankle) to the
//!   toe tip (the body model's foot bone tip, at sole level). A rigid foot on a flat floor rolls
//!   on the lowest end of that line: the heel while the toes are up, the toe tip while the heel
//!   is up; while the foot is flat the pivot is the sole point under the ankle (a flat foot that
//!   turns about the vertical turns about it, so turning on the spot does not move the body). The
//!   pivot changes with hysteresis, and the new pivot is locked where it is at that moment, so
//!   heel-to-toe roll neither skates nor jumps.
//! - **Contact.** Heights are compared relative to the pelvis (independent of any estimate): a
//!   foot comes into contact when its lowest point is within `contact_on_rel_m` of the other
//!   foot's, near the floor and not sweeping past the other foot; it leaves when it is more than
//!   `contact_off_rel_m` higher. The lowest foot is always in contact unless the body flies.
//! - **Weights.** Each foot in contact proposes a pelvis (its lock minus its current leg chain);
//!   the estimate is their weighted mean. A foot's weight falls exponentially with its height
//!   above the other foot (`weight_rel_scale_m` beyond `weight_flat_rel_m`) and with the speed
//!   of the two feet relative to each other when it is the higher one (of two feet that move
//!   apart, the higher one is the one that moves), or when the other has been carrying the body
//!   (a swinging heel can dip below a planted sole by a centimetre in a short or turning step).
//!   In double support, once one foot has kept still (its angular speed below
//!   `FOOT_STILL_RAD_S`, what a flat foot does) for `HANDOVER_HOLD_S`, the other, turning foot
//!   (rolling off its toes) loses its weight with `HANDOVER_TAU_S`: the height difference alone
//!   comes too late at toe-off when the chains' errors are a centimetre. Once both feet have
//!   kept still for `BOTH_STILL_S` (standing, crouching), the height difference counts less and
//!   less over as long again, and they share the body evenly: in a deep crouch the chains
//!   disagree by centimetres, and the foot that looked higher would otherwise show all of it.
//!   Optionally (`old_weight` < 1; off by
//!   default) the foot that carried the body before the other became the lower one loses weight
//!   over `transfer_s`, back to equal after `share_after_s` of double support. A new lock is
//!   always taken where the foot is at that moment, and locks that disagree by more than
//!   `relax_dead_band_m` are drawn together, so changing weights never make the output jump.
//! - **Floor.** The floor starts where the lowest foot is at the first frame (z = 0 for the
//!   default start). Locks within `floor_band_m` of it are drawn to it (`floor_pull_tau_s`), so
//!   the small height errors of each new lock do not add up over many steps; a stance foot
//!   locked further away stands on another level, which becomes the floor after
//!   `level_hold_s`. No foot point is let deeper than `penetration_max_m` below the floor (the
//!   body is lifted instead). Crouching lowers the pelvis by itself: both feet stay locked and
//!   the legs fold.
//! - **Flight.** When the specific force of the pelvis (or of both feet) falls below
//!   `free_fall_enter` the body flies: the pelvis leaves with its velocity at take-off (the
//!   pelvis's specific force integrated and drawn to the legs' velocity; without it, a fit of
//!   its last positions) and falls with gravity plus the measured pelvis specific force (~0 in
//!   flight). It lands when a foot reaches the floor (that foot is locked there), or when the
//!   specific force says it is supported again (`free_fall_exit` for 10 ms, or one sample above
//!   `landing_impact`; the feet are then drawn down fast). A foot that reaches the floor while
//!   the body still falls freely is held at the floor and the flight goes on. Without specific
//!   force there is no flight: one foot always carries the body.
//! - **Pinned feet.** The pelvis is the weighted mean of the two legs' proposals, and the two
//!   chains disagree by the nodes' errors (a 1 deg error on a 0.9 m leg is 1.6 cm), so a foot
//!   shown from its chain creeps while it stands. While a foot is in contact and its pivot, as
//!   the orientations show it, moves slower than `pin_speed`, what it moves is taken back: the
//!   output turns the thigh and shank (two-bone inverse kinematics, the foot's own orientation
//!   kept) so that the foot stays, up to `pin_max_m`; otherwise the pin lets go over
//!   `pin_release_tau_s`. Only the output is pinned: the estimate itself does not depend on it.
//! - **Missing nodes.** A segment without a live node (or with a non-finite quaternion) follows
//!   its parent, except a shank between a live thigh and foot, taken halfway between them. A
//!   leg with such a segment cannot tell its foot's height, so with one such leg the other leg
//!   decides: the degraded leg carries the body only while the whole leg swings (its thigh
//!   flexing faster than `swing_hip_rate` and its foot turning faster than `swing_foot_rate`).
//!
//! Use (the query loop, per skeleton frame; specific force from each node's accelerometer):
//!
//! ```text
//! let mut root = RootEstimator::new(&calibration.body);        // once; no allocation after
//! let out = root.update(time_s, &world_from_segment, &live, &SpecificForce {
//!     pelvis: Some(world_from_sensor_pelvis * acc_g_pelvis * GRAVITY),
//!     ..SpecificForce::NONE
//! });
//! // out.pelvis_position (m, ENU world) replaces the pinned standing pelvis; out.pose has
//! // every segment's origin from it. New calibration: root.set_body(&body).
//! ```
//!
//! Called once per skeleton frame by the query loop: no allocation after construction, no
//! locking, no I/O. ENU world frame (z up), metres, seconds.

use flextrack_shared::body::{BodyModel, SEGMENT_COUNT, Segment, SegmentPositions};
use flextrack_shared::math::Rotation;
use nalgebra::{Point3, Vector3};

use flextrack_shared::math::GRAVITY;

mod contact;
mod estimator;
mod flight;
mod pin;

/// The feet in the order of every per-foot array of this module: left, right.
pub const FEET: [Segment; 2] = [Segment::LeftFoot, Segment::RightFoot];

/// Thigh, shank and foot of each leg (left, right).
pub const LEGS: [[Segment; 3]; 2] = [
    [
        Segment::LeftUpperLeg,
        Segment::LeftLowerLeg,
        Segment::LeftFoot,
    ],
    [
        Segment::RightUpperLeg,
        Segment::RightLowerLeg,
        Segment::RightFoot,
    ],
];

/// Time constant of a foot's speed for [`LocomotionConfig::pin_speed`], seconds.
const PIN_SPEED_TAU_S: f64 = 0.15;

/// A carrying foot this much higher than the other (fully at twice that) is leaving the floor:
/// higher than a swinging heel dips below a planted sole, metres.
const LIFT_ON_M: f64 = 0.01;

/// A foot turning slower than this is still (filtered angular speed, rad/s): what a foot
/// flat on the floor does, and a foot rolling onto its toes does not.
const FOOT_STILL_RAD_S: f64 = 0.6;
/// In double support, once one foot has been still this long (seconds) ...
const HANDOVER_HOLD_S: f64 = 0.04;
/// ... the other, turning one loses its weight with this time constant, seconds: a foot rolls
/// off its toes at the end of its stance, and the flat one takes the body.
const HANDOVER_TAU_S: f64 = 0.04;
/// Both feet still this long, then as long again, and they share the body evenly.
const BOTH_STILL_S: f64 = 0.25;

/// Pelvis positions kept for the take-off velocity (120 ms at 200 Hz).
const HISTORY: usize = 24;

/// Tuning of the estimator. Distances in metres, times in seconds, speeds in m/s, specific
/// forces in m/s².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocomotionConfig {
    /// Heel point behind the ankle, as a fraction of body height (Winter: foot length 0.152 H,
    /// of which 0.114 H in front of the ankle).
    pub heel_back_ratio: f64,
    /// A foot comes into contact when its lowest point is at most this much above the other
    /// foot's (both relative to the pelvis) ...
    pub contact_on_rel_m: f64,
    /// ... at most this much above the floor ...
    pub contact_on_height_m: f64,
    /// ... and the feet move relative to each other slower than this (unless it is the lowest).
    pub contact_on_speed: f64,
    /// A foot leaves contact when its lowest point is more than this above the other foot's.
    pub contact_off_rel_m: f64,
    /// Full weight up to this height above the other foot ...
    pub weight_flat_rel_m: f64,
    /// ... then the weight falls by `e` per this much more.
    pub weight_rel_scale_m: f64,
    /// Relative speed of the feet at which the higher foot keeps `1/e` of its weight.
    pub slip_speed: f64,
    /// Height above the other foot from which the slip rule applies fully.
    pub slip_rel_m: f64,
    /// Time constant of the relative velocity of the feet.
    pub slip_tau_s: f64,
    /// The other foot becomes the stance leader when it is this much lower.
    pub leader_margin_m: f64,
    /// Pivot hysteresis: heel (toe) when the toe (heel) is this much higher ...
    pub pivot_on_m: f64,
    /// ... back to flat when the difference is below this.
    pub pivot_off_m: f64,
    /// The former stance foot's weight falls to `old_weight` within this time after the other
    /// foot became the lower one ...
    pub transfer_s: f64,
    pub old_weight: f64,
    /// ... and returns to full after this long in double support (over the same time again).
    pub share_after_s: f64,
    /// Locks of feet in contact that disagree by more than `relax_dead_band_m` are drawn
    /// together with this time constant.
    pub relax_tau_s: f64,
    pub relax_dead_band_m: f64,
    /// With one leg missing a node (its foot's height is then unknown), the other, whole leg is
    /// in its swing, and the degraded leg carries the body, while its thigh flexes faster than
    /// this (rad/s) ...
    pub swing_hip_rate: f64,
    /// ... and its foot turns faster than this (rad/s) ...
    pub swing_foot_rate: f64,
    /// ... for this long (and as long again to end the swing).
    pub swing_hold_s: f64,
    /// Locked feet are drawn to the floor with this time constant ...
    pub floor_pull_tau_s: f64,
    /// ... and with this one for `landing_s` after a landing told by the specific force.
    pub landing_pull_tau_s: f64,
    pub landing_s: f64,
    /// Only locks within this of the floor are drawn to it; a stance foot locked further away
    /// stands on another level (a step, a platform) ...
    pub floor_band_m: f64,
    /// ... which becomes the floor after the stance foot has stayed there this long.
    pub level_hold_s: f64,
    /// No foot point goes deeper than this below the floor.
    pub penetration_max_m: f64,
    /// Free fall below this specific force ...
    pub free_fall_enter: f64,
    /// ... supported again above this (for 10 ms) ...
    pub free_fall_exit: f64,
    /// ... or at once above this (the impact of a landing).
    pub landing_impact: f64,
    /// A flight shorter than this is cancelled (not landed) when support returns.
    pub flight_confirm_s: f64,
    /// No flight lasts longer than this ...
    pub flight_max_s: f64,
    /// ... nor starts sooner than this after a landing ...
    pub flight_refractory_s: f64,
    /// ... nor goes on longer than this with a foot held at the floor (the specific force still
    /// telling free fall).
    pub flight_held_s: f64,
    /// Without the pelvis's specific force, the take-off velocity is fitted over this much of
    /// the pelvis's last positions ...
    pub takeoff_window_s: f64,
    /// ... with it, it is the specific force integrated, drawn to the legs' velocity with this
    /// time constant.
    pub inertial_tau_s: f64,
    /// Crouch below this fraction of the standing pelvis height above the floor.
    pub crouch_ratio: f64,
    /// Walking above this horizontal pelvis speed (smoothed).
    pub walking_speed: f64,
    /// Time constant of the reported pelvis velocity.
    pub velocity_tau_s: f64,
    /// A longer pause between frames restarts the velocity filters (and ends a flight).
    pub max_gap_s: f64,
    /// Pinned feet: while a foot is in contact and nearly still, the skeleton shows it where
    /// it was (the thigh and shank turned by a two-bone inverse kinematics so that its ankle
    /// gets there), up to this far from where the orientations alone put it, metres (0: no
    /// pinning) ...
    pub pin_max_m: f64,
    /// ... while its pivot, as the orientations show it, moves slower than this (m/s, over
    /// 0.15 s: a swinging foot low enough to count as in contact is let go) ...
    pub pin_speed: f64,
    /// ... and lets go with this time constant otherwise.
    pub pin_release_tau_s: f64,
    /// The cap while both feet stand still together (they share the body evenly then): a
    /// crouch bends both legs far, and their chains' errors grow with it. A foot keeps its pin
    /// when the other lifts, until it lifts itself.
    pub pin_max_double_m: f64,
}

impl Default for LocomotionConfig {
    fn default() -> LocomotionConfig {
        LocomotionConfig {
            heel_back_ratio: 0.038,
            contact_on_rel_m: 0.012,
            contact_on_height_m: 0.04,
            contact_on_speed: 1.0,
            contact_off_rel_m: 0.03,
            weight_flat_rel_m: 0.002,
            weight_rel_scale_m: 0.003,
            slip_speed: 0.35,
            slip_rel_m: 0.006,
            slip_tau_s: 0.03,
            leader_margin_m: 0.005,
            pivot_on_m: 0.004,
            pivot_off_m: 0.002,
            transfer_s: 0.08,
            old_weight: 1.0,
            share_after_s: 0.6,
            relax_tau_s: 0.1,
            relax_dead_band_m: 0.01,
            swing_hip_rate: 20f64.to_radians(),
            swing_foot_rate: 30f64.to_radians(),
            swing_hold_s: 0.03,
            floor_pull_tau_s: 0.25,
            landing_pull_tau_s: 0.05,
            landing_s: 0.3,
            floor_band_m: 0.05,
            level_hold_s: 1.0,
            penetration_max_m: 0.004,
            free_fall_enter: 0.35 * GRAVITY,
            free_fall_exit: 0.6 * GRAVITY,
            landing_impact: 1.5 * GRAVITY,
            flight_confirm_s: 0.03,
            flight_max_s: 1.2,
            flight_refractory_s: 0.15,
            flight_held_s: 0.1,
            takeoff_window_s: 0.02,
            inertial_tau_s: 0.1,
            crouch_ratio: 0.85,
            walking_speed: 0.25,
            velocity_tau_s: 0.15,
            max_gap_s: 0.25,
            pin_max_m: 0.02,
            pin_speed: 0.3,
            pin_release_tau_s: 0.08,
            pin_max_double_m: 0.03,
        }
    }
}

/// Specific force (what an accelerometer measures: acceleration minus gravity) of the nodes used
/// for flight detection, in the **world frame** (ENU), in **m/s²**: at rest `(0, 0, +9.81)`, in
/// free fall `(0, 0, 0)`. From a JY901: `world_from_sensor * acc_g * GRAVITY`. `None` (or a
/// non-finite value) when the node has no fresh acceleration. The pelvis decides when it is
/// given; otherwise both feet must agree.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SpecificForce {
    pub pelvis: Option<Vector3<f64>>,
    pub left_foot: Option<Vector3<f64>>,
    pub right_foot: Option<Vector3<f64>>,
}

impl SpecificForce {
    /// No accelerometer data: flight is never detected.
    pub const NONE: SpecificForce = SpecificForce {
        pelvis: None,
        left_foot: None,
        right_foot: None,
    };

    /// What a JY901 measures, in the world frame, m/s²: `world_from_sensor * acc_g * g`.
    pub fn of_sensor(world_from_sensor: &Rotation, acc_g: [f32; 3]) -> Vector3<f64> {
        world_from_sensor * Vector3::from(acc_g.map(f64::from)) * GRAVITY
    }

    /// Sets the force of `seg` when it is one flights are told by (pelvis, feet).
    pub fn set(&mut self, seg: Segment, f: Option<Vector3<f64>>) {
        match seg {
            Segment::Pelvis => self.pelvis = f,
            Segment::LeftFoot => self.left_foot = f,
            Segment::RightFoot => self.right_foot = f,
            _ => {}
        }
    }
}

/// What the body is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// On the floor, upright, the pelvis not moving horizontally.
    Standing,
    /// On the floor, upright, the pelvis moving horizontally.
    Walking,
    /// On the floor, the pelvis lower than `crouch_ratio` of its standing height.
    Crouch,
    /// Both feet off the floor (told by the specific force).
    Flight,
}

/// The point of a foot's sole that is held still while the foot is in contact.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pivot {
    Heel,
    /// The sole point under the ankle (the foot is flat).
    Flat,
    Toe,
}

/// The estimate of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RootOutput {
    /// The frame's time (the last accepted one: monotonic), seconds.
    pub time_s: f64,
    /// The pelvis (root) origin in the world, metres.
    pub pelvis_position: Point3<f64>,
    /// Its velocity, m/s (smoothed; in flight the ballistic velocity).
    pub pelvis_velocity: Vector3<f64>,
    /// Floor height (world z), metres.
    pub floor_z: f64,
    /// Left, right: whether the foot is on the floor.
    pub contact: [bool; 2],
    /// Left, right: each foot's share of the pelvis estimate (sum 1 on the floor, 0 in flight).
    pub contact_weight: [f64; 2],
    /// Left, right: each foot's pivot.
    pub pivot: [Pivot; 2],
    /// Left, right: the lowest point of each foot's sole in the world.
    pub foot_point: [Point3<f64>; 2],
    pub phase: Phase,
    /// The orientations used: a segment without a live node or with an invalid quaternion
    /// follows its parent, except a shank between a live thigh and foot, which is taken halfway
    /// between them; the pelvis keeps its last valid orientation. The thigh and shank of a
    /// pinned foot are turned to keep it where it stands (module documentation).
    pub world_from_segment: [Rotation; SEGMENT_COUNT],
    /// Forward kinematics from `pelvis_position` and `world_from_segment`.
    pub pose: SegmentPositions,
}

/// A foot's sole points relative to the pelvis origin, world axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Sole {
    heel: Vector3<f64>,
    flat: Vector3<f64>,
    toe: Vector3<f64>,
}

impl Sole {
    const ZERO: Sole = Sole {
        heel: Vector3::new(0.0, 0.0, 0.0),
        flat: Vector3::new(0.0, 0.0, 0.0),
        toe: Vector3::new(0.0, 0.0, 0.0),
    };

    fn point(&self, p: Pivot) -> Vector3<f64> {
        match p {
            Pivot::Heel => self.heel,
            Pivot::Flat => self.flat,
            Pivot::Toe => self.toe,
        }
    }

    fn lowest_z(&self) -> f64 {
        self.heel.z.min(self.toe.z)
    }

    fn lowest(&self) -> Vector3<f64> {
        if self.heel.z <= self.toe.z {
            self.heel
        } else {
            self.toe
        }
    }

    /// The pivot by the height of the heel against the toe, with hysteresis.
    fn pivot_after(&self, p: Pivot, on: f64, off: f64) -> Pivot {
        let dz = self.toe.z - self.heel.z;
        match p {
            _ if dz > on => Pivot::Heel,
            _ if dz < -on => Pivot::Toe,
            Pivot::Heel if dz < off => Pivot::Flat,
            Pivot::Toe if dz > -off => Pivot::Flat,
            p => p,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct FootState {
    contact: bool,
    /// World position of the pivot while in contact.
    lock: Point3<f64>,
    pivot: Pivot,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Flight {
    start: f64,
    position: Point3<f64>,
    velocity: Vector3<f64>,
    /// Since when a foot has been held at the floor while the body still falls freely.
    held: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Start {
    /// The pelvis here; the floor where the lowest foot is.
    Pelvis(Point3<f64>),
    /// The pelvis above (x, y); the lowest foot on a floor at height `z`.
    Floor { x: f64, y: f64, z: f64 },
}

/// The geometry the estimator uses, from the body model: leg offsets and sole points in their
/// segments' frames.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Geometry {
    /// Per leg: hip in the pelvis frame, knee in the thigh frame, ankle in the shank frame.
    joints: [[Vector3<f64>; 3]; 2],
    /// Heel, flat and toe points in the foot frame.
    sole: [Vector3<f64>; 3],
    /// Standing height of the pelvis above the floor.
    standing: f64,
}

impl Geometry {
    fn of(body: &BodyModel, cfg: &LocomotionConfig) -> Geometry {
        let mut joints = [[Vector3::zeros(); 3]; 2];
        for (leg, segs) in LEGS.iter().enumerate() {
            for (j, s) in segs.iter().enumerate() {
                joints[leg][j] = finite_vector(body.offset(*s));
            }
        }
        let toe = finite_vector(body.tip(Segment::LeftFoot));
        let heel_back = finite_or(cfg.heel_back_ratio * body.height_m, 0.0).max(0.0);
        Geometry {
            joints,
            sole: [
                Vector3::new(toe.x, -heel_back, toe.z),
                Vector3::new(toe.x, 0.0, toe.z),
                toe,
            ],
            standing: finite_or(body.offset(Segment::Pelvis).z, 0.0),
        }
    }
}

/// The root-translation estimator (see the module documentation). One per subject; call
/// [`RootEstimator::update`] once per skeleton frame.
#[derive(Debug, Clone)]
pub struct RootEstimator {
    body: BodyModel,
    cfg: LocomotionConfig,
    geom: Geometry,
    /// Set until the first frame, and by the resets.
    start: Option<Start>,
    /// Whether `time` has been set by a frame.
    clock: bool,
    time: f64,
    pelvis: Point3<f64>,
    floor_z: f64,
    feet: [FootState; 2],
    /// The stance foot (the lower one, with hysteresis) and since when.
    leader: usize,
    leader_since: f64,
    flight: Option<Flight>,
    last_pelvis_rotation: Rotation,
    prev_sole: [Sole; 2],
    /// Filtered velocity of the left pivot relative to the right one.
    rel_velocity: Vector3<f64>,
    /// Per leg: the thigh and foot orientations of the last frame, the thigh's filtered flexion
    /// rate and the foot's filtered angular speed (rad/s).
    prev_thigh_foot: [[Rotation; 2]; 2],
    hip_rate: [f64; 2],
    foot_rate: [f64; 2],
    /// Per foot: since when it has turned slower than [`FOOT_STILL_RAD_S`].
    foot_still_since: [Option<f64>; 2],
    /// With one degraded leg: whether the whole leg swings, and since when the cue disagrees.
    swinging: bool,
    swing_cue_since: Option<f64>,
    velocity: Vector3<f64>,
    /// The pelvis velocity from its specific force and the legs, while the force comes.
    inertial: Option<Vector3<f64>>,
    /// The pelvis's specific force of the last frame (for the trapezoidal integration).
    prev_force: Option<Vector3<f64>>,
    prev_pelvis: Point3<f64>,
    /// The pelvis the last output showed (for the pins: `prev_pelvis` moves with flights).
    prev_pelvis_shown: Point3<f64>,
    history: [(f64, Point3<f64>); HISTORY],
    history_len: usize,
    history_head: usize,
    /// Since when the specific force says "supported" (in flight).
    supported_since: Option<f64>,
    landing_until: f64,
    /// When the last flight ended.
    landed_at: f64,
    /// Since when the stance foot has been locked off the floor's level.
    off_level_since: Option<f64>,
    crouching: bool,
    /// Per foot: how far the skeleton shows its pivot from where the orientations put it
    /// (horizontal, world), metres; see [`LocomotionConfig::pin_max_m`].
    pin: [Vector3<f64>; 2],
    /// Per foot: the filtered speed of its pivot as the orientations show it, m/s.
    pin_speed: [f64; 2],
    /// Per leg: which of the pelvis, thigh, shank and foot came from a node in the last frame
    /// (bits 0-3); a change makes the chain jump, see [`RootEstimator::rejoin`].
    leg_sources: [u8; 2],
    out: RootOutput,
}

/// The lowest sole point relative to the pelvis of the feet whose height is known: with one leg
/// missing a node, only the other's.
fn trusted_lowest(sole: &[Sole; 2], whole: [bool; 2]) -> f64 {
    match whole {
        [true, false] => sole[0].lowest_z(),
        [false, true] => sole[1].lowest_z(),
        _ => sole[0].lowest_z().min(sole[1].lowest_z()),
    }
}

fn smoothstep(x: f64) -> f64 {
    let x = if x.is_finite() {
        x.clamp(0.0, 1.0)
    } else {
        1.0
    };
    x * x * (3.0 - 2.0 * x)
}

fn finite_or(x: f64, default: f64) -> f64 {
    if x.is_finite() { x } else { default }
}

fn finite_vector(v: Vector3<f64>) -> Vector3<f64> {
    v.map(|c| finite_or(c, 0.0))
}

#[cfg(test)]
mod tests;
