use super::pin::reach;
use super::*;
use flextrack_shared::body::Segment::*;
use flextrack_shared::math::angle_between;
use std::f64::consts::TAU;

mod walker;
use walker::*;

#[test]
fn walking_100_m_with_turns() {
    let body = BodyModel::from_height(1.78);
    let run = walk_run(&body, model_sole(&body), false, 80.0);
    let (f, outs) = evaluate(&body, &run, 100.0, 0.0, |_| SpecificForce::NONE);
    report("walk, 100 Hz", &f);
    assert_walk(&f, 0.02, 0.02, 0.01);
    let walking = outs.iter().filter(|o| o.phase == Phase::Walking).count();
    assert!(walking > outs.len() * 9 / 10, "{walking} of {}", outs.len());
    // Single and double support alternate: every foot is off the floor a third of the time.
    for foot in 0..2 {
        let off = outs.iter().filter(|o| !o.contact[foot]).count();
        assert!(
            off > outs.len() / 4 && off < outs.len() / 2,
            "{foot}: {off}"
        );
    }
}

#[test]
fn walking_with_sensor_noise_at_200_hz() {
    // The emulator's default orientation noise: 0.2 deg per axis, white.
    let body = BodyModel::from_height(1.65);
    let run = walk_run(&body, model_sole(&body), false, 90.0);
    let (f, _) = evaluate(&body, &run, 200.0, 0.2, |_| SpecificForce::NONE);
    report("walk, 200 Hz, 0.2 deg noise", &f);
    assert_walk(&f, 0.02, 0.02, 0.02);
}

#[test]
fn walking_on_feet_of_another_shape() {
    // The truth's feet roll on a heel further forward, the ball of the foot and a raised toe
    // tip, and turn with the legs while planted: the estimator's foot model is off.
    let body = BodyModel::from_height(1.9);
    for (twist, name) in [(false, "other feet"), (true, "other feet, twisting")] {
        let run = walk_run(&body, other_sole(&body), twist, 80.0);
        let (f, _) = evaluate(&body, &run, 100.0, 0.2, |_| SpecificForce::NONE);
        report(&format!("walk, {name}"), &f);
        assert_walk(&f, 0.02, 0.03, 0.025);
    }
}

/// Standing with the feet flat, the body swaying about the ankles (forward and back as one
/// piece, sideways with the legs as a parallelogram under a level pelvis).
fn sway(t: f64, heading: f64) -> [Rotation; SEGMENT_COUNT] {
    let frame = rz(heading);
    let pitch = frame * rx(1.5 * (TAU * 0.3 * t).sin());
    let legs = pitch * ry(1.0 * (TAU * 0.23 * t + 1.0).sin());
    let mut w = [pitch; SEGMENT_COUNT];
    for leg in LEGS {
        w[leg[0].index()] = legs;
        w[leg[1].index()] = legs;
        w[leg[2].index()] = frame;
    }
    w[Head.index()] = pitch * rz(15.0 * (TAU * 0.07 * t).sin());
    w
}

#[test]
fn standing_still_does_not_drift() {
    let body = BodyModel::from_height(1.72);
    let run = record(&body, model_sole(&body), 60.0, |t| (sway(t, 30.0), false));
    for (noise, hz) in [(0.0, 100.0), (0.2, 200.0)] {
        let (f, outs) = evaluate(&body, &run, hz, noise, |_| SpecificForce::NONE);
        report(&format!("standing, {hz} Hz, {noise} deg noise"), &f);
        assert!(!f.nan);
        assert!(f.max_error < 0.01, "{f:?}");
        assert!(f.max_height_error < 0.01, "{f:?}");
        assert!(f.max_penetration < 0.01, "{f:?}");
        assert!(outs.iter().all(|o| o.contact == [true, true]));
        let standing = outs.iter().filter(|o| o.phase == Phase::Standing).count();
        assert!(standing > outs.len() * 99 / 100);
    }
}

