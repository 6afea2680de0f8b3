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
use nalgebra::{Matrix3, Point3, Vector3};

use flextrack_shared::math::GRAVITY;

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
struct Sole {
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
enum Start {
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

impl RootEstimator {
    /// An estimator for `body` with the default tuning. The first frame puts the lowest foot on
    /// the floor at z = 0 with the pelvis above the world origin (for a subject standing in the
    /// T-pose that is `body.standing_pelvis_position()`).
    pub fn new(body: &BodyModel) -> RootEstimator {
        RootEstimator::with_config(body, LocomotionConfig::default())
    }

    /// The same with a tuning of one's own.
    pub fn with_config(body: &BodyModel, cfg: LocomotionConfig) -> RootEstimator {
        let standing = body.standing_pelvis_position();
        let pose = body.forward_kinematics(&standing, &[Rotation::identity(); SEGMENT_COUNT]);
        let foot = FootState {
            contact: true,
            lock: Point3::origin(),
            pivot: Pivot::Flat,
        };
        let foot_point = [
            pose.tips[Segment::LeftFoot.index()],
            pose.tips[Segment::RightFoot.index()],
        ];
        RootEstimator {
            body: body.clone(),
            cfg,
            geom: Geometry::of(body, &cfg),
            start: Some(Start::Floor {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            }),
            clock: false,
            time: 0.0,
            pelvis: standing,
            floor_z: 0.0,
            feet: [foot; 2],
            leader: 0,
            leader_since: f64::NEG_INFINITY,
            flight: None,
            last_pelvis_rotation: Rotation::identity(),
            prev_sole: [Sole::ZERO; 2],
            rel_velocity: Vector3::zeros(),
            prev_thigh_foot: [[Rotation::identity(); 2]; 2],
            hip_rate: [0.0; 2],
            foot_rate: [0.0; 2],
            foot_still_since: [None; 2],
            swinging: false,
            swing_cue_since: None,
            velocity: Vector3::zeros(),
            inertial: None,
            prev_force: None,
            prev_pelvis: standing,
            prev_pelvis_shown: standing,
            history: [(0.0, Point3::origin()); HISTORY],
            history_len: 0,
            history_head: 0,
            supported_since: None,
            landing_until: f64::NEG_INFINITY,
            landed_at: f64::NEG_INFINITY,
            off_level_since: None,
            crouching: false,
            pin: [Vector3::zeros(); 2],
            pin_speed: [0.0; 2],
            leg_sources: [0; 2],
            out: RootOutput {
                time_s: 0.0,
                pelvis_position: standing,
                pelvis_velocity: Vector3::zeros(),
                floor_z: 0.0,
                contact: [true; 2],
                contact_weight: [0.5; 2],
                pivot: [Pivot::Flat; 2],
                foot_point,
                phase: Phase::Standing,
                world_from_segment: [Rotation::identity(); SEGMENT_COUNT],
                pose,
            },
        }
    }

    pub fn config(&self) -> &LocomotionConfig {
        &self.cfg
    }

    /// The body model in use.
    pub fn body(&self) -> &BodyModel {
        &self.body
    }

    /// A new body model (a new calibration). The feet in contact stay where they are and the
    /// pelvis follows from the new leg lengths at the next frame; the floor is kept. Does not
    /// allocate.
    pub fn set_body(&mut self, body: &BodyModel) {
        self.body.clone_from(body);
        self.geom = Geometry::of(body, &self.cfg);
        self.history_len = 0;
        self.restart_velocity();
    }

    /// Re-centres: at the next frame the pelvis is at `pelvis` and the floor is where the lowest
    /// foot is then; contacts start afresh. A non-finite position is ignored.
    pub fn reset(&mut self, pelvis: Point3<f64>) {
        if pelvis.coords.iter().all(|c| c.is_finite()) {
            self.start = Some(Start::Pelvis(pelvis));
        }
    }

    /// Re-centres: at the next frame the pelvis is above `(x, y)` with the lowest foot on a floor
    /// at height `floor_z`. Non-finite values are ignored.
    pub fn reset_on_floor(&mut self, x: f64, y: f64, floor_z: f64) {
        if x.is_finite() && y.is_finite() && floor_z.is_finite() {
            self.start = Some(Start::Floor { x, y, z: floor_z });
        }
    }

    /// The last estimate.
    pub fn output(&self) -> &RootOutput {
        &self.out
    }

    /// One frame. `time_s`: seconds, monotonic (a frame at the same or an earlier time, or at a
    /// non-finite time, is taken at the last time: the pose is re-evaluated but nothing
    /// time-dependent advances). `world_from_segment`: every segment's orientation (ENU);
    /// `live`: whether it comes from a live node (a segment that is not live, or whose
    /// quaternion is not finite, follows its parent; see [`RootOutput::world_from_segment`]).
    /// `force`: specific force for flight detection ([`SpecificForce::NONE`] without
    /// accelerometers).
    pub fn update(
        &mut self,
        time_s: f64,
        world_from_segment: &[Rotation; SEGMENT_COUNT],
        live: &[bool; SEGMENT_COUNT],
        force: &SpecificForce,
    ) -> &RootOutput {
        let (world, whole, sources) = self.sanitise(world_from_segment, live);
        let sole = [self.sole(&world, 0), self.sole(&world, 1)];
        for leg in 0..2 {
            if sources[leg] != self.leg_sources[leg] && self.start.is_none() {
                self.rejoin(leg, &world, &sole[leg]);
            }
        }
        self.leg_sources = sources;

        let mut dt = 0.0;
        let mut restarted = false;
        if time_s.is_finite() {
            if !self.clock {
                self.time = time_s;
                self.clock = true;
            } else if time_s > self.time {
                dt = time_s - self.time;
                self.time = time_s;
            } else if time_s < self.time - self.cfg.max_gap_s {
                // The clock restarted (a replay from its beginning): a gap on a new time base.
                self.rebase(time_s - self.time);
                restarted = true;
            }
        }
        let now = self.time;
        let gap = dt > self.cfg.max_gap_s || restarted;
        // The step the filters and the flight integrate over.
        let step = if gap { 0.0 } else { dt };
        if gap {
            self.history_len = 0;
            self.restart_velocity();
        }

        self.leg_rates(&world, step);
        for (since, rate) in self.foot_still_since.iter_mut().zip(self.foot_rate) {
            if step > 0.0 && rate < FOOT_STILL_RAD_S {
                since.get_or_insert(now);
            } else {
                *since = None;
            }
        }
        if let Some(start) = self.start.take() {
            self.begin(start, &sole, now);
        } else {
            self.track(&sole, whole, force, now, step, gap);
        }
        self.finish(&world, &sole, now, step);
        &self.out
    }

    /// Moves every stored time by `delta` (a new time base).
    fn rebase(&mut self, delta: f64) {
        self.time += delta;
        self.leader_since += delta;
        self.landing_until += delta;
        self.landed_at += delta;
        for t in [
            &mut self.supported_since,
            &mut self.off_level_since,
            &mut self.swing_cue_since,
        ]
        .into_iter()
        .flatten()
        {
            *t += delta;
        }
        if let Some(fl) = &mut self.flight {
            fl.start += delta;
        }
        for h in &mut self.history {
            h.0 += delta;
        }
    }

    /// A leg whose chain jumped because a node of it came or went (a node's first sample after
    /// start-up, a node lost): what the frames before showed of that leg says nothing of where
    /// its foot is now. Its foot is locked again where the chain puts it now (so the body does
    /// not move), its pin and rates start again, and its pivot's motion is not taken as the
    /// foot sliding.
    fn rejoin(&mut self, leg: usize, world: &[Rotation; SEGMENT_COUNT], sole: &Sole) {
        let [thigh, _, foot] = LEGS[leg];
        self.prev_thigh_foot[leg] = [world[thigh.index()], world[foot.index()]];
        self.hip_rate[leg] = 0.0;
        self.foot_rate[leg] = 0.0;
        self.foot_still_since[leg] = None;
        let f = &mut self.feet[leg];
        f.lock = self.pelvis + sole.point(f.pivot);
        self.prev_sole[leg] = *sole;
        self.pin[leg] = Vector3::zeros();
        // Not pinned until its speed is known again.
        self.pin_speed[leg] = 1.0;
    }

    /// Orientations with the fallbacks, whether each leg's three segments are live, and per
    /// leg which of the pelvis, thigh, shank and foot are (bits 0-3).
    fn sanitise(
        &mut self,
        input: &[Rotation; SEGMENT_COUNT],
        live: &[bool; SEGMENT_COUNT],
    ) -> ([Rotation; SEGMENT_COUNT], [bool; 2], [u8; 2]) {
        let mut world = [Rotation::identity(); SEGMENT_COUNT];
        let mut good = [false; SEGMENT_COUNT];
        for seg in Segment::ALL {
            let i = seg.index();
            let q = input[i].quaternion();
            let n = q.norm();
            good[i] = live[i] && q.coords.iter().all(|c| c.is_finite()) && n > 0.5 && n < 2.0;
            world[i] = if good[i] {
                Rotation::new_normalize(*q)
            } else {
                match seg.parent() {
                    Some(p) => world[p.index()],
                    None => self.last_pelvis_rotation,
                }
            };
        }
        if good[Segment::Pelvis.index()] {
            self.last_pelvis_rotation = world[Segment::Pelvis.index()];
        }
        // A shank without a node between a live thigh and foot: halfway between them (the knee
        // and the ankle share the bend) rather than a straight knee.
        for [thigh, shank, foot] in LEGS {
            let (t, f) = (thigh.index(), foot.index());
            if !good[shank.index()] && good[t] && good[f] {
                world[shank.index()] = world[t].slerp(&world[f], 0.5);
            }
        }
        let whole = LEGS.map(|leg| leg.iter().all(|s| good[s.index()]));
        let sources = LEGS.map(|leg| {
            let mut bits = u8::from(good[Segment::Pelvis.index()]);
            for (k, s) in leg.iter().enumerate() {
                bits |= u8::from(good[s.index()]) << (k + 1);
            }
            bits
        });
        (world, whole, sources)
    }

    /// The thighs' flexion rates and the feet's angular speeds, filtered.
    fn leg_rates(&mut self, world: &[Rotation; SEGMENT_COUNT], step: f64) {
        let lateral = world[Segment::Pelvis.index()] * Vector3::x();
        for (leg, [thigh, _, foot]) in LEGS.iter().enumerate() {
            let now = [world[thigh.index()], world[foot.index()]];
            if step > 0.0 {
                let k = 1.0 - (-step / self.cfg.slip_tau_s.max(1e-6)).exp();
                let turn = |i: usize| {
                    (now[i] * self.prev_thigh_foot[leg][i].inverse()).scaled_axis() / step
                };
                let hip = turn(0).dot(&lateral);
                let foot = turn(1).norm();
                if hip.is_finite() && foot.is_finite() {
                    self.hip_rate[leg] += (hip - self.hip_rate[leg]) * k;
                    self.foot_rate[leg] += (foot - self.foot_rate[leg]) * k;
                }
            }
            self.prev_thigh_foot[leg] = now;
        }
    }

