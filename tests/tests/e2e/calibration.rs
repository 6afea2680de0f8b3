//! The calibration end to end (issue 4): emulator with a prompt-following performer, the
//! service, and `flextrack-calib run --auto` in-process.
//!
//! - `calibration_binds_every_node_and_drives_the_skeleton`: bindings equal the emulator's hidden
//!   truth, the service accepts the calibration, and its skeleton frames follow the performer.
//! - `binding_from_a_walk_binds_every_node_and_drives_the_skeleton`: the same with
//!   `--from-motion` (a walk, the T-pose, and only the gestures the walk leaves open).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use flextrack_calib::live::{RunConfig, run};
use flextrack_calib::model::Model;
use flextrack_ipc::Ipc;
use flextrack_shared::body::Segment;
use flextrack_shared::math::{angle_between, quat_from_wxyz_f32};
use flextrack_sim::follow::Reactions;
use flextrack_tests::{InProcessService, emulator_time, unique};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

#[test]
fn calibration_binds_every_node_and_drives_the_skeleton() {
    end_to_end("calib-e2e", false);
}

/// Binding from motion (issue 15): the performer walks when asked, then holds the T-pose and
/// the one gesture that tells the shoulders apart; the bindings are the truth.
#[test]
fn binding_from_a_walk_binds_every_node_and_drives_the_skeleton() {
    end_to_end("calib-walk", true);
}

