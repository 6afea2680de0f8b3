//! The 17-segment body model: segment ids and names, the parent tree, segment lengths scaled
//! from body height, and forward kinematics.
//!
//! Segment frame convention: with the subject standing in the T-pose (arms horizontal, thumbs
//! forward) and facing north, every segment's frame coincides with the ENU world frame, so
//! `x` points to the subject's right, `y` forward and `z` up. The T-pose orientation of every
//! segment is therefore the subject's heading rotation, and the identity when facing north. The
//! JY901 board axes (X right, Y forward, Z up) use the same layout, so a node strapped "straight"
//! has `segment_from_sensor` = identity.

use crate::math::{Rotation, yaw_rotation};
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Number of body segments.
pub const SEGMENT_COUNT: usize = 17;

/// A body segment. The discriminant is the stable id used in files and shared memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[repr(u8)]
pub enum Segment {
    Pelvis = 0,
    Sternum = 1,
    Head = 2,
    LeftShoulder = 3,
    LeftUpperArm = 4,
    LeftForearm = 5,
    LeftHand = 6,
    RightShoulder = 7,
    RightUpperArm = 8,
    RightForearm = 9,
    RightHand = 10,
    LeftUpperLeg = 11,
    LeftLowerLeg = 12,
    LeftFoot = 13,
    RightUpperLeg = 14,
    RightLowerLeg = 15,
    RightFoot = 16,
}

use Segment::*;

impl Segment {
    /// Every segment in id order; parents come before their children.
    pub const ALL: [Segment; SEGMENT_COUNT] = [
        Pelvis,
        Sternum,
        Head,
        LeftShoulder,
        LeftUpperArm,
        LeftForearm,
        LeftHand,
        RightShoulder,
        RightUpperArm,
        RightForearm,
        RightHand,
        LeftUpperLeg,
        LeftLowerLeg,
        LeftFoot,
        RightUpperLeg,
        RightLowerLeg,
        RightFoot,
    ];

    /// Head, trunk and arms.
    pub const UPPER: [Segment; 11] = [
        Pelvis,
        Sternum,
        Head,
        LeftShoulder,
        LeftUpperArm,
        LeftForearm,
        LeftHand,
        RightShoulder,
        RightUpperArm,
        RightForearm,
        RightHand,
    ];

    /// Pelvis and legs.
    pub const LOWER: [Segment; 7] = [
        Pelvis,
        LeftUpperLeg,
        LeftLowerLeg,
        LeftFoot,
        RightUpperLeg,
        RightLowerLeg,
        RightFoot,
    ];

    /// The head, hands and feet: segments often turned on purpose in a neutral pose (a
    /// heading estimate lets them vote only when too few others do).
    pub const fn is_extremity(self) -> bool {
        matches!(self, Head | LeftHand | RightHand | LeftFoot | RightFoot)
    }

    /// The stable id.
    pub const fn id(self) -> u8 {
        self as u8
    }

    /// The segment of a stable id.
    pub const fn from_id(id: u8) -> Option<Segment> {
        if (id as usize) < SEGMENT_COUNT {
            Some(Segment::ALL[id as usize])
        } else {
            None
        }
    }

    pub const fn index(self) -> usize {
        self as usize
    }