    /// The sole of leg `leg` relative to the pelvis origin, world axes.
    fn sole(&self, world: &[Rotation; SEGMENT_COUNT], leg: usize) -> Sole {
        let [thigh, shank, foot] = LEGS[leg];
        let [hip_o, knee_o, ankle_o] = self.geom.joints[leg];
        let hip = world[Segment::Pelvis.index()] * hip_o;
        let knee = hip + world[thigh.index()] * knee_o;
        let ankle = knee + world[shank.index()] * ankle_o;
        let r = world[foot.index()];
        Sole {
            heel: ankle + r * self.geom.sole[0],
            flat: ankle + r * self.geom.sole[1],
            toe: ankle + r * self.geom.sole[2],
        }
    }

    /// The first frame, or the first after a reset.
    fn begin(&mut self, start: Start, sole: &[Sole; 2], now: f64) {
        let lo = sole[0].lowest_z().min(sole[1].lowest_z());
        let (pelvis, floor) = match start {
            Start::Pelvis(p) => (p, p.z + lo),
            Start::Floor { x, y, z } => (Point3::new(x, y, z - lo), z),
        };
        self.pelvis = pelvis;
        self.floor_z = floor;
        self.flight = None;
        for (foot, s) in self.feet.iter_mut().zip(sole) {
            foot.pivot = s.pivot_after(Pivot::Flat, self.cfg.pivot_on_m, self.cfg.pivot_off_m);
            foot.contact = s.lowest_z() - lo <= self.cfg.contact_on_rel_m;
            foot.lock = pelvis + s.point(foot.pivot);
        }
        self.lead(
            usize::from(sole[1].lowest_z() < sole[0].lowest_z()),
            now,
            true,
        );
        self.history_len = 0;
        self.prev_sole = *sole;
        self.pin = [Vector3::zeros(); 2];
        self.pin_speed = [0.0; 2];
        self.prev_pelvis_shown = pelvis;
        self.supported_since = None;
        self.landing_until = f64::NEG_INFINITY;
        self.off_level_since = None;
        self.restart_velocity();
    }

    /// A new stance leader; `settled`: as if after a long double support (equal weights).
    fn lead(&mut self, foot: usize, now: f64, settled: bool) {
        self.leader = foot;
        self.leader_since = if settled {
            now - 4.0 * self.cfg.share_after_s.max(self.cfg.transfer_s)
        } else {
            now
        };
    }

    fn restart_velocity(&mut self) {
        self.rel_velocity = Vector3::zeros();
        self.hip_rate = [0.0; 2];
        self.foot_rate = [0.0; 2];
        self.foot_still_since = [None; 2];
        self.velocity = Vector3::zeros();
        self.inertial = None;
        self.prev_pelvis = self.pelvis;
    }

    /// Every frame after the first.
    fn track(
        &mut self,
        sole: &[Sole; 2],
        whole: [bool; 2],
        force: &SpecificForce,
        now: f64,
        step: f64,
        gap: bool,
    ) {
        let cfg = self.cfg;
        // Relative velocity of the pivots (the same material points in both frames).
        if step > 0.0 {
            let moved = |i: usize| {
                let p = self.feet[i].pivot;
                sole[i].point(p) - self.prev_sole[i].point(p)
            };
            let d = moved(0) - moved(1);
            let k = 1.0 - (-step / cfg.slip_tau_s.max(1e-6)).exp();
            self.rel_velocity += (d / step - self.rel_velocity) * k;
        }
        let support = self.support(force);

        if self.flight.is_some() {
            self.fly(sole, whole, force, support, now, step, gap);
            return;
        }

        let lo = sole[0].lowest_z().min(sole[1].lowest_z());
        let rel = [sole[0].lowest_z() - lo, sole[1].lowest_z() - lo];
        let (w, _) = self.weights(&rel, now);
        let pelvis = self.blend(sole, &w);

        // Contacts on and off; the lowest foot is always in contact. New locks are where the
        // feet are now, so the pelvis does not move.
        let slow = self.rel_velocity.norm() < cfg.contact_on_speed;
        for i in 0..2 {
            let h = pelvis.z + sole[i].lowest_z() - self.floor_z;
            let foot = &mut self.feet[i];
            if !foot.contact
                && rel[i] <= cfg.contact_on_rel_m
                && h <= cfg.contact_on_height_m
                && (slow || rel[i] <= 0.0)
            {
                foot.contact = true;
                foot.lock = pelvis + sole[i].point(foot.pivot);
            }
        }
        for (i, &r) in rel.iter().enumerate() {
            if self.feet[i].contact && self.feet[1 - i].contact && r > cfg.contact_off_rel_m {
                self.feet[i].contact = false;
            }
        }
        let lowest = usize::from(rel[1] < rel[0]);
        if !self.feet[lowest].contact {
            let foot = &mut self.feet[lowest];
            foot.contact = true;
            foot.lock = pelvis + sole[lowest].point(foot.pivot);
        }
        // One degraded leg: its foot's height says nothing; the whole leg's swing decides.
        if whole[0] != whole[1] {
            let good = usize::from(whole[1]);
            let cue = self.hip_rate[good] > cfg.swing_hip_rate
                && self.foot_rate[good] > cfg.swing_foot_rate;
            if cue == self.swinging {
                self.swing_cue_since = None;
            } else if now - *self.swing_cue_since.get_or_insert(now) >= cfg.swing_hold_s {
                self.swinging = cue;
                self.swing_cue_since = None;
            }
            let stance = if self.swinging { 1 - good } else { good };
            let foot = &mut self.feet[stance];
            if !foot.contact {
                foot.contact = true;
                foot.lock = pelvis + sole[stance].point(foot.pivot);
            }
            self.feet[1 - stance].contact = false;
        } else {
            self.swinging = false;
            self.swing_cue_since = None;
        }
        // The stance leader: the lower foot, with hysteresis.
        let other = 1 - self.leader;
        if !self.feet[self.leader].contact
            || (self.feet[other].contact
                && sole[other].lowest_z() < sole[self.leader].lowest_z() - cfg.leader_margin_m)
        {
            self.lead(other, now, false);
        }
        self.pelvis = pelvis;

        // No foot deeper than allowed: lift the body.
        let depth = self.floor_z - (pelvis.z + trusted_lowest(sole, whole));
        if depth > cfg.penetration_max_m {
            self.shift_up(depth - cfg.penetration_max_m);
        }

        // The inertial velocity: the specific force integrated, drawn to the legs' velocity.
        let pelvis_force = force.pelvis.filter(|f| f.iter().all(|c| c.is_finite()));
        match (pelvis_force, step > 0.0) {
            (Some(f), true) => {
                let legs = (self.pelvis - self.prev_pelvis) / step;
                let v = match self.inertial {
                    Some(v) => {
                        // Trapezoidal; the legs' velocity is that of the middle of the step.
                        let mean = (f + self.prev_force.unwrap_or(f)) * 0.5;
                        let dv = (mean + Vector3::new(0.0, 0.0, -GRAVITY)) * step;
                        let k = 1.0 - (-step / cfg.inertial_tau_s.max(1e-6)).exp();
                        v + dv + (legs - (v + dv * 0.5)) * k
                    }
                    None => legs,
                };
                self.inertial = v.iter().all(|c| c.is_finite()).then_some(v);
            }
            (None, _) => self.inertial = None,
            _ => {}
        }
        if step > 0.0 || pelvis_force.is_none() {
            self.prev_force = pelvis_force;
        }

        // Take-off.
        if support == Some(false) && !gap && now - self.landed_at >= cfg.flight_refractory_s {
            self.push_history(now);
            let v = self.inertial.unwrap_or_else(|| self.takeoff_velocity(now));
            self.flight = Some(Flight {
                start: now,
                position: self.pelvis,
                velocity: v,
                held: None,
            });
            for f in &mut self.feet {
                f.contact = false;
            }
            self.supported_since = None;
        }
    }

    /// Whether a landing impact shows in the specific force.
    fn impact(&self, force: &SpecificForce) -> bool {
        [force.pelvis, force.left_foot, force.right_foot]
            .iter()
            .flatten()
            .any(|f| f.iter().all(|c| c.is_finite()) && f.norm() > self.cfg.landing_impact)
    }

    /// `Some(false)` in free fall, `Some(true)` when supported, `None` without data or between.
    fn support(&self, force: &SpecificForce) -> Option<bool> {
        let magnitude = |f: Option<Vector3<f64>>| {
            f.filter(|v| v.iter().all(|c| c.is_finite()))
                .map(|v| v.norm())
        };
        let (enter, exit) = (self.cfg.free_fall_enter, self.cfg.free_fall_exit);
        let classify = |m: f64| {
            if m < enter {
                Some(false)
            } else if m > exit {
                Some(true)
            } else {
                None
            }
        };
        if let Some(m) = magnitude(force.pelvis) {
            return classify(m);
        }
        match (magnitude(force.left_foot), magnitude(force.right_foot)) {
            (Some(l), Some(r)) if classify(l) == classify(r) => classify(l),
            _ => None,
        }
    }