#[test]
fn the_leg_reaches_where_it_is_asked_to() {
    let body = BodyModel::from_height(1.75);
    let geom = Geometry::of(&body, &LocomotionConfig::default());
    let mut world = [Rotation::identity(); SEGMENT_COUNT];
    world[LeftUpperLeg.index()] = rx(20.0);
    world[LeftLowerLeg.index()] = rx(-10.0);
    let ankle = |w: &[Rotation; SEGMENT_COUNT]| {
        body.forward_kinematics(&Point3::origin(), w).origins[LeftFoot.index()]
    };
    let before = ankle(&world);
    let by = Vector3::new(0.012, -0.015, 0.0);
    let foot = world[LeftFoot.index()];
    reach(&mut world, &geom.joints[0], 0, &by);
    assert!((ankle(&world) - (before + by)).norm() < 1e-6);
    // The foot keeps its orientation; the right leg is untouched.
    assert_eq!(world[LeftFoot.index()], foot);
    assert_eq!(world[RightUpperLeg.index()], Rotation::identity());
    // Beyond reach: no NaN, the leg as straight as it goes towards the point.
    reach(
        &mut world,
        &geom.joints[0],
        0,
        &Vector3::new(0.0, 0.0, -1.0),
    );
    assert!(world.iter().all(|r| r.coords.iter().all(|c| c.is_finite())));
}

/// Both feet stand; the left leg's nodes creep forward by 1 deg over 2 s (what their errors
/// do): the left foot shown stays where it stood, and without the pin it slides.
#[test]
fn a_standing_foot_is_pinned_while_its_leg_creeps() {
    let body = BodyModel::from_height(1.75);
    let slide = |pin_max_m: f64| {
        let cfg = LocomotionConfig {
            pin_max_m,
            ..LocomotionConfig::default()
        };
        let mut est = RootEstimator::with_config(&body, cfg);
        let live = [true; SEGMENT_COUNT];
        let mut start = None;
        let mut worst = 0.0f64;
        for k in 0..=300 {
            let t = k as f64 * 0.01;
            let creep = (t - 0.5).clamp(0.0, 2.0) * 0.5;
            let mut world = [Rotation::identity(); SEGMENT_COUNT];
            world[LeftUpperLeg.index()] = rx(creep);
            world[LeftLowerLeg.index()] = rx(creep);
            let out = est.update(t, &world, &live, &SpecificForce::NONE);
            let toe = out.pose.tips[LeftFoot.index()];
            let s = *start.get_or_insert(toe);
            worst = worst.max((toe - s).xy().norm());
        }
        worst
    };
    let (pinned, free) = (slide(LocomotionConfig::default().pin_max_m), slide(0.0));
    assert!(pinned < 0.002, "pinned: {pinned} m");
    assert!(free > 0.005, "free: {free} m");
}

#[test]
fn turning_on_the_spot_does_not_translate() {
    // The whole body turns about the vertical, the feet flat (each turning on its spot).
    let body = BodyModel::from_height(1.8);
    let turn = |t: f64| 180.0 * smoothstep((t - 1.0) / 4.0) - 90.0 * smoothstep((t - 7.0) / 2.0);
    for noise in [0.0, 0.2] {
        let mut est = RootEstimator::new(&body);
        let mut seed = 7u64;
        let mut worst: f64 = 0.0;
        for k in 0..1200 {
            let t = k as f64 / 100.0;
            let w = noisy(&[rz(turn(t)); SEGMENT_COUNT], &mut seed, noise);
            let out = est.update(t, &w, &LIVE, &SpecificForce::NONE);
            worst = worst.max(out.pelvis_position.xy().coords.norm());
        }
        println!(
            "turning on the spot, {noise} deg noise: pelvis moved {:.1} mm",
            1e3 * worst
        );
        assert!(worst < 0.01, "{worst}");
    }
}

/// A squat: the feet flat, knees 0 -> 100 deg over 3 s, held, back up.
fn squat(t: f64) -> [Rotation; SEGMENT_COUNT] {
    let knee = 100.0 * (smoothstep((t - 1.0) / 3.0) - smoothstep((t - 5.0) / 3.0));
    let frame = rz(-20.0);
    let leg = Leg {
        hip: 0.5 * knee,
        knee,
        ankle: 0.5 * knee,
    };
    let pelvis = frame * rx(-0.3 * knee);
    body_pose(frame, pelvis, [leg; 2], [frame; 2])
}

