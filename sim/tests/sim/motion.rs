//! The grounded motions of the virtual performer, checked against their own truth (no network).
//!
//! - `walking_a_path_keeps_the_stance_foot_still`: 100 m with turns; a foot in contact moves
//!   less than 1 mm, stays on the floor, nothing goes below it, one foot is always down.
//! - `sessions_from_seeds_are_consistent_and_reproducible`: the 10-minute benchmark session.
//! - `crouch_keeps_both_feet_down_and_lowers_the_pelvis_by_its_depth`.
//! - `jump_has_a_ballistic_flight`: both feet off the floor, the emulated accelerometers read
//!   about 0 g mid-flight and 1 g standing.
//! - `sitting_puts_the_thighs_horizontal`.
//! - `turning_on_the_spot_steps_round`.
//! - `scripts_join_without_a_jump_and_loop`.
//! - `the_truth_is_forward_kinematics_of_the_pose`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use flextrack_shared::body::{BodyModel, Segment};
use flextrack_shared::math::{Rotation, heading_of};
use flextrack_shared::wire::{Baud, FrameType, OutputRate};
use flextrack_sim::node::{Node, NodeSpec, Presence, SensorModel};
use flextrack_sim::performer::{Activity, Execution, LEFT, Performer, RIGHT, WorldPose};
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::net::{Ipv4Addr, SocketAddrV4};
use std::sync::Arc;

fn performer(height: f64) -> Performer {
    Performer::new(
        BodyModel::from_height(height),
        0.4,
        Execution::default(),
        ChaCha8Rng::seed_from_u64(7),
    )
}

/// What the truth says about the feet over a stretch of time.
#[derive(Debug, Default)]
struct Feet {
    /// Largest movement of a toe from where its contact began, metres.
    skate: f64,
    /// Largest height of a toe in contact above or below the floor.
    off_floor: f64,
    /// Lowest toe or ankle, any time.
    lowest: f64,
    /// Samples with no foot in contact, and with both.
    airborne: usize,
    double: usize,
    samples: usize,
    /// Largest pelvis displacement between two samples.
    largest_step: f64,
    /// Horizontal distance the pelvis travelled.
    travelled: f64,
    /// Every sample was grounded.
    grounded: bool,
}

fn feet(p: &Performer, t0: f64, t1: f64, hz: f64) -> Feet {
    let mut f = Feet {
        lowest: f64::INFINITY,
        grounded: true,
        ..Feet::default()
    };
    let mut anchor: [Option<Point3<f64>>; 2] = [None, None];
    let mut prev: Option<Point3<f64>> = None;
    let n = ((t1 - t0) * hz) as usize;
    for i in 0..=n {
        let t = t0 + i as f64 / hz;
        let w = p.sample(t);
        f.samples += 1;
        f.grounded &= w.grounded;
        for side in [LEFT, RIGHT] {
            let foot = &w.feet[side];
            f.lowest = f.lowest.min(foot.toe.z).min(foot.ankle.z);
            if foot.contact {
                let a = *anchor[side].get_or_insert(foot.toe);
                f.skate = f.skate.max((foot.toe - a).norm());
                f.off_floor = f.off_floor.max(foot.toe.z.abs());
            } else {
                anchor[side] = None;
            }
        }
        match (w.feet[0].contact, w.feet[1].contact) {
            (false, false) => f.airborne += 1,
            (true, true) => f.double += 1,
            _ => {}
        }
        if let Some(q) = prev {
            let d = w.pelvis_position - q;
            f.largest_step = f.largest_step.max(d.norm());
            f.travelled += (d.x * d.x + d.y * d.y).sqrt();
        }
        prev = Some(w.pelvis_position);
    }
    f
}

/// Every leg's hip-to-ankle distance is within the leg's length.
fn legs_within_reach(p: &Performer, w: &WorldPose) -> bool {
    let fk = p
        .body
        .forward_kinematics(&w.pelvis_position, &w.world_from_segment);
    let reach = p.body.length(Segment::LeftUpperLeg) + p.body.length(Segment::LeftLowerLeg);
    [
        (Segment::LeftUpperLeg, Segment::LeftFoot),
        (Segment::RightUpperLeg, Segment::RightFoot),
    ]
    .iter()
    .all(|(h, a)| (fk.origins[h.index()] - fk.origins[a.index()]).norm() <= reach + 1e-9)
}

