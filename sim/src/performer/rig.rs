//! The grounded body: its dimensions, where the feet are planted, the legs solved by two-bone
//! inverse kinematics to their ankles, the upper body over the pelvis, standing.

use super::*;
use flextrack_shared::body::{BodyModel, SEGMENT_COUNT, Segment};
use flextrack_shared::math::{Rotation, yaw_rotation};
use flextrack_shared::pose::{BodyPose, rot_x, rot_y, rot_z, slerp};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use std::f64::consts::TAU;

/// Knee flexion of the relaxed stance, degrees (straight legs would make the knee angle jump
/// with every millimetre of sway).
const NEUTRAL_KNEE_DEG: f64 = 10.0;
/// How far a leg in contact may stretch, as a fraction of thigh + shank.
pub(crate) const MAX_STRETCH: f64 = 0.998;
/// How far the arms hang from horizontal in the relaxed stance, degrees.
const ARM_DOWN_DEG: f64 = 80.0;
/// Standing still before and after a crouch, jump or sit, seconds.
pub(crate) const SETTLE_S: f64 = 0.3;

/// The body dimensions the grounded activities are built on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Dims {
    pub(crate) height: f64,
    /// Half the distance between the hip joints.
    pub(crate) hip: f64,
    pub(crate) thigh: f64,
    pub(crate) shank: f64,
    /// The toe point in the foot frame (`BodyModel::tip(Foot)`).
    pub(crate) tip: Vector3<f64>,
    /// Ankle height of a flat foot.
    pub(crate) ankle: f64,
    /// Pelvis height of the relaxed stance.
    pub(crate) neutral: f64,
}

impl Dims {
    pub(crate) fn of(body: &BodyModel) -> Dims {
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

    pub(crate) fn reach(&self) -> f64 {
        self.thigh + self.shank
    }

    /// Body height against a 1.75 m subject.
    pub(crate) fn scale(&self) -> f64 {
        self.height / 1.75
    }

    /// Both feet flat, under the hips, facing `+y`: the relaxed stance at the origin.
    pub(crate) fn stance(&self) -> [FootTarget; 2] {
        [
            Place::new(-self.hip, 0.0, 0.0).flat(self, true),
            Place::new(self.hip, 0.0, 0.0).flat(self, true),
        ]
    }
}

/// Where a foot is put down flat: its ankle over `(x, y)`, facing `yaw`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Place {
    pub(crate) x: f64,
    pub(crate) y: f64,
    pub(crate) yaw: f64,
}

impl Place {
    pub(crate) fn new(x: f64, y: f64, yaw: f64) -> Place {
        Place { x, y, yaw }
    }

    /// The toe point when the foot is flat here (on the floor).
    pub(crate) fn toe(&self, d: &Dims) -> Vector3<f64> {
        Vector3::new(self.x, self.y, d.ankle) + yaw_rotation(self.yaw) * d.tip
    }

    fn flat(&self, d: &Dims, contact: bool) -> FootTarget {
        FootTarget::on_toe(self.toe(d), self.yaw, 0.0, contact)
    }
}

/// How far the heel is behind the ankle, in body heights (Winter's foot length 0.152 minus
/// the 0.114 in front of the ankle).
pub(crate) const HEEL_BEHIND_ANKLE: f64 = 0.038;

/// Where a foot is: its toe point and orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FootTarget {
    pub(crate) toe: Vector3<f64>,
    pub(crate) rot: Rotation,
    pub(crate) contact: bool,
}

impl FootTarget {
    /// The foot facing `yaw` with its heel raised by `heel` radians about the toe (negative:
    /// toes up).
    pub(crate) fn on_toe(toe: Vector3<f64>, yaw: f64, heel: f64, contact: bool) -> FootTarget {
        FootTarget {
            toe,
            rot: yaw_rotation(yaw) * Rotation::from_axis_angle(&Vector3::x_axis(), -heel),
            contact,
        }
    }