fn end_to_end(name: &str, from_motion: bool) {
    let u = unique(name);
    // A fixed seed, so that a failure is reproducible; FLEXTRACK_TEST_SEED=N tries another.
    let seed: u64 = std::env::var("FLEXTRACK_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(424_242);
    eprintln!("emulator seed {seed} (set FLEXTRACK_TEST_SEED to change it)");
    let mut emu = flextrack_sim::Emulator::start(&flextrack_sim::SimConfig {
        motion: flextrack_sim::Motion::Idle,
        seed: Some(seed),
        // The walk reads where the nodes sit from their accelerations (frame 0x51).
        frames: if from_motion {
            vec![
                flextrack_shared::wire::FrameType::Acceleration,
                flextrack_shared::wire::FrameType::Quaternion,
            ]
        } else {
            vec![flextrack_shared::wire::FrameType::Quaternion]
        },
        ..u.sim(17)
    })
    .unwrap();
    emu.follow_prompts(&u.topics, Reactions::default()).unwrap();
    let _svc = InProcessService::start(u.service());
    let dir = std::env::temp_dir().join(format!("ft-{name}-{}-{seed}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("calibration.json");
    let cfg = RunConfig {
        auto: true,
        pose_timeout: Duration::from_secs(30),
        wait_nodes: Duration::from_secs(10),
        from_motion: from_motion.then(|| flextrack_calib::live::MotionRun {
            model: flextrack_calib::walk::MotionModel::default_model().unwrap(),
            walk: Duration::from_secs(12),
            six_axis: false,
        }),
        ..RunConfig::new(
            u.topics.clone(),
            Segment::ALL.to_vec(),
            Model::default_model().unwrap(),
            emu.truth.body_height_m,
            out.clone(),
        )
    };
    let result = run(&cfg, &AtomicBool::new(false)).unwrap();
    eprintln!("calibration took {:.1} s", result.wall_time.as_secs_f64());

    // The bindings are the hidden truth.
    let written = flextrack_shared::calibration::Calibration::from_json(
        &std::fs::read_to_string(&out).unwrap(),
    )
    .unwrap();
    assert_eq!(written.bindings().len(), 17);
    for (b, r) in written.bindings().iter().zip(result.calibration.bindings()) {
        assert_eq!((b.node, b.segment), (r.node, r.segment));
        assert!(angle_between(&b.segment_from_sensor, &r.segment_from_sensor) < 1e-6);
        assert_eq!(
            Some(b.segment),
            emu.truth.segment_of(&b.node.to_string()),
            "node {}",
            b.node
        );
    }
    assert_eq!(result.accepted, Some(true), "{:?}", result.service_answer);

    // The skeleton follows the performer within a few degrees. After the calibration the
    // performer walks; then it holds a pose unlike the T-pose (no timing error in the
    // comparison: what is measured is the binding and strapping).
    let ipc = Ipc::new(&u.topics, "test").unwrap();
    let sub = ipc.skeleton_subscriber().unwrap();
    std::thread::sleep(Duration::from_millis(2000));
    let p = &emu.performer;
    p.push(
        emu.now(),
        p.hold(flextrack_shared::pose::Gesture::LeftLeg),
        0.8,
        0.3,
    );
    std::thread::sleep(Duration::from_millis(2000));
    while sub.try_receive().unwrap().is_some() {}
    let end = Instant::now() + Duration::from_millis(500);
    let mut frames = Vec::new();
    while Instant::now() < end {
        sub.receive_all(Duration::from_millis(20), &mut frames)
            .unwrap();
    }
    let f = frames
        .last()
        .expect("skeleton frames after the calibration");
    let t_frame = emulator_time(&emu, f.time_ns);
    let mut errors = Vec::new();
    for seg in Segment::ALL {
        let p = f.segment(seg);
        assert_eq!(p.valid, 1);
        let truth = emu
            .performer
            .sample(t_frame - p.data_age_us as f64 / 1e6)
            .world_from_segment[seg.index()];
        errors.push((
            seg,
            angle_between(&quat_from_wxyz_f32(p.orientation_wxyz), &truth).to_degrees(),
        ));
    }
    let mean = errors.iter().map(|e| e.1).sum::<f64>() / errors.len() as f64;
    eprintln!("segment errors (deg): {errors:?}");
    // What remains is the subject's own T-pose error (each joint a few degrees off the ideal
    // T-pose, accumulating along the limbs) and the heading estimate: a few degrees. A wrong
    // strapping or binding is tens of degrees off.
    assert!(mean < 8.0, "mean error {mean:.1} deg: {errors:?}");
    assert!(errors.iter().all(|e| e.1 < 20.0), "{errors:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn without_a_service_the_tool_says_so_and_how_to_start_one() {
    let u = unique("calib-noservice");
    let cfg = RunConfig {
        auto: true,
        pose_timeout: Duration::from_secs(30),
        wait_nodes: Duration::from_secs(20),
        from_motion: None,
        ..RunConfig::new(
            u.topics.clone(),
            Segment::ALL.to_vec(),
            Model::default_model().unwrap(),
            1.75,
            std::env::temp_dir().join(format!("ft-noservice-{}.json", std::process::id())),
        )
    };
    let started = Instant::now();
    let e = run(&cfg, &AtomicBool::new(false)).expect_err("no service: no calibration");
    let text = e.to_string();
    assert!(text.contains("no flextrack-service runs"), "{text}");
    assert!(text.contains(u.topics.prefix()), "{text}");
    assert!(
        started.elapsed() < Duration::from_secs(15),
        "said so before the node wait ran out"
    );
    assert!(!cfg.out.exists(), "nothing written");
}

/// Two actors (issue 30): both walk at once when asked, each on their own path; the walk
/// splits the 34 nodes into actors, binds each actor on their own, then both hold the T-pose
/// (and any gesture the walk left) together. Every node's (actor, segment) is the truth, and
/// each actor's skeleton, on their own topic, follows their performer.
#[test]
fn two_actors_from_one_walk_are_each_bound_and_tracked() {
    let u = unique("calib-actors");
    let seed: u64 = std::env::var("FLEXTRACK_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(424_242);
    let mut emu = flextrack_sim::Emulator::start(&flextrack_sim::SimConfig {
        motion: flextrack_sim::Motion::Idle,
        seed: Some(seed),
        actors: 2,
        frames: vec![
            flextrack_shared::wire::FrameType::Acceleration,
            flextrack_shared::wire::FrameType::Quaternion,
        ],
        ..u.sim(17)
    })
    .unwrap();
    emu.follow_prompts(&u.topics, Reactions::default()).unwrap();
    let _svc = InProcessService::start(u.service());
    let dir = std::env::temp_dir().join(format!("ft-actors-{}-{seed}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("calibration.json");
    let heights: Vec<f64> = emu.truth.actors.iter().map(|a| a.body_height_m).collect();
    assert_eq!(heights.len(), 2);
    let cfg = RunConfig {
        auto: true,
        pose_timeout: Duration::from_secs(30),
        wait_nodes: Duration::from_secs(10),
        from_motion: Some(flextrack_calib::live::MotionRun {
            model: flextrack_calib::walk::MotionModel::default_model().unwrap(),
            walk: Duration::from_secs(15),
            six_axis: false,
        }),
        actors: heights
            .iter()
            .map(|h| flextrack_calib::live::ActorPlan {
                segments: Segment::ALL.to_vec(),
                height_m: *h,
            })
            .collect(),
        ..RunConfig::new(
            u.topics.clone(),
            Segment::ALL.to_vec(),
            Model::default_model().unwrap(),
            heights[0],
            out.clone(),
        )
    };
    let result = run(&cfg, &AtomicBool::new(false)).unwrap();
    eprintln!(
        "two actors calibrated in {:.1} s",
        result.wall_time.as_secs_f64()
    );
    let written = flextrack_shared::calibration::Calibration::from_json(
        &std::fs::read_to_string(&out).unwrap(),
    )
    .unwrap();
    assert_eq!(written.bindings().len(), 34);
    assert_eq!(written.actors().len(), 2);
    assert_every_binding_is_the_truth(&emu, &written);
    for (a, h) in heights.iter().enumerate() {
        assert!((written.actors()[a].body_height_m - h).abs() < 1e-9);
    }
    assert_eq!(result.accepted, Some(true), "{:?}", result.service_answer);

    // Each actor's frames on their own topic, each following their own performer.
    each_actor_follows_their_performer(&emu, &u.topics, &[&Segment::ALL, &Segment::ALL], 2500);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Two actors with the poses (issue 30), a mixed set: actor 0 wears the full set (17 nodes),
/// actor 1 the upper body (11). Everybody at rest; then actor 0 turns to face the other way,
/// takes the T-pose and the gestures while actor 1 stands still; back at rest; then actor 1.
/// Every node's (actor, segment) is the truth, each actor's skeleton follows their performer,
/// and actor 1's lower body is not worn.
#[test]
fn two_actors_with_the_poses_one_after_another_a_mixed_set() {
    let u = unique("calib-actor-poses");
    let seed: u64 = std::env::var("FLEXTRACK_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(515_151);
    let mut emu = flextrack_sim::Emulator::start(&flextrack_sim::SimConfig {
        motion: flextrack_sim::Motion::Idle,
        seed: Some(seed),
        actors: 2,
        actor_segments: vec![Segment::ALL.to_vec(), Segment::UPPER.to_vec()],
        ..u.sim(17)
    })
    .unwrap();
    emu.follow_prompts(&u.topics, Reactions::default()).unwrap();
    let _svc = InProcessService::start(u.service());
    let dir = std::env::temp_dir().join(format!("ft-actor-poses-{}-{seed}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("calibration.json");
    let heights: Vec<f64> = emu.truth.actors.iter().map(|a| a.body_height_m).collect();
    let wears = [Segment::ALL.to_vec(), Segment::UPPER.to_vec()];
    let cfg = RunConfig {
        auto: true,
        pose_timeout: Duration::from_secs(30),
        wait_nodes: Duration::from_secs(10),
        actors: heights
            .iter()
            .zip(&wears)
            .map(|(h, s)| flextrack_calib::live::ActorPlan {
                segments: s.clone(),
                height_m: *h,
            })
            .collect(),
        ..RunConfig::new(
            u.topics.clone(),
            Segment::ALL.to_vec(),
            Model::default_model().unwrap(),
            heights[0],
            out.clone(),
        )
    };
    let result = run(&cfg, &AtomicBool::new(false)).unwrap();
    eprintln!(
        "two actors calibrated with the poses in {:.1} s ({} repeats)",
        result.wall_time.as_secs_f64(),
        result.repeats
    );
    let written = flextrack_shared::calibration::Calibration::from_json(
        &std::fs::read_to_string(&out).unwrap(),
    )
    .unwrap();
    assert_eq!(written.bindings().len(), 28);
    assert_eq!(written.actors().len(), 2);
    assert_every_binding_is_the_truth(&emu, &written);
    assert_eq!(result.accepted, Some(true), "{:?}", result.service_answer);

    each_actor_follows_their_performer(&emu, &u.topics, &[&wears[0], &wears[1]], 1500);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every binding of `written` is its node's (actor, segment) in the emulator's truth.
fn assert_every_binding_is_the_truth(
    emu: &flextrack_sim::Emulator,
    written: &flextrack_shared::calibration::Calibration,
) {
    for b in written.bindings() {
        let t = emu
            .truth
            .nodes
            .iter()
            .find(|n| n.address == b.node.to_string())
            .unwrap();
        assert_eq!(
            (usize::from(b.actor), b.segment),
            (t.actor, t.segment),
            "node {}",
            b.node
        );
    }
}

/// After `settle_ms`, each actor's newest frame, on their own topic, follows their performer
/// on every segment they wear (mean within 10 deg, each within 20), and marks the segments
/// they do not wear as not valid.
fn each_actor_follows_their_performer(
    emu: &flextrack_sim::Emulator,
    topics: &flextrack_shared::payload::Topics,
    wears: &[&[Segment]],
    settle_ms: u64,
) {
    let ipc = Ipc::new(topics, "test").unwrap();
    let subs: Vec<_> = (0..wears.len() as u8)
        .map(|a| ipc.skeleton_subscriber_of(a).unwrap())
        .collect();
    std::thread::sleep(Duration::from_millis(settle_ms));
    for s in &subs {
        while s.try_receive().unwrap().is_some() {}
    }
    std::thread::sleep(Duration::from_millis(300));
    for (a, s) in subs.iter().enumerate() {
        let mut frames = Vec::new();
        s.receive_all(Duration::from_millis(200), &mut frames)
            .unwrap();
        let f = frames.last().expect("frames of every actor");
        assert_eq!(usize::from(f.actor), a);
        let mut errors = Vec::new();
        for seg in Segment::ALL {
            if !wears[a].contains(&seg) {
                assert_eq!(f.segment(seg).valid, 0, "actor {a}: {seg:?} is not worn");
                continue;
            }
            assert_eq!(f.segment(seg).valid, 1);
            // Within 5 ms of the frame's instant: what is checked is the binding and
            // strapping (tens of degrees off when wrong), not the latency of a loaded machine.
            errors.push(flextrack_tests::degrees_from(
                emu,
                &emu.performers[a],
                f,
                seg,
                5,
            ));
        }
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        eprintln!("actor {a}: segment errors (deg) {errors:.1?}");
        assert!(
            mean < 10.0,
            "actor {a}: mean error {mean:.1} deg: {errors:?}"
        );
        assert!(errors.iter().all(|e| *e < 20.0), "actor {a}: {errors:?}");
    }
}
