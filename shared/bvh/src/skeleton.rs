//! flextrack's skeleton as BVH ([`SkeletonBvh`]): the hierarchy from the body model, one motion
//! line per skeleton frame.

use super::*;
use flextrack_shared::body::{SEGMENT_COUNT, Segment};
use flextrack_shared::math::Rotation;
use nalgebra::Vector3;

/// Length unit of a BVH this project writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Units {
    #[default]
    Centimetres,
    Metres,
}

impl Units {
    pub fn per_metre(self) -> f64 {
        match self {
            Units::Centimetres => 100.0,
            Units::Metres => 1.0,
        }
    }
}

/// Writes this project's 17-segment skeleton as BVH: joints named as the segments, Y up, the
/// character facing `+Z` (so its right is `-X`), T-pose rest from the body model, root channels
/// `Xposition Yposition Zposition Zrotation Xrotation Yrotation`, joints `Zrotation Xrotation
/// Yrotation`. Angles are unwrapped from frame to frame.
#[derive(Debug, Clone)]
pub struct SkeletonBvh {
    pub hierarchy: Bvh,
    axes: BvhAxes,
    units: Units,
    previous: Option<Vec<f64>>,
}

/// Rotation channel order of every joint the skeleton writer emits.
pub const SKELETON_ROTATION_ORDER: [Channel; 3] =
    [Channel::Zrotation, Channel::Xrotation, Channel::Yrotation];

impl SkeletonBvh {
    /// The hierarchy for `body`, with no frames yet.
    pub fn new(
        body: &flextrack_shared::body::BodyModel,
        units: Units,
        frame_time: f64,
    ) -> SkeletonBvh {
        let axes = BvhAxes::y_up_facing_z();
        let to_file = |v: Vector3<f64>| axes.body_from_file.inverse() * v * units.per_metre();
        let mut joints = Vec::with_capacity(SEGMENT_COUNT);
        let mut first = 0;
        for s in Segment::ALL {
            let channels = if s.parent().is_none() {
                vec![
                    Channel::Xposition,
                    Channel::Yposition,
                    Channel::Zposition,
                    Channel::Zrotation,
                    Channel::Xrotation,
                    Channel::Yrotation,
                ]
            } else {
                SKELETON_ROTATION_ORDER.to_vec()
            };
            let n = channels.len();
            joints.push(Joint {
                name: s.name().to_owned(),
                parent: s.parent().map(|p| p.index()),
                offset: if s.parent().is_none() {
                    Vector3::zeros()
                } else {
                    to_file(body.offset(s))
                },
                channels,
                first_channel: first,
                end_site: s.bone_child().is_none().then(|| to_file(body.tip(s))),
            });
            first += n;
        }
        SkeletonBvh {
            hierarchy: Bvh {
                joints,
                frame_time,
                frames: Vec::new(),
            },
            axes,
            units,
            previous: None,
        }
    }

    /// The motion line of one skeleton pose: pelvis position (world ENU, metres) and every
    /// segment's `world_from_segment`.
    pub fn frame_values(
        &mut self,
        pelvis_position: &nalgebra::Point3<f64>,
        world_from_segment: &[Rotation; SEGMENT_COUNT],
    ) -> Vec<f64> {
        let to_file = self.axes.body_from_file.inverse();
        let p = to_file * pelvis_position.coords * self.units.per_metre();
        let mut values = Vec::with_capacity(6 + 3 * (SEGMENT_COUNT - 1));
        values.extend_from_slice(&[p.x, p.y, p.z]);
        for s in Segment::ALL {
            let local = match s.parent() {
                None => world_from_segment[s.index()],
                Some(par) => {
                    world_from_segment[par.index()].inverse() * world_from_segment[s.index()]
                }
            };
            let file = to_file * local * self.axes.body_from_file;
            let e = euler_from_rotation(SKELETON_ROTATION_ORDER, &file).unwrap_or([0.0; 3]);
            values.extend(e.iter().map(|a| a.to_degrees()));
        }
        if let Some(prev) = &self.previous {
            for k in (3..values.len()).step_by(3) {
                let u = unwrap_euler_deg(
                    [values[k], values[k + 1], values[k + 2]],
                    [prev[k], prev[k + 1], prev[k + 2]],
                );
                values[k..k + 3].copy_from_slice(&u);
            }
        }
        self.previous = Some(values.clone());
        values
    }

    /// Reads back the pose of a motion line written by [`SkeletonBvh::frame_values`] (or any
    /// file with this hierarchy): pelvis position in metres and `world_from_segment`.
    pub fn pose_of(
        &self,
        bvh: &Bvh,
        frame: &[f64],
    ) -> (nalgebra::Point3<f64>, [Rotation; SEGMENT_COUNT]) {
        let (rot, pos) = bvh.forward_kinematics(frame);
        let mut out = [Rotation::identity(); SEGMENT_COUNT];
        for s in Segment::ALL {
            if let Some(i) = bvh.joint_index(s.name()) {
                out[s.index()] = self.axes.rotation_to_body(&rot[i]);
            }
        }
        let root = pos.first().copied().unwrap_or_default();
        let p = self.axes.to_body(&root) / self.units.per_metre();
        (nalgebra::Point3::from(p), out)
    }
}
