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
use flextrack_shared::math::{Rotation, heading_of, wrap_pi, yaw_rotation};
use flextrack_shared::pose::{
    BodyPose, Gesture, GestureShape, arms_down, gesture_pose, rot_axis, rot_x, rot_y, rot_z, slerp,
};
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::{PI, TAU};
use std::sync::{Arc, Mutex, RwLock};

use Segment::*;

use flextrack_shared::math::GRAVITY;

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

impl Performer {
    /// A performer of `body` standing at the origin facing `heading` (radians, 0 = north).
    pub fn new(body: BodyModel, heading: f64, execution: Execution, rng: ChaCha8Rng) -> Performer {
        let first = Step {
            start: 0.0,
            activity: Activity::Idle,
            transition: 0.0,
            origin: Vector3::zeros(),
            heading,
        };
        Performer {
            dims: Dims::of(&body),
            body,
            execution,
            steps: RwLock::new(vec![first]),
            rng: Mutex::new(rng),
        }
    }

    /// A deterministic session of about `minutes` for offline benchmarks: a subject drawn from
    /// `seed` (height 1.55-1.95 m, any heading) standing at the origin, then
    /// [`Performer::session_script`] from t = 0 (grounded from the first instant). Sample it
    /// with [`Performer::sample`]; [`Performer::end`] says when it is over.
    pub fn session(seed: u64, minutes: f64) -> Performer {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let height = rng.random_range(1.55..1.95);
        let heading = rng.random_range(-PI..PI);
        Performer::session_with(BodyModel::from_height(height), heading, seed, minutes)
    }

    /// [`Performer::session`] for a given body and initial heading (radians, 0 = north).
    pub fn session_with(body: BodyModel, heading: f64, seed: u64, minutes: f64) -> Performer {
        let p = Performer::new(
            body,
            heading,
            Execution::default(),
            ChaCha8Rng::seed_from_u64(seed ^ 0x5E55_10F0_0D00),
        );
        let s = p.session_script(minutes);
        p.push(0.0, s, 0.0, 0.0);
        p
    }

    /// The heading the performer faced at the start, radians (0 = north, counter-clockwise).
    pub fn initial_heading(&self) -> f64 {
        read(&self.steps).first().map_or(0.0, |s| s.heading)
    }

    /// When the timeline's last step ends by itself (`None` when it is endless).
    pub fn end(&self) -> Option<f64> {
        let steps = read(&self.steps);
        let last = steps.last()?;
        last.activity.duration().map(|d| last.start + d)
    }

    /// A new held-gesture activity with this execution's own variation.
    pub fn hold(&self, gesture: Gesture) -> Activity {
        let mut rng = lock(&self.rng);
        let e = self.execution;
        let n = |rng: &mut ChaCha8Rng, sd: f64| -> f64 {
            Normal::new(0.0, sd.max(1e-9)).map_or(0.0, |d| d.sample(rng))
        };
        let base = GestureShape::default();
        let shape = GestureShape {
            elbow_deg: (base.elbow_deg + n(&mut rng, e.shape_sd_deg)).clamp(100.0, 175.0),
            head_down_deg: base.head_down_deg + n(&mut rng, e.shape_sd_deg),
            thigh_out_deg: base.thigh_out_deg + n(&mut rng, e.shape_sd_deg),
            hip_flexion_deg: base.hip_flexion_deg + n(&mut rng, e.shape_sd_deg),
            arms_down_deg: base.arms_down_deg + n(&mut rng, e.shape_sd_deg),
            bow_deg: base.bow_deg + n(&mut rng, e.shape_sd_deg),
        };
        let mut joint_error = [Rotation::identity(); SEGMENT_COUNT];
        for j in joint_error.iter_mut() {
            let axis = Vector3::new(n(&mut rng, 1.0), n(&mut rng, 1.0), n(&mut rng, 1.0));
            if axis.norm() > 1e-6 {
                *j = rot_axis(axis, n(&mut rng, e.joint_sd_deg));
            }
        }
        let pose = gesture_pose(gesture, &shape, &self.body).perturbed(&joint_error);
        Activity::Hold {
            gesture,
            shape,
            pose,
            sway_phase: rng.random_range(0.0..TAU),
        }
    }

    /// Walking about `length_m` metres (1 m to 10 km) along a path drawn from the performer's
    /// random stream: straight legs of 3-10 m joined by turns of 45-120 degrees either way
    /// (arcs of 0.8-1.6 m radius), at this execution's own speed (about 1.1 m/s scaled by
    /// height) and cadence.
    pub fn walk_path(&self, length_m: f64) -> Activity {
        let mut rng = lock(&self.rng);
        let path = Path::random(&mut *rng, finite(length_m, 100.0).clamp(1.0, 10_000.0));
        Activity::WalkPath(Arc::new(Gait::walk(&self.dims, path, &mut *rng)))
    }

    /// Walking a given path: `legs` of (straight metres, then a turn in degrees, positive to
    /// the left, on an arc of 1 m radius); the last turn is ignored. For tests and scripted
    /// scenes.
    pub fn walk_legs(&self, legs: &[(f64, f64)]) -> Activity {
        let mut rng = lock(&self.rng);
        let path = Path::from_legs(legs, 1.0);
        Activity::WalkPath(Arc::new(Gait::walk(&self.dims, path, &mut *rng)))
    }

    /// Turning on the spot by `degrees` (positive to the left), a step pair per 50 degrees.
    pub fn turn(&self, degrees: f64) -> Activity {
        Activity::Turn(Arc::new(Gait::spin(
            &self.dims,
            finite(degrees, 0.0).clamp(-720.0, 720.0).to_radians(),
        )))
    }

    /// A crouch of this execution's own depth: the pelvis 0.40-0.60 m lower (scaled by body
    /// height against 1.75 m).
    pub fn crouch(&self) -> Activity {
        let depth = lock(&self.rng).random_range(0.40..0.60) * self.dims.scale();
        self.crouch_to(depth)
    }

    /// A crouch lowering the pelvis by `depth_m` (at most 70 % of the leg length).
    pub fn crouch_to(&self, depth_m: f64) -> Activity {
        let depth = finite(depth_m, 0.5).clamp(0.02, 0.7 * self.dims.reach());
        Activity::Crouch(Crouch {
            depth_m: depth,
            down_s: 1.0 + 0.6 * depth / 0.5,
            hold_s: 0.6,
            up_s: 1.0 + 0.6 * depth / 0.5,
        })
    }

    /// A jump of this execution's own height (0.12-0.28 m of flight rise), in place.
    pub fn jump(&self) -> Activity {
        let h = lock(&self.rng).random_range(0.12..0.28);
        self.jump_with(h, 0.0)
    }

    /// A jump whose flight rises `height_m` (0.02-0.6 m) and carries `distance_m` forward
    /// (0-1 m).
    pub fn jump_with(&self, height_m: f64, distance_m: f64) -> Activity {
        Activity::Jump(Jump::new(
            &self.dims,
            finite(height_m, 0.2).clamp(0.02, 0.6),
            finite(distance_m, 0.0).clamp(0.0, 1.0),
        ))
    }

    /// Sitting down on a chair for 2.5-4 s and standing up.
    pub fn sit(&self) -> Activity {
        let s = lock(&self.rng).random_range(2.5..4.0);
        self.sit_for(s)
    }

    /// Sitting down, staying `seated_s` seconds (0-600), standing up.
    pub fn sit_for(&self, seated_s: f64) -> Activity {
        Activity::Sit(Sit {
            down_s: 1.6,
            seated_s: finite(seated_s, 3.0).clamp(0.0, 600.0),
            up_s: 1.6,
            seat_m: self.dims.ankle + self.dims.shank,
        })
    }

    /// A script of grounded activities played one after the other, each `(activity, seconds)`:
    /// the seconds are how long an endless one ([`Activity::Stand`]) lasts; the others take
    /// their own time. Looping, it starts again where it ended.
    pub fn script(
        &self,
        items: Vec<(Activity, f64)>,
        looping: bool,
    ) -> Result<Activity, ScriptError> {
        Ok(Activity::Script(Arc::new(Script::new(items, looping)?)))
    }