#[test]
fn squatting_lowers_the_pelvis_with_the_feet_on_the_floor() {
    let body = BodyModel::from_height(1.75);
    let run = record(&body, model_sole(&body), 9.0, |t| (squat(t), false));
    let (f, outs) = evaluate(&body, &run, 100.0, 0.2, |_| SpecificForce::NONE);
    report("squat", &f);
    let lowest = run.pelvis.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
    println!(
        "squat: the pelvis went down {:.0} mm",
        1e3 * (body.offset(Pelvis).z - lowest)
    );
    assert!(body.offset(Pelvis).z - lowest > 0.3);
    assert!(f.max_height_error < 0.05, "{f:?}");
    assert!(f.max_error < 0.02, "{f:?}");
    assert!(f.max_penetration < 0.01, "{f:?}");
    assert!(outs.iter().all(|o| o.contact == [true, true]));
    assert!(outs.iter().any(|o| o.phase == Phase::Crouch));
    assert_eq!(outs.last().map(|o| o.phase), Some(Phase::Standing));
}

/// A squat whose two legs' nodes are off by a few degrees (one thigh turned forward, the
/// other shank back: the chains then disagree by centimetres at the bottom). Both feet
/// stand still together, so they share the body evenly and neither is shown sliding.
/// Without orientation noise: the service smooths the orientations before they get here,
/// and white noise on a still foot reads as turning.
#[test]
fn a_squat_on_disagreeing_legs_keeps_both_feet_planted() {
    let body = BodyModel::from_height(1.75);
    let mut run = record(&body, model_sole(&body), 9.0, |t| (squat(t), false));
    for w in &mut run.world {
        w[LeftUpperLeg.index()] = w[LeftUpperLeg.index()] * rx(4.0) * rz(6.0);
        w[LeftLowerLeg.index()] = w[LeftLowerLeg.index()] * ry(5.0);
        w[RightLowerLeg.index()] = w[RightLowerLeg.index()] * rx(-3.0);
    }
    let (f, outs) = evaluate(&body, &run, 100.0, 0.0, |_| SpecificForce::NONE);
    report("squat on disagreeing legs", &f);
    assert!(outs.iter().all(|o| o.contact == [true, true]));
    // What the skeleton shows: each toe where it stood.
    let slide = |foot: Segment| {
        let start = outs[0].pose.tips[foot.index()];
        outs.iter()
            .map(|o| (o.pose.tips[foot.index()] - start).xy().norm())
            .fold(0.0, f64::max)
    };
    let (left, right) = (slide(LeftFoot), slide(RightFoot));
    println!(
        "toes shown slide {:.1} and {:.1} mm",
        left * 1e3,
        right * 1e3
    );
    // Deep in the squat the weights are even, whichever foot the chains put higher.
    let bottom = &outs[outs.len() / 2];
    assert!(
        (bottom.contact_weight[0] - 0.5).abs() < 0.05,
        "{:?}",
        bottom.contact_weight
    );
    assert!(left < 0.01 && right < 0.01, "{left} {right}");
    assert!(f.max_penetration < 0.01, "{f:?}");
}

/// A jump: crouch 35 cm, push off for 0.25 s (the pelvis accelerating up by
/// `A sin(pi x)`, never less than 0: the floor only pushes) to leave at 2.2 m/s with the
/// knees still bent, stretch the legs and point the toes in the air, land on the toes, roll
/// down and absorb, stand up.
fn jump(body: &BodyModel) -> impl Fn(f64) -> ([Rotation; SEGMENT_COUNT], bool) + use<> {
    const CROUCH: f64 = 1.0;
    const PUSH: f64 = 1.6;
    const TAKE_OFF: f64 = 1.85;
    const SPEED: f64 = 2.2;
    let ankle = -body.tip(LeftFoot).z;
    let legs = -(body.offset(LeftLowerLeg).z + body.offset(LeftFoot).z);
    let standing = ankle + legs;
    let knee_at = move |z: f64| 2.0 * ((z - ankle) / legs).clamp(-1.0, 1.0).acos().to_degrees();
    move |t: f64| {
        let frame = rz(10.0);
        let (knee, pitch) = if t < PUSH {
            (
                knee_at(standing - 0.35 * smoothstep((t - CROUCH) / (PUSH - CROUCH))),
                0.0,
            )
        } else if t < TAKE_OFF {
            let d = TAKE_OFF - PUSH;
            let x = (t - PUSH) / d;
            let a = SPEED * std::f64::consts::PI / (2.0 * d);
            // z = z0 + a d^2 / pi (x - sin(pi x) / pi)
            let pi = std::f64::consts::PI;
            let z = standing - 0.35 + a * d * d / pi * (x - (pi * x).sin() / pi);
            (knee_at(z), 0.0)
        } else {
            let air = t - TAKE_OFF;
            let at_take_off = knee_at(standing - 0.35 + SPEED * (TAKE_OFF - PUSH) / 2.0);
            let stretch = at_take_off - (at_take_off - 5.0) * smoothstep(air / 0.15);
            let absorb = 55.0 * (smoothstep((air - 0.3) / 0.25) - smoothstep((air - 0.8) / 0.8));
            let toes = -20.0 * (smoothstep(air / 0.1) - smoothstep((air - 0.3) / 0.3));
            (stretch + absorb, toes)
        };
        let leg = Leg {
            hip: 0.5 * knee,
            knee,
            ankle: 0.5 * knee + pitch,
        };
        let pelvis = frame * rx(-0.2 * knee);
        (
            body_pose(frame, pelvis, [leg; 2], [frame; 2]),
            (TAKE_OFF..TAKE_OFF + 0.002).contains(&t),
        )
    }
}

