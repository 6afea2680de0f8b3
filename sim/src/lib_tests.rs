use super::*;
use flextrack_shared::body::BodyModel;
use flextrack_shared::pose::Gesture;
use performer::{Execution, Performer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn motions_parse_from_the_command_line() {
    let m = |s: &str| s.parse::<Motion>();
    assert_eq!(m("walk"), Ok(Motion::Walk));
    assert_eq!(m("bow"), Ok(Motion::Hold(Gesture::Bow)));
    assert_eq!(m("take.BVH"), Ok(Motion::Bvh(PathBuf::from("take.BVH"))));
    assert_eq!(
        m("walk-path"),
        Ok(Motion::Script(vec![Move::WalkPath { metres: 100.0 }]))
    );
    assert_eq!(
        m("walk-path:30, crouch, turn:-90,jump:0.4,sit:2,stand"),
        Ok(Motion::Script(vec![
            Move::WalkPath { metres: 30.0 },
            Move::Crouch { depth_m: None },
            Move::Turn { degrees: -90.0 },
            Move::Jump { distance_m: 0.4 },
            Move::Sit { seconds: Some(2.0) },
            Move::Stand { seconds: 3.0 },
        ]))
    );
    assert_eq!(
        m("crouch:0.5"),
        Ok(Motion::Script(vec![Move::Crouch { depth_m: Some(0.5) }]))
    );
    assert_eq!(m("session"), Ok(Motion::Session { minutes: 10.0 }));
    assert_eq!(m("session:2.5"), Ok(Motion::Session { minutes: 2.5 }));
    for bad in [
        "walk-path:-3",
        "jump:7",
        "crouch,wave",
        "session:0",
        "sessions",
        "dance",
        "turn:x",
    ] {
        let e = m(bad).unwrap_err();
        assert!(
            e.contains(bad.split([',', ':']).next().unwrap_or(bad)),
            "{bad}: {e}"
        );
    }
}

fn performer() -> Performer {
    Performer::new(
        BodyModel::from_height(1.75),
        0.0,
        Execution::default(),
        ChaCha8Rng::seed_from_u64(9),
    )
}

#[test]
fn grounded_motions_start_at_once_and_loop() {
    let p = performer();
    let plan = Plan::new(&"crouch:0.5,jump".parse().unwrap(), &p.body).unwrap();
    script_motion(&p, &plan);
    assert!(p.sample(0.0).grounded, "grounded from the first instant");
    assert_eq!(p.activity_at(0.5).1, "crouch");
    assert!(p.end().is_none(), "a motion script loops");
    // Over two passes the pelvis goes down by the crouch twice.
    let low = (0..4000)
        .map(|i| p.sample(i as f64 * 0.005).pelvis_position.z)
        .fold(f64::INFINITY, f64::min);
    assert!((p.sample(0.0).pelvis_position.z - low - 0.5).abs() < 1e-3);
}

#[test]
fn after_the_calibration_comes_the_motion() {
    // What follow mode does at the tool's final prompt: the motion blends in then.
    let p = performer();
    p.push(2.0, p.hold(Gesture::TPose), 0.9, 0.0);
    let plan = Plan::new(
        &Motion::Script(vec![Move::Jump { distance_m: 0.0 }]),
        &p.body,
    )
    .unwrap();
    schedule_after(&p, &plan, 10.0);
    assert_eq!(p.activity_at(9.0).1, Gesture::TPose.name());
    assert_eq!(p.activity_at(10.5).1, "jump");
    assert!(!p.sample(10.5).grounded, "blending out of the T-pose");
    assert!(p.sample(11.5).grounded);
    let q = performer();
    schedule_after(&q, &Plan::new(&Motion::Calibrate, &q.body).unwrap(), 5.0);
    assert_eq!(q.activity_at(5.5).1, Gesture::TPose.name());
    // A BVH that cannot be read is an error when the plan is made, not later.
    let missing = Plan::new(&Motion::Bvh(PathBuf::from("/nonexistent/x.bvh")), &q.body);
    assert!(missing.is_err());
}