    /// The mixed session [`Performer::session`] plays, drawn from the performer's random
    /// stream: blocks of walking a path (100 m with turns in the first block, 20-60 m later),
    /// turns on the spot, crouches, a jump (in place, later forward), sitting on a chair and
    /// standing idle, until `minutes` (0.1 to 1440) are filled. Not looping: at the end the
    /// performer stands still.
    pub fn session_script(&self, minutes: f64) -> Activity {
        let total = finite(minutes, 10.0).clamp(0.1, 1440.0) * 60.0;
        let draw = |lo: f64, hi: f64| lock(&self.rng).random_range(lo..hi);
        let side = || {
            if lock(&self.rng).random_bool(0.5) {
                1.0
            } else {
                -1.0
            }
        };
        let mut items: Vec<(Activity, f64)> = vec![(Activity::Stand, 3.0)];
        let mut t = 3.0;
        let mut block = 0usize;
        let add = |items: &mut Vec<(Activity, f64)>, t: &mut f64, a: Activity, seconds: f64| {
            *t += a.duration().unwrap_or(seconds);
            items.push((a, seconds));
        };
        while t < total {
            let first = block == 0;
            add(
                &mut items,
                &mut t,
                self.walk_path(if first { 100.0 } else { draw(20.0, 60.0) }),
                0.0,
            );
            add(&mut items, &mut t, Activity::Stand, draw(1.0, 3.0));
            add(
                &mut items,
                &mut t,
                self.turn(side() * draw(90.0, 180.0)),
                0.0,
            );
            for _ in 0..(1 + usize::from(draw(0.0, 1.0) < 0.5)) {
                add(&mut items, &mut t, self.crouch(), 0.0);
            }
            add(&mut items, &mut t, Activity::Stand, draw(1.0, 2.0));
            if block.is_multiple_of(2) {
                let distance = if first { 0.0 } else { draw(0.2, 0.5) };
                add(
                    &mut items,
                    &mut t,
                    self.jump_with(draw(0.12, 0.28), distance),
                    0.0,
                );
                add(&mut items, &mut t, Activity::Stand, draw(1.0, 2.0));
            }
            add(&mut items, &mut t, self.walk_path(draw(10.0, 30.0)), 0.0);
            add(&mut items, &mut t, self.sit(), 0.0);
            add(&mut items, &mut t, Activity::Stand, draw(2.0, 5.0));
            add(
                &mut items,
                &mut t,
                self.turn(side() * draw(45.0, 120.0)),
                0.0,
            );
            block += 1;
        }
        match Script::new(items, false) {
            Ok(s) => Activity::Script(Arc::new(s)),
            Err(_) => Activity::Stand,
        }
    }

    /// Appends a step starting at `start` (seconds) that blends in over `transition` seconds and
    /// turns the subject by `turn` radians on the way. Steps must be appended in time order; one
    /// that starts before the last is moved to the last one's start. A grounded step after a
    /// grounded one starts in the stance the previous one is in at `start` (after it ended: its
    /// final stance, so the feet do not move; before: the blend slides the feet, which are then
    /// not in contact).
    pub fn push(&self, start: f64, activity: Activity, transition: f64, turn: f64) {
        let mut steps = write(&self.steps);
        let last_start = steps.last().map_or(0.0, |s| s.start);
        let start = start.max(last_start);
        let (origin, heading) = match steps.last() {
            Some(prev) => self.frame_after(prev, start),
            None => (Vector3::zeros(), 0.0),
        };
        steps.push(Step {
            start,
            activity,
            transition,
            origin,
            heading: heading + turn,
        });
    }

    /// Where a step leaves the performer at `t`: floor position and heading.
    fn frame_after(&self, prev: &Step, t: f64) -> (Vector3<f64>, f64) {
        let tl = (t - prev.start).max(0.0);
        if let Some(rig) = prev.activity.rig(&self.dims, tl, None) {
            // The stance: between the ankles, facing the feet's mean heading.
            let rig = rig.moved(&prev.origin, prev.heading);
            let a = rig.feet[LEFT].ankle(&self.dims);
            let b = rig.feet[RIGHT].ankle(&self.dims);
            let ha = heading_of(&rig.feet[LEFT].rot).unwrap_or(prev.heading);
            let hb = heading_of(&rig.feet[RIGHT].rot).unwrap_or(prev.heading);
            let mid = (a + b) * 0.5;
            return (Vector3::new(mid.x, mid.y, 0.0), ha + wrap_pi(hb - ha) * 0.5);
        }
        let lp = self.local(prev, t);
        let world = yaw_rotation(prev.heading) * lp.displacement;
        (prev.origin + world, prev.heading + lp.turn)
    }

    /// Start time and label of the step in force at `t` (inside a script: its current item).
    pub fn activity_at(&self, t: f64) -> (f64, String) {
        let steps = read(&self.steps);
        let k = current(&steps, t);
        (
            steps[k].start,
            steps[k].activity.label_at((t - steps[k].start).max(0.0)),
        )
    }

    /// End of the timeline: start of the last step.
    pub fn last_start(&self) -> f64 {
        read(&self.steps).last().map_or(0.0, |s| s.start)
    }

    /// The performer's world pose at `t` seconds.
    pub fn sample(&self, t: f64) -> WorldPose {
        let steps = read(&self.steps);
        let k = current(&steps, t);
        let step = &steps[k];
        let cur = self.parts(step, t);
        let parts = if k > 0 && step.transition > 0.0 && t < step.start + step.transition {
            let s = smoothstep((t - step.start) / step.transition);
            let prev = self.parts(&steps[k - 1], t);
            self.blend(prev, cur, s)
        } else {
            cur
        };
        drop(steps);
        self.finish(parts)
    }

    fn parts(&self, step: &Step, t: f64) -> Parts {
        let tl = (t - step.start).max(0.0);
        if let Some(rig) = step.activity.rig(&self.dims, tl, None) {
            return Parts::Rig(rig.moved(&step.origin, step.heading));
        }
        let (body, pos, heading, height) = self.world_parts(step, t);
        Parts::Free {
            body,
            pos,
            heading,
            height,
        }
    }

    fn blend(&self, prev: Parts, cur: Parts, s: f64) -> Parts {
        match (prev, cur) {
            (
                Parts::Free {
                    body: pb,
                    pos: pp,
                    heading: ph,
                    height: phh,
                },
                Parts::Free {
                    body,
                    pos,
                    heading,
                    height,
                },
            ) => {
                let dh = wrap_pi(heading - ph);
                Parts::Free {
                    body: pb.blend(&body, s),
                    pos: pp + (pos - pp) * s,
                    heading: ph + dh * s,
                    height: phh + (height - phh) * s,
                }
            }
            (Parts::Rig(a), Parts::Rig(b)) => Parts::Rig(a.blend(&b, s)),
            (a, b) => {
                let (wa, pa) = self.world_of(a);
                let (wb, pb) = self.world_of(b);
                let mut world = wa;
                for i in 0..SEGMENT_COUNT {
                    world[i] = slerp(&wa[i], &wb[i], s);
                }
                Parts::World {
                    world,
                    pelvis: pa + (pb - pa) * s,
                }
            }
        }
    }

    /// World orientations and pelvis position of any parts (grounded ones solved).
    fn world_of(&self, p: Parts) -> ([Rotation; SEGMENT_COUNT], Vector3<f64>) {
        match p {
            Parts::Free {
                body,
                pos,
                heading,
                height,
            } => {
                let world = yaw_rotation(heading);
                let mut w = body.0;
                for r in w.iter_mut() {
                    *r = world * *r;
                }
                (w, Vector3::new(pos.x, pos.y, height))
            }
            Parts::Rig(rig) => rig.solve(&self.dims),
            Parts::World { world, pelvis } => (world, pelvis),
        }
    }

    fn finish(&self, parts: Parts) -> WorldPose {
        let contact = match &parts {
            Parts::Rig(rig) => Some([rig.feet[LEFT].contact, rig.feet[RIGHT].contact]),
            _ => None,
        };
        let (world_from_segment, pelvis) = self.world_of(parts);
        let pelvis_position = Point3::from(pelvis);
        let fk = self
            .body
            .forward_kinematics(&pelvis_position, &world_from_segment);
        let foot = |seg: Segment, side: usize| {
            let ankle = fk.origins[seg.index()];
            let toe = fk.tips[seg.index()];
            let contact = match contact {
                Some(c) => c[side],
                None => toe.z < 0.02 || ankle.z - self.dims.ankle < 0.02,
            };
            FootTruth {
                ankle,
                toe,
                contact,
            }
        };
        WorldPose {
            pelvis_position,
            world_from_segment,
            feet: [foot(LeftFoot, LEFT), foot(RightFoot, RIGHT)],
            grounded: contact.is_some(),
        }
    }

    fn world_parts(&self, step: &Step, t: f64) -> (BodyPose, Vector3<f64>, f64, f64) {
        let lp = self.local(step, t);
        let pos = step.origin + yaw_rotation(step.heading) * lp.displacement;
        (lp.body, pos, step.heading + lp.turn, lp.pelvis_height)
    }