    /// The exact name used in files and on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            Pelvis => "Pelvis",
            Sternum => "Sternum",
            Head => "Head",
            LeftShoulder => "LeftShoulder",
            LeftUpperArm => "LeftUpperArm",
            LeftForearm => "LeftForearm",
            LeftHand => "LeftHand",
            RightShoulder => "RightShoulder",
            RightUpperArm => "RightUpperArm",
            RightForearm => "RightForearm",
            RightHand => "RightHand",
            LeftUpperLeg => "LeftUpperLeg",
            LeftLowerLeg => "LeftLowerLeg",
            LeftFoot => "LeftFoot",
            RightUpperLeg => "RightUpperLeg",
            RightLowerLeg => "RightLowerLeg",
            RightFoot => "RightFoot",
        }
    }

    /// The parent in the kinematic tree; `None` for the root (pelvis).
    pub const fn parent(self) -> Option<Segment> {
        Some(match self {
            Pelvis => return None,
            Sternum | LeftUpperLeg | RightUpperLeg => Pelvis,
            Head | LeftShoulder | RightShoulder => Sternum,
            LeftUpperArm => LeftShoulder,
            LeftForearm => LeftUpperArm,
            LeftHand => LeftForearm,
            RightUpperArm => RightShoulder,
            RightForearm => RightUpperArm,
            RightHand => RightForearm,
            LeftLowerLeg => LeftUpperLeg,
            LeftFoot => LeftLowerLeg,
            RightLowerLeg => RightUpperLeg,
            RightFoot => RightLowerLeg,
        })
    }

    /// The segment that continues this one's bone (its tip is that child's origin); `None` for
    /// the ends of chains (head, hands, feet), whose tip is an end site.
    pub const fn bone_child(self) -> Option<Segment> {
        Some(match self {
            Pelvis => Sternum,
            Sternum => Head,
            LeftShoulder => LeftUpperArm,
            LeftUpperArm => LeftForearm,
            LeftForearm => LeftHand,
            RightShoulder => RightUpperArm,
            RightUpperArm => RightForearm,
            RightForearm => RightHand,
            LeftUpperLeg => LeftLowerLeg,
            LeftLowerLeg => LeftFoot,
            RightUpperLeg => RightLowerLeg,
            RightLowerLeg => RightFoot,
            Head | LeftHand | RightHand | LeftFoot | RightFoot => return None,
        })
    }

    /// The same segment on the other side; centre segments map to themselves.
    pub const fn mirror(self) -> Segment {
        match self {
            LeftShoulder => RightShoulder,
            LeftUpperArm => RightUpperArm,
            LeftForearm => RightForearm,
            LeftHand => RightHand,
            RightShoulder => LeftShoulder,
            RightUpperArm => LeftUpperArm,
            RightForearm => LeftForearm,
            RightHand => LeftHand,
            LeftUpperLeg => RightUpperLeg,
            LeftLowerLeg => RightLowerLeg,
            LeftFoot => RightFoot,
            RightUpperLeg => LeftUpperLeg,
            RightLowerLeg => LeftLowerLeg,
            RightFoot => LeftFoot,
            s => s,
        }
    }

    /// The thighs, shanks and feet.
    pub const fn is_leg(self) -> bool {
        matches!(
            self,
            LeftUpperLeg | LeftLowerLeg | LeftFoot | RightUpperLeg | RightLowerLeg | RightFoot
        )
    }

    /// `-1` for the left side, `+1` for the right, `0` for the centre line.
    pub const fn side(self) -> i8 {
        match self {
            LeftShoulder | LeftUpperArm | LeftForearm | LeftHand | LeftUpperLeg | LeftLowerLeg
            | LeftFoot => -1,
            RightShoulder | RightUpperArm | RightForearm | RightHand | RightUpperLeg
            | RightLowerLeg | RightFoot => 1,
            Pelvis | Sternum | Head => 0,
        }
    }
}

impl fmt::Display for Segment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not one of the 17 segment names.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown body segment {0:?} (expected one of Pelvis, Sternum, Head, LeftShoulder, ...)")]
pub struct UnknownSegment(pub String);

impl FromStr for Segment {
    type Err = UnknownSegment;

    fn from_str(s: &str) -> Result<Segment, UnknownSegment> {
        Segment::ALL
            .into_iter()
            .find(|seg| seg.name() == s)
            .ok_or_else(|| UnknownSegment(s.to_owned()))
    }
}

/// Anthropometric segment proportions as fractions of body height, from Drillis and Contini as
/// tabulated by D. A. Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed.
/// (2009), Fig. 4.1: hip (greater trochanter) 0.530 H, shoulder 0.818 H, shoulder width 0.259 H,
/// upper arm 0.186 H, forearm 0.146 H, hand 0.108 H, thigh 0.245 H, shank 0.246 H, ankle height
/// 0.039 H, foot length 0.152 H, head and neck 0.182 H. The split of the trunk between pelvis and
/// sternum and the clavicle's inner end are this model's choice, not from the table.
pub mod ratio {
    pub const HIP_HEIGHT: f64 = 0.530;
    pub const SHOULDER_HEIGHT: f64 = 0.818;
    pub const SHOULDER_WIDTH: f64 = 0.259;
    /// Distance between the hip joint centres.
    pub const HIP_JOINT_WIDTH: f64 = 0.110;
    pub const UPPER_ARM: f64 = 0.186;
    pub const FOREARM: f64 = 0.146;
    pub const HAND: f64 = 0.108;
    pub const THIGH: f64 = 0.245;
    pub const SHANK: f64 = 0.246;
    pub const ANKLE_HEIGHT: f64 = 0.039;
    /// Ankle to toe tip, about three quarters of the foot length.
    pub const FOOT_FORWARD: f64 = 0.114;
    pub const HEAD_NECK: f64 = 0.182;
    /// Mid-hip to the thorax joint (about L3): this model's split of the lumbar spine.
    pub const PELVIS_TO_STERNUM: f64 = 0.100;
    /// Height of the clavicle's inner end below the shoulder line.
    pub const CLAVICLE_DROP: f64 = 0.018;
    /// Half the distance between the clavicles' inner ends.
    pub const CLAVICLE_INNER: f64 = 0.020;
}