#[test]
fn walking_a_path_keeps_the_stance_foot_still() {
    for height in [1.55, 1.75, 1.95] {
        let p = performer(height);
        let walk = p.walk_path(100.0);
        let Activity::WalkPath(g) = &walk else {
            panic!("a walk path")
        };
        assert!(g.length() >= 100.0 && g.length() < 115.0, "{}", g.length());
        let duration = walk.duration().unwrap();
        p.push(0.0, walk, 0.0, 0.0);
        let f = feet(&p, 0.0, duration + 1.0, 200.0);
        eprintln!("walk {height} m: {duration:.1} s, {f:?}");
        assert!(f.grounded);
        assert!(f.skate < 1e-3, "stance foot moved {:.2} mm", f.skate * 1e3);
        assert!(
            f.off_floor < 1e-6,
            "a toe in contact is {} m off the floor",
            f.off_floor
        );
        assert!(
            f.lowest > -1e-9,
            "something went {} m below the floor",
            f.lowest
        );
        assert_eq!(f.airborne, 0, "walking never leaves the floor");
        assert!(f.double > 0 && f.double < f.samples / 2);
        assert!(f.travelled > 95.0, "pelvis travelled {:.1} m", f.travelled);
        assert!(f.largest_step < 0.02, "{}", f.largest_step);
        // Heading follows the path: the pelvis faces where it goes.
        let mut worst: f64 = 0.0;
        for i in 0..(duration as usize * 10) {
            let t = i as f64 / 10.0;
            let (a, b) = (p.sample(t), p.sample(t + 0.2));
            let v = b.pelvis_position - a.pelvis_position;
            if (v.x * v.x + v.y * v.y).sqrt() < 0.15 {
                continue;
            }
            let going = (-v.x).atan2(v.y);
            let facing = heading_of(&a.world_from_segment[Segment::Pelvis.index()]).unwrap();
            let d = (going - facing + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            worst = worst.max(d.abs());
        }
        assert!(worst.to_degrees() < 25.0, "{:.1} deg", worst.to_degrees());
        for i in 0..200 {
            assert!(legs_within_reach(
                &p,
                &p.sample(i as f64 * duration / 200.0)
            ));
        }
    }
}

#[test]
fn sessions_from_seeds_are_consistent_and_reproducible() {
    for seed in [1u64, 2, 3] {
        let p = Performer::session(seed, 10.0);
        let end = p.end().expect("a session ends");
        assert!((600.0..800.0).contains(&end), "{end}");
        let f = feet(&p, 0.0, end + 2.0, 100.0);
        eprintln!("session {seed}: {end:.0} s {f:?}");
        assert!(f.grounded);
        assert!(f.skate < 1e-3, "seed {seed}: {:.2} mm", f.skate * 1e3);
        assert!(f.off_floor < 1e-6);
        assert!(f.lowest > -1e-9);
        assert!(f.airborne > 0, "a jump");
        assert!(f.largest_step < 0.03, "{}", f.largest_step);
        assert!(f.travelled > 150.0, "{}", f.travelled);
        // Every kind of activity appears.
        let mut seen = std::collections::BTreeSet::new();
        for i in 0..(end as usize) {
            seen.insert(p.activity_at(i as f64).1);
        }
        for kind in ["walk-path", "turn", "crouch", "jump", "sit", "stand"] {
            assert!(seen.contains(kind), "{kind} in {seen:?}");
        }
    }
    // The same seed gives the same session.
    let (a, b) = (Performer::session(5, 2.0), Performer::session(5, 2.0));
    for i in 0..500 {
        let t = i as f64 * 0.25;
        assert_eq!(a.sample(t), b.sample(t));
    }
    assert_ne!(
        Performer::session(6, 2.0).sample(30.0),
        a.sample(30.0),
        "another seed, another session"
    );
}

#[test]
fn crouch_keeps_both_feet_down_and_lowers_the_pelvis_by_its_depth() {
    for depth in [0.40, 0.50, 0.60] {
        let p = performer(1.8);
        let c = p.crouch_to(depth);
        let duration = c.duration().unwrap();
        p.push(0.0, c, 0.0, 0.0);
        let f = feet(&p, 0.0, duration, 200.0);
        assert_eq!(f.double, f.samples, "both feet down throughout");
        assert!(f.skate < 1e-6, "{}", f.skate);
        assert!(f.off_floor < 1e-9);
        let start = p.sample(0.0).pelvis_position.z;
        let lowest = (0..=2000)
            .map(|i| p.sample(i as f64 * duration / 2000.0).pelvis_position.z)
            .fold(f64::INFINITY, f64::min);
        assert!(
            ((start - lowest) - depth).abs() < 1e-3,
            "pelvis went down {:.3} m for {depth}",
            start - lowest
        );
        assert!((p.sample(duration).pelvis_position.z - start).abs() < 1e-9);
    }
}

fn node_on(p: &Arc<Performer>, segment: Segment) -> Node {
    let spec = NodeSpec {
        number: 1,
        addr: SocketAddrV4::new(Ipv4Addr::new(127, 0, 1, 1), 9250),
        model: SensorModel {
            segment,
            segment_from_sensor: Rotation::identity(),
            drift_rad_per_s: 0.0,
            noise_rad: 0.0,
            disturbance: None,
        },
        presence: Presence::default(),
    };
    Node::new(
        spec,
        p.clone(),
        std::time::Instant::now(),
        &[FrameType::Acceleration],
        OutputRate::Hz200,
        Baud::B115200,
        ChaCha8Rng::seed_from_u64(1),
    )
}

fn specific_force_g(node: &Node, t: f64) -> f64 {
    let a = node.reading_at(t, Rotation::identity(), true).acc_g;
    Vector3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2])).norm()
}

