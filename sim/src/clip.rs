//! BVH playback for the virtual performer.
//!
//! Each frame of the file becomes a body pose: every segment takes the world rotation of the
//! joint mapped to it (by name, with the mapping the retargeter uses too:
//! `flextrack_bvh::SegmentMapping`), corrected by the rotation between the file's rest
//! bone direction and this project's T-pose bone direction, so that files with an A-pose rest
//! play back with the limbs pointing where the file's do. Segments without a joint follow their
//! parent.
//!
//! Root translation: the file's root positions, turned into the body frame and scaled by the
//! ratio of the performer's hip height to the file's (its rest pose: root above the lowest
//! joint or end site), become the pelvis displacement from the first frame. The floor is where
//! the lowest point of the performer's own skeleton (forward kinematics of each frame) gets
//! over the whole clip: the feet touch the floor at their lowest and never go through it,
//! whether the file's root channels are absolute or relative to the root offset. A file without
//! root position channels plays in place ([`Clip::in_place`]), each frame's pelvis put at the
//! height that sets the lowest point on the floor. Looping continues from where the last pass
//! ended (position and heading), so a walking clip walks on instead of jumping back.

use crate::performer::LocalPose;
use flextrack_bvh::{Bvh, BvhAxes, JointNaming, SegmentMapping, segment_name_candidates};
use flextrack_shared::body::{BodyModel, SEGMENT_COUNT, Segment};
use flextrack_shared::math::{Rotation, heading_of};
use flextrack_shared::pose::{BodyPose, slerp};
use nalgebra::{Point3, Vector2, Vector3};
use std::f64::consts::{PI, TAU};

/// A BVH motion converted to body poses.
#[derive(Debug, Clone)]
pub struct Clip {
    pub name: String,
    pub frame_time: f64,
    frames: Vec<(BodyPose, Vector3<f64>)>,
    /// Segments the file has no joint for (they follow their parent).
    pub unmapped: Vec<Segment>,
    /// The naming family the joint names were read as.
    pub naming: JointNaming,
    /// The file has no root translation channels: the clip plays in place.
    pub in_place: bool,
    /// What one pass moves the pelvis on the floor (step frame, metres) and turns it (radians):
    /// where the next pass starts.
    pass_move: Vector2<f64>,
    pass_turn: f64,
}

/// Why a BVH file cannot drive the performer.
#[derive(Debug, thiserror::Error)]
pub enum ClipError {
    #[error("the file has no motion frames")]
    NoFrames,
    #[error(
        "no joint of the file maps to the pelvis (looked for {})",
        looked_for(Segment::Pelvis)
    )]
    NoPelvis,
    #[error(
        "no joint of the file maps to {}: a clip needs the pelvis and both legs (looked for {})",
        list(.0), .0.iter().map(|s| looked_for(*s)).collect::<Vec<_>>().join("; ")
    )]
    MissingLegs(Vec<Segment>),
    #[error(
        "only {mapped} of the 17 segments map to joints of the file ({naming}); at least 9 are needed; unmapped: {}",
        list(.unmapped)
    )]
    TooFewSegments {
        mapped: usize,
        naming: JointNaming,
        unmapped: Vec<Segment>,
    },
    #[error(
        "the joint names do not fit the hierarchy, so the binding would be wrong: {}",
        .0.join("; ")
    )]
    Inconsistent(Vec<String>),
}

fn list(s: &[Segment]) -> String {
    s.iter().map(|s| s.name()).collect::<Vec<_>>().join(", ")
}

fn looked_for(s: Segment) -> String {
    format!("{}: {}", s.name(), segment_name_candidates(s).join(", "))
}

/// The lowest point of a skeleton pose: every segment's origin and bone tip.
fn lowest(body: &BodyModel, pelvis: &Point3<f64>, pose: &BodyPose) -> f64 {
    let fk = body.forward_kinematics(pelvis, &pose.0);
    fk.origins
        .iter()
        .chain(fk.tips.iter())
        .map(|p| p.z)
        .fold(f64::INFINITY, f64::min)
}