    fn local(&self, step: &Step, t: f64) -> LocalPose {
        let tl = (t - step.start).max(0.0);
        let standing = self.body.offset(Pelvis).z;
        let still = |body: BodyPose| LocalPose {
            body,
            displacement: Vector3::zeros(),
            turn: 0.0,
            pelvis_height: standing,
        };
        match &step.activity {
            Activity::Hold {
                pose, sway_phase, ..
            } => still(sway(pose, tl, *sway_phase, self.execution.sway_deg)),
            Activity::Idle => still(idle(tl)),
            Activity::Wave => still(wave(tl)),
            Activity::Walk => walk(tl, standing),
            Activity::Clip(clip) => clip.local_pose(tl, standing),
            // Grounded activities are placed by their rigs; this is only their fallback.
            _ => still(neutral_upper(Rotation::identity())),
        }
    }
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

/// Small sway of a held pose: the whole body rocks about the ankles, arms tremble a little.
fn sway(pose: &BodyPose, t: f64, phase: f64, deg: f64) -> BodyPose {
    let a = deg * (TAU * 0.3 * t + phase).sin();
    let b = 0.6 * deg * (TAU * 0.23 * t + 2.0 * phase).sin();
    let mut delta = [Rotation::identity(); SEGMENT_COUNT];
    delta[Pelvis.index()] = rot_x(a) * rot_y(b);
    let arm = 0.5 * deg * (TAU * 0.41 * t + phase).sin();
    for s in [LeftUpperArm, RightUpperArm] {
        delta[s.index()] = rot_z(arm);
    }
    let mut local = pose.to_local();
    for i in 0..SEGMENT_COUNT {
        local[i] = delta[i] * local[i];
    }
    BodyPose::from_local(&local)
}

/// Standing relaxed: arms hanging, slow sway, the head looking around.
fn idle(t: f64) -> BodyPose {
    let mut p = arms_down(80.0);
    let sway = rot_x(1.0 * (TAU * 0.2 * t).sin()) * rot_y(0.8 * (TAU * 0.13 * t).sin());
    for r in p.0.iter_mut() {
        *r = sway * *r;
    }
    let look = rot_z(12.0 * (TAU * 0.07 * t).sin()) * rot_x(-5.0 + 4.0 * (TAU * 0.11 * t).sin());
    p.set(Head, sway * look);
    p
}

/// Waving the right hand overhead while the left arm hangs.
fn wave(t: f64) -> BodyPose {
    let mut p = arms_down(80.0);
    // Right upper arm raised 50 deg above horizontal, forearm up, hand waving side to side.
    let upper = rot_y(-50.0);
    let fore = rot_y(-100.0) * rot_x(0.0);
    let wag = rot_y(25.0 * (TAU * 1.5 * t).sin());
    p.set(RightShoulder, rot_y(-10.0));
    p.set(RightUpperArm, upper);
    p.set(RightForearm, fore * wag);
    p.set(RightHand, fore * wag);
    p
}

/// Walking a circle: hips, knees and ankles follow a gait cycle, arms swing against the legs,
/// the trunk counter-rotates.
fn walk(t: f64, standing: f64) -> LocalPose {
    const STRIDE_HZ: f64 = 0.9;
    const SPEED: f64 = 1.1;
    const RADIUS: f64 = 2.5;
    let phi = TAU * STRIDE_HZ * t;
    let mut p = BodyPose::tpose();
    let mut legs = |hip: Segment, knee: Segment, foot: Segment, phase: f64| {
        let hip_flex = 5.0 + 22.0 * (phi + phase).sin();
        // Knee flexes most in the swing, when the hip flexes forward.
        let swing = ((phi + phase + 0.5).cos()).max(0.0);
        let knee_flex = 5.0 + 55.0 * swing * swing;
        let ankle = 8.0 * (phi + phase - 0.8).sin();
        let thigh = rot_x(hip_flex);
        let shank = thigh * rot_x(-knee_flex);
        p.set(hip, thigh);
        p.set(knee, shank);
        p.set(foot, shank * rot_x(ankle));
    };
    legs(LeftUpperLeg, LeftLowerLeg, LeftFoot, 0.0);
    legs(RightUpperLeg, RightLowerLeg, RightFoot, PI);
    let pelvis = rot_z(5.0 * phi.sin()) * rot_y(3.0 * (2.0 * phi).sin());
    let trunk = rot_z(-4.0 * phi.sin()) * rot_x(-3.0);
    // Arms hang and swing opposite to the leg of their side.
    let swing_l = -15.0 * phi.sin();
    let swing_r = 15.0 * phi.sin();
    let arm = |down: f64, swing: f64, elbow: f64| {
        let upper = rot_x(swing) * rot_y(down);
        (upper, rot_x(swing + elbow) * rot_y(down))
    };
    let (lu, lf) = arm(-82.0, swing_l, 10.0 + 8.0 * (phi + PI).sin().max(0.0));
    let (ru, rf) = arm(82.0, swing_r, 10.0 + 8.0 * phi.sin().max(0.0));
    // Trunk segments rotate with the trunk; limbs keep their own orientation composed with the
    // pelvis (legs) or trunk (arms).
    for s in [
        LeftUpperLeg,
        LeftLowerLeg,
        LeftFoot,
        RightUpperLeg,
        RightLowerLeg,
        RightFoot,
    ] {
        p.set(s, pelvis * p.get(s));
    }
    p.set(Pelvis, pelvis);
    let chest = pelvis * trunk;
    p.set(Sternum, chest);
    p.set(Head, chest * rot_x(2.0));
    p.set(LeftShoulder, chest);
    p.set(RightShoulder, chest);
    p.set(LeftUpperArm, chest * lu);
    p.set(LeftForearm, chest * lf);
    p.set(LeftHand, chest * lf);
    p.set(RightUpperArm, chest * ru);
    p.set(RightForearm, chest * rf);
    p.set(RightHand, chest * rf);
    // Circle to the left: centre at (-R, 0) in the step's frame.
    let a = SPEED / RADIUS * t;
    LocalPose {
        body: p,
        displacement: Vector3::new(-RADIUS + RADIUS * a.cos(), RADIUS * a.sin(), 0.0),
        turn: a,
        pelvis_height: standing - 0.02 + 0.015 * (2.0 * phi).cos(),
    }
}

/// The scripted calibration session: idle, T-pose, each gesture with a return to the T-pose in
/// between, then walking. Returns the time the walk starts.
pub fn script_calibration(p: &Performer, gestures: &[Gesture], start: f64) -> f64 {
    let mut t = start;
    p.push(t, p.hold(Gesture::TPose), 1.0, 0.0);
    t += 3.5;
    for g in gestures {
        p.push(t, p.hold(*g), 1.0, 0.0);
        t += 3.5;
        p.push(t, p.hold(Gesture::TPose), 1.0, 0.0);
        t += 2.5;
    }
    p.push(t, Activity::Walk, 1.0, 0.0);
    t
}

// ---------------------------------------------------------------------------------------------
// Grounded activities: planned feet, legs by inverse kinematics.
// ---------------------------------------------------------------------------------------------

/// Knee flexion of the relaxed stance, degrees (straight legs would make the knee angle jump
/// with every millimetre of sway).
const NEUTRAL_KNEE_DEG: f64 = 10.0;
/// How far a leg in contact may stretch, as a fraction of thigh + shank.
const MAX_STRETCH: f64 = 0.998;
/// How far the arms hang from horizontal in the relaxed stance, degrees.
const ARM_DOWN_DEG: f64 = 80.0;
/// Standing still before and after a crouch, jump or sit, seconds.
const SETTLE_S: f64 = 0.3;

/// The body dimensions the grounded activities are built on.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Dims {
    height: f64,
    /// Half the distance between the hip joints.
    hip: f64,
    thigh: f64,
    shank: f64,
    /// The toe point in the foot frame (`BodyModel::tip(Foot)`).
    tip: Vector3<f64>,
    /// Ankle height of a flat foot.
    ankle: f64,
    /// Pelvis height of the relaxed stance.
    neutral: f64,
}

impl Dims {
    fn of(body: &BodyModel) -> Dims {
        let thigh = body.offset(LeftLowerLeg).norm();
        let shank = body.offset(LeftFoot).norm();
        let tip = body.tip(LeftFoot);
        let ankle = -tip.z;
        let k = NEUTRAL_KNEE_DEG.to_radians();
        let legs = (thigh * thigh + shank * shank + 2.0 * thigh * shank * k.cos()).sqrt();
        Dims {
            height: body.height_m,
            hip: body.offset(RightUpperLeg).x.abs(),
            thigh,
            shank,
            tip,
            ankle,
            neutral: ankle + legs,
        }
    }