#[test]
fn jump_has_a_ballistic_flight() {
    for (height, distance) in [(0.2, 0.0), (0.25, 0.4), (0.12, 0.2)] {
        let p = Arc::new(performer(1.75));
        let j = p.jump_with(height, distance);
        let Activity::Jump(jump) = &j else {
            panic!("a jump")
        };
        let (off, on) = jump.flight();
        let duration = j.duration().unwrap();
        p.push(0.0, j, 0.0, 0.0);
        let f = feet(&p, 0.0, duration, 500.0);
        eprintln!("jump {height} {distance}: flight {:.3} s, {f:?}", on - off);
        assert!(f.skate < 1e-6, "{}", f.skate);
        assert!(f.lowest > -1e-9);
        assert!(f.airborne > 0);
        // Mid-flight both feet are above the floor, the pelvis at the top of its parabola.
        let mid = p.sample(0.5 * (off + on));
        for side in [LEFT, RIGHT] {
            assert!(!mid.feet[side].contact);
            assert!(
                mid.feet[side].toe.z > 0.5 * height,
                "{}",
                mid.feet[side].toe.z
            );
        }
        let takeoff = p.sample(off).pelvis_position;
        assert!((mid.pelvis_position.z - takeoff.z - height).abs() < 1e-6);
        // Every sensor is in free fall between take-off and landing (10 ms margins for the
        // accelerometer's central differences), and reads 1 g standing.
        for seg in [
            Segment::Pelvis,
            Segment::Head,
            Segment::LeftHand,
            Segment::RightForearm,
            Segment::LeftLowerLeg,
            Segment::RightFoot,
        ] {
            let node = node_on(&p, seg);
            for k in 1..10 {
                let t = off + 0.011 + (on - off - 0.022) * k as f64 / 10.0;
                let g = specific_force_g(&node, t);
                assert!(g < 0.1, "{seg} at {t:.3}: {g:.3} g");
            }
            let g = specific_force_g(&node, 0.1);
            assert!((g - 1.0).abs() < 0.02, "{seg} standing: {g:.3} g");
        }
        // It lands `distance` ahead, feet on the floor again, in the relaxed stance.
        let end = p.sample(duration + 0.5);
        let start = p.sample(0.0);
        let moved = end.pelvis_position - start.pelvis_position;
        assert!((moved.norm() - distance).abs() < 1e-6, "{moved}");
        assert!(end.feet.iter().all(|f| f.contact && f.toe.z.abs() < 1e-9));
    }
}

