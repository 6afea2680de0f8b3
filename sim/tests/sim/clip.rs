//! BVH playback: joint naming families, root translation and the floor, playing in place.
//!
//! - `a_recorded_walk_plays_back_on_the_floor`: a planted-feet walk written as BVH (root
//!   channels absolute, root offset zero) plays back at the recorded pelvis heights and
//!   displacements, the feet on the floor, not a leg length above it.
//! - `every_naming_family_plays_the_same_motion`: the same motion with joints renamed to the
//!   Biovision (`LeftCollar`/`LeftShoulder`/`LeftElbow`/`LeftHip`...), Mixamo and Biped
//!   families gives the same poses, all 17 segments mapped.
//! - `a_clip_without_root_translation_plays_in_place`.
//! - `partial_files_say_what_is_missing`.
//! - `looping_walks_on`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use flextrack_bvh::{Bvh, Channel, JointNaming, SkeletonBvh, Units};
use flextrack_shared::body::{BodyModel, SEGMENT_COUNT, Segment};
use flextrack_shared::math::angle_between;
use flextrack_sim::clip::{Clip, ClipError};
use flextrack_sim::performer::{Activity, Execution, Performer, WorldPose};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn performer(height: f64) -> Performer {
    Performer::new(
        BodyModel::from_height(height),
        0.0,
        Execution::default(),
        ChaCha8Rng::seed_from_u64(3),
    )
}

/// A grounded walk of the performer (4 m, a left turn, 2 m) recorded as BVH at 60 Hz, and the
/// poses recorded.
fn recorded_walk(p: &Performer) -> (Bvh, Vec<WorldPose>) {
    let walk = p.walk_legs(&[(4.0, 90.0), (2.0, 0.0)]);
    let d = walk.duration().unwrap();
    p.push(0.0, walk, 0.0, 0.0);
    let mut w = SkeletonBvh::new(&p.body, Units::Centimetres, 1.0 / 60.0);
    let mut file = w.hierarchy.clone();
    let mut poses = Vec::new();
    for i in 0..(d * 60.0) as usize {
        let pose = p.sample(i as f64 / 60.0);
        file.frames
            .push(w.frame_values(&pose.pelvis_position, &pose.world_from_segment));
        poses.push(pose);
    }
    (Bvh::parse(&file.to_text()).unwrap(), poses)
}

#[test]
fn a_recorded_walk_plays_back_on_the_floor() {
    let p = performer(1.8);
    let (bvh, poses) = recorded_walk(&p);
    let clip = Clip::from_bvh(&bvh, "walk", &p.body).unwrap();
    assert!(!clip.in_place);
    assert!(clip.unmapped.is_empty());
    assert_eq!(clip.naming, JointNaming::Flextrack);
    let first = poses[0].pelvis_position;
    let mut worst: f64 = 0.0;
    for (i, pose) in poses.iter().enumerate() {
        let d = clip.frame_pelvis(i).unwrap();
        let want = pose.pelvis_position - first;
        worst = worst
            .max((d.x - want.x).abs())
            .max((d.y - want.y).abs())
            .max((d.z - pose.pelvis_position.z).abs());
    }
    // Centimetres with six decimals: far below a millimetre.
    assert!(worst < 1e-4, "pelvis off by {worst} m");

    // Played by the emulator's performer: the feet touch the floor and never go through it.
    let q = performer(1.8);
    q.push(0.0, Activity::Clip(std::sync::Arc::new(clip)), 0.0, 0.0);
    let mut lowest = f64::INFINITY;
    for i in 0..poses.len() {
        let w = q.sample(i as f64 / 60.0 + 1e-6);
        for f in &w.feet {
            lowest = lowest.min(f.toe.z).min(f.ankle.z);
        }
        assert!(!w.grounded);
    }
    assert!(lowest.abs() < 1e-3, "lowest foot point {lowest} m");
}

/// `bvh` with every joint renamed by `rename` (joints it leaves alone keep their name).
fn renamed(bvh: &Bvh, rename: &dyn Fn(&str) -> Option<String>) -> Bvh {
    let mut out = bvh.clone();
    for j in out.joints.iter_mut() {
        if let Some(n) = rename(&j.name) {
            j.name = n;
        }
    }
    Bvh::parse(&out.to_text()).unwrap()
}

fn biovision_name(s: &str) -> Option<String> {
    Some(
        match s {
            "Pelvis" => "Hips",
            "Sternum" => "Chest",
            "Head" => "Head",
            "LeftShoulder" => "LeftCollar",
            "LeftUpperArm" => "LeftShoulder",
            "LeftForearm" => "LeftElbow",
            "LeftHand" => "LeftWrist",
            "RightShoulder" => "RightCollar",
            "RightUpperArm" => "RightShoulder",
            "RightForearm" => "RightElbow",
            "RightHand" => "RightWrist",
            "LeftUpperLeg" => "LeftHip",
            "LeftLowerLeg" => "LeftKnee",
            "LeftFoot" => "LeftAnkle",
            "RightUpperLeg" => "RightHip",
            "RightLowerLeg" => "RightKnee",
            "RightFoot" => "RightAnkle",
            _ => return None,
        }
        .to_owned(),
    )
}