    fn reach(&self) -> f64 {
        self.thigh + self.shank
    }

    /// Body height against a 1.75 m subject.
    fn scale(&self) -> f64 {
        self.height / 1.75
    }

    /// Both feet flat, under the hips, facing `+y`: the relaxed stance at the origin.
    fn stance(&self) -> [FootTarget; 2] {
        [
            Place::new(-self.hip, 0.0, 0.0).flat(self, true),
            Place::new(self.hip, 0.0, 0.0).flat(self, true),
        ]
    }
}

/// Where a foot is put down flat: its ankle over `(x, y)`, facing `yaw`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Place {
    x: f64,
    y: f64,
    yaw: f64,
}

impl Place {
    fn new(x: f64, y: f64, yaw: f64) -> Place {
        Place { x, y, yaw }
    }

    /// The toe point when the foot is flat here (on the floor).
    fn toe(&self, d: &Dims) -> Vector3<f64> {
        Vector3::new(self.x, self.y, d.ankle) + yaw_rotation(self.yaw) * d.tip
    }

    fn flat(&self, d: &Dims, contact: bool) -> FootTarget {
        FootTarget::on_toe(self.toe(d), self.yaw, 0.0, contact)
    }
}

/// Where a foot is: its toe point and orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FootTarget {
    toe: Vector3<f64>,
    rot: Rotation,
    contact: bool,
}

impl FootTarget {
    /// The foot facing `yaw` with its heel raised by `heel` radians about the toe (negative:
    /// toes up).
    fn on_toe(toe: Vector3<f64>, yaw: f64, heel: f64, contact: bool) -> FootTarget {
        FootTarget {
            toe,
            rot: yaw_rotation(yaw) * Rotation::from_axis_angle(&Vector3::x_axis(), -heel),
            contact,
        }
    }

    fn ankle(&self, d: &Dims) -> Vector3<f64> {
        self.toe - self.rot * d.tip
    }
}

/// A grounded pose before the legs are solved: the pelvis, every segment's orientation above
/// the legs (and anything in the leg slots, overwritten by [`Rig::solve`]), and both feet.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rig {
    pelvis: Vector3<f64>,
    body: BodyPose,
    feet: [FootTarget; 2],
}

impl Rig {
    /// The rig placed at floor point `origin` facing `heading`.
    fn moved(&self, origin: &Vector3<f64>, heading: f64) -> Rig {
        let r = yaw_rotation(heading);
        let o = Vector3::new(origin.x, origin.y, 0.0);
        let mut out = *self;
        out.pelvis = o + r * self.pelvis;
        for q in out.body.0.iter_mut() {
            *q = r * *q;
        }
        for f in out.feet.iter_mut() {
            f.toe = o + r * f.toe;
            f.rot = r * f.rot;
        }
        out
    }

    fn shifted(&self, by: Vector3<f64>) -> Rig {
        let mut out = *self;
        out.pelvis += by;
        for f in out.feet.iter_mut() {
            f.toe += by;
        }
        out
    }

    fn blend(&self, other: &Rig, s: f64) -> Rig {
        let mut out = *self;
        out.pelvis = self.pelvis + (other.pelvis - self.pelvis) * s;
        out.body = self.body.blend(&other.body, s);
        for (i, f) in out.feet.iter_mut().enumerate() {
            let (a, b) = (&self.feet[i], &other.feet[i]);
            f.toe = a.toe + (b.toe - a.toe) * s;
            f.rot = slerp(&a.rot, &b.rot, s);
            // A foot between two places slides: not in contact.
            f.contact = a.contact
                && b.contact
                && (a.toe - b.toe).norm() < 1e-9
                && ((a.rot.coords - b.rot.coords).norm() < 1e-9
                    || (a.rot.coords + b.rot.coords).norm() < 1e-9);
        }
        out
    }

    /// World orientations with the legs solved, and the pelvis position. A pelvis too high for
    /// a foot in contact to reach is lowered until it can (the activities are built so that it
    /// is not).
    fn solve(&self, d: &Dims) -> ([Rotation; SEGMENT_COUNT], Vector3<f64>) {
        let mut w = self.body.0;
        let pelvis_rot = w[Pelvis.index()];
        let hips = [
            pelvis_rot * Vector3::new(-d.hip, 0.0, 0.0),
            pelvis_rot * Vector3::new(d.hip, 0.0, 0.0),
        ];
        let ankles = [self.feet[0].ankle(d), self.feet[1].ankle(d)];
        let mut pelvis = self.pelvis;
        let reach = MAX_STRETCH * d.reach();
        for i in 0..2 {
            if !self.feet[i].contact {
                continue;
            }
            let hip = pelvis + hips[i];
            let dx = hip.x - ankles[i].x;
            let dy = hip.y - ankles[i].y;
            let flat = (dx * dx + dy * dy).sqrt().min(reach);
            let top = ankles[i].z - hips[i].z + (reach * reach - flat * flat).sqrt();
            pelvis.z = pelvis.z.min(top);
        }
        let legs = [
            (LeftUpperLeg, LeftLowerLeg, LeftFoot),
            (RightUpperLeg, RightLowerLeg, RightFoot),
        ];
        for (i, (thigh, shank, foot)) in legs.into_iter().enumerate() {
            let f = &self.feet[i];
            // The knee points where the foot points.
            let mut hint = f.rot * Vector3::y();
            hint.z = 0.0;
            if hint.norm() < 1e-6 {
                hint = pelvis_rot * Vector3::y();
            }
            let (t, s) = leg_ik(pelvis + hips[i], ankles[i], hint, d.thigh, d.shank);
            w[thigh.index()] = t;
            w[shank.index()] = s;
            w[foot.index()] = f.rot;
        }
        (w, pelvis)
    }
}

/// Two-bone inverse kinematics: thigh and shank orientations (`world_from_segment`, bones
/// along `-z`, knee axis `x`) that put the ankle of a leg from `hip` at `ankle`, the knee bending
/// towards `hint`. Out of reach, the leg points straight at the target.
fn leg_ik(
    hip: Vector3<f64>,
    ankle: Vector3<f64>,
    hint: Vector3<f64>,
    l1: f64,
    l2: f64,
) -> (Rotation, Rotation) {
    let d = ankle - hip;
    let dist = d.norm().max(1e-9);
    let e = d / dist;
    let mut f = hint - e * e.dot(&hint);
    if f.norm() < 1e-9 {
        f = e.cross(&Vector3::x()).cross(&e);
        if f.norm() < 1e-9 {
            f = Vector3::y();
        }
    }
    let f = f.normalize();
    let reach = dist.clamp((l1 - l2).abs() + 1e-12, l1 + l2);
    let cos_a = ((l1 * l1 + reach * reach - l2 * l2) / (2.0 * l1 * reach)).clamp(-1.0, 1.0);
    let sin_a = (1.0 - cos_a * cos_a).max(0.0).sqrt();
    let knee = hip + (e * cos_a + f * sin_a) * l1;
    let foot = hip + e * reach;
    let x = e.cross(&f).normalize();
    let frame = |z: Vector3<f64>| {
        let z = z.normalize();
        let y = z.cross(&x);
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_columns(&[x, y, z]),
        ))
    };
    (frame(hip - knee), frame(knee - foot))
}

/// How the upper body is held, relative to the pelvis.
#[derive(Debug, Clone, Copy, Default)]
struct Upper {
    /// Trunk bent forward from the pelvis, degrees.
    lean: f64,
    /// Trunk turned left of the pelvis, degrees.
    twist: f64,
    /// Head turned left and bowed, degrees (relative to a head that keeps level with the
    /// trunk's lean).
    head_yaw: f64,
    head_down: f64,
    /// Shoulder flexion (arm forward), left and right, degrees.
    flex: [f64; 2],
    /// Elbow flexion, left and right, degrees.
    elbow: [f64; 2],
    /// Shoulder girdle protraction (the clavicle's outer end forward), left and right, degrees.
    protraction: [f64; 2],
    /// Shoulder girdle elevation (the clavicle's outer end up), left and right, degrees.
    elevation: [f64; 2],
    /// Wrist flexion (the hand relative to the forearm, palm towards the body), degrees.
    wrist: [f64; 2],
}

