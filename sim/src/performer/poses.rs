//! Held poses and motions in place: sway, idle, wave, the in-place walk, the calibration
//! script.

use super::*;
use flextrack_shared::body::{SEGMENT_COUNT, Segment};
use flextrack_shared::math::Rotation;
use flextrack_shared::pose::{BodyPose, Gesture, arms_down, rot_x, rot_y, rot_z};
use nalgebra::Vector3;
use std::f64::consts::{PI, TAU};

/// Small sway of a held pose: the whole body rocks about the ankles, arms tremble a little.
pub(crate) fn sway(pose: &BodyPose, t: f64, phase: f64, deg: f64) -> BodyPose {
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
pub(crate) fn idle(t: f64) -> BodyPose {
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
pub(crate) fn wave(t: f64) -> BodyPose {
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
pub(crate) fn walk(t: f64, standing: f64) -> LocalPose {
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