impl Clip {
    /// Converts `bvh` for a performer of `body`'s size.
    pub fn from_bvh(bvh: &Bvh, name: &str, body: &BodyModel) -> Result<Clip, ClipError> {
        if bvh.frames.is_empty() {
            return Err(ClipError::NoFrames);
        }
        let mapping = SegmentMapping::by_name(bvh);
        let map = mapping.joint_of;
        let Some(root) = map[Segment::Pelvis.index()] else {
            return Err(ClipError::NoPelvis);
        };
        let legs: Vec<Segment> = [
            Segment::LeftUpperLeg,
            Segment::LeftLowerLeg,
            Segment::RightUpperLeg,
            Segment::RightLowerLeg,
        ]
        .into_iter()
        .filter(|s| map[s.index()].is_none())
        .collect();
        if !legs.is_empty() {
            return Err(ClipError::MissingLegs(legs));
        }
        let mapped = mapping.mapped_count();
        if mapped < 9 {
            return Err(ClipError::TooFewSegments {
                mapped,
                naming: mapping.naming,
                unmapped: mapping.unmapped(),
            });
        }
        if !mapping.problems.is_empty() {
            return Err(ClipError::Inconsistent(mapping.problems));
        }
        let axes = BvhAxes::detect(bvh, &map);
        let rest = bvh.rest_positions();
        // The file's hip height: the root above the lowest point of the rest pose.
        let mut rest_floor = f64::INFINITY;
        for (i, j) in bvh.joints.iter().enumerate() {
            rest_floor = rest_floor.min(axes.to_body(&rest[i]).z);
            if let Some(e) = j.end_site {
                rest_floor = rest_floor.min(axes.to_body(&(rest[i] + e)).z);
            }
        }
        let file_hip = axes.to_body(&rest[root]).z - rest_floor;
        let standing = body.offset(Segment::Pelvis).z;
        let scale = if file_hip > 1e-9 {
            standing / file_hip
        } else {
            1.0
        };
        // Root translation channels on the pelvis joint or above it.
        let mut in_place = true;
        let mut at = Some(root);
        while let Some(j) = at {
            in_place &= !bvh.joints[j].channels.iter().any(|c| !c.is_rotation());
            at = bvh.joints[j].parent;
        }

        // Rest correction per segment: our T-pose bone direction to the file's rest bone.
        let mut correction = [Rotation::identity(); SEGMENT_COUNT];
        for s in Segment::ALL {
            let Some(j) = map[s.index()] else { continue };
            let file_dir = match s.bone_child().and_then(|c| map[c.index()]) {
                Some(c) => rest[c] - rest[j],
                None => bvh.joints[j]
                    .end_site
                    .or_else(|| bvh.children(j).next().map(|c| bvh.joints[c].offset))
                    .unwrap_or_else(Vector3::zeros),
            };
            let ours = body.tip(s);
            let theirs = axes.to_body(&file_dir);
            if theirs.norm() > 1e-9 && ours.norm() > 1e-9 {
                correction[s.index()] =
                    Rotation::rotation_between(&ours, &theirs).unwrap_or_else(Rotation::identity);
            }
        }

        let mut frames = Vec::with_capacity(bvh.frames.len());
        let mut first_xy = None;
        let mut floor = f64::INFINITY;
        for f in &bvh.frames {
            let (rot, pos) = bvh.forward_kinematics(f);
            let mut pose = BodyPose::tpose();
            for s in Segment::ALL {
                let r = match map[s.index()] {
                    Some(j) => axes.rotation_to_body(&rot[j]) * correction[s.index()],
                    None => s.parent().map_or(Rotation::identity(), |p| pose.get(p)),
                };
                pose.set(s, r);
            }
            let d = if in_place {
                // The lowest point on the floor in every frame.
                let low = lowest(body, &Point3::origin(), &pose);
                Vector3::new(0.0, 0.0, -low)
            } else {
                let p = axes.to_body(&pos[root]) * scale;
                let xy = *first_xy.get_or_insert(Vector3::new(p.x, p.y, 0.0));
                floor = floor.min(lowest(body, &Point3::from(p), &pose));
                Vector3::new(p.x - xy.x, p.y - xy.y, p.z)
            };
            frames.push((pose, d));
        }
        if !in_place && floor.is_finite() {
            for (_, d) in frames.iter_mut() {
                d.z -= floor;
            }
        }
        // One pass: from the first frame to the last (and the one frame step after it).
        let (pass_move, pass_turn) = match (frames.first(), frames.last()) {
            (Some((p0, d0)), Some((p1, d1))) if frames.len() > 1 => {
                let h0 = heading_of(&p0.get(Segment::Pelvis)).unwrap_or(0.0);
                let h1 = heading_of(&p1.get(Segment::Pelvis)).unwrap_or(h0);
                (
                    Vector2::new(d1.x - d0.x, d1.y - d0.y),
                    (h1 - h0 + PI).rem_euclid(TAU) - PI,
                )
            }
            _ => (Vector2::zeros(), 0.0),
        };
        Ok(Clip {
            name: name.to_owned(),
            frame_time: bvh.frame_time,
            frames,
            unmapped: mapping.unmapped(),
            naming: mapping.naming,
            in_place,
            pass_move,
            pass_turn,
        })
    }