    /// The foot facing `yaw` with its heel at `heel` (a floor point) and its toes up by
    /// `toes_up` radians about the heel: heel strike and the roll flat after it.
    pub(crate) fn on_heel(
        heel: Vector3<f64>,
        yaw: f64,
        toes_up: f64,
        d: &Dims,
        contact: bool,
    ) -> FootTarget {
        let rot = yaw_rotation(yaw) * Rotation::from_axis_angle(&Vector3::x_axis(), toes_up);
        let heel_in_foot = Vector3::new(0.0, -HEEL_BEHIND_ANKLE * d.height, d.tip.z);
        let ankle = heel - rot * heel_in_foot;
        FootTarget {
            toe: ankle + rot * d.tip,
            rot,
            contact,
        }
    }

    pub(crate) fn ankle(&self, d: &Dims) -> Vector3<f64> {
        self.toe - self.rot * d.tip
    }
}

/// A grounded pose before the legs are solved: the pelvis, every segment's orientation above
/// the legs (and anything in the leg slots, overwritten by [`Rig::solve`]), and both feet.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rig {
    pub(crate) pelvis: Vector3<f64>,
    pub(crate) body: BodyPose,
    pub(crate) feet: [FootTarget; 2],
}

impl Rig {
    /// The rig placed at floor point `origin` facing `heading`.
    pub(crate) fn moved(&self, origin: &Vector3<f64>, heading: f64) -> Rig {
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

    pub(crate) fn shifted(&self, by: Vector3<f64>) -> Rig {
        let mut out = *self;
        out.pelvis += by;
        for f in out.feet.iter_mut() {
            f.toe += by;
        }
        out
    }

    pub(crate) fn blend(&self, other: &Rig, s: f64) -> Rig {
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
    pub(crate) fn solve(&self, d: &Dims) -> ([Rotation; SEGMENT_COUNT], Vector3<f64>) {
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
pub(crate) struct Upper {
    /// Trunk bent forward from the pelvis, degrees.
    pub(crate) lean: f64,
    /// Trunk turned left of the pelvis, degrees.
    pub(crate) twist: f64,
    /// Head turned left and bowed, degrees (relative to a head that keeps level with the
    /// trunk's lean).
    pub(crate) head_yaw: f64,
    pub(crate) head_down: f64,
    /// Shoulder flexion (arm forward), left and right, degrees.
    pub(crate) flex: [f64; 2],
    /// Elbow flexion, left and right, degrees.
    pub(crate) elbow: [f64; 2],
    /// Shoulder girdle protraction (the clavicle's outer end forward), left and right, degrees.
    pub(crate) protraction: [f64; 2],
    /// Shoulder girdle elevation (the clavicle's outer end up), left and right, degrees.
    pub(crate) elevation: [f64; 2],
    /// Wrist flexion (the hand relative to the forearm, palm towards the body), degrees.
    pub(crate) wrist: [f64; 2],
}

/// The body pose of everything above the legs (the leg slots follow the pelvis).
pub(crate) fn upper_body(pelvis: Rotation, u: &Upper) -> BodyPose {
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
pub(crate) fn neutral_upper(pelvis: Rotation) -> BodyPose {
    upper_body(pelvis, &Upper::default())
}

/// The relaxed stance at the origin.
pub(crate) fn neutral_rig(d: &Dims) -> Rig {
    Rig {
        pelvis: Vector3::new(0.0, 0.0, d.neutral),
        body: neutral_upper(Rotation::identity()),
        feet: d.stance(),
    }
}

/// 0 -> 1 over `rise`, 1 for `hold`, 1 -> 0 over `fall` (quintic ease), from `t = 0`.
pub(crate) fn bump(t: f64, rise: f64, hold: f64, fall: f64) -> f64 {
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
pub(crate) fn stand(d: &Dims, t: f64, until: Option<f64>) -> Rig {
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
