//! Body poses of the virtual performer and the calibration gestures.
//!
//! A [`BodyPose`] gives every segment's orientation in the *body frame*: the world frame of a
//! subject who faces north (`x` right, `y` forward, `z` up). The performer turns it to its
//! heading and places it in the world. Gestures follow the paper's section 3.2; their geometry is
//! solved on the body model so that, for instance, the hands really meet in front.

use crate::body::{BodyModel, SEGMENT_COUNT, Segment};
use crate::math::Rotation;
use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

use Segment::*;

/// Orientation of every segment in the body frame (`body_from_segment`), identity in the T-pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPose(pub [Rotation; SEGMENT_COUNT]);

impl Default for BodyPose {
    fn default() -> BodyPose {
        BodyPose::tpose()
    }
}

impl BodyPose {
    pub fn tpose() -> BodyPose {
        BodyPose([Rotation::identity(); SEGMENT_COUNT])
    }

    pub fn get(&self, s: Segment) -> Rotation {
        self.0[s.index()]
    }

    pub fn set(&mut self, s: Segment, r: Rotation) {
        self.0[s.index()] = r;
    }

    /// Joint rotations: each segment relative to its parent (`parent_from_segment`).
    pub fn to_local(&self) -> [Rotation; SEGMENT_COUNT] {
        let mut local = self.0;
        for s in Segment::ALL {
            if let Some(p) = s.parent() {
                local[s.index()] = self.get(p).inverse() * self.get(s);
            }
        }
        local
    }

    /// Inverse of [`BodyPose::to_local`].
    pub fn from_local(local: &[Rotation; SEGMENT_COUNT]) -> BodyPose {
        let mut pose = BodyPose(*local);
        for s in Segment::ALL {
            if let Some(p) = s.parent() {
                pose.0[s.index()] = pose.get(p) * local[s.index()];
            }
        }
        pose
    }

    /// Per-segment slerp, `t` in `[0, 1]`.
    pub fn blend(&self, other: &BodyPose, t: f64) -> BodyPose {
        let mut out = *self;
        for i in 0..SEGMENT_COUNT {
            out.0[i] = slerp(&self.0[i], &other.0[i], t);
        }
        out
    }

    /// The pose mirrored across the sagittal plane (`x -> -x`), left and right swapped.
    pub fn mirrored(&self) -> BodyPose {
        let mut out = *self;
        for s in Segment::ALL {
            out.0[s.mirror().index()] = mirror_rotation(&self.get(s));
        }
        out
    }

    /// Applies a joint-level perturbation: each joint rotation is followed by `delta[i]`
    /// (children move with their parents, as a real joint error would carry them).
    pub fn perturbed(&self, delta: &[Rotation; SEGMENT_COUNT]) -> BodyPose {
        let mut local = self.to_local();
        for i in 0..SEGMENT_COUNT {
            local[i] *= delta[i];
        }
        BodyPose::from_local(&local)
    }
}

/// Slerp that tolerates opposite quaternions and `t` outside `[0, 1]` (clamped).
pub fn slerp(a: &Rotation, b: &Rotation, t: f64) -> Rotation {
    let t = t.clamp(0.0, 1.0);
    a.try_slerp(b, t, 1e-9)
        .unwrap_or(if t < 0.5 { *a } else { *b })
}

/// Reflection of a rotation through the plane `x = 0`: `M R M` with `M = diag(-1, 1, 1)`.
pub fn mirror_rotation(r: &Rotation) -> Rotation {
    let q = r.quaternion();
    UnitQuaternion::new_normalize(nalgebra::Quaternion::new(q.w, q.i, -q.j, -q.k))
}