/// Segment geometry of one subject: where each segment starts in its parent's frame and where
/// its bone ends in its own frame, in metres, T-pose rest.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyModel {
    pub height_m: f64,
    /// Origin of each segment in its parent's frame (the root's is its height above the floor).
    offsets: [Vector3<f64>; SEGMENT_COUNT],
    /// Bone tip of each segment in its own frame.
    tips: [Vector3<f64>; SEGMENT_COUNT],
}

/// The positions forward kinematics gives: each segment's origin (proximal joint) and bone tip.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentPositions {
    pub origins: [Point3<f64>; SEGMENT_COUNT],
    pub tips: [Point3<f64>; SEGMENT_COUNT],
}

impl BodyModel {
    /// The model of a subject of `height_m` metres (Winter's proportions).
    pub fn from_height(height_m: f64) -> BodyModel {
        use ratio::*;
        let h = height_m;
        let v = |x: f64, y: f64, z: f64| Vector3::new(x * h, y * h, z * h);
        let mut offsets = [Vector3::zeros(); SEGMENT_COUNT];
        let mut tips = [Vector3::zeros(); SEGMENT_COUNT];
        let trunk = SHOULDER_HEIGHT - HIP_HEIGHT - PELVIS_TO_STERNUM;
        let clavicle = SHOULDER_WIDTH / 2.0 - CLAVICLE_INNER;
        for seg in Segment::ALL {
            // Left is -x, right is +x.
            let s = f64::from(seg.side());
            let offset = match seg {
                Pelvis => v(0.0, 0.0, HIP_HEIGHT),
                Sternum => v(0.0, 0.0, PELVIS_TO_STERNUM),
                Head => v(0.0, 0.0, trunk),
                LeftShoulder | RightShoulder => v(s * CLAVICLE_INNER, 0.0, trunk - CLAVICLE_DROP),
                LeftUpperArm | RightUpperArm => v(s * clavicle, 0.0, CLAVICLE_DROP),
                LeftForearm | RightForearm => v(s * UPPER_ARM, 0.0, 0.0),
                LeftHand | RightHand => v(s * FOREARM, 0.0, 0.0),
                LeftUpperLeg | RightUpperLeg => v(s * HIP_JOINT_WIDTH / 2.0, 0.0, 0.0),
                LeftLowerLeg | RightLowerLeg => v(0.0, 0.0, -THIGH),
                LeftFoot | RightFoot => v(0.0, 0.0, -SHANK),
            };
            offsets[seg.index()] = offset;
        }
        for seg in Segment::ALL {
            let s = f64::from(seg.side());
            tips[seg.index()] = match seg.bone_child() {
                Some(child) => offsets[child.index()],
                None => match seg {
                    Head => v(0.0, 0.0, HEAD_NECK),
                    LeftHand | RightHand => v(s * HAND, 0.0, 0.0),
                    _ => v(0.0, FOOT_FORWARD, -ANKLE_HEIGHT),
                },
            };
        }
        BodyModel {
            height_m,
            offsets,
            tips,
        }
    }

    /// Where `seg` starts, in its parent's frame (for the pelvis: above the floor, world frame).
    pub fn offset(&self, seg: Segment) -> Vector3<f64> {
        self.offsets[seg.index()]
    }

    /// Where `seg`'s bone ends, in its own frame.
    pub fn tip(&self, seg: Segment) -> Vector3<f64> {
        self.tips[seg.index()]
    }

    /// Length of `seg`'s bone.
    pub fn length(&self, seg: Segment) -> f64 {
        self.tip(seg).norm()
    }

    /// Forward kinematics: positions of every segment's origin and tip in the world frame, from
    /// each segment's `world_from_segment` orientation and the pelvis origin.
    pub fn forward_kinematics(
        &self,
        pelvis_position: &Point3<f64>,
        world_from_segment: &[Rotation; SEGMENT_COUNT],
    ) -> SegmentPositions {
        let mut origins = [Point3::origin(); SEGMENT_COUNT];
        let mut tips = [Point3::origin(); SEGMENT_COUNT];
        // Segment::ALL lists parents before children.
        for seg in Segment::ALL {
            let origin = match seg.parent() {
                None => *pelvis_position,
                Some(p) => origins[p.index()] + world_from_segment[p.index()] * self.offset(seg),
            };
            origins[seg.index()] = origin;
            tips[seg.index()] = origin + world_from_segment[seg.index()] * self.tip(seg);
        }
        SegmentPositions { origins, tips }
    }