    /// Each foot's share of the pelvis estimate (not normalised), and the evidence that it is
    /// planted (height and slip factors, 0..1).
    fn weights(&self, rel: &[f64; 2], now: f64) -> ([f64; 2], [f64; 2]) {
        let cfg = &self.cfg;
        let slip = self.rel_velocity.norm() / cfg.slip_speed.max(1e-6);
        let slip_keep = (-slip * slip).exp();
        let both = self.feet[0].contact && self.feet[1].contact;
        // Two feet that have both stood still for a while both stand, whichever looks higher
        // (in a deep crouch the legs' chains disagree by centimetres): they share the body
        // evenly, so that neither shows all of the disagreement.
        let standing_together = self
            .still_together_for(now)
            .map_or(0.0, |held| smoothstep((held - BOTH_STILL_S) / BOTH_STILL_S));
        let mut w = [0.0; 2];
        let mut planted = [0.0; 2];
        for i in 0..2 {
            if !self.feet[i].contact {
                continue;
            }
            let above = (rel[i] - cfg.weight_flat_rel_m).max(0.0);
            let height = (-above / cfg.weight_rel_scale_m.max(1e-6)).exp();
            let height = height + (1.0 - height) * standing_together;
            // Of two feet that move relative to each other, the one that moves is the higher
            // one, unless it has been carrying the body and the other not (its heel can dip
            // below a planted foot's sole in a short or turning step): then the other.
            let share = self.out.contact_weight;
            let carrier = |k: usize| smoothstep((share[k] - share[1 - k]) / 0.8);
            let high = smoothstep(rel[i] / cfg.slip_rel_m.max(1e-6));
            // ... but a carrier that is itself the higher one is leaving the floor (toe-off):
            // it is the mover then.
            let mover = if both {
                let lifting = smoothstep((rel[1 - i] - LIFT_ON_M) / LIFT_ON_M);
                (high * (1.0 - carrier(i))).max(carrier(1 - i) * (1.0 - lifting))
            } else {
                high
            };
            let slip_factor = 1.0 - (1.0 - slip_keep) * mover;
            let mut recency = 1.0;
            if both && i != self.leader {
                let tau = (now - self.leader_since).max(0.0);
                let share = cfg.share_after_s.max(1e-6);
                let drop = if tau < share {
                    smoothstep(tau / cfg.transfer_s.max(1e-6))
                } else {
                    1.0 - smoothstep((tau - share) / share)
                };
                recency = 1.0 - (1.0 - cfg.old_weight.clamp(0.0, 1.0)) * drop;
            }
            // Of two feet on the floor, a still one carries a turning one (rolling off its
            // toes) over.
            let mut handover = 1.0;
            if both
                && self.foot_still_since[i].is_none()
                && let Some(since) = self.foot_still_since[1 - i]
            {
                let held = now - since - HANDOVER_HOLD_S;
                if held > 0.0 {
                    handover = (-held / HANDOVER_TAU_S).exp();
                }
            }
            planted[i] = height * slip_factor;
            w[i] = planted[i] * recency * handover;
        }
        let total = w[0] + w[1];
        if total.is_nan() || total <= 1e-9 {
            // The lowest foot in contact carries the body.
            let pick = match (self.feet[0].contact, self.feet[1].contact) {
                (true, true) => usize::from(rel[1] < rel[0]),
                (false, true) => 1,
                _ => 0,
            };
            w = [0.0; 2];
            w[pick] = 1.0;
            planted[pick] = planted[pick].max(1e-3);
        }
        (w, planted)
    }

    /// How long both feet have been in contact and still together, seconds.
    fn still_together_for(&self, now: f64) -> Option<f64> {
        match self.foot_still_since {
            [Some(a), Some(b)] if self.feet[0].contact && self.feet[1].contact => {
                Some(now - a.max(b))
            }
            _ => None,
        }
    }

    /// The pelvis from the locked pivots.
    fn blend(&self, sole: &[Sole; 2], w: &[f64; 2]) -> Point3<f64> {
        let mut sum = Vector3::zeros();
        let mut total = 0.0;
        for i in 0..2 {
            if w[i] > 0.0 && self.feet[i].contact {
                sum += (self.feet[i].lock.coords - sole[i].point(self.feet[i].pivot)) * w[i];
                total += w[i];
            }
        }
        if total > 0.0 {
            Point3::from(sum / total)
        } else {
            // No foot in contact (not reached on the floor): keep the pelvis.
            self.pelvis
        }
    }

    /// Lifts the pelvis and every lock by `dz`.
    fn shift_up(&mut self, dz: f64) {
        self.pelvis.z += dz;
        for f in &mut self.feet {
            f.lock.z += dz;
        }
    }

    fn push_history(&mut self, now: f64) {
        if self.history_len > 0 {
            let last = (self.history_head + HISTORY - 1) % HISTORY;
            if self.history[last].0 >= now {
                self.history[last] = (now, self.pelvis);
                return;
            }
        }
        self.history[self.history_head] = (now, self.pelvis);
        self.history_head = (self.history_head + 1) % HISTORY;
        self.history_len = (self.history_len + 1).min(HISTORY);
    }

    /// The pelvis velocity at `now` from a least-squares quadratic of its last positions (linear
    /// with few samples; the smoothed velocity with fewer).
    fn takeoff_velocity(&self, now: f64) -> Vector3<f64> {
        let window = self.cfg.takeoff_window_s.max(1e-3);
        // Normal equations of x(τ) = c0 + c1 τ + c2 τ², τ = t - now (scaled by the window).
        let mut m = Matrix3::<f64>::zeros();
        let mut b = [Vector3::zeros(); 3];
        let mut n = 0;
        for k in 0..self.history_len {
            let (t, p) = self.history[(self.history_head + HISTORY - 1 - k) % HISTORY];
            let tau = (t - now) / window;
            if tau < -1.0 - 1e-9 {
                break;
            }
            let basis = [1.0, tau, tau * tau];
            for r in 0..3 {
                for c in 0..3 {
                    m[(r, c)] += basis[r] * basis[c];
                }
                b[r] += p.coords * basis[r];
            }
            n += 1;
        }
        let quadratic = if n >= 3 {
            m.try_inverse()
                .map(|inv| (b[0] * inv[(1, 0)] + b[1] * inv[(1, 1)] + b[2] * inv[(1, 2)]) / window)
        } else {
            None
        };
        let v = quadratic.or_else(|| {
            let (s0, s1, s2) = (m[(0, 0)], m[(0, 1)], m[(1, 1)]);
            let det = s0 * s2 - s1 * s1;
            (n >= 2 && det.abs() > 1e-12).then(|| (b[1] * s0 - b[0] * s1) / (det * window))
        });
        v.filter(|v| v.iter().all(|c| c.is_finite()))
            .unwrap_or(self.velocity)
    }

    /// A frame in flight.
    #[allow(clippy::too_many_arguments)]
    fn fly(
        &mut self,
        sole: &[Sole; 2],
        whole: [bool; 2],
        force: &SpecificForce,
        support: Option<bool>,
        now: f64,
        step: f64,
        gap: bool,
    ) {
        let cfg = self.cfg;
        let Some(mut fl) = self.flight else {
            return;
        };
        let measured = force
            .pelvis
            .filter(|f| f.iter().all(|c| c.is_finite()) && f.norm() < cfg.free_fall_exit);
        let acc = Vector3::new(0.0, 0.0, -GRAVITY) + measured.unwrap_or_else(Vector3::zeros);
        fl.position += fl.velocity * step + acc * (0.5 * step * step);
        fl.velocity += acc * step;
        self.pelvis = fl.position;
        self.flight = Some(fl);

        if support == Some(true) {
            self.supported_since.get_or_insert(now);
        } else {
            self.supported_since = None;
        }
        let depth = self.floor_z - (self.pelvis.z + trusted_lowest(sole, whole));
        let aloft = now - fl.start;
        let held_long = fl.held.is_some_and(|h| now - h > cfg.flight_held_s);
        if gap || aloft > cfg.flight_max_s || held_long {
            self.shift_up(depth.max(0.0));
            self.land(sole, now, true);
        } else if depth >= 0.0 && support == Some(false) && aloft > cfg.flight_confirm_s {
            // A foot reached the floor while the body still falls freely: the flight was lower
            // than the estimate; it goes on (for a while), the feet no lower than the floor.
            self.shift_up(depth);
            fl.position = self.pelvis;
            fl.held.get_or_insert(now);
            self.flight = Some(fl);
        } else if depth >= 0.0 && (fl.velocity.z <= 0.0 || aloft > cfg.flight_confirm_s) {
            // A foot reached the floor: it lands there.
            self.shift_up(depth);
            self.land(sole, now, false);
        } else if let Some(since) = self.supported_since {
            // Supported again: a short flight was none (the feet stay where they are); a real
            // one lands where the feet are, drawn down to the floor quickly.
            if aloft < cfg.flight_confirm_s || now - since >= 0.01 || self.impact(force) {
                self.land(sole, now, aloft >= cfg.flight_confirm_s);
            }
        }
    }

    /// Ends a flight: the lowest foot (and the other if it is as low) in contact where they are.
    fn land(&mut self, sole: &[Sole; 2], now: f64, pull_fast: bool) {
        self.flight = None;
        self.landed_at = now;
        self.supported_since = None;
        let lo = sole[0].lowest_z().min(sole[1].lowest_z());
        let lowest = usize::from(sole[1].lowest_z() < sole[0].lowest_z());
        for (i, (foot, s)) in self.feet.iter_mut().zip(sole).enumerate() {
            foot.contact = i == lowest || s.lowest_z() - lo <= self.cfg.contact_on_rel_m;
            foot.lock = self.pelvis + s.point(foot.pivot);
        }
        let both = self.feet[0].contact && self.feet[1].contact;
        self.lead(lowest, now, both);
        if pull_fast {
            self.landing_until = now + self.cfg.landing_s;
        }
        self.history_len = 0;
        self.inertial = None;
    }