/// The rotation that takes direction `d0` to `d` and, as far as it can, `u0` to `u` (the twist
/// about the bone). `u0` must not be parallel to `d0`, nor `u` to `d`.
pub fn aim(d0: Vector3<f64>, u0: Vector3<f64>, d: Vector3<f64>, u: Vector3<f64>) -> Rotation {
    let frame = |d: Vector3<f64>, u: Vector3<f64>| {
        let x = d.normalize();
        let y = (u - x * x.dot(&u)).normalize();
        let z = x.cross(&y);
        Matrix3::from_columns(&[x, y, z])
    };
    let m = frame(d, u) * frame(d0, u0).transpose();
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

pub fn rot_x(deg: f64) -> Rotation {
    Rotation::from_axis_angle(&Vector3::x_axis(), deg.to_radians())
}

pub fn rot_y(deg: f64) -> Rotation {
    Rotation::from_axis_angle(&Vector3::y_axis(), deg.to_radians())
}

pub fn rot_z(deg: f64) -> Rotation {
    Rotation::from_axis_angle(&Vector3::z_axis(), deg.to_radians())
}

/// Rotation about an arbitrary axis (need not be unit), degrees.
pub fn rot_axis(axis: Vector3<f64>, deg: f64) -> Rotation {
    Rotation::from_axis_angle(&Unit::new_normalize(axis), deg.to_radians())
}

/// The poses the calibration asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Gesture {
    /// Upright, arms horizontal, thumbs forward (paper, Figure 5a).
    TPose,
    /// Head lowered, hands together in front, elbows at about 145 deg, upper limbs horizontal
    /// (Figure 5b).
    UpperLimbs,
    /// Left thigh and foot horizontal, calf inward, leg turned out (Figure 5c).
    LeftLeg,
    /// The mirror of [`Gesture::LeftLeg`] (Figure 5d).
    RightLeg,
    /// Standing with the arms hanging: not a calibration pose, the rest between poses.
    ArmsDown,
    /// Bow forward from the waist about 50 deg, back rounded, arms hanging: the extra gesture
    /// that separates the pelvis node from the sternum node (in the paper's four gestures both
    /// stay still).
    Bow,
    /// [`Gesture::UpperLimbs`] and a left-leg gesture at once: standing on the right leg, head
    /// lowered and hands together in front as in the upper-limb gesture, the left knee lifted
    /// almost straight ahead (not turned out as in [`Gesture::LeftLeg`]), calf across and foot
    /// turned in. The leg is held so that its segments' features fall where no upper-limb
    /// segment's do; one hold does the work of two.
    LeftLegReach,
    /// [`Gesture::RightLeg`] and [`Gesture::Bow`] at once, a standing crunch: standing on the
    /// left leg, the right knee lifted as in [`Gesture::LeftLegReach`] (mirrored), the chest
    /// bowed down towards it, back rounded, arms hanging.
    RightLegBow,
}

impl Gesture {
    pub const ALL: [Gesture; 8] = [
        Gesture::TPose,
        Gesture::UpperLimbs,
        Gesture::LeftLeg,
        Gesture::RightLeg,
        Gesture::ArmsDown,
        Gesture::Bow,
        Gesture::LeftLegReach,
        Gesture::RightLegBow,
    ];

    /// The gestures of the full-body calibration, after the T-pose, in the order they are
    /// asked for (the calibration tool's procedure and the emulator's scripted calibration).
    pub const FULL_BODY: [Gesture; 2] = [Gesture::LeftLegReach, Gesture::RightLegBow];

    /// Stable id, used in shared memory (calibration prompts).
    pub fn id(self) -> u8 {
        match self {
            Gesture::TPose => 0,
            Gesture::UpperLimbs => 1,
            Gesture::LeftLeg => 2,
            Gesture::RightLeg => 3,
            Gesture::ArmsDown => 4,
            Gesture::Bow => 5,
            Gesture::LeftLegReach => 6,
            Gesture::RightLegBow => 7,
        }
    }

    pub fn from_id(id: u8) -> Option<Gesture> {
        Gesture::ALL.into_iter().find(|g| g.id() == id)
    }

    pub fn name(self) -> &'static str {
        match self {
            Gesture::TPose => "t-pose",
            Gesture::UpperLimbs => "upper-limbs",
            Gesture::LeftLeg => "left-leg",
            Gesture::RightLeg => "right-leg",
            Gesture::ArmsDown => "arms-down",
            Gesture::Bow => "bow",
            Gesture::LeftLegReach => "left-leg-reach",
            Gesture::RightLegBow => "right-leg-bow",
        }
    }

    /// What the subject is asked to do.
    pub fn instruction(self) -> &'static str {
        match self {
            Gesture::TPose => {
                "Stand upright, arms straight out to the sides and horizontal, thumbs forward."
            }
            Gesture::UpperLimbs => {
                "Lower your head; bring your hands together in front of you, palms pressed \
                 together, fingers forward; arms horizontal, elbows slightly bent (about 145 \
                 degrees)."
            }
            Gesture::LeftLeg => {
                "Lift your left leg: thigh horizontal and turned out, calf hanging inward, \
                 foot horizontal. Arms stay out."
            }
            Gesture::RightLeg => {
                "Lift your right leg: thigh horizontal and turned out, calf hanging inward, \
                 foot horizontal. Arms stay out."
            }
            Gesture::ArmsDown => "Stand relaxed, arms hanging.",
            Gesture::Bow => {
                "Bow forward from the waist, about 50 degrees, back rounded, arms hanging loose."
            }
            Gesture::LeftLegReach => {
                "Stand on your right leg and lift your left knee in front of you: thigh \
                 horizontal, pointing almost straight ahead, calf hanging inward across your \
                 right leg, foot turned in. At the same time lower your head and bring your \
                 hands together in front of you, palms pressed together, fingers forward, arms \
                 horizontal, elbows slightly bent."
            }
            Gesture::RightLegBow => {
                "Stand on your left leg and lift your right knee in front of you: thigh \
                 horizontal, pointing almost straight ahead, calf hanging inward across your \
                 left leg, foot turned in. At the same time bow your chest down towards the \
                 knee, about 50 degrees, back rounded, arms hanging loose."
            }
        }
    }
}