    /// Pelvis position of a subject standing in the T-pose on the floor at the world origin.
    pub fn standing_pelvis_position(&self) -> Point3<f64> {
        Point3::from(self.offsets[Pelvis.index()])
    }
}

/// The T-pose `world_from_segment` of every segment for a subject facing `heading` radians
/// (0 = north, counter-clockwise positive).
pub fn tpose_orientations(heading: f64) -> [Rotation; SEGMENT_COUNT] {
    [yaw_rotation(heading); SEGMENT_COUNT]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn ids_and_names_are_stable() {
        let names: Vec<_> = Segment::ALL.iter().map(|s| s.name()).collect();
        assert_eq!(
            names,
            [
                "Pelvis",
                "Sternum",
                "Head",
                "LeftShoulder",
                "LeftUpperArm",
                "LeftForearm",
                "LeftHand",
                "RightShoulder",
                "RightUpperArm",
                "RightForearm",
                "RightHand",
                "LeftUpperLeg",
                "LeftLowerLeg",
                "LeftFoot",
                "RightUpperLeg",
                "RightLowerLeg",
                "RightFoot"
            ]
        );
        for (i, s) in Segment::ALL.iter().enumerate() {
            assert_eq!(s.id() as usize, i);
            assert_eq!(Segment::from_id(s.id()), Some(*s));
            assert_eq!(s.name().parse::<Segment>(), Ok(*s));
            assert_eq!(s.mirror().mirror(), *s);
            if let Some(p) = s.parent() {
                assert!(p.id() < s.id(), "parents come first");
            }
        }
        assert_eq!(Segment::from_id(17), None);
        assert!("Hips".parse::<Segment>().is_err());
        let json = serde_json::to_string(&LeftForearm).expect("json");
        assert_eq!(json, "\"LeftForearm\"");
    }

    #[test]
    fn tpose_forward_kinematics_gives_the_expected_joints() {
        let h = 1.80;
        let body = BodyModel::from_height(h);
        let pose =
            body.forward_kinematics(&body.standing_pelvis_position(), &tpose_orientations(0.0));
        let at = |s: Segment| pose.origins[s.index()];
        let tip = |s: Segment| pose.tips[s.index()];
        let close = |a: Point3<f64>, b: [f64; 3]| (a - Point3::from(b)).norm() < 1e-9;

        assert!(close(at(Pelvis), [0.0, 0.0, 0.530 * h]));
        // Shoulder joints at shoulder height, half the shoulder width out.
        assert!(
            close(at(LeftUpperArm), [-0.1295 * h, 0.0, 0.818 * h]),
            "{}",
            at(LeftUpperArm)
        );
        assert!(close(at(RightUpperArm), [0.1295 * h, 0.0, 0.818 * h]));
        // Elbow and wrist out along the arm; fingertips at the arm span.
        assert!(close(
            at(LeftForearm),
            [-(0.1295 + 0.186) * h, 0.0, 0.818 * h]
        ));
        assert!(close(
            at(RightHand),
            [(0.1295 + 0.186 + 0.146) * h, 0.0, 0.818 * h]
        ));
        assert!(close(
            tip(RightHand),
            [(0.1295 + 0.186 + 0.146 + 0.108) * h, 0.0, 0.818 * h]
        ));
        // Knees, ankles, toes on the floor, head top at body height.
        assert!(close(
            at(LeftLowerLeg),
            [-0.055 * h, 0.0, (0.530 - 0.245) * h]
        ));
        assert!(close(at(RightFoot), [0.055 * h, 0.0, 0.039 * h]));
        assert!(close(tip(LeftFoot), [-0.055 * h, 0.114 * h, 0.0]));
        assert!(close(tip(Head), [0.0, 0.0, h]));
    }

    #[test]
    fn turning_the_subject_turns_the_skeleton() {
        let body = BodyModel::from_height(1.7);
        // Facing west (+90 deg): the subject's right hand points north.
        let pose = body.forward_kinematics(
            &body.standing_pelvis_position(),
            &tpose_orientations(FRAC_PI_2),
        );
        let hand = pose.tips[RightHand.index()];
        assert!(hand.y > 0.9 && hand.x.abs() < 1e-9, "{hand}");
    }
}