#[test]
fn sitting_puts_the_thighs_horizontal() {
    let p = performer(1.75);
    let s = p.sit_for(3.0);
    let duration = s.duration().unwrap();
    p.push(0.0, s, 0.0, 0.0);
    let f = feet(&p, 0.0, duration, 200.0);
    assert_eq!(f.double, f.samples);
    assert!(f.skate < 1e-6);
    let start = p.sample(0.0);
    // Seated: the middle of the stay.
    let seated = p.sample(0.3 + 1.6 + 1.5);
    let z = seated.pelvis_position.z;
    assert!((0.45..=0.52).contains(&z), "seated pelvis at {z:.3} m");
    let back = start.pelvis_position - seated.pelvis_position;
    let fwd = start.world_from_segment[Segment::Pelvis.index()] * Vector3::y();
    assert!(
        back.dot(&fwd) > 0.35,
        "the pelvis moves back {:.3} m",
        back.dot(&fwd)
    );
    for thigh in [Segment::LeftUpperLeg, Segment::RightUpperLeg] {
        let bone = seated.world_from_segment[thigh.index()] * Vector3::z();
        assert!(bone.z.abs() < 0.02, "{thigh} not horizontal: {bone}");
        let shank = seated.world_from_segment[Segment::LeftLowerLeg.index()] * Vector3::z();
        assert!(shank.z > 0.99, "shank vertical: {shank}");
    }
    assert!((p.sample(duration).pelvis_position - start.pelvis_position).norm() < 1e-9);
}

#[test]
fn turning_on_the_spot_steps_round() {
    for degrees in [90.0, -135.0, 180.0] {
        let p = performer(1.7);
        let turn = p.turn(degrees);
        let duration = turn.duration().unwrap();
        p.push(0.0, turn, 0.0, 0.0);
        let f = feet(&p, 0.0, duration, 200.0);
        assert!(f.skate < 1e-3, "{}", f.skate);
        assert!(f.lowest > -1e-9);
        assert_eq!(f.airborne, 0);
        assert!(f.double < f.samples, "the feet step");
        let h0 = heading_of(&p.sample(0.0).world_from_segment[0]).unwrap();
        let h1 = heading_of(&p.sample(duration).world_from_segment[0]).unwrap();
        let d = (h1 - h0 - degrees.to_radians() + std::f64::consts::PI)
            .rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        assert!(d.abs() < 1e-6, "turned {:.1} deg", (h1 - h0).to_degrees());
        let moved = p.sample(duration).pelvis_position - p.sample(0.0).pelvis_position;
        assert!(moved.norm() < 1e-6);
    }
}

#[test]
fn scripts_join_without_a_jump_and_loop() {
    let p = performer(1.75);
    let items = vec![
        (p.walk_legs(&[(4.0, 90.0), (3.0, 0.0)]), 0.0),
        (Activity::Stand, 2.0),
        (p.crouch_to(0.45), 0.0),
        (p.turn(-90.0), 0.0),
        (p.jump_with(0.15, 0.3), 0.0),
        (p.sit_for(1.0), 0.0),
    ];
    let script = p.script(items, true).unwrap();
    let Activity::Script(s) = &script else {
        panic!("a script")
    };
    let cycle = s.cycle();
    assert!(p.script(vec![(Activity::Walk, 1.0)], false).is_err());
    p.push(0.0, script, 0.0, 0.0);
    let f = feet(&p, 0.0, 2.5 * cycle, 200.0);
    eprintln!("script cycle {cycle:.1} s: {f:?}");
    assert!(f.skate < 1e-3);
    assert!(f.lowest > -1e-9);
    assert!(f.largest_step < 0.02, "{}", f.largest_step);
    // Looping: the second pass starts where the first ended, turned as the first turned.
    let (a, b) = (p.sample(0.0), p.sample(cycle));
    let net = b.pelvis_position - a.pelvis_position;
    assert!(net.norm() > 3.0, "{net}");
    let (c, d) = (p.sample(cycle + 3.0), p.sample(2.0 * cycle + 3.0));
    assert!(((d.pelvis_position - c.pelvis_position).norm() - net.norm()).abs() < 1e-6);
    assert_eq!(p.activity_at(cycle + 1.0).1, "walk-path");
}