impl fmt::Display for Gesture {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Gesture {
    type Err = String;

    fn from_str(s: &str) -> Result<Gesture, String> {
        Gesture::ALL
            .into_iter()
            .find(|g| g.name() == s)
            .ok_or_else(|| format!("unknown gesture {s:?}"))
    }
}

/// The nominal shape of a gesture: the few angles a subject varies from one execution to the next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GestureShape {
    /// Interior elbow angle of [`Gesture::UpperLimbs`], degrees.
    pub elbow_deg: f64,
    /// How far the head is lowered, degrees.
    pub head_down_deg: f64,
    /// Thigh turn-out of the leg gestures, degrees from straight ahead.
    pub thigh_out_deg: f64,
    /// Thigh elevation of the leg gestures (90 = horizontal), degrees.
    pub hip_flexion_deg: f64,
    /// Arm depression below horizontal in the arms-down pose, degrees.
    pub arms_down_deg: f64,
    /// Trunk (sternum) flexion of the bow, degrees.
    pub bow_deg: f64,
}

impl Default for GestureShape {
    fn default() -> GestureShape {
        GestureShape {
            elbow_deg: 145.0,
            head_down_deg: 40.0,
            thigh_out_deg: 45.0,
            hip_flexion_deg: 90.0,
            arms_down_deg: 80.0,
            bow_deg: 50.0,
        }
    }
}

/// Rest (T-pose) bone direction of a segment in the body frame.
fn rest_dir(body: &BodyModel, s: Segment) -> Vector3<f64> {
    body.tip(s).normalize()
}

/// The body pose of `gesture` for a subject with `body`'s proportions.
pub fn gesture_pose(gesture: Gesture, shape: &GestureShape, body: &BodyModel) -> BodyPose {
    match gesture {
        Gesture::TPose => BodyPose::tpose(),
        Gesture::UpperLimbs => upper_limbs(shape, body),
        Gesture::LeftLeg => left_leg(shape, body),
        Gesture::RightLeg => left_leg(shape, body).mirrored(),
        Gesture::ArmsDown => arms_down(shape.arms_down_deg),
        Gesture::Bow => bow(shape),
        Gesture::LeftLegReach => left_leg_reach(shape, body),
        Gesture::RightLegBow => right_leg_bow(shape, body),
    }
}

/// Arms hanging by the sides, palms in (thumbs forward, as in the T-pose, rotated down).
pub fn arms_down(depression_deg: f64) -> BodyPose {
    let mut p = BodyPose::tpose();
    for s in [LeftUpperArm, LeftForearm, LeftHand] {
        p.set(s, rot_y(-depression_deg));
    }
    for s in [RightUpperArm, RightForearm, RightHand] {
        p.set(s, rot_y(depression_deg));
    }
    p
}

fn upper_limbs(shape: &GestureShape, body: &BodyModel) -> BodyPose {
    let mut p = BodyPose::tpose();
    p.set(Sternum, rot_x(-5.0));
    p.set(Head, rot_x(-5.0) * rot_x(-shape.head_down_deg));
    // Clavicles protract when both hands reach forward.
    let clavicle = rot_x(-5.0) * rot_z(-25.0);
    p.set(LeftShoulder, clavicle);
    let bend = 180.0 - shape.elbow_deg;
    // Solve the upper arm's angle from straight ahead so that the wrists meet in front
    // (palms touching: each wrist about 1.5% of body height off the midline).
    let wrist_x = |beta_deg: f64| {
        let mut q = p;
        set_left_arm(&mut q, body, beta_deg, bend);
        let pose = body.forward_kinematics(&nalgebra::Point3::origin(), &q.0);
        pose.origins[LeftHand.index()].x
    };
    let target = -0.015 * body.height_m;
    // wrist_x grows (towards the midline) as the arm turns inward (beta decreasing).
    let (mut lo, mut hi) = (-60.0, 60.0);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if wrist_x(mid) > target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    set_left_arm(&mut p, body, 0.5 * (lo + hi), bend);
    let left = p;
    // The right arm is the mirror of the left.
    let mirrored = left.mirrored();
    for s in [RightShoulder, RightUpperArm, RightForearm, RightHand] {
        p.set(s, mirrored.get(s));
    }
    p
}

