//! `--follow-prompts` with a motion afterwards: the performer takes the poses the calibration
//! tool asks for and, at the tool's final prompt (or when its prompts stop), plays the motion
//! it was given (here a BVH clip): calibrate, then perform.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use flextrack_bvh::{SkeletonBvh, Units};
use flextrack_ipc::Ipc;
use flextrack_shared::body::BodyModel;
use flextrack_shared::payload::{CalibrationPrompt, Topics, prompt_state};
use flextrack_shared::pose::Gesture;
use flextrack_sim::follow::Reactions;
use flextrack_sim::performer::{Execution, Performer};
use flextrack_sim::{Emulator, Motion, SimConfig};
use rand::SeedableRng;
use std::net::Ipv4Addr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// A short clip: the performer crouching, written as BVH.
fn clip_file(name: &str) -> PathBuf {
    let body = BodyModel::from_height(1.75);
    let p = Performer::new(
        body.clone(),
        0.0,
        Execution::default(),
        rand_chacha::ChaCha8Rng::seed_from_u64(1),
    );
    p.push(0.0, p.crouch_to(0.4), 0.0, 0.0);
    let mut w = SkeletonBvh::new(&body, Units::Centimetres, 1.0 / 30.0);
    let mut file = w.hierarchy.clone();
    for i in 0..90 {
        let s = p.sample(i as f64 / 30.0);
        file.frames
            .push(w.frame_values(&s.pelvis_position, &s.world_from_segment));
    }
    let dir = std::env::temp_dir().join(format!("ft-sim-follow-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, file.to_text()).unwrap();
    path
}

fn start(tag: u8, after: Motion) -> (Emulator, Topics) {
    let pid = std::process::id();
    let topics = Topics::new(&format!("ft-sim-follow-{pid}-{tag}"));
    let cfg = SimConfig {
        nodes: 1,
        base_addr: Ipv4Addr::new(127, 110 + (pid % 40) as u8, tag, 1),
        port: 21000 + (pid % 20000) as u16,
        seed: Some(5),
        motion: Motion::Idle,
        after_calibration: after,
        ..SimConfig::default()
    };
    let emu = Emulator::start(&cfg).unwrap();
    (emu, topics)
}

fn prompt(seq: u64, pose: Gesture, state: u8) -> CalibrationPrompt {
    CalibrationPrompt {
        seq,
        pose: pose.id(),
        state,
        attempt: 1,
        steps: 2,
        ..CalibrationPrompt::default()
    }
}

/// Waits until the performer's label at a moment a little ahead starts with `what`.
fn wait_for(emu: &Emulator, what: &str) -> bool {
    let end = Instant::now() + Duration::from_secs(5);
    while Instant::now() < end {
        if emu
            .performer
            .activity_at(emu.now() + 0.3)
            .1
            .starts_with(what)
        {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

const QUICK: Reactions = Reactions {
    min_reaction_s: 0.05,
    max_reaction_s: 0.1,
    transition_s: 0.2,
    give_up_s: 60.0,
};

#[test]
fn the_clip_plays_when_the_calibration_is_done() {
    let path = clip_file("crouch.bvh");
    let (mut emu, topics) = start(1, Motion::Bvh(path.clone()));
    let ipc = Ipc::new(&topics, "test-tool").unwrap();
    let out = ipc.prompts_publisher().unwrap();
    emu.follow_prompts(&topics, QUICK).unwrap();
    out.send_copy(prompt(1, Gesture::TPose, prompt_state::WAITING))
        .unwrap();
    assert!(
        wait_for(&emu, Gesture::TPose.name()),
        "the performer takes the T-pose"
    );
    out.send_copy(prompt(2, Gesture::UpperLimbs, prompt_state::WAITING))
        .unwrap();
    assert!(wait_for(&emu, Gesture::UpperLimbs.name()));
    out.send_copy(prompt(3, Gesture::TPose, prompt_state::DONE))
        .unwrap();
    assert!(wait_for(&emu, "clip crouch.bvh"), "then plays the clip");
    emu.stop();
    if let Some(dir) = path_dir() {
        let _ = std::fs::remove_dir_all(dir);
    }
}

fn path_dir() -> Option<PathBuf> {
    Some(std::env::temp_dir().join(format!("ft-sim-follow-{}", std::process::id())))
}

#[test]
fn when_the_prompts_stop_the_performer_moves_on() {
    let (mut emu, topics) = start(2, "crouch".parse().unwrap());
    let ipc = Ipc::new(&topics, "test-tool").unwrap();
    let out = ipc.prompts_publisher().unwrap();
    emu.follow_prompts(
        &topics,
        Reactions {
            give_up_s: 0.5,
            ..QUICK
        },
    )
    .unwrap();
    out.send_copy(prompt(1, Gesture::TPose, prompt_state::WAITING))
        .unwrap();
    assert!(wait_for(&emu, Gesture::TPose.name()));
    // No more prompts: the tool is gone.
    assert!(wait_for(&emu, "crouch"));
    emu.stop();
}
