//! The skeleton frame from the latest orientation of every bound node: each segment's
//! `world_from_segment = world_from_sensor * sensor_from_segment`; segments without a node keep
//! their parent's orientation (the T-pose relative to it); the root (pelvis) position from foot
//! contact (`flextrack_shared::locomotion`: the stance foot's sole locked to the floor, the
//! pelvis carried by the leg chain), positions by forward kinematics from it. Stack only: the
//! query loop calls it.

use crate::calibration::LoopCalibration;
use flextrack_shared::body::{SEGMENT_COUNT, Segment};
use flextrack_shared::drift::DriftCorrector;
use flextrack_shared::frame::{NodeAddr, SegmentPose, SkeletonFrame, contact, root_phase};
use flextrack_shared::locomotion::{LEGS, Phase, RootEstimator, SpecificForce};
use flextrack_shared::math::{Rotation, quat_to_wxyz_f32};
use flextrack_shared::smooth::Smoother;
use nalgebra::Point3;

/// One segment's input: `world_from_segment`, the node it came from, the sample's age (µs).
pub type SegmentInput = Option<(Rotation, NodeAddr, u32)>;

/// Turns the live segments' headings back by the drift corrector's estimate (after updating it
/// with this frame): `inputs` are `world_from_segment` after strapping; `rates` each
/// segment's node's angular rate, rad/s.
pub fn correct_drift(
    drift: &mut DriftCorrector,
    inputs: &mut [SegmentInput; SEGMENT_COUNT],
    rates: &[f64; SEGMENT_COUNT],
    t_s: f64,
) {
    let mut world = [Rotation::identity(); SEGMENT_COUNT];
    let mut live = [false; SEGMENT_COUNT];
    for i in 0..SEGMENT_COUNT {
        if let Some((r, _, _)) = inputs[i] {
            world[i] = r;
            live[i] = true;
        }
    }
    drift.update(t_s, &world, &live, rates);
    for (i, input) in inputs.iter_mut().enumerate() {
        if let Some((r, _, _)) = input.as_mut() {
            *r = drift.correction_at(i) * *r;
        }
    }
}

/// Smooths the orientation of every segment with a node (`shared::smooth`), in place; a
/// sample's time is the frame's less its age.
pub fn smooth(smoother: &mut Smoother, inputs: &mut [SegmentInput; SEGMENT_COUNT], t_s: f64) {
    for (i, input) in inputs.iter_mut().enumerate() {
        if let Some((r, _, age_us)) = input.as_mut() {
            *r = smoother.filter_sample(i, t_s, t_s - f64::from(*age_us) * 1e-6, *r);
        }
    }
}

/// What one frame needs besides the segments.
pub struct FrameClock {
    pub frame_no: u64,
    /// ns since the Unix epoch.
    pub time_ns: u64,
    /// Monotonic seconds (the root estimate's clock).
    pub t_s: f64,
}

/// Fills `f` (every field) from the inputs, advancing the root estimate.
pub fn fill(
    f: &mut SkeletonFrame,
    cal: &LoopCalibration,
    inputs: &[SegmentInput; SEGMENT_COUNT],
    root: &mut RootEstimator,
    force: &SpecificForce,
    clock: &FrameClock,
) {
    let mut world = [Rotation::identity(); SEGMENT_COUNT];
    let mut live = [false; SEGMENT_COUNT];
    for seg in Segment::ALL {
        let i = seg.index();
        live[i] = inputs[i].is_some();
        world[i] = match (inputs[i], seg.parent()) {
            (Some((r, _, _)), _) => r,
            (None, Some(p)) => world[p.index()],
            (None, None) => Rotation::identity(),
        };
    }
    // Without a node on any leg segment the root cannot walk, and stays pinned.
    let walking = LEGS.iter().flatten().any(|s| live[s.index()]);
    let (origins, phase, contacts, floor) = if walking {
        let out = root.update(clock.t_s, &world, &live, force);
        let phase = match out.phase {
            Phase::Standing => root_phase::STANDING,
            Phase::Walking => root_phase::WALKING,
            Phase::Crouch => root_phase::CROUCH,
            Phase::Flight => root_phase::FLIGHT,
        };
        let contacts = (if out.contact[0] {
            contact::LEFT_FOOT
        } else {
            0
        }) | (if out.contact[1] {
            contact::RIGHT_FOOT
        } else {
            0
        });
        // The legs of a pinned foot are turned to keep it where it stands: the orientations
        // sent are those the positions come from.
        for s in flextrack_shared::locomotion::LEGS.iter().flatten() {
            if live[s.index()] {
                world[s.index()] = out.world_from_segment[s.index()];
            }
        }
        (out.pose.origins, phase, contacts, out.floor_z)
    } else {
        let pelvis = Point3::from(cal.body.offset(Segment::Pelvis));
        let fk = cal.body.forward_kinematics(&pelvis, &world);
        (fk.origins, root_phase::PINNED, 0, 0.0)
    };
    let p = origins[Segment::Pelvis.index()];
    f.frame = clock.frame_no;
    f.time_ns = clock.time_ns;
    f.calibration_id = cal.id;
    f.body_height_m = cal.body.height_m as f32;
    f.heading_deg = cal.heading_deg;
    f.root_position_m = [p.x as f32, p.y as f32, p.z as f32];
    f.floor_m = floor as f32;
    f.contacts = contacts;
    f.root_phase = phase;
    f._pad = [0; 2];
    for seg in Segment::ALL {
        let i = seg.index();
        let o = origins[i];
        let (source, age, valid) = match inputs[i] {
            Some((_, a, age)) => (a, age, 1),
            None => (NodeAddr::UNSET, 0, 0),
        };
        f.segments[i] = SegmentPose {
            orientation_wxyz: quat_to_wxyz_f32(&world[i]),
            position_m: [o.x as f32, o.y as f32, o.z as f32],
            source,
            data_age_us: age,
            valid,
            stale: u8::from(valid == 1 && age > flextrack_shared::frame::STALE_AFTER_US),
            _pad: [0; 2],
        };
    }
}