fn mixamo_name(s: &str) -> Option<String> {
    let n = match s {
        "Pelvis" => "Hips",
        "Sternum" => "Spine2",
        "Head" => "Head",
        "LeftShoulder" => "LeftShoulder",
        "LeftUpperArm" => "LeftArm",
        "LeftForearm" => "LeftForeArm",
        "LeftHand" => "LeftHand",
        "RightShoulder" => "RightShoulder",
        "RightUpperArm" => "RightArm",
        "RightForearm" => "RightForeArm",
        "RightHand" => "RightHand",
        "LeftUpperLeg" => "LeftUpLeg",
        "LeftLowerLeg" => "LeftLeg",
        "LeftFoot" => "LeftFoot",
        "RightUpperLeg" => "RightUpLeg",
        "RightLowerLeg" => "RightLeg",
        "RightFoot" => "RightFoot",
        _ => return None,
    };
    Some(format!("mixamorig:{n}"))
}

fn biped_name(s: &str) -> Option<String> {
    let n = match s {
        "Pelvis" => "Pelvis",
        "Sternum" => "Spine2",
        "Head" => "Head",
        "LeftShoulder" => "L Clavicle",
        "LeftUpperArm" => "L UpperArm",
        "LeftForearm" => "L Forearm",
        "LeftHand" => "L Hand",
        "RightShoulder" => "R Clavicle",
        "RightUpperArm" => "R UpperArm",
        "RightForearm" => "R Forearm",
        "RightHand" => "R Hand",
        "LeftUpperLeg" => "L Thigh",
        "LeftLowerLeg" => "L Calf",
        "LeftFoot" => "L Foot",
        "RightUpperLeg" => "R Thigh",
        "RightLowerLeg" => "R Calf",
        "RightFoot" => "R Foot",
        _ => return None,
    };
    Some(format!("Bip01 {n}"))
}

#[test]
fn every_naming_family_plays_the_same_motion() {
    let p = performer(1.7);
    let (bvh, _) = recorded_walk(&p);
    let ours = Clip::from_bvh(&bvh, "ours", &p.body).unwrap();
    for (family, rename, naming) in [
        (
            "biovision",
            &biovision_name as &dyn Fn(&str) -> Option<String>,
            JointNaming::Biovision,
        ),
        ("mixamo", &mixamo_name, JointNaming::Mixamo),
        ("biped", &biped_name, JointNaming::Biped),
    ] {
        let file = renamed(&bvh, rename);
        let clip = Clip::from_bvh(&file, family, &p.body).unwrap();
        assert!(clip.unmapped.is_empty(), "{family}: {:?}", clip.unmapped);
        assert_eq!(clip.naming, naming, "{family}");
        for i in (0..clip.frame_count()).step_by(7) {
            let (a, b) = (ours.frame_pose(i).unwrap(), clip.frame_pose(i).unwrap());
            for s in 0..SEGMENT_COUNT {
                let e = angle_between(&a.0[s], &b.0[s]).to_degrees();
                assert!(e < 1e-6, "{family} frame {i} {}: {e} deg", Segment::ALL[s]);
            }
            assert!((ours.frame_pelvis(i).unwrap() - clip.frame_pelvis(i).unwrap()).norm() < 1e-9);
        }
    }
}

#[test]
fn a_clip_without_root_translation_plays_in_place() {
    let p = performer(1.75);
    let (bvh, _) = recorded_walk(&p);
    // Drop the root's three position channels (and their values).
    let mut file = bvh.clone();
    let root = &mut file.joints[0];
    assert_eq!(root.channels[0], Channel::Xposition);
    root.channels.drain(0..3);
    for j in file.joints.iter_mut().skip(1) {
        j.first_channel -= 3;
    }
    for f in file.frames.iter_mut() {
        f.drain(0..3);
    }
    let file = Bvh::parse(&file.to_text()).unwrap();
    let clip = Clip::from_bvh(&file, "in place", &p.body).unwrap();
    assert!(clip.in_place);
    for i in 0..clip.frame_count() {
        let d = clip.frame_pelvis(i).unwrap();
        assert!(d.x == 0.0 && d.y == 0.0, "frame {i} moves: {d}");
        // The lowest point of every frame is on the floor.
        let pose = clip.frame_pose(i).unwrap();
        let fk = p
            .body
            .forward_kinematics(&nalgebra::Point3::new(0.0, 0.0, d.z), &pose.0);
        let low = fk
            .origins
            .iter()
            .chain(fk.tips.iter())
            .map(|p| p.z)
            .fold(f64::INFINITY, f64::min);
        assert!(low.abs() < 1e-9, "frame {i}: lowest {low}");
    }
}