    pub fn duration(&self) -> f64 {
        self.frames.len() as f64 * self.frame_time
    }

    /// Where pass `k` (from 0) starts: floor offset and heading change (the sum of `k` passes,
    /// each turned by the ones before).
    fn pass_start(&self, k: f64) -> (Vector2<f64>, f64) {
        let (dd, dh) = (self.pass_move, self.pass_turn);
        if dh.abs() < 1e-9 {
            return (dd * k, 0.0);
        }
        // (1 - w^k) / (1 - w) with w = e^{i dh}, times dd (complex numbers).
        let (num_re, num_im) = (1.0 - (k * dh).cos(), -(k * dh).sin());
        let (den_re, den_im) = (1.0 - dh.cos(), -dh.sin());
        let den = den_re * den_re + den_im * den_im;
        let q_re = (num_re * den_re + num_im * den_im) / den;
        let q_im = (num_im * den_re - num_re * den_im) / den;
        (
            Vector2::new(dd.x * q_re - dd.y * q_im, dd.x * q_im + dd.y * q_re),
            k * dh,
        )
    }

    /// The pose at `t` seconds into the clip (looping), interpolated between frames.
    pub(crate) fn local_pose(&self, t: f64, _standing: f64) -> LocalPose {
        let n = self.frames.len();
        let x = (t / self.frame_time).max(0.0);
        let whole = x.floor();
        let pass = (whole / n as f64).floor();
        let i = (whole as usize) % n;
        let k = (i + 1) % n;
        let a = x.fract();
        let (pa, da) = &self.frames[i];
        let (pb, db) = &self.frames[k];
        // Do not interpolate across the loop seam: the next pass starts turned and moved by
        // where this one ended, so the first frame is not where the last one leads (a walk on
        // a circle ends facing another way); hold the last frame until the seam.
        let mut body = *pa;
        if k != 0 {
            for s in 0..SEGMENT_COUNT {
                body.0[s] = slerp(&pa.0[s], &pb.0[s], a);
            }
        }
        let d = if k == 0 { *da } else { da + (db - da) * a };
        let (start, turn) = self.pass_start(pass);
        let (c, s) = (turn.cos(), turn.sin());
        let xy = Vector2::new(c * d.x - s * d.y, s * d.x + c * d.y) + start;
        LocalPose {
            body,
            displacement: Vector3::new(xy.x, xy.y, 0.0),
            turn,
            pelvis_height: d.z,
        }
    }

    /// The body pose of frame `i` (for tests and benchmarks).
    pub fn frame_pose(&self, i: usize) -> Option<&BodyPose> {
        self.frames.get(i).map(|f| &f.0)
    }

    /// The pelvis of frame `i`: displacement on the floor from the first frame (step frame,
    /// metres) and height above the floor.
    pub fn frame_pelvis(&self, i: usize) -> Option<Vector3<f64>> {
        self.frames.get(i).map(|f| f.1)
    }

    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }
}