/// The body pose of everything above the legs (the leg slots follow the pelvis).
fn upper_body(pelvis: Rotation, u: &Upper) -> BodyPose {
    let mut p = BodyPose::tpose();
    for s in Segment::LOWER {
        p.set(s, pelvis);
    }
    let chest = pelvis * rot_z(u.twist) * rot_x(-u.lean);
    p.set(Sternum, chest);
    p.set(
        Head,
        chest * rot_x(0.7 * u.lean) * rot_z(u.head_yaw) * rot_x(-u.head_down),
    );
    let down = ARM_DOWN_DEG;
    for (i, (shoulder, upper, fore, hand, side)) in [
        (LeftShoulder, LeftUpperArm, LeftForearm, LeftHand, -1.0),
        (RightShoulder, RightUpperArm, RightForearm, RightHand, 1.0),
    ]
    .into_iter()
    .enumerate()
    {
        // Protraction turns the clavicle about the vertical, its outer end forward; elevation
        // about the forward axis, its outer end up.
        let girdle = chest * rot_z(side * u.protraction[i]) * rot_y(-side * u.elevation[i]);
        p.set(shoulder, girdle);
        p.set(upper, girdle * rot_x(u.flex[i]) * rot_y(side * down));
        let f = girdle * rot_x(u.flex[i] + u.elbow[i]) * rot_y(side * down);
        p.set(fore, f);
        p.set(hand, f * rot_x(u.wrist[i]));
    }
    p
}

/// The relaxed stance's upper body for a pelvis orientation.
fn neutral_upper(pelvis: Rotation) -> BodyPose {
    upper_body(pelvis, &Upper::default())
}

/// The relaxed stance at the origin.
fn neutral_rig(d: &Dims) -> Rig {
    Rig {
        pelvis: Vector3::new(0.0, 0.0, d.neutral),
        body: neutral_upper(Rotation::identity()),
        feet: d.stance(),
    }
}

/// 0 -> 1 over `rise`, 1 for `hold`, 1 -> 0 over `fall` (quintic ease), from `t = 0`.
fn bump(t: f64, rise: f64, hold: f64, fall: f64) -> f64 {
    if t <= 0.0 {
        0.0
    } else if t < rise {
        smoother(t / rise)
    } else if t < rise + hold {
        1.0
    } else {
        1.0 - smoother((t - rise - hold) / fall)
    }
}

/// Standing on planted feet: the pelvis sways over them, the head looks around. The sway
/// fades in over the first second and, when the stand ends at `until`, out over the last.
fn stand(d: &Dims, t: f64, until: Option<f64>) -> Rig {
    let mut env = smoother(t / 1.0);
    if let Some(end) = until {
        env *= smoother((end - t) / 1.0);
    }
    let w = |hz: f64, phase: f64| (TAU * hz * t + phase).sin();
    let pelvis = Vector3::new(
        0.012 * env * w(0.2, 0.0),
        0.008 * env * w(0.13, 1.0),
        d.neutral - 0.004 * env * (1.0 - (TAU * 0.17 * t).cos()) * 0.5,
    );
    let rot = rot_z(2.0 * env * w(0.11, 0.5)) * rot_y(1.0 * env * w(0.2, 0.0));
    let u = Upper {
        head_yaw: 12.0 * env * w(0.07, 0.0),
        head_down: env * (5.0 - 4.0 * w(0.11, 0.0)),
        flex: [3.0 * env * w(0.41, 0.0), 3.0 * env * w(0.37, 1.0)],
        ..Upper::default()
    };
    Rig {
        pelvis,
        body: upper_body(rot, &u),
        feet: d.stance(),
    }
}

/// A squat: the pelvis goes down by `depth_m` and a quarter of that back, the trunk leans
/// forward and the arms reach forward for balance; both feet stay flat.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crouch {
    /// How much lower the pelvis goes than in the relaxed stance, metres.
    pub depth_m: f64,
    pub down_s: f64,
    pub hold_s: f64,
    pub up_s: f64,
}

impl Crouch {
    pub fn duration(&self) -> f64 {
        SETTLE_S + self.down_s + self.hold_s + self.up_s + SETTLE_S
    }

    fn rig(&self, d: &Dims, t: f64) -> Rig {
        let e = bump(t - SETTLE_S, self.down_s, self.hold_s, self.up_s);
        let deep = (self.depth_m / (0.5 * d.scale())).min(1.4);
        let u = Upper {
            lean: 30.0 * deep * e,
            flex: [70.0 * e; 2],
            elbow: [10.0 * e; 2],
            head_down: -10.0 * e,
            ..Upper::default()
        };
        Rig {
            pelvis: Vector3::new(0.0, -0.25 * self.depth_m * e, d.neutral - self.depth_m * e),
            body: upper_body(rot_x(-12.0 * deep * e), &u),
            feet: d.stance(),
        }
    }
}

/// Sitting down on a chair behind the subject: the pelvis goes back by a thigh length and down
/// until the thighs are horizontal (pelvis at ankle height + shank above the floor), the trunk
/// leaning forward on the way down and up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sit {
    pub down_s: f64,
    pub seated_s: f64,
    pub up_s: f64,
    /// Pelvis height when seated, metres.
    pub seat_m: f64,
}

impl Sit {
    pub fn duration(&self) -> f64 {
        SETTLE_S + self.down_s + self.seated_s + self.up_s + SETTLE_S
    }

    fn rig(&self, d: &Dims, t: f64) -> Rig {
        let t = t - SETTLE_S;
        let e = bump(t, self.down_s, self.seated_s, self.up_s);
        // Trunk: forward on the way down and (more) on the way up, upright when seated.
        let lean = if t <= 0.0 {
            0.0
        } else if t < self.down_s {
            35.0 * (PI * t / self.down_s).sin()
        } else if t < self.down_s + self.seated_s {
            0.0
        } else {
            let u = ((t - self.down_s - self.seated_s) / self.up_s).clamp(0.0, 1.0);
            45.0 * (PI * u).sin()
        };
        let seated = if t > self.down_s && t < self.down_s + self.seated_s {
            let ts = t - self.down_s;
            smoother(ts / 1.0) * smoother((self.seated_s - ts) / 1.0)
        } else {
            0.0
        };
        let u = Upper {
            lean,
            flex: [40.0 * e + 0.5 * lean; 2],
            elbow: [45.0 * e; 2],
            head_yaw: 15.0 * seated * (TAU * 0.09 * t).sin(),
            head_down: 5.0 * e,
            ..Upper::default()
        };
        Rig {
            pelvis: Vector3::new(0.0, -d.thigh * e, d.neutral - (d.neutral - self.seat_m) * e),
            body: upper_body(rot_x(10.0 * e), &u),
            feet: d.stance(),
        }
    }
}

/// A jump: countermovement, push-off rising onto the toes at constant acceleration, flight as
/// one rigid body on a parabola, landing on the toes and absorbing (the push-off in reverse),
/// standing up. `distance_m` forward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jump {
    /// Rise of the pelvis in flight above its take-off height, metres.
    pub height_m: f64,
    /// How far forward the jump carries, metres.
    pub distance_m: f64,
    counter_s: f64,
    push_s: f64,
    flight_s: f64,
    recover_s: f64,
    /// Pelvis at the bottom of the countermovement and at take-off (y, z).
    bottom: Vector2<f64>,
    takeoff: Vector2<f64>,
    /// Heel raise at take-off, radians.
    heel: f64,
    v_up: f64,
    v_fwd: f64,
}

impl Jump {
    fn new(d: &Dims, height_m: f64, distance_m: f64) -> Jump {
        let heel = 35f64.to_radians();
        let toe = Place::new(d.hip, 0.0, 0.0).toe(d);
        let ankle = FootTarget::on_toe(toe, 0.0, heel, true).ankle(d);
        // Take-off: legs almost straight, the pelvis over the ankles.
        let takeoff = Vector2::new(ankle.y, ankle.z + 0.995 * d.reach());
        let v_up = (2.0 * GRAVITY * height_m).sqrt();
        let bottom_z = d.neutral - 0.20 * d.scale();
        let push_s = 2.0 * (takeoff.y - bottom_z) / v_up;
        let flight_s = 2.0 * v_up / GRAVITY;
        let v_fwd = distance_m / flight_s;
        Jump {
            height_m,
            distance_m,
            counter_s: 0.55,
            push_s,
            flight_s,
            recover_s: 0.9,
            bottom: Vector2::new(takeoff.x - v_fwd * push_s / 2.0, bottom_z),
            takeoff,
            heel,
            v_up,
            v_fwd,
        }
    }