/// Bowing: the pelvis tips forward a quarter of the way, the rounded back the rest; the head
/// follows the chest; the arms hang straight down; the legs stay upright.
fn bow(shape: &GestureShape) -> BodyPose {
    let mut p = BodyPose::tpose();
    let trunk = rot_x(-shape.bow_deg);
    let pelvis = rot_x(-shape.bow_deg / 4.0);
    p.set(Pelvis, pelvis);
    p.set(Sternum, trunk);
    p.set(Head, trunk * rot_x(15.0));
    p.set(LeftShoulder, trunk * rot_z(-10.0));
    p.set(RightShoulder, trunk * rot_z(10.0));
    // Arms hang plumb: thumbs forward, so the T-pose arm turns 90 deg about the forward axis.
    for s in [LeftUpperArm, LeftForearm, LeftHand] {
        p.set(s, rot_y(-88.0));
    }
    for s in [RightUpperArm, RightForearm, RightHand] {
        p.set(s, rot_y(88.0));
    }
    p
}

/// Left arm horizontal, upper arm `beta_deg` from straight ahead towards the left, forearm and
/// hand `bend_deg` further inward with the palm turned to face the midline.
fn set_left_arm(p: &mut BodyPose, body: &BodyModel, beta_deg: f64, bend_deg: f64) {
    let b = beta_deg.to_radians();
    let upper = Vector3::new(-b.sin(), b.cos(), 0.0);
    let f = (beta_deg - bend_deg).to_radians();
    let fore = Vector3::new(-f.sin(), f.cos(), 0.0);
    let palm_in = Vector3::new(f.cos(), f.sin(), 0.0);
    let d0 = rest_dir(body, LeftUpperArm);
    // In the T-pose the palm faces down.
    let down = -Vector3::z();
    p.set(LeftUpperArm, aim(d0, down, upper, down));
    // The forearm's twist grows from elbow to wrist: a node strapped mid-forearm turns about
    // half as far as the hand (45 of the 90 deg from palms-down to palms-facing).
    p.set(
        LeftForearm,
        aim(d0, down, fore, (palm_in + down).normalize()),
    );
    // Palms pressed together, fingers pointing straight ahead: the wrist bends the hand out of
    // the forearm's line.
    p.set(LeftHand, aim(d0, down, Vector3::y(), Vector3::x()));
}

fn left_leg(shape: &GestureShape, body: &BodyModel) -> BodyPose {
    left_leg_with(shape, body, &LegShape::LEFT_LEG)
}

/// How the lifted leg is held, beyond the subject's [`GestureShape`].
struct LegShape {
    /// Added to [`GestureShape::thigh_out_deg`].
    thigh_out_offset_deg: f64,
    /// How far the foot turns inward about the vertical, degrees.
    foot_in_deg: f64,
    /// Direction the calf hangs in (body frame: x right, y forward, z up).
    calf: [f64; 3],
    /// Where the shin faces.
    shin_front: [f64; 3],
}

impl LegShape {
    /// The paper's leg gesture (Figure 5c).
    const LEFT_LEG: LegShape = LegShape {
        thigh_out_offset_deg: 0.0,
        foot_in_deg: 75.0,
        calf: [0.7, 0.15, -0.7],
        shin_front: [-0.3, 1.0, 0.0],
    };
    /// The leg of [`Gesture::LeftLegReach`]. With the upper-limb gesture in the same hold, the
    /// paper's leg would put the thigh where the right hand is in feature space (both turned
    /// about 1 rad), the calf where the head is and the foot where the left upper arm is. So
    /// the thigh points almost straight ahead (about 5 deg out), the calf hangs further across
    /// with the shin turned out, and the foot turns in less. Chosen with
    /// `flextrack-calib-lab`'s `feature_stats` example and `evaluate` on lab seeds 11, 19, 23.
    const REACH: LegShape = LegShape {
        thigh_out_offset_deg: -40.0,
        foot_in_deg: 55.0,
        calf: [0.78, 0.15, -0.62],
        shin_front: [-1.2, 1.0, 0.0],
    };
}