/// The pelvis's specific force in the world, m/s², by central differences of the truth.
fn pelvis_force(run: &Run, k: usize) -> SpecificForce {
    let h = 5;
    let (a, b) = (k.saturating_sub(h), (k + h).min(run.pelvis.len() - 1));
    let acc = if b - k == h && k - a == h {
        (run.pelvis[b].coords - 2.0 * run.pelvis[k].coords + run.pelvis[a].coords)
            * (TRUTH_HZ / h as f64).powi(2)
    } else {
        Vector3::zeros()
    };
    SpecificForce {
        pelvis: Some(acc + Vector3::new(0.0, 0.0, GRAVITY)),
        ..SpecificForce::NONE
    }
}

#[test]
fn a_jump_flies_and_lands_on_the_floor() {
    let body = BodyModel::from_height(1.8);
    let run = record(&body, model_sole(&body), 4.5, jump(&body));
    let flight: Vec<usize> = (0..run.anchor.len())
        .filter(|&k| run.anchor[k].is_none())
        .collect();
    let (first, last) = (flight[0], flight[flight.len() - 1]);
    let apex = run.pelvis.iter().map(|p| p.z).fold(0.0, f64::max);
    println!(
        "jump: flight {:.2} s, the pelvis {:.0} mm above standing",
        (last - first) as f64 / TRUTH_HZ,
        1e3 * (apex - body.offset(Pelvis).z)
    );
    assert!(last - first > 300, "a flight of {} ms", last - first);
    let (f, outs) = evaluate(&body, &run, 100.0, 0.2, |k| pelvis_force(&run, k));
    report("jump", &f);
    let flying = outs.iter().filter(|o| o.phase == Phase::Flight).count() * 10;
    println!("jump: {flying} ms of flight estimated");
    assert!(
        (flying as f64 - (last - first) as f64).abs() < 60.0,
        "{flying}"
    );
    assert!(f.max_height_error < 0.05, "{f:?}");
    assert!(f.max_error < 0.02, "{f:?}");
    assert!(f.max_penetration < 0.01, "{f:?}");
    let end = outs.last().expect("frames");
    assert_eq!(end.contact, [true, true]);
    assert!(
        (end.pelvis_position.z - body.offset(Pelvis).z).abs() < 0.01,
        "{end:?}"
    );
    for p in end.foot_point {
        assert!(p.z.abs() < 0.005, "{p}");
    }

    // Without specific force there is no flight, and the feet still end on the floor.
    let (f, outs) = evaluate(&body, &run, 100.0, 0.0, |_| SpecificForce::NONE);
    report("jump, no specific force", &f);
    assert!(outs.iter().all(|o| o.phase != Phase::Flight));
    assert!(!f.nan && f.max_penetration < 0.01, "{f:?}");
}