    /// Pivots, locks, floor, velocity, phase and the output of a frame.
    fn finish(&mut self, world: &[Rotation; SEGMENT_COUNT], sole: &[Sole; 2], now: f64, step: f64) {
        let cfg = self.cfg;
        if !self.pelvis.coords.iter().all(|c| c.is_finite()) || !self.floor_z.is_finite() {
            // Not reached with finite geometry; start again where the output was.
            let last = self.out.pelvis_position;
            let p = if last.coords.iter().all(|c| c.is_finite()) {
                last
            } else {
                self.body.standing_pelvis_position()
            };
            self.begin(Start::Pelvis(p), sole, now);
        }
        let lo = sole[0].lowest_z().min(sole[1].lowest_z());
        let rel = [sole[0].lowest_z() - lo, sole[1].lowest_z() - lo];
        let in_flight = self.flight.is_some();
        let (mut w, planted) = if in_flight {
            ([0.0; 2], [0.0; 2])
        } else {
            self.weights(&rel, now)
        };
        let total = w[0] + w[1];
        if total > 0.0 {
            w = w.map(|x| x / total);
        }

        for (foot, s) in self.feet.iter_mut().zip(sole) {
            let p = s.pivot_after(foot.pivot, cfg.pivot_on_m, cfg.pivot_off_m);
            if p != foot.pivot {
                // The new pivot is locked where it is now.
                foot.pivot = p;
                foot.lock = self.pelvis + s.point(p);
            }
        }
        // How far each foot's pivot moved since the last frame as the orientations show it.
        let moved: [Vector3<f64>; 2] = std::array::from_fn(|i| {
            let p = self.feet[i].pivot;
            (self.pelvis + sole[i].point(p)) - (self.prev_pelvis_shown + self.prev_sole[i].point(p))
        });
        if !in_flight {
            let landing = now < self.landing_until;
            let tau = if landing {
                cfg.landing_pull_tau_s
            } else {
                cfg.floor_pull_tau_s
            };
            let pull = 1.0 - (-step / tau.max(1e-6)).exp();
            let relax = 1.0 - (-step / cfg.relax_tau_s.max(1e-6)).exp();
            for i in 0..2 {
                let foot = &mut self.feet[i];
                if !foot.contact {
                    continue;
                }
                // A foot that carries little follows where it is; locks that disagree with the
                // estimate beyond the dead band are drawn to it.
                let off = self.pelvis + sole[i].point(foot.pivot) - foot.lock;
                let follow = (1.0 - 2.0 * planted[i]).clamp(0.0, 1.0);
                let n = off.norm();
                let beyond = if n > cfg.relax_dead_band_m {
                    relax * (1.0 - cfg.relax_dead_band_m / n)
                } else {
                    0.0
                };
                foot.lock += off * follow.max(beyond);
                if landing || (foot.lock.z - self.floor_z).abs() <= cfg.floor_band_m {
                    foot.lock.z += (self.floor_z - foot.lock.z) * pull;
                }
            }
            // Another level: the stance foot stays locked away from the floor.
            let stance = &self.feet[self.leader];
            if !landing && stance.contact && (stance.lock.z - self.floor_z).abs() > cfg.floor_band_m
            {
                let since = *self.off_level_since.get_or_insert(now);
                if now - since >= cfg.level_hold_s {
                    self.floor_z = stance.lock.z;
                    self.off_level_since = None;
                }
            } else {
                self.off_level_since = None;
            }
            if step > 0.0 {
                self.push_history(now);
            }
        }

        // Velocity and phase.
        if step > 0.0 {
            let v = (self.pelvis - self.prev_pelvis) / step;
            let k = 1.0 - (-step / cfg.velocity_tau_s.max(1e-6)).exp();
            self.velocity += (v - self.velocity) * k;
        }
        if let Some(fl) = self.flight {
            self.velocity = fl.velocity;
        }
        self.prev_pelvis = self.pelvis;
        self.prev_sole = *sole;
        let height = self.pelvis.z - self.floor_z;
        let standing = self.geom.standing.max(1e-6);
        if height < cfg.crouch_ratio * standing {
            self.crouching = true;
        } else if height > (cfg.crouch_ratio + 0.03) * standing {
            self.crouching = false;
        }
        let phase = if in_flight {
            Phase::Flight
        } else if self.crouching {
            Phase::Crouch
        } else if self.velocity.xy().norm() > cfg.walking_speed {
            Phase::Walking
        } else {
            Phase::Standing
        };
        let together = self.still_together_for(now).is_some();

        let out = &mut self.out;
        out.time_s = now;
        out.pelvis_position = self.pelvis;
        out.pelvis_velocity = self.velocity;
        out.floor_z = self.floor_z;
        out.contact = [self.feet[0].contact, self.feet[1].contact];
        out.contact_weight = w;
        out.pivot = [self.feet[0].pivot, self.feet[1].pivot];
        out.foot_point = [
            self.pelvis + sole[0].lowest(),
            self.pelvis + sole[1].lowest(),
        ];
        out.phase = phase;
        out.world_from_segment = *world;
        // Pinned feet: a planted foot stays where it was although the two legs' chains do not
        // quite agree (the pelvis is their weighted mean, and the weights move).
        for (i, moved) in moved.iter().enumerate() {
            if step > 0.0 {
                let v = moved.xy().norm() / step;
                let k = 1.0 - (-step / PIN_SPEED_TAU_S).exp();
                self.pin_speed[i] += (v - self.pin_speed[i]) * k;
                if !self.pin_speed[i].is_finite() {
                    // Not known: not pinned now, and the filter starts again from there.
                    self.pin_speed[i] = 1.0;
                }
            }
        }
        let standing =
            |i: usize| !in_flight && self.feet[i].contact && self.pin_speed[i] < cfg.pin_speed;
        let contact = [standing(0), standing(1)];
        let cap = if contact[0] && contact[1] && together {
            cfg.pin_max_double_m.max(cfg.pin_max_m)
        } else {
            cfg.pin_max_m
        };
        for (i, moved) in moved.iter().enumerate() {
            let pin = &mut self.pin[i];
            if contact[i] && step > 0.0 && cfg.pin_max_m > 0.0 {
                // A foot that stands keeps what it was pinned by when the cap comes down (the
                // other foot lifting): only its growth is capped.
                let limit = cap.max(pin.norm());
                *pin -= Vector3::new(moved.x, moved.y, 0.0);
                let n = pin.norm();
                if n > limit {
                    *pin *= limit / n;
                }
            } else if step > 0.0 {
                *pin *= (-step / cfg.pin_release_tau_s.max(1e-6)).exp();
            }
            if !pin.iter().all(|c| c.is_finite()) || cfg.pin_max_m <= 0.0 {
                *pin = Vector3::zeros();
            }
            if pin.norm() > 1e-5 {
                reach(
                    &mut out.world_from_segment,
                    &self.geom.joints[i],
                    i,
                    &self.pin[i],
                );
            }
        }
        self.prev_pelvis_shown = self.pelvis;
        out.pose = self
            .body
            .forward_kinematics(&self.pelvis, &out.world_from_segment);
    }
}

/// Two-bone inverse kinematics: turns leg `leg`'s thigh and shank in `world` (the foot keeps its
/// orientation) so that its ankle moves by `by` (world, metres), as far as the leg reaches; the
/// knee bends in the plane it bends in and the leg turns by the smallest rotation. `joints`:
/// the hip, knee and ankle offsets ([`Geometry::joints`]).
fn reach(
    world: &mut [Rotation; SEGMENT_COUNT],
    joints: &[Vector3<f64>; 3],
    leg: usize,
    by: &Vector3<f64>,
) {
    let [thigh, shank, _] = LEGS[leg];
    let [_, knee_o, ankle_o] = joints;
    let (rt, rs) = (world[thigh.index()], world[shank.index()]);
    let upper = rt * knee_o;
    let lower = rs * ankle_o;
    let (l1, l2) = (upper.norm(), lower.norm());
    let now = upper + lower;
    let want = now + by;
    let (d0, d) = (now.norm(), want.norm());
    if !(l1 > 1e-6 && l2 > 1e-6 && d0 > 1e-6 && d > 1e-6) {
        return;
    }
    // The knee: bend (or straighten) it about its own axis so that hip-to-ankle is `d` long.
    let reachable = |x: f64| x.clamp((l1 - l2).abs() + 1e-4, l1 + l2 - 1e-4);
    let interior = |x: f64| {
        ((l1 * l1 + l2 * l2 - x * x) / (2.0 * l1 * l2))
            .clamp(-1.0, 1.0)
            .acos()
    };
    let bend = interior(reachable(d0)) - interior(reachable(d));
    let axis = upper.cross(&lower);
    let knee = if axis.norm() > 1e-9 && bend.abs() > 1e-9 {
        Rotation::from_axis_angle(&nalgebra::Unit::new_normalize(axis), bend)
    } else {
        Rotation::identity()
    };
    let lower_new = knee * lower;
    // Then the whole leg about the hip onto the wanted direction.
    let swing =
        Rotation::rotation_between(&(upper + lower_new), &want).unwrap_or_else(Rotation::identity);
    let (t, s) = (swing * rt, swing * knee * rs);
    if t.coords
        .iter()
        .chain(s.coords.iter())
        .all(|c| c.is_finite())
    {
        world[thigh.index()] = t;
        world[shank.index()] = s;
    }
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
mod tests {
    use super::*;
    use flextrack_shared::body::Segment::*;
    use flextrack_shared::math::angle_between;
    use std::f64::consts::TAU;

    const LIVE: [bool; SEGMENT_COUNT] = [true; SEGMENT_COUNT];
    /// Truth is integrated at 1 kHz.
    const TRUTH_HZ: f64 = 1000.0;

    fn rx(deg: f64) -> Rotation {
        Rotation::from_axis_angle(&Vector3::x_axis(), deg.to_radians())
    }
    fn ry(deg: f64) -> Rotation {
        Rotation::from_axis_angle(&Vector3::y_axis(), deg.to_radians())
    }
    fn rz(deg: f64) -> Rotation {
        Rotation::from_axis_angle(&Vector3::z_axis(), deg.to_radians())
    }

    /// Degrees: hip flexion (thigh forward of vertical), knee flexion, ankle dorsiflexion (toes
    /// up), relative to an upright frame.
    #[derive(Clone, Copy)]
    struct Leg {
        hip: f64,
        knee: f64,
        ankle: f64,
    }

    /// Orientations of the whole body: `frame` is the legs' upright frame (heading), `pelvis`
    /// the pelvis (and trunk) orientation, `feet` the heading frames of the feet (the foot
    /// pitch is `hip - knee + ankle` about their x axis).
    fn body_pose(
        frame: Rotation,
        pelvis: Rotation,
        legs: [Leg; 2],
        feet: [Rotation; 2],
    ) -> [Rotation; SEGMENT_COUNT] {
        let mut w = [pelvis; SEGMENT_COUNT];
        for ((leg, a), foot) in LEGS.iter().zip(legs).zip(feet) {
            let thigh = frame * rx(a.hip);
            let shank = thigh * rx(-a.knee);
            w[leg[0].index()] = thigh;
            w[leg[1].index()] = shank;
            w[leg[2].index()] = foot * rx(a.hip - a.knee + a.ankle);
        }
        for s in [LeftUpperArm, LeftForearm, LeftHand] {
            w[s.index()] = pelvis * ry(-80.0);
        }
        for s in [RightUpperArm, RightForearm, RightHand] {
            w[s.index()] = pelvis * ry(80.0);
        }
        w
    }

    /// The truth: the lowest sole point of either foot is on the floor (z = 0) and does not
    /// slide; when another point becomes lower it takes over where it is (a rigid body rolling
    /// on the floor). Between a scripted take-off and the first touch the pelvis is ballistic.
    struct Planter {
        body: BodyModel,
        /// Sole points of the truth's feet, foot frame (not the estimator's).
        sole: Vec<Vector3<f64>>,
        anchor: (usize, usize),
        anchor_world: Point3<f64>,
        pelvis: Point3<f64>,
        prev: Point3<f64>,
        flight: Option<Vector3<f64>>,
    }

    impl Planter {
        fn new(
            body: &BodyModel,
            sole: Vec<Vector3<f64>>,
            world: &[Rotation; SEGMENT_COUNT],
        ) -> Planter {
            let mut p = Planter {
                body: body.clone(),
                sole,
                anchor: (0, 0),
                anchor_world: Point3::origin(),
                pelvis: Point3::origin(),
                prev: Point3::origin(),
                flight: None,
            };
            let (foot, k, rel) = p.lowest(world);
            p.anchor = (foot, k);
            p.pelvis = Point3::new(0.0, 0.0, -rel.z);
            p.anchor_world = p.pelvis + rel;
            p.prev = p.pelvis;
            p
        }

        /// Sole point `k` of `foot` relative to the pelvis.
        fn rel(&self, world: &[Rotation; SEGMENT_COUNT], foot: usize, k: usize) -> Vector3<f64> {
            let fk = self.body.forward_kinematics(&Point3::origin(), world);
            let f = FEET[foot].index();
            fk.origins[f].coords + world[f] * self.sole[k]
        }

        fn lowest(&self, world: &[Rotation; SEGMENT_COUNT]) -> (usize, usize, Vector3<f64>) {
            let mut best = (0, 0, Vector3::new(0.0, 0.0, f64::INFINITY));
            for foot in 0..2 {
                for k in 0..self.sole.len() {
                    let r = self.rel(world, foot, k);
                    if r.z < best.2.z - 1e-12 {
                        best = (foot, k, r);
                    }
                }
            }
            best
        }

        fn step(&mut self, world: &[Rotation; SEGMENT_COUNT], take_off: bool) -> Point3<f64> {
            let dt = 1.0 / TRUTH_HZ;
            let before = self.pelvis;
            if take_off && self.flight.is_none() {
                self.flight = Some((self.pelvis - self.prev) / dt);
            }
            if let Some(mut v) = self.flight {
                self.pelvis += v * dt - Vector3::new(0.0, 0.0, 0.5 * GRAVITY * dt * dt);
                v.z -= GRAVITY * dt;
                self.flight = Some(v);
                let (foot, k, rel) = self.lowest(world);
                if v.z < 0.0 && self.pelvis.z + rel.z <= 0.0 {
                    self.flight = None;
                    self.anchor = (foot, k);
                    self.anchor_world = self.pelvis + rel;
                    self.anchor_world.z = 0.0;
                    self.pelvis = self.anchor_world - rel;
                }
            } else {
                let (af, ak) = self.anchor;
                let rel_a = self.rel(world, af, ak);
                self.pelvis = self.anchor_world - rel_a;
                let (foot, k, rel) = self.lowest(world);
                if (foot, k) != self.anchor && rel.z < rel_a.z - 1e-12 {
                    self.anchor = (foot, k);
                    self.anchor_world = self.pelvis + rel;
                    self.anchor_world.z = 0.0;
                    self.pelvis = self.anchor_world - rel;
                }
            }
            self.prev = before;
            self.pelvis
        }
    }

    /// The estimator's own sole (heel, toe) for a truth that matches its model.
    fn model_sole(body: &BodyModel) -> Vec<Vector3<f64>> {
        let toe = body.tip(LeftFoot);
        vec![Vector3::new(0.0, -0.038 * body.height_m, toe.z), toe]
    }

    /// A different foot: rounder heel further forward, the ball of the foot, toe tip raised
    /// (toe spring).
    fn other_sole(body: &BodyModel) -> Vec<Vector3<f64>> {
        let h = body.height_m;
        let toe = body.tip(LeftFoot);
        vec![
            Vector3::new(0.0, -0.030 * h, toe.z + 0.004),
            Vector3::new(0.0, -0.022 * h, toe.z),
            Vector3::new(0.0, 0.085 * h, toe.z),
            Vector3::new(0.0, toe.y, toe.z + 0.008),
        ]
    }

    /// One recorded run: truth at 1 kHz.
    struct Run {
        world: Vec<[Rotation; SEGMENT_COUNT]>,
        pelvis: Vec<Point3<f64>>,
        /// Anchor (foot, point) of the truth, `None` in flight.
        anchor: Vec<Option<(usize, usize)>>,
        sole: Vec<Vector3<f64>>,
    }

    fn record(
        body: &BodyModel,
        sole: Vec<Vector3<f64>>,
        seconds: f64,
        pose: impl Fn(f64) -> ([Rotation; SEGMENT_COUNT], bool),
    ) -> Run {
        let n = (seconds * TRUTH_HZ) as usize;
        let (w0, _) = pose(0.0);
        let mut planter = Planter::new(body, sole.clone(), &w0);
        let mut run = Run {
            world: Vec::with_capacity(n),
            pelvis: Vec::with_capacity(n),
            anchor: Vec::with_capacity(n),
            sole,
        };
        for k in 0..n {
            let t = k as f64 / TRUTH_HZ;
            let (w, take_off) = pose(t);
            let p = planter.step(&w, take_off);
            run.world.push(w);
            run.pelvis.push(p);
            run.anchor
                .push(planter.flight.is_none().then_some(planter.anchor));
        }
        run
    }

    /// Orientation noise: a rotation of `sd_deg` per axis, deterministic.
    fn noisy(
        w: &[Rotation; SEGMENT_COUNT],
        seed: &mut u64,
        sd_deg: f64,
    ) -> [Rotation; SEGMENT_COUNT] {
        let mut out = *w;
        if sd_deg <= 0.0 {
            return out;
        }
        let mut gauss = || {
            // Sum of uniforms, variance 1.
            let mut s = 0.0;
            for _ in 0..12 {
                *seed ^= *seed << 13;
                *seed ^= *seed >> 7;
                *seed ^= *seed << 17;
                s += (*seed >> 11) as f64 / (1u64 << 53) as f64;
            }
            s - 6.0
        };
        for r in out.iter_mut() {
            let v = Vector3::new(gauss(), gauss(), gauss()) * sd_deg.to_radians();
            *r *= Rotation::from_scaled_axis(v);
        }
        out
    }

    #[derive(Debug, Default)]
    struct Figures {
        /// Largest horizontal pelvis error, m.
        max_error: f64,
        final_error: f64,
        /// Truth and estimated horizontal path lengths (sampled every second), m.
        truth_path: f64,
        est_path: f64,
        /// Largest horizontal slide of a truth-stance foot point in the estimate, per stance, m.
        max_skate: f64,
        mean_skate: f64,
        /// Largest vertical pelvis error, m.
        max_height_error: f64,
        /// Deepest foot point of the estimate below the true floor (z = 0), m (positive = below).
        max_penetration: f64,
        /// Largest difference between the estimate's and the truth's motion in one frame, m.
        max_step: f64,
        /// When the deepest penetration happened, s.
        penetration_at: f64,
        nan: bool,
    }

    /// Feeds `run` to a fresh estimator at `hz` and measures it.
    fn evaluate(
        body: &BodyModel,
        run: &Run,
        hz: f64,
        noise_deg: f64,
        force: impl Fn(usize) -> SpecificForce,
    ) -> (Figures, Vec<RootOutput>) {
        let mut est = RootEstimator::new(body);
        let every = (TRUTH_HZ / hz).round() as usize;
        let mut fig = Figures::default();
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut outs = Vec::new();
        let mut last_sample: Option<(Point3<f64>, Point3<f64>)> = None;
        let mut prev_out: Option<(Point3<f64>, Point3<f64>)> = None;
        // Skate: per truth stance (contiguous anchor foot), per anchor point the estimate's
        // excursion from where it was when the point took over.
        let mut stance: Option<(usize, usize, Point3<f64>, f64, f64)> = None;
        let mut skates = Vec::new();
        for k in (0..run.world.len()).step_by(every) {
            let t = k as f64 / TRUTH_HZ;
            let w = noisy(&run.world[k], &mut seed, noise_deg);
            let out = est.update(t, &w, &LIVE, &force(k)).clone();
            let truth = run.pelvis[k];
            let p = out.pelvis_position;
            fig.nan |= !p.coords.iter().all(|c| c.is_finite());
            let e = (p.xy() - truth.xy()).norm();
            fig.max_error = fig.max_error.max(e);
            fig.final_error = e;
            fig.max_height_error = fig.max_height_error.max((p.z - truth.z).abs());
            if let Some((q, tq)) = prev_out {
                fig.max_step = fig.max_step.max(((p - q) - (truth - tq)).norm());
            }
            prev_out = Some((p, truth));
            for foot in FEET {
                let fk = &out.pose;
                let fi = foot.index();
                for s in &run.sole {
                    let z = fk.origins[fi].z + (out.world_from_segment[fi] * s).z;
                    if -z > fig.max_penetration {
                        fig.max_penetration = -z;
                        fig.penetration_at = t;
                    }
                }
            }
            if k % (TRUTH_HZ as usize) == 0 {
                if let Some((tp, ep)) = last_sample {
                    fig.truth_path += (truth.xy() - tp.xy()).norm();
                    fig.est_path += (p.xy() - ep.xy()).norm();
                }
                last_sample = Some((truth, p));
            }
            // Skate of the truth's anchor point, seen in the estimate.
            match run.anchor[k] {
                Some((foot, point)) => {
                    let fi = FEET[foot].index();
                    let here = out.pose.origins[fi] + out.world_from_segment[fi] * run.sole[point];
                    stance = match stance {
                        Some((sf, sp, start, sub, total)) if sf == foot => {
                            if sp == point {
                                let d = (here.xy() - start.xy()).norm();
                                Some((sf, sp, start, sub.max(d), total))
                            } else {
                                Some((sf, point, here, 0.0, total + sub))
                            }
                        }
                        other => {
                            if let Some((_, _, _, sub, total)) = other {
                                skates.push(sub + total);
                            }
                            Some((foot, point, here, 0.0, 0.0))
                        }
                    };
                }
                None => {
                    if let Some((_, _, _, sub, total)) = stance.take() {
                        skates.push(sub + total);
                    }
                }
            }
            outs.push(out);
        }
        if !skates.is_empty() {
            fig.max_skate = skates.iter().copied().fold(0.0, f64::max);
            fig.mean_skate = skates.iter().sum::<f64>() / skates.len() as f64;
        }
        (fig, outs)
    }

    /// Heading of the walk (degrees): straight stretches and turns of both directions.
    fn walk_heading(t: f64) -> f64 {
        let turns = [
            (12.0, 90.0, 4.0),
            (27.0, -90.0, 3.0),
            (40.0, 180.0, 6.0),
            (55.0, -45.0, 2.0),
            (66.0, -120.0, 5.0),
        ];
        turns
            .iter()
            .map(|&(at, deg, dur)| deg * smoothstep((t - at) / dur))
            .sum()
    }

    fn bump(x: f64) -> f64 {
        if x.abs() < 1.0 {
            (std::f64::consts::FRAC_PI_2 * x).cos().powi(2)
        } else {
            0.0
        }
    }

    /// One leg at gait phase `u` (0 = heel strike, toe-off at 0.62): the thigh swings
    /// sinusoidally from -13 to +25 deg, the knee flexes 10 deg in the loading response and up to
    /// 63 deg in the swing, the foot lands toes up, is flat in mid-stance, rolls onto its toes.
    fn gait_leg(u: f64) -> Leg {
        let u = u.rem_euclid(1.0);
        let hip = 6.0 + 19.0 * (TAU * (u - 0.95)).cos();
        let knee = 3.0 + 10.0 * bump((u - 0.15) / 0.15) + 60.0 * bump((u - 0.70) / 0.30);
        let pitch = if u < 0.08 {
            12.0 * (1.0 - smoothstep(u / 0.08))
        } else if u < 0.40 {
            0.0
        } else if u < 0.62 {
            -20.0 * smoothstep((u - 0.40) / 0.22)
        } else if u < 0.80 {
            -20.0 + 15.0 * smoothstep((u - 0.62) / 0.18)
        } else {
            -5.0 + 17.0 * smoothstep((u - 0.80) / 0.20)
        };
        Leg {
            hip,
            knee,
            ankle: pitch - (hip - knee),
        }
    }

    /// Walking at `stride_hz` strides per second along `heading` (degrees, of time). A foot
    /// keeps the heading it landed with until it lifts (`twist`: it turns with the legs instead,
    /// about its truth pivot); the pelvis rocks and turns a little with the stride.
    fn gait(
        t: f64,
        stride_hz: f64,
        heading: impl Fn(f64) -> f64,
        twist: bool,
    ) -> [Rotation; SEGMENT_COUNT] {
        let u = stride_hz * t;
        let phi = TAU * u;
        let frame = rz(heading(t));
        let pelvis = frame * rz(4.0 * phi.sin()) * ry(2.0 * (2.0 * phi).sin()) * rx(-3.0);
        let foot = |offset: f64| {
            if twist {
                return frame;
            }
            let v = u + offset;
            let n = v.floor();
            let (strike, next) = ((n - offset) / stride_hz, (n + 1.0 - offset) / stride_hz);
            let s = smoothstep((v - n - 0.62) / 0.38);
            rz(heading(strike) + (heading(next) - heading(strike)) * s)
        };
        body_pose(
            frame,
            pelvis,
            [gait_leg(u), gait_leg(u + 0.5)],
            [foot(0.0), foot(0.5)],
        )
    }

    fn report(name: &str, f: &Figures) {
        println!(
            "{name}: path {:.1} m (estimate {:.1} m, {:+.2} %), max error {:.3} m ({:.2} %), \
             final {:.3} m, skate max {:.1} mm mean {:.1} mm, height error max {:.1} mm, \
             penetration {:.1} mm, largest jump {:.1} mm",
            f.truth_path,
            f.est_path,
            100.0 * (f.est_path / f.truth_path.max(1e-9) - 1.0),
            f.max_error,
            100.0 * f.max_error / f.truth_path.max(1e-9),
            f.final_error,
            1e3 * f.max_skate,
            1e3 * f.mean_skate,
            1e3 * f.max_height_error,
            1e3 * f.max_penetration,
            1e3 * f.max_step,
        );
    }

    /// Walking about 100 m (`seconds`), with turns.
    fn walk_run(body: &BodyModel, sole: Vec<Vector3<f64>>, twist: bool, seconds: f64) -> Run {
        record(body, sole, seconds, |t| {
            (gait(t, 0.95, walk_heading, twist), false)
        })
    }

    /// `jump`: the largest difference of one frame's motion from the truth's (orientation noise
    /// alone moves the pelvis by a few millimetres from frame to frame).
    fn assert_walk(f: &Figures, error: f64, skate: f64, jump: f64) {
        assert!(!f.nan);
        assert!(f.truth_path > 100.0, "{f:?}");
        assert!(f.max_error < error * f.truth_path, "{f:?}");
        assert!((f.est_path / f.truth_path - 1.0).abs() < error, "{f:?}");
        assert!(f.max_skate < skate, "{f:?}");
        assert!(f.max_penetration < 0.01, "{f:?}");
        assert!(f.max_step < jump, "{f:?}");
    }

    #[test]
    fn walking_100_m_with_turns() {
        let body = BodyModel::from_height(1.78);
        let run = walk_run(&body, model_sole(&body), false, 80.0);
        let (f, outs) = evaluate(&body, &run, 100.0, 0.0, |_| SpecificForce::NONE);
        report("walk, 100 Hz", &f);
        assert_walk(&f, 0.02, 0.02, 0.01);
        let walking = outs.iter().filter(|o| o.phase == Phase::Walking).count();
        assert!(walking > outs.len() * 9 / 10, "{walking} of {}", outs.len());
        // Single and double support alternate: every foot is off the floor a third of the time.
        for foot in 0..2 {
            let off = outs.iter().filter(|o| !o.contact[foot]).count();
            assert!(
                off > outs.len() / 4 && off < outs.len() / 2,
                "{foot}: {off}"
            );
        }
    }

    #[test]
    fn walking_with_sensor_noise_at_200_hz() {
        // The emulator's default orientation noise: 0.2 deg per axis, white.
        let body = BodyModel::from_height(1.65);
        let run = walk_run(&body, model_sole(&body), false, 90.0);
        let (f, _) = evaluate(&body, &run, 200.0, 0.2, |_| SpecificForce::NONE);
        report("walk, 200 Hz, 0.2 deg noise", &f);
        assert_walk(&f, 0.02, 0.02, 0.02);
    }

    #[test]
    fn walking_on_feet_of_another_shape() {
        // The truth's feet roll on a heel further forward, the ball of the foot and a raised toe
        // tip, and turn with the legs while planted: the estimator's foot model is off.
        let body = BodyModel::from_height(1.9);
        for (twist, name) in [(false, "other feet"), (true, "other feet, twisting")] {
            let run = walk_run(&body, other_sole(&body), twist, 80.0);
            let (f, _) = evaluate(&body, &run, 100.0, 0.2, |_| SpecificForce::NONE);
            report(&format!("walk, {name}"), &f);
            assert_walk(&f, 0.02, 0.03, 0.025);
        }
    }

    /// Standing with the feet flat, the body swaying about the ankles (forward and back as one
    /// piece, sideways with the legs as a parallelogram under a level pelvis).
    fn sway(t: f64, heading: f64) -> [Rotation; SEGMENT_COUNT] {
        let frame = rz(heading);
        let pitch = frame * rx(1.5 * (TAU * 0.3 * t).sin());
        let legs = pitch * ry(1.0 * (TAU * 0.23 * t + 1.0).sin());
        let mut w = [pitch; SEGMENT_COUNT];
        for leg in LEGS {
            w[leg[0].index()] = legs;
            w[leg[1].index()] = legs;
            w[leg[2].index()] = frame;
        }
        w[Head.index()] = pitch * rz(15.0 * (TAU * 0.07 * t).sin());
        w
    }

    #[test]
    fn standing_still_does_not_drift() {
        let body = BodyModel::from_height(1.72);
        let run = record(&body, model_sole(&body), 60.0, |t| (sway(t, 30.0), false));
        for (noise, hz) in [(0.0, 100.0), (0.2, 200.0)] {
            let (f, outs) = evaluate(&body, &run, hz, noise, |_| SpecificForce::NONE);
            report(&format!("standing, {hz} Hz, {noise} deg noise"), &f);
            assert!(!f.nan);
            assert!(f.max_error < 0.01, "{f:?}");
            assert!(f.max_height_error < 0.01, "{f:?}");
            assert!(f.max_penetration < 0.01, "{f:?}");
            assert!(outs.iter().all(|o| o.contact == [true, true]));
            let standing = outs.iter().filter(|o| o.phase == Phase::Standing).count();
            assert!(standing > outs.len() * 99 / 100);
        }
    }

    #[test]
    fn the_leg_reaches_where_it_is_asked_to() {
        let body = BodyModel::from_height(1.75);
        let geom = Geometry::of(&body, &LocomotionConfig::default());
        let mut world = [Rotation::identity(); SEGMENT_COUNT];
        world[LeftUpperLeg.index()] = rx(20.0);
        world[LeftLowerLeg.index()] = rx(-10.0);
        let ankle = |w: &[Rotation; SEGMENT_COUNT]| {
            body.forward_kinematics(&Point3::origin(), w).origins[LeftFoot.index()]
        };
        let before = ankle(&world);
        let by = Vector3::new(0.012, -0.015, 0.0);
        let foot = world[LeftFoot.index()];
        reach(&mut world, &geom.joints[0], 0, &by);
        assert!((ankle(&world) - (before + by)).norm() < 1e-6);
        // The foot keeps its orientation; the right leg is untouched.
        assert_eq!(world[LeftFoot.index()], foot);
        assert_eq!(world[RightUpperLeg.index()], Rotation::identity());
        // Beyond reach: no NaN, the leg as straight as it goes towards the point.
        reach(
            &mut world,
            &geom.joints[0],
            0,
            &Vector3::new(0.0, 0.0, -1.0),
        );
        assert!(world.iter().all(|r| r.coords.iter().all(|c| c.is_finite())));
    }

    /// Both feet stand; the left leg's nodes creep forward by 1 deg over 2 s (what their errors
    /// do): the left foot shown stays where it stood, and without the pin it slides.
    #[test]
    fn a_standing_foot_is_pinned_while_its_leg_creeps() {
        let body = BodyModel::from_height(1.75);
        let slide = |pin_max_m: f64| {
            let cfg = LocomotionConfig {
                pin_max_m,
                ..LocomotionConfig::default()
            };
            let mut est = RootEstimator::with_config(&body, cfg);
            let live = [true; SEGMENT_COUNT];
            let mut start = None;
            let mut worst = 0.0f64;
            for k in 0..=300 {
                let t = k as f64 * 0.01;
                let creep = (t - 0.5).clamp(0.0, 2.0) * 0.5;
                let mut world = [Rotation::identity(); SEGMENT_COUNT];
                world[LeftUpperLeg.index()] = rx(creep);
                world[LeftLowerLeg.index()] = rx(creep);
                let out = est.update(t, &world, &live, &SpecificForce::NONE);
                let toe = out.pose.tips[LeftFoot.index()];
                let s = *start.get_or_insert(toe);
                worst = worst.max((toe - s).xy().norm());
            }
            worst
        };
        let (pinned, free) = (slide(LocomotionConfig::default().pin_max_m), slide(0.0));
        assert!(pinned < 0.002, "pinned: {pinned} m");
        assert!(free > 0.005, "free: {free} m");
    }

    #[test]
    fn turning_on_the_spot_does_not_translate() {
        // The whole body turns about the vertical, the feet flat (each turning on its spot).
        let body = BodyModel::from_height(1.8);
        let turn =
            |t: f64| 180.0 * smoothstep((t - 1.0) / 4.0) - 90.0 * smoothstep((t - 7.0) / 2.0);
        for noise in [0.0, 0.2] {
            let mut est = RootEstimator::new(&body);
            let mut seed = 7u64;
            let mut worst: f64 = 0.0;
            for k in 0..1200 {
                let t = k as f64 / 100.0;
                let w = noisy(&[rz(turn(t)); SEGMENT_COUNT], &mut seed, noise);
                let out = est.update(t, &w, &LIVE, &SpecificForce::NONE);
                worst = worst.max(out.pelvis_position.xy().coords.norm());
            }
            println!(
                "turning on the spot, {noise} deg noise: pelvis moved {:.1} mm",
                1e3 * worst
            );
            assert!(worst < 0.01, "{worst}");
        }
    }

    /// A squat: the feet flat, knees 0 -> 100 deg over 3 s, held, back up.
    fn squat(t: f64) -> [Rotation; SEGMENT_COUNT] {
        let knee = 100.0 * (smoothstep((t - 1.0) / 3.0) - smoothstep((t - 5.0) / 3.0));
        let frame = rz(-20.0);
        let leg = Leg {
            hip: 0.5 * knee,
            knee,
            ankle: 0.5 * knee,
        };
        let pelvis = frame * rx(-0.3 * knee);
        body_pose(frame, pelvis, [leg; 2], [frame; 2])
    }

    #[test]
    fn squatting_lowers_the_pelvis_with_the_feet_on_the_floor() {
        let body = BodyModel::from_height(1.75);
        let run = record(&body, model_sole(&body), 9.0, |t| (squat(t), false));
        let (f, outs) = evaluate(&body, &run, 100.0, 0.2, |_| SpecificForce::NONE);
        report("squat", &f);
        let lowest = run.pelvis.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
        println!(
            "squat: the pelvis went down {:.0} mm",
            1e3 * (body.offset(Pelvis).z - lowest)
        );
        assert!(body.offset(Pelvis).z - lowest > 0.3);
        assert!(f.max_height_error < 0.05, "{f:?}");
        assert!(f.max_error < 0.02, "{f:?}");
        assert!(f.max_penetration < 0.01, "{f:?}");
        assert!(outs.iter().all(|o| o.contact == [true, true]));
        assert!(outs.iter().any(|o| o.phase == Phase::Crouch));
        assert_eq!(outs.last().map(|o| o.phase), Some(Phase::Standing));
    }

    /// A squat whose two legs' nodes are off by a few degrees (one thigh turned forward, the
    /// other shank back: the chains then disagree by centimetres at the bottom). Both feet
    /// stand still together, so they share the body evenly and neither is shown sliding.
    /// Without orientation noise: the service smooths the orientations before they get here,
    /// and white noise on a still foot reads as turning.
    #[test]
    fn a_squat_on_disagreeing_legs_keeps_both_feet_planted() {
        let body = BodyModel::from_height(1.75);
        let mut run = record(&body, model_sole(&body), 9.0, |t| (squat(t), false));
        for w in &mut run.world {
            w[LeftUpperLeg.index()] = w[LeftUpperLeg.index()] * rx(4.0) * rz(6.0);
            w[LeftLowerLeg.index()] = w[LeftLowerLeg.index()] * ry(5.0);
            w[RightLowerLeg.index()] = w[RightLowerLeg.index()] * rx(-3.0);
        }
        let (f, outs) = evaluate(&body, &run, 100.0, 0.0, |_| SpecificForce::NONE);
        report("squat on disagreeing legs", &f);
        assert!(outs.iter().all(|o| o.contact == [true, true]));
        // What the skeleton shows: each toe where it stood.
        let slide = |foot: Segment| {
            let start = outs[0].pose.tips[foot.index()];
            outs.iter()
                .map(|o| (o.pose.tips[foot.index()] - start).xy().norm())
                .fold(0.0, f64::max)
        };
        let (left, right) = (slide(LeftFoot), slide(RightFoot));
        println!(
            "toes shown slide {:.1} and {:.1} mm",
            left * 1e3,
            right * 1e3
        );
        // Deep in the squat the weights are even, whichever foot the chains put higher.
        let bottom = &outs[outs.len() / 2];
        assert!(
            (bottom.contact_weight[0] - 0.5).abs() < 0.05,
            "{:?}",
            bottom.contact_weight
        );
        assert!(left < 0.01 && right < 0.01, "{left} {right}");
        assert!(f.max_penetration < 0.01, "{f:?}");
    }

    /// A jump: crouch 35 cm, push off for 0.25 s (the pelvis accelerating up by
    /// `A sin(pi x)`, never less than 0: the floor only pushes) to leave at 2.2 m/s with the
    /// knees still bent, stretch the legs and point the toes in the air, land on the toes, roll
    /// down and absorb, stand up.
    fn jump(body: &BodyModel) -> impl Fn(f64) -> ([Rotation; SEGMENT_COUNT], bool) + use<> {
        const CROUCH: f64 = 1.0;
        const PUSH: f64 = 1.6;
        const TAKE_OFF: f64 = 1.85;
        const SPEED: f64 = 2.2;
        let ankle = -body.tip(LeftFoot).z;
        let legs = -(body.offset(LeftLowerLeg).z + body.offset(LeftFoot).z);
        let standing = ankle + legs;
        let knee_at = move |z: f64| 2.0 * ((z - ankle) / legs).clamp(-1.0, 1.0).acos().to_degrees();
        move |t: f64| {
            let frame = rz(10.0);
            let (knee, pitch) = if t < PUSH {
                (
                    knee_at(standing - 0.35 * smoothstep((t - CROUCH) / (PUSH - CROUCH))),
                    0.0,
                )
            } else if t < TAKE_OFF {
                let d = TAKE_OFF - PUSH;
                let x = (t - PUSH) / d;
                let a = SPEED * std::f64::consts::PI / (2.0 * d);
                // z = z0 + a d^2 / pi (x - sin(pi x) / pi)
                let pi = std::f64::consts::PI;
                let z = standing - 0.35 + a * d * d / pi * (x - (pi * x).sin() / pi);
                (knee_at(z), 0.0)
            } else {
                let air = t - TAKE_OFF;
                let at_take_off = knee_at(standing - 0.35 + SPEED * (TAKE_OFF - PUSH) / 2.0);
                let stretch = at_take_off - (at_take_off - 5.0) * smoothstep(air / 0.15);
                let absorb =
                    55.0 * (smoothstep((air - 0.3) / 0.25) - smoothstep((air - 0.8) / 0.8));
                let toes = -20.0 * (smoothstep(air / 0.1) - smoothstep((air - 0.3) / 0.3));
                (stretch + absorb, toes)
            };
            let leg = Leg {
                hip: 0.5 * knee,
                knee,
                ankle: 0.5 * knee + pitch,
            };
            let pelvis = frame * rx(-0.2 * knee);
            (
                body_pose(frame, pelvis, [leg; 2], [frame; 2]),
                (TAKE_OFF..TAKE_OFF + 0.002).contains(&t),
            )
        }
    }

    /// The pelvis's specific force in the world, m/s², by central differences of the truth.
    fn pelvis_force(run: &Run, k: usize) -> SpecificForce {
        let h = 5;
        let (a, b) = (k.saturating_sub(h), (k + h).min(run.pelvis.len() - 1));
        let acc = if b - k == h && k - a == h {
            (run.pelvis[b].coords - 2.0 * run.pelvis[k].coords + run.pelvis[a].coords)
                * (TRUTH_HZ / h as f64).powi(2)
        } else {
            Vector3::zeros()
        };
        SpecificForce {
            pelvis: Some(acc + Vector3::new(0.0, 0.0, GRAVITY)),
            ..SpecificForce::NONE
        }
    }

    #[test]
    fn a_jump_flies_and_lands_on_the_floor() {
        let body = BodyModel::from_height(1.8);
        let run = record(&body, model_sole(&body), 4.5, jump(&body));
        let flight: Vec<usize> = (0..run.anchor.len())
            .filter(|&k| run.anchor[k].is_none())
            .collect();
        let (first, last) = (flight[0], flight[flight.len() - 1]);
        let apex = run.pelvis.iter().map(|p| p.z).fold(0.0, f64::max);
        println!(
            "jump: flight {:.2} s, the pelvis {:.0} mm above standing",
            (last - first) as f64 / TRUTH_HZ,
            1e3 * (apex - body.offset(Pelvis).z)
        );
        assert!(last - first > 300, "a flight of {} ms", last - first);
        let (f, outs) = evaluate(&body, &run, 100.0, 0.2, |k| pelvis_force(&run, k));
        report("jump", &f);
        let flying = outs.iter().filter(|o| o.phase == Phase::Flight).count() * 10;
        println!("jump: {flying} ms of flight estimated");
        assert!(
            (flying as f64 - (last - first) as f64).abs() < 60.0,
            "{flying}"
        );
        assert!(f.max_height_error < 0.05, "{f:?}");
        assert!(f.max_error < 0.02, "{f:?}");
        assert!(f.max_penetration < 0.01, "{f:?}");
        let end = outs.last().expect("frames");
        assert_eq!(end.contact, [true, true]);
        assert!(
            (end.pelvis_position.z - body.offset(Pelvis).z).abs() < 0.01,
            "{end:?}"
        );
        for p in end.foot_point {
            assert!(p.z.abs() < 0.005, "{p}");
        }

        // Without specific force there is no flight, and the feet still end on the floor.
        let (f, outs) = evaluate(&body, &run, 100.0, 0.0, |_| SpecificForce::NONE);
        report("jump, no specific force", &f);
        assert!(outs.iter().all(|o| o.phase != Phase::Flight));
        assert!(!f.nan && f.max_penetration < 0.01, "{f:?}");
    }

    #[test]
    fn invalid_inputs_never_give_nan_nor_panic() {
        let body = BodyModel::from_height(1.7);
        let mut est = RootEstimator::new(&body);
        let nan = Rotation::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
        let zero = Rotation::new_unchecked(nalgebra::Quaternion::new(0.0, 0.0, 0.0, 0.0));
        let big = Rotation::new_unchecked(nalgebra::Quaternion::new(1e300, 1e300, 0.0, 0.0));
        let mut seed = 3u64;
        let times = [
            0.0,
            0.01,
            0.01,
            0.005,
            f64::NAN,
            f64::INFINITY,
            0.02,
            0.02,
            5.0,
            5.01,
            -1.0,
        ];
        let mut t_walk = 0.0;
        for round in 0..400 {
            let time = times[round % times.len()] + (round / times.len()) as f64 * 0.1;
            t_walk += 0.01;
            let mut w = gait(t_walk, 0.95, walk_heading, false);
            let mut live = LIVE;
            match round % 7 {
                0 => w[LeftLowerLeg.index()] = nan,
                1 => live[RightFoot.index()] = false,
                2 => {
                    live[LeftUpperLeg.index()] = false;
                    live[LeftLowerLeg.index()] = false;
                }
                3 => w[Pelvis.index()] = zero,
                4 => w[RightUpperLeg.index()] = big,
                5 => live = [false; SEGMENT_COUNT],
                _ => w = noisy(&w, &mut seed, 5.0),
            }
            let force = match round % 5 {
                0 => SpecificForce {
                    pelvis: Some(Vector3::new(f64::NAN, 0.0, 0.0)),
                    ..SpecificForce::NONE
                },
                1 => SpecificForce {
                    pelvis: Some(Vector3::zeros()),
                    ..SpecificForce::NONE
                },
                2 => SpecificForce {
                    left_foot: Some(Vector3::zeros()),
                    right_foot: Some(Vector3::new(0.0, 0.0, f64::INFINITY)),
                    ..SpecificForce::NONE
                },
                _ => SpecificForce::NONE,
            };
            let out = est.update(time, &w, &live, &force).clone();
            let finite = |p: &Point3<f64>| p.coords.iter().all(|c| c.is_finite());
            assert!(finite(&out.pelvis_position), "round {round}: {out:?}");
            assert!(out.pelvis_velocity.iter().all(|c| c.is_finite()), "{out:?}");
            assert!(out.floor_z.is_finite() && out.time_s.is_finite());
            assert!(out.contact_weight.iter().all(|c| c.is_finite()));
            assert!(out.foot_point.iter().all(finite));
            assert!(
                out.pose
                    .origins
                    .iter()
                    .chain(out.pose.tips.iter())
                    .all(finite)
            );
            assert!(
                out.world_from_segment
                    .iter()
                    .all(|q| q.coords.iter().all(|c| c.is_finite()))
            );
            if round % 50 == 0 {
                est.reset(Point3::new(f64::NAN, 0.0, 0.0));
                est.reset_on_floor(1.0, 2.0, 0.1);
            }
        }
        // A time step of zero leaves the estimate where it was.
        let w = sway(0.0, 0.0);
        let a = est
            .update(100.0, &w, &LIVE, &SpecificForce::NONE)
            .pelvis_position;
        let b = est
            .update(100.0, &w, &LIVE, &SpecificForce::NONE)
            .pelvis_position;
        let c = est
            .update(99.0, &w, &LIVE, &SpecificForce::NONE)
            .pelvis_position;
        assert!((a - b).norm() < 1e-12 && (a - c).norm() < 1e-12);
    }

    #[test]
    fn a_leg_without_live_nodes_still_walks() {
        // The left shank's node is off: it follows the thigh (a straight knee).
        let body = BodyModel::from_height(1.78);
        let run = walk_run(&body, model_sole(&body), false, 80.0);
        let mut est = RootEstimator::new(&body);
        let mut live = LIVE;
        live[LeftLowerLeg.index()] = false;
        let mut worst: f64 = 0.0;
        let mut prev: Option<Point3<f64>> = None;
        for k in (0..20_000).step_by(10) {
            let out = est.update(
                k as f64 / TRUTH_HZ,
                &run.world[k],
                &live,
                &SpecificForce::NONE,
            );
            let p = out.pelvis_position;
            assert!(p.coords.iter().all(|c| c.is_finite()));
            if let Some(q) = prev {
                worst = worst.max((p - q).norm());
            }
            prev = Some(p);
        }
        let end = est.output().pelvis_position;
        let truth = run.pelvis[19_990];
        let walked = truth.xy().coords.norm();
        println!(
            "walk, left shank not live: {:.2} m off after {walked:.1} m, largest frame step {:.1} mm",
            (end.xy() - truth.xy()).norm(),
            1e3 * worst
        );
        assert!((end.xy() - truth.xy()).norm() < 0.25 * walked);
        assert!(worst < 0.05);
    }

    /// Nodes answer one by one after start-up: until a leg's first samples arrive its
    /// segments follow their parents, and the foot the frames showed was not where it is. When
    /// they arrive the leg is shown as the nodes say, not bent to hold the foot it had.
    #[test]
    fn a_leg_whose_nodes_arrive_late_is_not_bent_to_its_old_foot() {
        let body = BodyModel::from_height(1.78);
        let run = walk_run(&body, model_sole(&body), false, 6.0);
        let mut worst = [0.0f64; 2];
        for arrive in [1203, 1517, 1871, 2339] {
            let mut est = RootEstimator::new(&body);
            let mut prev: Option<Point3<f64>> = None;
            let mut jump: f64 = 0.0;
            for k in (0..arrive + 1000).step_by(5) {
                let mut live = LIVE;
                if k < arrive {
                    live[RightLowerLeg.index()] = false;
                    live[RightFoot.index()] = false;
                }
                let out = est.update(
                    k as f64 / TRUTH_HZ,
                    &run.world[k],
                    &live,
                    &SpecificForce::NONE,
                );
                let p = out.pelvis_position;
                if let Some(q) = prev
                    && k >= arrive
                    && k < arrive + 5
                {
                    jump = (p - q).norm();
                }
                prev = Some(p);
                if k >= arrive {
                    for s in [RightUpperLeg, RightLowerLeg] {
                        let e = angle_between(
                            &out.world_from_segment[s.index()],
                            &run.world[k][s.index()],
                        );
                        worst[0] = worst[0].max(e.to_degrees());
                    }
                }
            }
            worst[1] = worst[1].max(jump);
        }
        println!(
            "right shank and foot answering late: legs shown up to {:.2} deg from the nodes, \
             pelvis step at their arrival {:.1} mm",
            worst[0],
            1e3 * worst[1]
        );
        assert!(worst[0] < 3.0, "{worst:?}");
        assert!(worst[1] < 0.02, "{worst:?}");
    }

    /// Of two feet in contact moving apart fast, the one that has carried the body keeps its
    /// weight while the other's heel dips below it (a short or turning step), but not once it
    /// is itself clearly up: at toe-off the planted foot takes the body (else it slides along
    /// with the lifting one).
    /// Both feet on the floor, the left one carrying the body (long since).
    fn double_support_carried_by_the_left() -> RootEstimator {
        let body = BodyModel::from_height(1.75);
        let mut est = RootEstimator::new(&body);
        for f in &mut est.feet {
            f.contact = true;
        }
        est.out.contact_weight = [1.0, 0.0];
        est.leader = 0;
        est.leader_since = -10.0;
        est
    }

    #[test]
    fn a_carrier_that_lifts_clear_hands_the_body_over() {
        let mut est = double_support_carried_by_the_left();
        est.rel_velocity = Vector3::new(0.0, 1.5, 0.0);
        let share = |rel: [f64; 2]| {
            let (w, _) = est.weights(&rel, 0.0);
            w[0] / (w[0] + w[1])
        };
        // The other foot's heel 5 mm below the carrier: the carrier still carries.
        assert!(share([0.005, 0.0]) > 0.9, "{}", share([0.005, 0.0]));
        // The carrier 2.5 cm up: it is leaving, the other foot carries.
        assert!(share([0.025, 0.0]) < 0.1, "{}", share([0.025, 0.0]));
    }

    #[test]
    fn a_still_foot_takes_the_body_from_one_rolling_off_its_toes() {
        // Double support at the end of a step: the carrier (left) is still the lower foot by
        // 8 mm, as the chains show it (a 1 deg error on each leg is about that much), but
        // it rolls onto its toes while the right foot has landed flat and keeps still.
        let mut est = double_support_carried_by_the_left();
        let rel = [0.0, 0.008];
        let share = |est: &RootEstimator, now: f64| {
            let (w, _) = est.weights(&rel, now);
            w[0] / (w[0] + w[1])
        };
        // Both turning (the right heel still coming down): the carrier carries.
        est.foot_still_since = [None, None];
        assert!(share(&est, 1.0) > 0.85, "{}", share(&est, 1.0));
        // The right foot flat and still for a moment: not yet ...
        est.foot_still_since = [None, Some(1.0)];
        assert!(share(&est, 1.0 + 0.5 * HANDOVER_HOLD_S) > 0.85);
        // ... and a few time constants later it carries.
        let later = 1.0 + HANDOVER_HOLD_S + 6.0 * HANDOVER_TAU_S;
        assert!(share(&est, later) < 0.1, "{}", share(&est, later));
        // Both still (standing): height decides, as before.
        est.foot_still_since = [Some(0.0), Some(1.0)];
        assert!(share(&est, later) > 0.85, "{}", share(&est, later));
    }

    #[test]
    fn reset_and_a_new_body_model() {
        let body = BodyModel::from_height(1.7);
        let mut est = RootEstimator::new(&body);
        let w = flextrack_shared::body::tpose_orientations(0.4);
        let out = est.update(0.0, &w, &LIVE, &SpecificForce::NONE);
        assert!((out.pelvis_position - body.standing_pelvis_position()).norm() < 1e-9);
        assert!(out.floor_z.abs() < 1e-12);
        est.reset(Point3::new(1.0, 2.0, 3.0));
        let out = est.update(0.01, &w, &LIVE, &SpecificForce::NONE);
        assert!((out.pelvis_position - Point3::new(1.0, 2.0, 3.0)).norm() < 1e-9);
        assert!((out.floor_z - (3.0 - body.offset(Pelvis).z)).abs() < 1e-9);
        est.reset_on_floor(-1.0, 0.5, 0.0);
        let out = est.update(0.02, &w, &LIVE, &SpecificForce::NONE);
        assert!(
            (out.pelvis_position - Point3::new(-1.0, 0.5, body.offset(Pelvis).z)).norm() < 1e-9
        );
        // A taller subject: the feet stay on the floor, the pelvis goes up by the longer legs.
        let taller = BodyModel::from_height(1.9);
        est.set_body(&taller);
        let out = est.update(0.03, &w, &LIVE, &SpecificForce::NONE);
        assert!(
            (out.pelvis_position.z - taller.offset(Pelvis).z).abs() < 1e-6,
            "{out:?}"
        );
        assert!((out.pelvis_position.xy() - Point3::new(-1.0, 0.5, 0.0).xy()).norm() < 1e-6);
        assert!(out.foot_point.iter().all(|p| p.z.abs() < 1e-6));
        assert_eq!(est.body().height_m, 1.9);
    }

    #[test]
    fn a_stuck_accelerometer_does_not_move_a_standing_body() {
        // The pelvis node reads zero (free fall) for 5 s while the subject stands: against the
        // same frames without specific force.
        let body = BodyModel::from_height(1.75);
        let mut est = RootEstimator::new(&body);
        let mut reference = RootEstimator::new(&body);
        let stuck = SpecificForce {
            pelvis: Some(Vector3::zeros()),
            ..SpecificForce::NONE
        };
        let mut worst: f64 = 0.0;
        let mut flying = 0;
        for k in 0..700 {
            let t = k as f64 / 100.0;
            let force = if (1.0..6.0).contains(&t) {
                stuck
            } else {
                SpecificForce::NONE
            };
            let w = sway(t, 0.0);
            let out = est.update(t, &w, &LIVE, &force);
            flying += usize::from(out.phase == Phase::Flight);
            let truth = reference.update(t, &w, &LIVE, &SpecificForce::NONE);
            worst = worst.max((out.pelvis_position - truth.pelvis_position).norm());
        }
        println!(
            "stuck accelerometer: {flying} frames of flight, the pelvis {:.1} mm off at most",
            1e3 * worst
        );
        assert!(worst < 0.02, "{worst}");
        let end = est.output().pelvis_position;
        assert!((end - reference.output().pelvis_position).norm() < 0.005);
    }

    #[test]
    fn one_frame_costs_microseconds() {
        let body = BodyModel::from_height(1.78);
        let mut est = RootEstimator::new(&body);
        let frames: Vec<_> = (0..2000)
            .map(|k| gait(k as f64 / 200.0, 0.95, walk_heading, false))
            .collect();
        let begin = std::time::Instant::now();
        for (k, w) in frames.iter().enumerate() {
            est.update(k as f64 / 200.0, w, &LIVE, &SpecificForce::NONE);
        }
        let per_frame = begin.elapsed().as_secs_f64() / frames.len() as f64;
        println!("one frame: {:.1} us", 1e6 * per_frame);
        assert!(per_frame < 1e-3);
    }
}