#[test]
fn partial_files_say_what_is_missing() {
    let p = performer(1.75);
    let (bvh, _) = recorded_walk(&p);
    // No arms at all: they follow the trunk, and the clip says which segments those are.
    let arms = |s: &str| s.contains("Arm") || s.contains("Forearm") || s.contains("Hand");
    let file = renamed(&bvh, &|s: &str| arms(s).then(|| format!("Prop{}", s.len())));
    let clip = Clip::from_bvh(&file, "no arms", &p.body).unwrap();
    assert_eq!(
        clip.unmapped,
        vec![
            Segment::LeftUpperArm,
            Segment::LeftForearm,
            Segment::LeftHand,
            Segment::RightUpperArm,
            Segment::RightForearm,
            Segment::RightHand
        ]
    );
    // No legs: refused, naming the legs.
    let file = renamed(&bvh, &|s: &str| {
        s.contains("Leg").then(|| format!("Thing{}", s.len()))
    });
    let err = Clip::from_bvh(&file, "no legs", &p.body).unwrap_err();
    assert!(matches!(err, ClipError::MissingLegs(_)), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("LeftUpperLeg") && msg.contains("RightLowerLeg"),
        "{msg}"
    );
    // No pelvis: refused.
    let file = renamed(&bvh, &|s: &str| (s == "Pelvis").then(|| "Body".to_owned()));
    assert!(matches!(
        Clip::from_bvh(&file, "no pelvis", &p.body),
        Err(ClipError::NoPelvis)
    ));
}

#[test]
fn looping_walks_on() {
    let p = performer(1.75);
    let (bvh, poses) = recorded_walk(&p);
    let clip = std::sync::Arc::new(Clip::from_bvh(&bvh, "walk", &p.body).unwrap());
    let q = performer(1.75);
    q.push(0.0, Activity::Clip(clip.clone()), 0.0, 0.0);
    let n = clip.frame_count();
    let t = |i: usize| i as f64 * clip.frame_time + 1e-9;
    // The second pass starts where the first ended, turned by the first pass's turn (90 deg).
    let end_first = q.sample(t(n - 1)).pelvis_position;
    let start_second = q.sample(t(n)).pelvis_position;
    assert!(
        (end_first - start_second).norm() < 0.05,
        "{end_first} vs {start_second}"
    );
    let walked = poses.last().unwrap().pelvis_position - poses[0].pelvis_position;
    let second = q.sample(t(2 * n - 1)).pelvis_position - start_second;
    assert!((walked.norm() - second.norm()).abs() < 0.01);
    assert!(
        walked.dot(&second).abs() < 0.2 * walked.norm_squared(),
        "turned"
    );
}

#[test]
fn the_loop_seam_never_swings_a_segment_through_a_big_angle() {
    use flextrack_shared::math::angle_between;
    // A clip that ends facing another way than it starts: a quarter turn over its frames.
    let body = flextrack_shared::body::BodyModel::from_height(1.75);
    let mut w =
        flextrack_bvh::SkeletonBvh::new(&body, flextrack_bvh::Units::Centimetres, 1.0 / 60.0);
    let mut file = w.hierarchy.clone();
    let pelvis = body.standing_pelvis_position();
    for i in 0..60 {
        let r =
            flextrack_shared::math::yaw_rotation(f64::from(i) / 60.0 * std::f64::consts::FRAC_PI_2);
        let world = [r; flextrack_shared::body::SEGMENT_COUNT];
        file.frames.push(w.frame_values(&pelvis, &world));
    }
    let bvh = flextrack_bvh::Bvh::parse(&file.to_text()).expect("parses");
    let clip = flextrack_sim::clip::Clip::from_bvh(&bvh, "quarter", &body).expect("a clip");
    let p = flextrack_sim::performer::Performer::new(
        body.clone(),
        0.0,
        flextrack_sim::performer::Execution::default(),
        rand_chacha::ChaCha8Rng::seed_from_u64(1),
    );
    p.push(
        0.0,
        flextrack_sim::performer::Activity::Clip(std::sync::Arc::new(clip)),
        0.0,
        0.0,
    );
    let mut prev = p.sample(0.0).world_from_segment;
    let mut t = 0.001;
    while t < 2.5 {
        let now = p.sample(t).world_from_segment;
        for (a, b) in prev.iter().zip(&now) {
            // A quarter turn a second: at most a fraction of a degree per millisecond.
            assert!(
                angle_between(a, b).to_degrees() < 2.0,
                "a jump at t = {t:.3}"
            );
        }
        prev = now;
        t += 0.001;
    }
}