fn left_leg_with(shape: &GestureShape, body: &BodyModel, leg: &LegShape) -> BodyPose {
    let mut p = BodyPose::tpose();
    let out = (shape.thigh_out_deg + leg.thigh_out_offset_deg).to_radians();
    let up = (shape.hip_flexion_deg - 90.0).to_radians();
    // Thigh forward and out to the left, horizontal at 90 deg of flexion.
    let thigh = Vector3::new(-out.sin() * up.cos(), out.cos() * up.cos(), up.sin());
    // Turned out: the kneecap faces up and outwards.
    let thigh_front = Vector3::new(-0.4, 0.0, 1.0);
    let rest_leg = rest_dir(body, LeftUpperLeg);
    p.set(
        LeftUpperLeg,
        aim(rest_leg, Vector3::y(), thigh, thigh_front),
    );
    // Calf hangs down and inward, across the standing leg.
    let calf = Vector3::from(leg.calf);
    let shin_front = Vector3::from(leg.shin_front);
    p.set(
        LeftLowerLeg,
        aim(rest_dir(body, LeftLowerLeg), Vector3::y(), calf, shin_front),
    );
    // Foot roughly horizontal, pointing inward, the ankle relaxed (toes drop, sole turns in).
    p.set(
        LeftFoot,
        rot_z(-leg.foot_in_deg) * rot_x(-20.0) * rot_y(20.0),
    );
    // Arms stay out; the trunk leans slightly to keep balance.
    for s in above_the_hips() {
        p.set(s, rot_y(-3.0));
    }
    p
}

/// The trunk above the pelvis and everything it carries: the upper body but the pelvis.
fn above_the_hips() -> impl Iterator<Item = Segment> {
    Segment::UPPER.into_iter().filter(|s| *s != Pelvis)
}

/// The upper-limb gesture above the hips, the left-leg gesture below, and the left-leg
/// gesture's balancing lean carried by the trunk and everything above it.
fn left_leg_reach(shape: &GestureShape, body: &BodyModel) -> BodyPose {
    let mut p = upper_limbs(shape, body);
    let leg = left_leg_with(shape, body, &LegShape::REACH);
    for s in [LeftUpperLeg, LeftLowerLeg, LeftFoot] {
        p.set(s, leg.get(s));
    }
    let lean = leg.get(Sternum);
    for s in above_the_hips() {
        p.set(s, lean * p.get(s));
    }
    p
}

