//! `flextrack-calib reset` end to end (issue #13): emulator and service in-process, a
//! calibration in force that is wrong (heading 20 deg off, several straps off by 20 deg of yaw
//! and 8 deg of tilt), the performer holding the pose; the reset must give back the emulator's
//! hidden strapping and heading within a couple of degrees, well under 3 s.
//!
//! - `a_reset_in_the_i_pose_restores_strapping_and_heading`: the performer already holds the
//!   I-pose (arms down).
//! - `a_prompt_following_performer_takes_the_t_pose_for_a_reset`: the performer stands idle
//!   and takes the T-pose when the reset's prompt asks for it.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use flextrack_calib::reset::{ResetConfig, ResetPose, reset};
use flextrack_ipc::Ipc;
use flextrack_shared::body::Segment;
use flextrack_shared::calibration::{Calibration, NodeBinding};
use flextrack_shared::math::angle_between;
use flextrack_shared::pose::{Gesture, rot_x, rot_z};
use flextrack_sim::performer::Execution;
use flextrack_sim::{Motion, Truth};
use flextrack_tests::Rig;
use std::collections::HashSet;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

fn wrap_deg(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

/// The truth, spoiled: the heading 20 deg off, and the straps of the head, hands, feet, left
/// upper arm, right forearm and left shank turned by 20 deg (either way) and tilted by 8.
fn wrong_calibration(truth: &Truth) -> Calibration {
    let good = truth.calibration();
    let spoiled = [
        (Segment::Head, 20.0),
        (Segment::LeftHand, -20.0),
        (Segment::RightHand, 20.0),
        (Segment::LeftFoot, 20.0),
        (Segment::RightFoot, -20.0),
        (Segment::LeftUpperArm, 20.0),
        (Segment::RightForearm, -20.0),
        (Segment::LeftLowerLeg, 20.0),
    ];
    let bindings = good
        .bindings()
        .iter()
        .map(|b| {
            let error = spoiled
                .iter()
                .find(|(s, _)| *s == b.segment)
                .map_or(flextrack_shared::math::Rotation::identity(), |(_, yaw)| {
                    rot_z(*yaw) * rot_x(8.0)
                });
            NodeBinding {
                segment_from_sensor: error * b.segment_from_sensor,
                ..*b
            }
        })
        .collect();
    Calibration::new(
        7,
        good.body_height_m(),
        wrap_deg(good.heading_deg() + 20.0),
        "spoiled",
        bindings,
    )
    .unwrap()
}

/// Starts the rig, waits for every node to stream, puts the wrong calibration in force.
fn rig(tag: &str, motion: Motion, seed: u64) -> (Rig, Ipc) {
    let rig = Rig::start(tag, 17, |c| {
        c.motion = motion;
        c.seed = Some(seed);
        // The performer holds the nominal pose (no per-execution variation): what is measured
        // is the reset, not the subject.
        c.execution = Execution {
            shape_sd_deg: 0.0,
            joint_sd_deg: 0.0,
            ..Execution::default()
        };
    });
    let ipc = Ipc::new(&rig.unique.topics, "test").unwrap();
    let samples = ipc.node_samples_subscriber().unwrap();
    let mut seen = HashSet::new();
    let end = Instant::now() + Duration::from_secs(20);
    let mut batches = Vec::new();
    while seen.len() < 17 && Instant::now() < end {
        batches.clear();
        samples
            .receive_all(Duration::from_millis(50), &mut batches)
            .unwrap();
        for b in &batches {
            for s in b.as_slice() {
                seen.insert(s.addr);
            }
        }
    }
    assert_eq!(seen.len(), 17, "every node streams");
    let wrong = wrong_calibration(&rig.emulator.truth);
    let r = ipc
        .send_calibration(&wrong.to_request(), Duration::from_secs(2))
        .unwrap()
        .answered()
        .expect("the service answers");
    assert_eq!(r.accepted, 1, "{}", r.reason());
    (rig, ipc)
}

/// The reset's calibration against the emulator's truth: (heading error, worst strapping
/// error, mean strapping error), degrees.
fn compare(truth: &Truth, cal: &Calibration) -> (f64, f64, f64) {
    let good = truth.calibration();
    assert_eq!(cal.bindings().len(), good.bindings().len());
    let mut errors = Vec::new();
    for b in cal.bindings() {
        let t = good.binding_of(b.node).expect("a bound node of the truth");
        assert_eq!(b.segment, t.segment, "binding kept for {}", b.node);
        errors.push(angle_between(&b.segment_from_sensor, &t.segment_from_sensor).to_degrees());
    }
    let worst = errors.iter().copied().fold(0.0, f64::max);
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    (wrap_deg(cal.heading_deg() - truth.heading_deg), worst, mean)
}

/// The calibration the service republishes now.
fn in_force(ipc: &Ipc) -> Calibration {
    let sub = ipc.calibration_current_subscriber().unwrap();
    let end = Instant::now() + Duration::from_secs(2);
    let mut got = Vec::new();
    while got.is_empty() && Instant::now() < end {
        sub.receive_all(Duration::from_millis(20), &mut got)
            .unwrap();
    }
    Calibration::from_request(got.last().expect("a calibration in force")).unwrap()
}

#[test]
fn a_reset_in_the_i_pose_restores_strapping_and_heading() {
    let (rig, ipc) = rig("reset-i", Motion::Hold(Gesture::ArmsDown), 31_337);
    // The hold blends in from 0.5 s to 1.5 s after the emulator's start.
    while rig.emulator.now() < 2.0 {
        std::thread::sleep(Duration::from_millis(50));
    }
    let before = compare(&rig.emulator.truth, &in_force(&ipc));
    let cfg = ResetConfig::new(rig.unique.topics.clone(), ResetPose::I);
    let started = Instant::now();
    let r = reset(&cfg, &AtomicBool::new(false)).unwrap();
    let took = started.elapsed();
    assert_eq!(r.accepted, Some(true), "{:?}", r.service_answer);
    let (heading, worst, mean) = compare(&rig.emulator.truth, &r.realignment.calibration);
    eprintln!(
        "I-pose reset in {:.2} s (capture {:.2} s): heading error {heading:+.2} deg (was \
         {:+.1}), strapping error worst {worst:.2} mean {mean:.2} deg (was worst {:.1})",
        took.as_secs_f64(),
        r.capture_time.as_secs_f64(),
        before.0,
        before.1
    );
    assert!(took < Duration::from_millis(2500), "{took:?}");
    assert!(heading.abs() < 2.0, "heading {heading}");
    assert!(worst < 2.0, "strapping {worst}");
    // The service has it in force.
    let now = in_force(&ipc);
    assert_eq!(Some(now.created_unix_ms()), r.service_id);
    assert!((now.heading_deg() - r.realignment.heading_deg).abs() < 1e-3);
    assert_eq!(now.model_id(), "spoiled", "the model id is kept");
}

#[test]
fn a_prompt_following_performer_takes_the_t_pose_for_a_reset() {
    let (mut rig, ipc) = rig("reset-t", Motion::Idle, 4_242);
    rig.emulator
        .follow_prompts(
            &rig.unique.topics,
            flextrack_sim::follow::Reactions::default(),
        )
        .unwrap();
    // The performer reacts 0.5-1.5 s after the prompt and takes 0.9 s into the pose.
    let cfg = ResetConfig {
        timeout: Duration::from_secs(8),
        ..ResetConfig::new(rig.unique.topics.clone(), ResetPose::T)
    };
    let r = reset(&cfg, &AtomicBool::new(false)).unwrap();
    assert_eq!(r.accepted, Some(true), "{:?}", r.service_answer);
    let (heading, worst, mean) = compare(&rig.emulator.truth, &r.realignment.calibration);
    eprintln!(
        "T-pose reset with a prompt-following performer in {:.2} s (capture done at {:.2} s): \
         heading error {heading:+.2} deg, strapping error worst {worst:.2} mean {mean:.2} deg",
        r.wall_time.as_secs_f64(),
        r.capture_time.as_secs_f64()
    );
    assert!(heading.abs() < 2.0, "heading {heading}");
    assert!(worst < 2.0, "strapping {worst}");
    assert_eq!(
        in_force(&ipc).heading_deg() as f32,
        r.realignment.heading_deg as f32
    );
}

#[test]
fn without_a_service_the_reset_says_so_and_changes_nothing() {
    let u = flextrack_tests::unique("reset-noservice");
    let started = Instant::now();
    let e = reset(
        &ResetConfig::new(u.topics.clone(), ResetPose::I),
        &AtomicBool::new(false),
    )
    .expect_err("no service: no reset");
    let text = e.to_string();
    assert!(text.contains("no flextrack-service runs"), "{text}");
    assert!(text.contains(u.topics.prefix()), "{text}");
    assert!(
        started.elapsed() < Duration::from_secs(2),
        "said so at once"
    );
}