    pub fn duration(&self) -> f64 {
        SETTLE_S + self.counter_s + 2.0 * self.push_s + self.flight_s + self.recover_s + SETTLE_S
    }

    /// When the feet leave the floor and when they touch it again, seconds into the jump.
    pub fn flight(&self) -> (f64, f64) {
        let off = SETTLE_S + self.counter_s + self.push_s;
        (off, off + self.flight_s)
    }

    /// The push-off `s` seconds in (0 at the bottom, `push_s` at take-off); `landing` for the
    /// arms' way on landing.
    fn push(&self, d: &Dims, s: f64, landing: bool) -> Rig {
        let q = (s / self.push_s).clamp(0.0, 1.0);
        let q2 = q * q;
        let y = self.bottom.x + (self.takeoff.x - self.bottom.x) * q2;
        let z = self.bottom.y + (self.takeoff.y - self.bottom.y) * q2;
        let heel = self.heel * q2;
        let arm = if landing {
            130.0 - 100.0 * (1.0 - q)
        } else {
            -40.0 + 170.0 * q
        };
        let u = Upper {
            lean: 30.0 * (1.0 - q) + 5.0 * q,
            flex: [arm; 2],
            elbow: [15.0; 2],
            head_down: -5.0,
            ..Upper::default()
        };
        let mut feet = d.stance();
        for (i, f) in feet.iter_mut().enumerate() {
            let x = if i == LEFT { -d.hip } else { d.hip };
            *f = FootTarget::on_toe(Place::new(x, 0.0, 0.0).toe(d), 0.0, heel, true);
        }
        Rig {
            pelvis: Vector3::new(0.0, y, z),
            body: upper_body(rot_x(-15.0 * (1.0 - q)), &u),
            feet,
        }
    }

    fn rig(&self, d: &Dims, t: f64) -> Rig {
        let mut t = t - SETTLE_S;
        if t <= 0.0 {
            return neutral_rig(d);
        }
        if t < self.counter_s {
            let e = smoother(t / self.counter_s);
            return neutral_rig(d).blend(&self.push(d, 0.0, false), e);
        }
        t -= self.counter_s;
        if t < self.push_s {
            return self.push(d, t, false);
        }
        t -= self.push_s;
        if t < self.flight_s {
            let mut r = self.push(d, self.push_s, false).shifted(Vector3::new(
                0.0,
                self.v_fwd * t,
                self.v_up * t - 0.5 * GRAVITY * t * t,
            ));
            for f in r.feet.iter_mut() {
                f.contact = false;
            }
            return r;
        }
        t -= self.flight_s;
        let ahead = Vector3::new(0.0, self.distance_m, 0.0);
        // Landing: the push-off backwards in time, still moving forward.
        let landing = |s: f64| {
            let mut r = self.push(d, self.push_s - s, true).shifted(ahead);
            let y = r.pelvis.y - self.distance_m;
            r.pelvis.y = self.distance_m + 2.0 * self.takeoff.x - y;
            r
        };
        if t < self.push_s {
            return landing(t);
        }
        t -= self.push_s;
        let e = smoother(t / self.recover_s);
        landing(self.push_s).blend(&neutral_rig(d).shifted(ahead), e)
    }
}

/// A path on the floor: straight pieces and arcs, tangent-continuous, from the origin facing
/// `+y`.
#[derive(Debug, Clone, PartialEq)]
struct Path {
    pieces: Vec<Piece>,
    length: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Piece {
    /// Arc length where the piece starts.
    s0: f64,
    start: Vector2<f64>,
    heading: f64,
    /// Signed curvature (1/radius, positive turning left), 0 for a straight piece.
    curvature: f64,
}

/// Forward and right on the floor for a heading (0 = `+y`, counter-clockwise).
fn forward(h: f64) -> Vector2<f64> {
    Vector2::new(-h.sin(), h.cos())
}

fn right(h: f64) -> Vector2<f64> {
    Vector2::new(h.cos(), h.sin())
}

impl Path {
    fn empty() -> Path {
        Path {
            pieces: Vec::new(),
            length: 0.0,
        }
    }

    fn add(&mut self, len: f64, curvature: f64) {
        let (start, heading) = self.at(self.length);
        self.pieces.push(Piece {
            s0: self.length,
            start,
            heading,
            curvature,
        });
        self.length += len.max(0.0);
    }

    /// Position and heading at arc length `s` (clamped to the path).
    fn at(&self, s: f64) -> (Vector2<f64>, f64) {
        let s = s.clamp(0.0, self.length);
        let i = self.pieces.partition_point(|p| p.s0 <= s).saturating_sub(1);
        let Some(p) = self.pieces.get(i) else {
            return (Vector2::zeros(), 0.0);
        };
        let ds = s - p.s0;
        if p.curvature == 0.0 {
            return (p.start + forward(p.heading) * ds, p.heading);
        }
        let radius = 1.0 / p.curvature;
        let h = p.heading + ds * p.curvature;
        let centre = p.start - right(p.heading) * radius;
        (centre + right(h) * radius, h)
    }

    /// Straight legs of 3-10 m (the first 3-8 m) joined by turns of 45-120 degrees either way
    /// on arcs of 0.8-1.6 m radius, until `length` metres; it ends with a straight leg.
    fn random(rng: &mut impl Rng, length: f64) -> Path {
        let mut p = Path::empty();
        p.add(rng.random_range(3.0f64..8.0).min(length), 0.0);
        while p.length < length {
            let turn = rng.random_range(45f64..120.0).to_radians();
            let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let radius = rng.random_range(0.8..1.6);
            p.add(radius * turn, sign / radius);
            p.add(rng.random_range(3.0..10.0), 0.0);
        }
        p
    }

    /// `legs` of (straight metres, turn degrees) on arcs of `radius`; the last turn is ignored.
    fn from_legs(legs: &[(f64, f64)], radius: f64) -> Path {
        let mut p = Path::empty();
        for (i, (len, turn)) in legs.iter().enumerate() {
            p.add(len.clamp(0.0, 10_000.0), 0.0);
            let turn = turn.clamp(-360.0, 360.0).to_radians();
            if i + 1 < legs.len() && turn.abs() > 1e-9 {
                p.add(radius * turn.abs(), turn.signum() / radius);
            }
        }
        if p.pieces.is_empty() || p.length <= 0.0 {
            p.add(0.5, 0.0);
        }
        p
    }
}

/// One step of a foot: it lifts at `lift`, swings from `from` to `to` and is down at `land`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Footstep {
    lift: f64,
    land: f64,
    from: Place,
    to: Place,
    /// Heel raise at lift-off, radians (reached during the stance before).
    heel: f64,
    /// Highest toe point of the swing above the floor, metres.
    clearance: f64,
}

/// What the pelvis follows while the feet step.
#[derive(Debug, Clone, PartialEq)]
enum Track {
    /// Along a path: speed ramps up over `ramp` seconds, cruises, ramps down to stop at the
    /// path's end at `stop`.
    Path {
        path: Path,
        speed: f64,
        ramp: f64,
        stop: f64,
    },
    /// Turning on the spot by `angle` from `from` to `to` seconds.
    Spin { angle: f64, from: f64, to: f64 },
}

/// A planned gait: the pelvis track and every footstep of both feet.
#[derive(Debug, Clone, PartialEq)]
pub struct Gait {
    track: Track,
    /// Steps of the left and the right foot, in time order.
    steps: [Vec<Footstep>; 2],
    start: [Place; 2],
    /// Seconds per step (half a stride).
    step_s: f64,
    /// How long a heel takes to come up before the foot lifts.
    heel_off_s: f64,
    /// Pelvis height at mid-stance and its drop at double support while cruising.
    top: f64,
    bob: f64,
    duration: f64,
    /// Final stance: floor point and heading, in the gait's frame.
    end: (Vector2<f64>, f64),
    /// How this walker swings arms, pelvis and head.
    style: GaitStyle,
}

/// How one walker moves above the legs: people differ in how much they swing their arms and
/// pelvis, how loosely the hands hang and how often they look about.
#[derive(Debug, Clone, Copy, PartialEq)]
struct GaitStyle {
    /// Arm swing at the shoulder, degrees (each way).
    arm_swing_deg: f64,
    /// Pelvis rotation about the vertical, degrees (each way).
    pelvis_yaw_deg: f64,
    /// Shoulder girdle protraction per degree of arm swing.
    girdle: f64,
    /// How far the hands trail the swing, degrees.
    wrist_deg: f64,
    /// Looking about: amplitude (degrees), frequency and phase of the head's turn.
    look_deg: f64,
    look_hz: f64,
    look_phase: f64,
}