/// The bow above the hips and on the standing leg, the right knee lifted as in
/// [`Gesture::LeftLegReach`], mirrored.
fn right_leg_bow(shape: &GestureShape, body: &BodyModel) -> BodyPose {
    let mut p = bow(shape);
    let leg = left_leg_with(shape, body, &LegShape::REACH).mirrored();
    for s in [RightUpperLeg, RightLowerLeg, RightFoot] {
        p.set(s, leg.get(s));
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::angle_between;
    use nalgebra::Point3;

    #[test]
    fn hands_meet_in_front_with_elbows_at_145() {
        let body = BodyModel::from_height(1.75);
        let p = gesture_pose(Gesture::UpperLimbs, &GestureShape::default(), &body);
        let fk = body.forward_kinematics(&Point3::origin(), &p.0);
        let lw = fk.origins[LeftHand.index()];
        let rw = fk.origins[RightHand.index()];
        assert!((lw - rw).norm() < 0.06, "wrists {lw} {rw}");
        assert!(lw.y > 0.3, "in front: {lw}");
        // Elbow interior angle.
        let ua = p.get(LeftUpperArm) * Vector3::x();
        let fa = p.get(LeftForearm) * Vector3::x();
        let interior = 180.0 - ua.angle(&fa).to_degrees();
        assert!((interior - 145.0).abs() < 0.5, "{interior}");
        // Arms horizontal.
        assert!(ua.z.abs() < 1e-9 && fa.z.abs() < 1e-9);
    }

    #[test]
    fn leg_gestures_are_mirrors() {
        let body = BodyModel::from_height(1.75);
        let l = gesture_pose(Gesture::LeftLeg, &GestureShape::default(), &body);
        let r = gesture_pose(Gesture::RightLeg, &GestureShape::default(), &body);
        let fk = body.forward_kinematics(&Point3::origin(), &l.0);
        let knee = fk.origins[LeftLowerLeg.index()];
        let hip = fk.origins[LeftUpperLeg.index()];
        assert!((knee.z - hip.z).abs() < 1e-9, "thigh horizontal");
        assert!(knee.x < hip.x && knee.y > hip.y, "forward and out");
        assert!(
            angle_between(
                &l.get(LeftUpperLeg),
                &mirror_rotation(&r.get(RightUpperLeg))
            ) < 1e-9
        );
    }

    #[test]
    fn the_merged_gesture_reaches_like_the_upper_limb_gesture_and_lifts_the_left_knee() {
        let body = BodyModel::from_height(1.75);
        let shape = GestureShape::default();
        let p = gesture_pose(Gesture::LeftLegReach, &shape, &body);
        let fk = body.forward_kinematics(&Point3::origin(), &p.0);
        // Hands together in front, as in the upper-limb gesture.
        let (lw, rw) = (fk.origins[LeftHand.index()], fk.origins[RightHand.index()]);
        assert!((lw - rw).norm() < 0.06, "wrists {lw} {rw}");
        assert!(lw.y > 0.3, "in front: {lw}");
        // The upper body is the upper-limb gesture leaning as the leg gesture does.
        let u = gesture_pose(Gesture::UpperLimbs, &shape, &body);
        let lean = gesture_pose(Gesture::LeftLeg, &shape, &body).get(Sternum);
        for s in [Sternum, Head, LeftUpperArm, RightForearm, RightHand] {
            assert!(angle_between(&p.get(s), &(lean * u.get(s))) < 1e-9, "{s}");
        }
        // The left thigh horizontal and almost straight ahead; the right leg stands.
        let (hip, knee) = (
            fk.origins[LeftUpperLeg.index()],
            fk.origins[LeftLowerLeg.index()],
        );
        assert!((knee.z - hip.z).abs() < 1e-9, "thigh horizontal");
        let out_deg = (hip.x - knee.x).atan2(knee.y - hip.y).to_degrees();
        assert!((0.0..15.0).contains(&out_deg), "thigh {out_deg:.1} deg out");
        for s in [Pelvis, RightUpperLeg, RightLowerLeg, RightFoot] {
            assert!(
                angle_between(&p.get(s), &Rotation::identity()) < 1e-9,
                "{s}"
            );
        }
        // The foot crosses in front of the standing leg.
        let (foot, right_knee) = (
            fk.origins[LeftFoot.index()],
            fk.origins[RightLowerLeg.index()],
        );
        assert!(foot.x > hip.x && foot.y > right_knee.y, "foot {foot}");
    }

    #[test]
    fn the_standing_crunch_bows_and_lifts_the_right_knee() {
        let body = BodyModel::from_height(1.75);
        let shape = GestureShape::default();
        let p = gesture_pose(Gesture::RightLegBow, &shape, &body);
        let b = gesture_pose(Gesture::Bow, &shape, &body);
        let reach = gesture_pose(Gesture::LeftLegReach, &shape, &body);
        // Above the hips and on the standing leg: the bow.
        for s in [
            Pelvis,
            Sternum,
            Head,
            LeftUpperArm,
            RightHand,
            LeftUpperLeg,
            LeftFoot,
        ] {
            assert!(angle_between(&p.get(s), &b.get(s)) < 1e-9, "{s}");
        }
        // The right leg: the merged left-leg gesture's leg, mirrored.
        for (r, l) in [(RightUpperLeg, LeftUpperLeg), (RightFoot, LeftFoot)] {
            assert!(angle_between(&p.get(r), &mirror_rotation(&reach.get(l))) < 1e-9);
        }
        let fk = body.forward_kinematics(&Point3::origin(), &p.0);
        let (hip, knee) = (
            fk.origins[RightUpperLeg.index()],
            fk.origins[RightLowerLeg.index()],
        );
        assert!(
            (knee.z - hip.z).abs() < 1e-9 && knee.y > hip.y,
            "thigh forward, horizontal"
        );
    }

    #[test]
    fn local_and_body_frames_round_trip() {
        let body = BodyModel::from_height(1.6);
        let p = gesture_pose(Gesture::UpperLimbs, &GestureShape::default(), &body);
        let back = BodyPose::from_local(&p.to_local());
        for s in Segment::ALL {
            assert!(angle_between(&p.get(s), &back.get(s)) < 1e-9);
        }
    }
}