#[test]
fn invalid_inputs_never_give_nan_nor_panic() {
    let body = BodyModel::from_height(1.7);
    let mut est = RootEstimator::new(&body);
    let nan = Rotation::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
    let zero = Rotation::new_unchecked(nalgebra::Quaternion::new(0.0, 0.0, 0.0, 0.0));
    let big = Rotation::new_unchecked(nalgebra::Quaternion::new(1e300, 1e300, 0.0, 0.0));
    let mut seed = 3u64;
    let times = [
        0.0,
        0.01,
        0.01,
        0.005,
        f64::NAN,
        f64::INFINITY,
        0.02,
        0.02,
        5.0,
        5.01,
        -1.0,
    ];
    let mut t_walk = 0.0;
    for round in 0..400 {
        let time = times[round % times.len()] + (round / times.len()) as f64 * 0.1;
        t_walk += 0.01;
        let mut w = gait(t_walk, 0.95, walk_heading, false);
        let mut live = LIVE;
        match round % 7 {
            0 => w[LeftLowerLeg.index()] = nan,
            1 => live[RightFoot.index()] = false,
            2 => {
                live[LeftUpperLeg.index()] = false;
                live[LeftLowerLeg.index()] = false;
            }
            3 => w[Pelvis.index()] = zero,
            4 => w[RightUpperLeg.index()] = big,
            5 => live = [false; SEGMENT_COUNT],
            _ => w = noisy(&w, &mut seed, 5.0),
        }
        let force = match round % 5 {
            0 => SpecificForce {
                pelvis: Some(Vector3::new(f64::NAN, 0.0, 0.0)),
                ..SpecificForce::NONE
            },
            1 => SpecificForce {
                pelvis: Some(Vector3::zeros()),
                ..SpecificForce::NONE
            },
            2 => SpecificForce {
                left_foot: Some(Vector3::zeros()),
                right_foot: Some(Vector3::new(0.0, 0.0, f64::INFINITY)),
                ..SpecificForce::NONE
            },
            _ => SpecificForce::NONE,
        };
        let out = est.update(time, &w, &live, &force).clone();
        let finite = |p: &Point3<f64>| p.coords.iter().all(|c| c.is_finite());
        assert!(finite(&out.pelvis_position), "round {round}: {out:?}");
        assert!(out.pelvis_velocity.iter().all(|c| c.is_finite()), "{out:?}");
        assert!(out.floor_z.is_finite() && out.time_s.is_finite());
        assert!(out.contact_weight.iter().all(|c| c.is_finite()));
        assert!(out.foot_point.iter().all(finite));
        assert!(
            out.pose
                .origins
                .iter()
                .chain(out.pose.tips.iter())
                .all(finite)
        );
        assert!(
            out.world_from_segment
                .iter()
                .all(|q| q.coords.iter().all(|c| c.is_finite()))
        );
        if round % 50 == 0 {
            est.reset(Point3::new(f64::NAN, 0.0, 0.0));
            est.reset_on_floor(1.0, 2.0, 0.1);
        }
    }
    // A time step of zero leaves the estimate where it was.
    let w = sway(0.0, 0.0);
    let a = est
        .update(100.0, &w, &LIVE, &SpecificForce::NONE)
        .pelvis_position;
    let b = est
        .update(100.0, &w, &LIVE, &SpecificForce::NONE)
        .pelvis_position;
    let c = est
        .update(99.0, &w, &LIVE, &SpecificForce::NONE)
        .pelvis_position;
    assert!((a - b).norm() < 1e-12 && (a - c).norm() < 1e-12);
}

#[test]
fn a_leg_without_live_nodes_still_walks() {
    // The left shank's node is off: it follows the thigh (a straight knee).
    let body = BodyModel::from_height(1.78);
    let run = walk_run(&body, model_sole(&body), false, 80.0);
    let mut est = RootEstimator::new(&body);
    let mut live = LIVE;
    live[LeftLowerLeg.index()] = false;
    let mut worst: f64 = 0.0;
    let mut prev: Option<Point3<f64>> = None;
    for k in (0..20_000).step_by(10) {
        let out = est.update(
            k as f64 / TRUTH_HZ,
            &run.world[k],
            &live,
            &SpecificForce::NONE,
        );
        let p = out.pelvis_position;
        assert!(p.coords.iter().all(|c| c.is_finite()));
        if let Some(q) = prev {
            worst = worst.max((p - q).norm());
        }
        prev = Some(p);
    }
    let end = est.output().pelvis_position;
    let truth = run.pelvis[19_990];
    let walked = truth.xy().coords.norm();
    println!(
        "walk, left shank not live: {:.2} m off after {walked:.1} m, largest frame step {:.1} mm",
        (end.xy() - truth.xy()).norm(),
        1e3 * worst
    );
    assert!((end.xy() - truth.xy()).norm() < 0.25 * walked);
    assert!(worst < 0.05);
}