impl GaitStyle {
    const TYPICAL: GaitStyle = GaitStyle {
        arm_swing_deg: ARM_SWING_DEG,
        pelvis_yaw_deg: PELVIS_YAW_DEG,
        girdle: 0.25,
        wrist_deg: 6.0,
        look_deg: 0.0,
        look_hz: 0.1,
        look_phase: 0.0,
    };

    /// A walker's style from a seed of its own (so that drawing it leaves the performer's
    /// random stream, and every activity after it, as it was).
    fn draw(seed: u64) -> GaitStyle {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        GaitStyle {
            arm_swing_deg: rng.random_range(9.0..24.0),
            pelvis_yaw_deg: rng.random_range(2.5..6.5),
            girdle: rng.random_range(0.12..0.35),
            wrist_deg: rng.random_range(2.0..10.0),
            look_deg: rng.random_range(0.0..12.0),
            look_hz: rng.random_range(0.05..0.2),
            look_phase: rng.random_range(0.0..TAU),
        }
    }
}

/// Walking: fraction of a step the foot is in the air.
const SWING: f64 = 0.8;
/// Walking: heel raise at toe-off.
const TOE_OFF_DEG: f64 = 35.0;
/// Walking: pelvis sway to the stance side, metres, and its turn and drop, degrees.
const SWAY_M: f64 = 0.02;
const PELVIS_YAW_DEG: f64 = 4.0;
const PELVIS_DROP_DEG: f64 = 3.0;
/// Walking: arm swing at the shoulder, degrees.
const ARM_SWING_DEG: f64 = 16.0;

impl Gait {
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// Length of the path walked, metres (0 for a turn on the spot).
    pub fn length(&self) -> f64 {
        match &self.track {
            Track::Path { path, .. } => path.length,
            Track::Spin { .. } => 0.0,
        }
    }

    /// Number of footsteps.
    pub fn step_count(&self) -> usize {
        self.steps[0].len() + self.steps[1].len()
    }

    fn walk(d: &Dims, path: Path, rng: &mut impl Rng) -> Gait {
        let s = d.scale();
        let step_len = 0.33 * d.height * rng.random_range(0.93..1.07);
        let cadence = rng.random_range(1.75..1.95);
        let step_s = 1.0 / cadence;
        let speed = step_len * cadence;
        let ramp = (2.0 * step_s).min(path.length / speed);
        let stop = path.length / speed + ramp;
        // The pelvis is highest at mid-stance, the hip over the stance ankle (give or take the
        // sway to the side, a little fore and aft, the hip raised by the pelvis' drop on the
        // other side); lowest when the leading foot strikes half a step ahead of it.
        let reach = MAX_STRETCH * d.reach();
        let side = 0.2 * d.hip + SWAY_M * s;
        let fore = 0.15 * step_len;
        let raised = d.hip * PELVIS_DROP_DEG.to_radians().sin();
        let top = (d.ankle + (reach * reach - side * side - fore * fore).max(0.0).sqrt()
            - raised
            - 0.003 * s)
            .min(d.neutral);
        let half = 0.525 * step_len;
        let low = d.ankle + (reach * reach - half * half).max(0.0).sqrt() - 0.005 * s;
        let bob = (top - low).max(0.01 * s);
        let mut g = Gait {
            track: Track::Path {
                path,
                speed,
                ramp,
                stop,
            },
            steps: [Vec::new(), Vec::new()],
            start: [Place::new(-d.hip, 0.0, 0.0), Place::new(d.hip, 0.0, 0.0)],
            step_s,
            heel_off_s: 0.55 * step_s,
            top,
            bob,
            duration: 0.0,
            end: (Vector2::zeros(), 0.0),
            style: GaitStyle::draw(step_len.to_bits() ^ cadence.to_bits().rotate_left(17)),
        };
        let Track::Path { path, .. } = &g.track else {
            return g;
        };
        let (end_pos, end_heading) = path.at(path.length);
        let mut last = g.start;
        let mut closed = [false; 2];
        let mut steps: [Vec<Footstep>; 2] = [Vec::new(), Vec::new()];
        let mut k = 1usize;
        let mut last_land = 0.0;
        while !(closed[0] && closed[1]) && k < 100_000 {
            let side = if k % 2 == 1 { RIGHT } else { LEFT };
            let land = k as f64 * step_s;
            let lift = land - SWING * step_s;
            let closing = land + 0.5 * step_s >= stop;
            let sign = if side == LEFT { -1.0 } else { 1.0 };
            let (pos, h, off) = if closing {
                (end_pos, end_heading, d.hip)
            } else {
                let (p, h) = path.at(g.progress(land + 0.5 * step_s).0);
                (p, h, 0.8 * d.hip)
            };
            let at = pos + right(h) * (sign * off);
            let to = Place::new(at.x, at.y, h);
            let from = last[side];
            let travel = Vector2::new(to.x - from.x, to.y - from.y).norm();
            k += 1;
            if closing {
                closed[side] = true;
                if travel < 0.01 && wrap_pi(to.yaw - from.yaw).abs() < 0.03 {
                    continue;
                }
            }
            steps[side].push(Footstep {
                lift,
                land,
                from,
                to,
                heel: TOE_OFF_DEG.to_radians() * (travel / (2.0 * step_len)).min(1.0),
                clearance: (0.03 + 0.03 * (travel / (2.0 * step_len)).min(1.0)) * s,
            });
            last[side] = to;
            last_land = land;
        }
        g.steps = steps;
        g.duration = last_land.max(stop) + SETTLE_S;
        g.end = (end_pos, end_heading);
        g
    }

    fn spin(d: &Dims, angle: f64) -> Gait {
        let pairs = (angle.abs() / 50f64.to_radians()).ceil().max(1.0) as usize;
        let lead = if angle >= 0.0 { LEFT } else { RIGHT };
        let (swing_s, gap) = (0.45, 0.1);
        let start = [Place::new(-d.hip, 0.0, 0.0), Place::new(d.hip, 0.0, 0.0)];
        let mut steps: [Vec<Footstep>; 2] = [Vec::new(), Vec::new()];
        let mut last = start;
        let mut land = 0.0;
        for j in 0..2 * pairs {
            let side = if j % 2 == 0 { lead } else { 1 - lead };
            let yaw = angle * (j / 2 + 1) as f64 / pairs as f64;
            let x = if side == LEFT { -d.hip } else { d.hip };
            let at = Vector2::new(x * yaw.cos(), x * yaw.sin());
            let to = Place::new(at.x, at.y, yaw);
            let lift = 0.2 + j as f64 * (swing_s + gap);
            land = lift + swing_s;
            steps[side].push(Footstep {
                lift,
                land,
                from: last[side],
                to,
                heel: 0.0,
                clearance: 0.035 * d.scale(),
            });
            last[side] = to;
        }
        Gait {
            track: Track::Spin {
                angle,
                from: 0.1,
                to: land,
            },
            steps,
            start,
            step_s: swing_s + gap,
            heel_off_s: 0.0,
            top: d.neutral,
            bob: 0.0,
            duration: land + SETTLE_S,
            end: (Vector2::zeros(), angle),
            style: GaitStyle::TYPICAL,
        }
    }

    /// Arc length walked by `t` and the speed as a fraction of cruising speed.
    fn progress(&self, t: f64) -> (f64, f64) {
        let Track::Path {
            path,
            speed,
            ramp,
            stop,
        } = &self.track
        else {
            return (0.0, 0.0);
        };
        let (v, ta, te, len) = (*speed, *ramp, *stop, path.length);
        // Distance covered `tau` seconds into a ramp whose speed follows a smoothstep.
        let ramp_dist = |tau: f64| {
            let u = (tau / ta).clamp(0.0, 1.0);
            v * ta * (u * u * u - 0.5 * u * u * u * u)
        };
        if t <= 0.0 || ta <= 0.0 {
            (0.0, 0.0)
        } else if t < ta {
            (ramp_dist(t), smoothstep(t / ta))
        } else if t < te - ta {
            (0.5 * v * ta + v * (t - ta), 1.0)
        } else if t < te {
            (len - ramp_dist(te - t), smoothstep((te - t) / ta))
        } else {
            (len, 0.0)
        }
    }

