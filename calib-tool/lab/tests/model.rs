//! The model and the classification on virtual subjects.
//!
//! - `training_with_the_same_seed_reproduces_the_shipped_model`
//! - `held_out_subjects_are_bound_correctly`: 100 subjects, default conditions and turns.
//! - `a_gesture_not_performed_is_asked_for_again`: never a silent wrong binding.
//! - `with_doubled_variation_the_second_judge_settles_what_the_svm_gets_wrong`: the 3-D check.
//! - `subsets_of_segments_work`: upper body, lower body, a short list.
//! - `the_node_count_must_match_the_segments`

#![allow(clippy::unwrap_used, clippy::expect_used)]

use flextrack_calib::classify::{ClassifyError, Outcome, classify};
use flextrack_calib::model::{GESTURES, Model, gestures_for};
use flextrack_calib_lab::evaluate::evaluate;
use flextrack_calib_lab::session::{Conditions, simulate};
use flextrack_calib_lab::train::train;
use flextrack_shared::body::{BodyModel, Segment};
use flextrack_shared::pose::Gesture;

#[test]
fn training_with_the_same_seed_reproduces_the_shipped_model() {
    let shipped = Model::default_model().unwrap();
    let again = train(shipped.seed, shipped.sessions, |_| {}).unwrap();
    assert_eq!(again, shipped);
    // Each dividing line also reads as the paper's y = kx + b.
    for l in &shipped.lines {
        if let (Some(k), Some(b)) = (l.k, l.intercept) {
            let x = 0.7;
            assert!(l.distance([x, k * x + b]).abs() < 1e-9);
        }
    }
}

#[test]
fn held_out_subjects_are_bound_correctly() {
    let model = Model::default_model().unwrap();
    for (name, cond) in [
        ("default", Conditions::default()),
        (
            "turns",
            Conditions {
                max_turn_deg: 30.0,
                ..Conditions::default()
            },
        ),
    ] {
        let t = evaluate(&model, name, &cond, 100, 11, &Segment::ALL, |_| {}).unwrap();
        assert_eq!(t.wrong_bindings_written, 0, "{t:?}");
        assert_eq!(t.fully_correct + t.asked_to_repeat, 100, "{t:?}");
        assert!(t.asked_to_repeat <= 1, "{t:?}");
    }
}

#[test]
fn with_doubled_variation_the_second_judge_settles_what_the_svm_gets_wrong() {
    let model = Model::default_model().unwrap();
    let mut cond = Conditions::default();
    cond.execution.shape_sd_deg *= 2.0;
    cond.execution.joint_sd_deg *= 2.0;
    let t = evaluate(&model, "doubled", &cond, 300, 11, &Segment::ALL, |_| {}).unwrap();
    assert_eq!(t.wrong_bindings_written, 0, "{t:?}");
    // The SVM alone binds some of these subjects wrongly: the 3-D check's binding is taken.
    let svm_wrong = t.checks.iter().filter(|c| !c.svm_right).count();
    assert!(svm_wrong >= 1 && t.overruled >= 1, "{t:?}");
    assert!(t.asked_to_repeat <= 3, "{t:?}");
}

#[test]
fn a_gesture_not_performed_is_asked_for_again() {
    let model = Model::default_model().unwrap();
    let s = simulate(1 << 62, &Segment::ALL, &GESTURES, &Conditions::default()).unwrap();
    let body = BodyModel::from_height(s.body_height_m);
    let mut captures = s.gestures.clone();
    // The subject stayed in the T-pose instead of the standing crunch.
    let bow = captures
        .iter_mut()
        .find(|c| c.pose == Gesture::RightLegBow)
        .unwrap();
    bow.world_from_sensor = s.tpose.world_from_sensor.clone();
    match classify(&model, &Segment::ALL, &s.tpose, &captures, &GESTURES, &body).unwrap() {
        Outcome::Repeat {
            gesture, reason, ..
        } => {
            assert_eq!(gesture, Gesture::RightLegBow, "{reason}");
        }
        Outcome::Bound { .. } => panic!("bound without the standing crunch"),
    }
}

#[test]
fn subsets_of_segments_work() {
    let model = Model::default_model().unwrap();
    let short = [
        Segment::Pelvis,
        Segment::Head,
        Segment::LeftHand,
        Segment::RightFoot,
    ];
    for segs in [&Segment::UPPER[..], &Segment::LOWER[..], &short[..]] {
        let t = evaluate(
            &model,
            "subset",
            &Conditions::default(),
            30,
            12,
            segs,
            |_| {},
        )
        .unwrap();
        assert_eq!(t.wrong_bindings_written, 0, "{segs:?}: {t:?}");
        assert_eq!(t.fully_correct, 30, "{segs:?}: {t:?}");
    }
    // Without the sternum nothing needs the bow.
    assert_eq!(
        gestures_for(&Segment::LOWER),
        vec![Gesture::LeftLeg, Gesture::RightLeg]
    );
    // The full body: the upper-limb and left-leg gestures in one hold, the right leg and the
    // bow in another.
    assert_eq!(
        gestures_for(&Segment::ALL),
        vec![Gesture::LeftLegReach, Gesture::RightLegBow]
    );
    // The lower body and the trunk: both legs, the right one with the bow.
    let mut legs_and_trunk = Segment::LOWER.to_vec();
    legs_and_trunk.push(Segment::Sternum);
    assert_eq!(
        gestures_for(&legs_and_trunk),
        vec![Gesture::LeftLeg, Gesture::RightLegBow]
    );
    assert_eq!(
        gestures_for(&[Segment::LeftHand, Segment::RightHand]),
        vec![Gesture::UpperLimbs]
    );
}

#[test]
fn the_node_count_must_match_the_segments() {
    let model = Model::default_model().unwrap();
    let s = simulate(1 << 61, &Segment::ALL, &GESTURES, &Conditions::default()).unwrap();
    let body = BodyModel::from_height(s.body_height_m);
    let err = classify(
        &model,
        &Segment::UPPER,
        &s.tpose,
        &s.gestures,
        &GESTURES,
        &body,
    )
    .unwrap_err();
    assert_eq!(
        err,
        ClassifyError::Count {
            nodes: 17,
            segments: 11
        }
    );
}