/// Nodes answer one by one after start-up: until a leg's first samples arrive its
/// segments follow their parents, and the foot the frames showed was not where it is. When
/// they arrive the leg is shown as the nodes say, not bent to hold the foot it had.
#[test]
fn a_leg_whose_nodes_arrive_late_is_not_bent_to_its_old_foot() {
    let body = BodyModel::from_height(1.78);
    let run = walk_run(&body, model_sole(&body), false, 6.0);
    let mut worst = [0.0f64; 2];
    for arrive in [1203, 1517, 1871, 2339] {
        let mut est = RootEstimator::new(&body);
        let mut prev: Option<Point3<f64>> = None;
        let mut jump: f64 = 0.0;
        for k in (0..arrive + 1000).step_by(5) {
            let mut live = LIVE;
            if k < arrive {
                live[RightLowerLeg.index()] = false;
                live[RightFoot.index()] = false;
            }
            let out = est.update(
                k as f64 / TRUTH_HZ,
                &run.world[k],
                &live,
                &SpecificForce::NONE,
            );
            let p = out.pelvis_position;
            if let Some(q) = prev
                && k >= arrive
                && k < arrive + 5
            {
                jump = (p - q).norm();
            }
            prev = Some(p);
            if k >= arrive {
                for s in [RightUpperLeg, RightLowerLeg] {
                    let e =
                        angle_between(&out.world_from_segment[s.index()], &run.world[k][s.index()]);
                    worst[0] = worst[0].max(e.to_degrees());
                }
            }
        }
        worst[1] = worst[1].max(jump);
    }
    println!(
        "right shank and foot answering late: legs shown up to {:.2} deg from the nodes, \
         pelvis step at their arrival {:.1} mm",
        worst[0],
        1e3 * worst[1]
    );
    assert!(worst[0] < 3.0, "{worst:?}");
    assert!(worst[1] < 0.02, "{worst:?}");
}

/// Of two feet in contact moving apart fast, the one that has carried the body keeps its
/// weight while the other's heel dips below it (a short or turning step), but not once it
/// is itself clearly up: at toe-off the planted foot takes the body (else it slides along
/// with the lifting one).
/// Both feet on the floor, the left one carrying the body (long since).
fn double_support_carried_by_the_left() -> RootEstimator {
    let body = BodyModel::from_height(1.75);
    let mut est = RootEstimator::new(&body);
    for f in &mut est.feet {
        f.contact = true;
    }
    est.out.contact_weight = [1.0, 0.0];
    est.leader = 0;
    est.leader_since = -10.0;
    est
}

#[test]
fn a_carrier_that_lifts_clear_hands_the_body_over() {
    let mut est = double_support_carried_by_the_left();
    est.rel_velocity = Vector3::new(0.0, 1.5, 0.0);
    let share = |rel: [f64; 2]| {
        let (w, _) = est.weights(&rel, 0.0);
        w[0] / (w[0] + w[1])
    };
    // The other foot's heel 5 mm below the carrier: the carrier still carries.
    assert!(share([0.005, 0.0]) > 0.9, "{}", share([0.005, 0.0]));
    // The carrier 2.5 cm up: it is leaving, the other foot carries.
    assert!(share([0.025, 0.0]) < 0.1, "{}", share([0.025, 0.0]));
}

#[test]
fn a_still_foot_takes_the_body_from_one_rolling_off_its_toes() {
    // Double support at the end of a step: the carrier (left) is still the lower foot by
    // 8 mm, as the chains show it (a 1 deg error on each leg is about that much), but
    // it rolls onto its toes while the right foot has landed flat and keeps still.
    let mut est = double_support_carried_by_the_left();
    let rel = [0.0, 0.008];
    let share = |est: &RootEstimator, now: f64| {
        let (w, _) = est.weights(&rel, now);
        w[0] / (w[0] + w[1])
    };
    // Both turning (the right heel still coming down): the carrier carries.
    est.foot_still_since = [None, None];
    assert!(share(&est, 1.0) > 0.85, "{}", share(&est, 1.0));
    // The right foot flat and still for a moment: not yet ...
    est.foot_still_since = [None, Some(1.0)];
    assert!(share(&est, 1.0 + 0.5 * HANDOVER_HOLD_S) > 0.85);
    // ... and a few time constants later it carries.
    let later = 1.0 + HANDOVER_HOLD_S + 6.0 * HANDOVER_TAU_S;
    assert!(share(&est, later) < 0.1, "{}", share(&est, later));
    // Both still (standing): height decides, as before.
    est.foot_still_since = [Some(0.0), Some(1.0)];
    assert!(share(&est, later) > 0.85, "{}", share(&est, later));
}