    fn foot(&self, d: &Dims, side: usize, t: f64) -> FootTarget {
        let steps = &self.steps[side];
        let i = steps.partition_point(|s| s.land <= t);
        if let Some(s) = steps.get(i)
            && t >= s.lift
        {
            return swing(d, s, (t - s.lift) / (s.land - s.lift).max(1e-9));
        }
        let (place, since) = match i.checked_sub(1).and_then(|k| steps.get(k)) {
            Some(prev) => (prev.to, prev.land),
            None => (self.start[side], 0.0),
        };
        let heel = steps.get(i).map_or(0.0, |next| {
            let window = (next.lift - since).min(self.heel_off_s);
            if window <= 1e-9 || next.heel == 0.0 {
                return 0.0;
            }
            next.heel * smoothstep(1.0 - (next.lift - t) / window)
        });
        FootTarget::on_toe(place.toe(d), place.yaw, heel, true)
    }

    fn rig(&self, d: &Dims, t: f64) -> Rig {
        let feet = [self.foot(d, LEFT, t), self.foot(d, RIGHT, t)];
        match &self.track {
            Track::Path { path, .. } => {
                let (s, f) = self.progress(t);
                let (pos, h) = path.at(s);
                let ts = self.step_s;
                // Right foot strikes at odd multiples of the step time, left at even ones.
                let right_strike = (PI * (t - ts) / ts).cos();
                let right_stance = (PI * (t - 1.6 * ts) / ts).cos();
                let at = pos + right(h) * (f * SWAY_M * d.scale() * right_stance);
                let nominal =
                    self.top - self.bob * (1.0 + (TAU * (t - 0.05 * ts) / ts).cos()) * 0.5;
                let z = d.neutral - f * (d.neutral - nominal);
                let st = &self.style;
                let yaw = f * st.pelvis_yaw_deg * right_strike;
                let pelvis =
                    yaw_rotation(h) * rot_z(yaw) * rot_y(-f * PELVIS_DROP_DEG * right_stance);
                let swing_l = f * st.arm_swing_deg * right_strike;
                // The hands trail the swing a little (a quarter cycle behind).
                let trail = f * st.wrist_deg * (PI * (t - 0.5 * ts) / ts).cos();
                // Now and then the walker looks about.
                let look = st.look_deg * (TAU * st.look_hz * t + st.look_phase).sin();
                let u = Upper {
                    lean: 3.0 * f,
                    twist: -0.8 * yaw,
                    head_yaw: -0.2 * yaw + look,
                    flex: [swing_l, -swing_l],
                    elbow: [
                        f * (12.0 + 8.0 * right_strike.max(0.0)),
                        f * (12.0 + 8.0 * (-right_strike).max(0.0)),
                    ],
                    protraction: [st.girdle * swing_l, -st.girdle * swing_l],
                    // Each shoulder rises a little as its arm swings out either way.
                    elevation: [
                        0.5 * st.girdle * swing_l.abs(),
                        0.5 * st.girdle * swing_l.abs(),
                    ],
                    wrist: [8.0 + trail, 8.0 - trail],
                    ..Upper::default()
                };
                Rig {
                    pelvis: Vector3::new(at.x, at.y, z),
                    body: upper_body(pelvis, &u),
                    feet,
                }
            }
            Track::Spin { angle, from, to } => {
                let u = ((t - from) / (to - from).max(1e-9)).clamp(0.0, 1.0);
                let yaw = angle * smoother(u);
                let dip = 0.015 * d.scale() * (PI * u).sin().powi(2);
                Rig {
                    pelvis: Vector3::new(0.0, 0.0, d.neutral - dip),
                    body: upper_body(
                        yaw_rotation(yaw),
                        &Upper {
                            head_yaw: 10.0 * (PI * u).sin() * angle.signum(),
                            ..Upper::default()
                        },
                    ),
                    feet,
                }
            }
        }
    }
}

/// A foot `u` (0..1) through its swing: the toe travels on a low arch, the heel comes down from
/// its push-off raise through a little dorsiflexion to flat at landing.
/// How far the heel is behind the ankle, in body heights (Winter's foot length 0.152 minus
/// the 0.114 in front of the ankle).
const HEEL_BEHIND_ANKLE: f64 = 0.038;

fn swing(d: &Dims, s: &Footstep, u: f64) -> FootTarget {
    let e = smoother(u);
    let a = s.from.toe(d);
    let b = s.to.toe(d);
    let lift = s.clearance * (PI * u).sin().powi(2);
    let toe = Vector3::new(a.x + (b.x - a.x) * e, a.y + (b.y - a.y) * e, lift);
    let yaw = s.from.yaw + wrap_pi(s.to.yaw - s.from.yaw) * e;
    let heel = s.heel * (1.0 - e) - 10f64.to_radians() * (PI * u).sin().powi(2);
    // Toes up never put the heel through the floor: with the heel (Winter: 3.8 % of the
    // height behind the ankle) at least 1 cm above it, whatever the step's clearance.
    let toe_to_heel = d.tip.y + HEEL_BEHIND_ANKLE * d.height;
    let room = ((lift - 0.01) / toe_to_heel).clamp(0.0, 1.0).asin();
    FootTarget::on_toe(toe, yaw, heel.max(-room), false)
}

/// Grounded activities one after the other, each starting in the stance the previous one ended
/// in.
#[derive(Debug, Clone)]
pub struct Script {
    items: Vec<Item>,
    /// Length of one pass, seconds.
    cycle: f64,
    looping: bool,
    /// Where one pass leaves the performer: floor point and heading change.
    net: (Vector2<f64>, f64),
}

#[derive(Debug, Clone)]
struct Item {
    start: f64,
    duration: f64,
    origin: Vector3<f64>,
    heading: f64,
    activity: Activity,
}

impl Script {
    fn new(items: Vec<(Activity, f64)>, looping: bool) -> Result<Script, ScriptError> {
        let mut out = Vec::with_capacity(items.len());
        let mut t = 0.0;
        let mut origin = Vector3::zeros();
        let mut heading = 0.0;
        for (activity, seconds) in items {
            if !activity.is_grounded() {
                return Err(ScriptError::NotGrounded(activity.label()));
            }
            let duration = activity
                .duration()
                .unwrap_or(finite(seconds, 0.0))
                .clamp(0.0, 7.0 * 86_400.0);
            let (o, h) = activity.end_frame();
            out.push(Item {
                start: t,
                duration,
                origin,
                heading,
                activity,
            });
            t += duration;
            origin += yaw_rotation(heading) * Vector3::new(o.x, o.y, 0.0);
            heading += h;
        }
        if out.is_empty() {
            return Err(ScriptError::Empty);
        }
        Ok(Script {
            items: out,
            cycle: t,
            looping: looping && t > 0.0,
            net: (Vector2::new(origin.x, origin.y), heading),
        })
    }

    /// Length of one pass, seconds.
    pub fn cycle(&self) -> f64 {
        self.cycle
    }

    /// The item at `t` seconds into the script: index, time into the item, and the pass.
    fn item_at(&self, t: f64) -> Option<(usize, f64, f64)> {
        let (pass, tc) = if self.looping {
            let k = (t.max(0.0) / self.cycle).floor();
            (k, t - k * self.cycle)
        } else {
            (0.0, t.clamp(0.0, self.cycle))
        };
        let i = self
            .items
            .partition_point(|it| it.start <= tc)
            .saturating_sub(1);
        let it = self.items.get(i)?;
        Some((i, tc - it.start, pass))
    }

    fn rig(&self, d: &Dims, t: f64) -> Rig {
        let Some((i, ti, pass)) = self.item_at(t) else {
            return neutral_rig(d);
        };
        let it = &self.items[i];
        let rig = it
            .activity
            .rig(d, ti, Some(it.duration))
            .unwrap_or_else(|| neutral_rig(d))
            .moved(&it.origin, it.heading);
        if pass < 0.5 {
            return rig;
        }
        // Pass k starts where k passes left the performer: sum of the net move turned by
        // every earlier pass's heading change (a geometric series of rotations).
        let (dd, dh) = self.net;
        let k = pass;
        let offset = if dh.abs() < 1e-9 {
            dd * k
        } else {
            // (1 - w^k) / (1 - w) with w = e^{i dh}, times dd (as complex numbers).
            let (wk_re, wk_im) = ((k * dh).cos(), (k * dh).sin());
            let (num_re, num_im) = (1.0 - wk_re, -wk_im);
            let (den_re, den_im) = (1.0 - dh.cos(), -dh.sin());
            let den = den_re * den_re + den_im * den_im;
            let q_re = (num_re * den_re + num_im * den_im) / den;
            let q_im = (num_im * den_re - num_re * den_im) / den;
            Vector2::new(dd.x * q_re - dd.y * q_im, dd.x * q_im + dd.y * q_re)
        };
        rig.moved(&Vector3::new(offset.x, offset.y, 0.0), k * dh)
    }
}
