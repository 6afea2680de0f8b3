//! Forward kinematics of a parsed file: joint lookup, each joint's local transform from a frame,
//! world transforms, rest positions; [`BvhAxes`], where the character faces.

use super::*;
use flextrack_shared::body::{SEGMENT_COUNT, Segment};
use flextrack_shared::math::Rotation;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

impl Bvh {
    /// Channels per motion line.
    pub fn channel_count(&self) -> usize {
        self.joints.iter().map(|j| j.channels.len()).sum()
    }

    /// Index of the joint called `name` (exact match).
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Children of joint `i`.
    pub fn children(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        self.joints
            .iter()
            .enumerate()
            .filter(move |(_, j)| j.parent == Some(i))
            .map(|(k, _)| k)
    }

    /// Local rotation (`parent_from_joint`) and root translation of joint `i` in `frame`.
    pub fn local(&self, frame: &[f64], i: usize) -> (Rotation, Option<Vector3<f64>>) {
        let j = &self.joints[i];
        let mut r = Rotation::identity();
        let mut t = Vector3::zeros();
        let mut has_t = false;
        for (k, c) in j.channels.iter().enumerate() {
            let v = frame.get(j.first_channel + k).copied().unwrap_or(0.0);
            if c.is_rotation() {
                r *= Rotation::from_axis_angle(
                    &nalgebra::Unit::new_unchecked(c.axis()),
                    v.to_radians(),
                );
            } else {
                t += c.axis() * v;
                has_t = true;
            }
        }
        (r, has_t.then_some(t))
    }

    /// World rotations and positions of every joint in `frame` (file axes and units).
    pub fn forward_kinematics(&self, frame: &[f64]) -> (Vec<Rotation>, Vec<Vector3<f64>>) {
        let n = self.joints.len();
        let mut rot = vec![Rotation::identity(); n];
        let mut pos = vec![Vector3::zeros(); n];
        for i in 0..n {
            let (r, t) = self.local(frame, i);
            match self.joints[i].parent {
                None => {
                    rot[i] = r;
                    pos[i] = t.unwrap_or(self.joints[i].offset);
                }
                Some(p) => {
                    rot[i] = rot[p] * r;
                    pos[i] = pos[p] + rot[p] * self.joints[i].offset;
                }
            }
        }
        (rot, pos)
    }

    /// Rest-pose (all channels zero) positions of every joint, the root at its offset.
    pub fn rest_positions(&self) -> Vec<Vector3<f64>> {
        let mut out = vec![Vector3::zeros(); self.joints.len()];
        for (i, j) in self.joints.iter().enumerate() {
            out[i] = match j.parent {
                None => j.offset,
                Some(p) => out[p] + j.offset,
            };
        }
        out
    }
}

/// The axes of a BVH file: `body_from_file` turns file vectors into this project's body frame
/// (`x` right, `y` forward, `z` up). Up is the file's `+Y`; right is found from the rest pose
/// (right hip minus left hip, or shoulders), so a file whose character faces `+Z` or `-Z` both
/// play the right way round.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BvhAxes {
    pub body_from_file: Rotation,
}

impl BvhAxes {
    /// The usual convention: Y up, character facing `+Z`, so its right is `-X`.
    pub fn y_up_facing_z() -> BvhAxes {
        BvhAxes::from_right_up(-Vector3::x(), Vector3::y())
    }

    /// From the file's right and up directions.
    pub fn from_right_up(right: Vector3<f64>, up: Vector3<f64>) -> BvhAxes {
        let up = up.normalize();
        let right = (right - up * up.dot(&right)).normalize();
        let forward = up.cross(&right);
        // Rows: the body axes expressed in file coordinates.
        let m = Matrix3::from_rows(&[right.transpose(), forward.transpose(), up.transpose()]);
        BvhAxes {
            body_from_file: UnitQuaternion::from_rotation_matrix(
                &Rotation3::from_matrix_unchecked(m),
            ),
        }
    }

    /// Detects the axes from the rest pose of a file mapped with `map`.
    pub fn detect(bvh: &Bvh, map: &[Option<usize>; SEGMENT_COUNT]) -> BvhAxes {
        let rest = bvh.rest_positions();
        let pair = |l: Segment, r: Segment| match (map[l.index()], map[r.index()]) {
            (Some(a), Some(b)) => Some(rest[b] - rest[a]),
            _ => None,
        };
        let right = pair(Segment::LeftUpperLeg, Segment::RightUpperLeg)
            .or_else(|| pair(Segment::LeftUpperArm, Segment::RightUpperArm))
            .filter(|v| {
                let h = Vector3::new(v.x, 0.0, v.z);
                h.norm() > 1e-9
            });
        match right {
            Some(r) => BvhAxes::from_right_up(r, Vector3::y()),
            None => BvhAxes::y_up_facing_z(),
        }
    }

    pub fn to_body(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.body_from_file * v
    }

    pub fn rotation_to_body(&self, r: &Rotation) -> Rotation {
        self.body_from_file * r * self.body_from_file.inverse()
    }
}