#[test]
fn reset_and_a_new_body_model() {
    let body = BodyModel::from_height(1.7);
    let mut est = RootEstimator::new(&body);
    let w = flextrack_shared::body::tpose_orientations(0.4);
    let out = est.update(0.0, &w, &LIVE, &SpecificForce::NONE);
    assert!((out.pelvis_position - body.standing_pelvis_position()).norm() < 1e-9);
    assert!(out.floor_z.abs() < 1e-12);
    est.reset(Point3::new(1.0, 2.0, 3.0));
    let out = est.update(0.01, &w, &LIVE, &SpecificForce::NONE);
    assert!((out.pelvis_position - Point3::new(1.0, 2.0, 3.0)).norm() < 1e-9);
    assert!((out.floor_z - (3.0 - body.offset(Pelvis).z)).abs() < 1e-9);
    est.reset_on_floor(-1.0, 0.5, 0.0);
    let out = est.update(0.02, &w, &LIVE, &SpecificForce::NONE);
    assert!((out.pelvis_position - Point3::new(-1.0, 0.5, body.offset(Pelvis).z)).norm() < 1e-9);
    // A taller subject: the feet stay on the floor, the pelvis goes up by the longer legs.
    let taller = BodyModel::from_height(1.9);
    est.set_body(&taller);
    let out = est.update(0.03, &w, &LIVE, &SpecificForce::NONE);
    assert!(
        (out.pelvis_position.z - taller.offset(Pelvis).z).abs() < 1e-6,
        "{out:?}"
    );
    assert!((out.pelvis_position.xy() - Point3::new(-1.0, 0.5, 0.0).xy()).norm() < 1e-6);
    assert!(out.foot_point.iter().all(|p| p.z.abs() < 1e-6));
    assert_eq!(est.body().height_m, 1.9);
}

#[test]
fn a_stuck_accelerometer_does_not_move_a_standing_body() {
    // The pelvis node reads zero (free fall) for 5 s while the subject stands: against the
    // same frames without specific force.
    let body = BodyModel::from_height(1.75);
    let mut est = RootEstimator::new(&body);
    let mut reference = RootEstimator::new(&body);
    let stuck = SpecificForce {
        pelvis: Some(Vector3::zeros()),
        ..SpecificForce::NONE
    };
    let mut worst: f64 = 0.0;
    let mut flying = 0;
    for k in 0..700 {
        let t = k as f64 / 100.0;
        let force = if (1.0..6.0).contains(&t) {
            stuck
        } else {
            SpecificForce::NONE
        };
        let w = sway(t, 0.0);
        let out = est.update(t, &w, &LIVE, &force);
        flying += usize::from(out.phase == Phase::Flight);
        let truth = reference.update(t, &w, &LIVE, &SpecificForce::NONE);
        worst = worst.max((out.pelvis_position - truth.pelvis_position).norm());
    }
    println!(
        "stuck accelerometer: {flying} frames of flight, the pelvis {:.1} mm off at most",
        1e3 * worst
    );
    assert!(worst < 0.02, "{worst}");
    let end = est.output().pelvis_position;
    assert!((end - reference.output().pelvis_position).norm() < 0.005);
}

#[test]
fn one_frame_costs_microseconds() {
    let body = BodyModel::from_height(1.78);
    let mut est = RootEstimator::new(&body);
    let frames: Vec<_> = (0..2000)
        .map(|k| gait(k as f64 / 200.0, 0.95, walk_heading, false))
        .collect();
    let begin = std::time::Instant::now();
    for (k, w) in frames.iter().enumerate() {
        est.update(k as f64 / 200.0, w, &LIVE, &SpecificForce::NONE);
    }
    let per_frame = begin.elapsed().as_secs_f64() / frames.len() as f64;
    println!("one frame: {:.1} us", 1e6 * per_frame);
    assert!(per_frame < 1e-3);
}