#[test]
fn grounded_after_free_and_back_blends() {
    // From a held T-pose into a walk and from the walk's end into a held gesture: the blends
    // are flagged not grounded, everything else is.
    let p = performer(1.75);
    p.push(
        0.0,
        p.hold(flextrack_shared::pose::Gesture::TPose),
        0.0,
        0.0,
    );
    let walk = p.walk_legs(&[(3.0, 0.0)]);
    let d = walk.duration().unwrap();
    p.push(1.0, walk, 1.0, 0.0);
    p.push(
        1.0 + d + 1.0,
        p.hold(flextrack_shared::pose::Gesture::TPose),
        1.0,
        0.0,
    );
    assert!(!p.sample(0.5).grounded);
    assert!(!p.sample(1.5).grounded);
    assert!(p.sample(2.5).grounded);
    assert!(p.sample(1.0 + d + 0.5).grounded);
    assert!(!p.sample(1.0 + d + 1.5).grounded);
    // The walk went 3 m forward from where the T-pose stood.
    let moved = p.sample(1.0 + d + 0.9).pelvis_position - p.sample(0.5).pelvis_position;
    assert!((moved.norm() - 3.0).abs() < 0.02, "{moved}");
}

#[test]
fn the_truth_is_forward_kinematics_of_the_pose() {
    let p = Performer::session(11, 1.0);
    for i in 0..120 {
        let w = p.sample(i as f64 * 0.5);
        let fk = p
            .body
            .forward_kinematics(&w.pelvis_position, &w.world_from_segment);
        for (side, seg) in [(LEFT, Segment::LeftFoot), (RIGHT, Segment::RightFoot)] {
            assert_eq!(w.feet[side].ankle, fk.origins[seg.index()]);
            assert_eq!(w.feet[side].toe, fk.tips[seg.index()]);
        }
    }
}

/// The lowest of heel and toe of a foot, as the estimator's sole model sees it: the heel 3.8 %
/// of the height behind the ankle at sole level (Winter), the toe the foot's bone tip.
fn sole_low(p: &Performer, w: &WorldPose, foot: Segment) -> f64 {
    let tip = p.body.tip(foot);
    let heel = Vector3::new(0.0, -0.038 * p.body.height_m, tip.z);
    let r = w.world_from_segment[foot.index()];
    let ankle = w.feet[if foot == Segment::LeftFoot {
        LEFT
    } else {
        RIGHT
    }]
    .ankle;
    (ankle + r * heel).z.min((ankle + r * tip).z)
}

#[test]
fn a_swinging_foot_never_goes_through_the_floor() {
    // A whole session: walks (first and last steps too), turns on the spot, crouches, jumps.
    let p = Performer::session(7, 3.0);
    let end = p.end().unwrap_or(180.0).min(180.0);
    let mut lowest = f64::INFINITY;
    let mut t = 0.0;
    while t < end {
        let w = p.sample(t);
        if w.grounded {
            for (k, foot) in [(LEFT, Segment::LeftFoot), (RIGHT, Segment::RightFoot)] {
                if !w.feet[k].contact {
                    lowest = lowest.min(sole_low(&p, &w, foot));
                }
            }
        }
        t += 0.005;
    }
    // The heel touches the floor at heel strike and while the foot rolls flat (the toe not yet
    // planted), never below it.
    assert!(
        lowest > -1e-9,
        "a swinging foot's sole reached {lowest:.6} m"
    );
}
