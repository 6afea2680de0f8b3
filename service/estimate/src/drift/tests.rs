use super::*;
use flextrack_shared::math::heading_of;
use flextrack_shared::pose::{arms_down, rot_x, rot_y, rot_z};
use std::f64::consts::TAU;

const N: usize = SEGMENT_COUNT;

/// A small deterministic generator (no dependency): uniform in [0, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The standing subject facing `heading` (radians), arms hanging, swaying slightly.
fn standing(heading: f64, t: f64) -> [Rotation; N] {
    let pose = arms_down(80.0);
    let sway = rot_x(0.5 * (TAU * 0.3 * t).sin()) * rot_y(0.3 * (TAU * 0.23 * t).sin());
    let mut w = [Rotation::identity(); N];
    for s in Segment::ALL {
        w[s.index()] = yaw_rotation(heading) * sway * pose.get(s);
    }
    w
}

/// Moving (phase `u` in 0..1): arms and legs swinging.
fn moving(heading: f64, u: f64) -> [Rotation; N] {
    let mut w = standing(heading, 0.0);
    let swing = 35.0 * (TAU * 3.0 * u).sin();
    for (s, sign) in [
        (Segment::LeftUpperArm, 1.0),
        (Segment::LeftForearm, 1.0),
        (Segment::RightUpperArm, -1.0),
        (Segment::RightForearm, -1.0),
        (Segment::LeftUpperLeg, -1.0),
        (Segment::LeftLowerLeg, -1.0),
        (Segment::RightUpperLeg, 1.0),
        (Segment::RightLowerLeg, 1.0),
    ] {
        w[s.index()] *= rot_x(sign * swing);
    }
    w
}

fn heading_error_deg(corrected: &Rotation, truth: &Rotation) -> Option<f64> {
    Some(wrap(heading_of(corrected)? - heading_of(truth)?).to_degrees())
}

/// Magnetic disturbance (radians) of segment `i` at `t`: a 25 deg ramp on the left forearm,
/// a -35 deg step on the sternum, 15 deg on the right foot, each for tens of seconds.
fn disturbance(i: usize, t: f64) -> f64 {
    let ramp = |t0: f64, t1: f64, t2: f64, t3: f64, deg: f64| -> f64 {
        let f = if t < t0 || t >= t3 {
            0.0
        } else if t < t1 {
            (t - t0) / (t1 - t0)
        } else if t < t2 {
            1.0
        } else {
            (t3 - t) / (t3 - t2)
        };
        f * deg.to_radians()
    };
    match Segment::from_id(i as u8) {
        Some(Segment::LeftForearm) => ramp(100.0, 110.0, 140.0, 150.0, 25.0),
        Some(Segment::Sternum) => ramp(300.0, 300.01, 340.0, 340.01, -35.0),
        Some(Segment::RightFoot) => ramp(425.0, 430.0, 465.0, 470.0, 15.0),
        _ => 0.0,
    }
}

/// 10 minutes: 40 s standing, 20 s moving (turning 70 deg, limbs swinging), repeated; every
/// node drifts 0.5 deg/min, each its own way (and, with `disturbed`, the disturbances
/// above). Returns the mean |heading error| (deg) over all frames, over the last rest, and
/// the worst frame's mean, with or without the corrector.
fn ten_minutes(correct: bool, disturbed: bool) -> (f64, f64, f64) {
    let mut rng = Lcg(7);
    let drift: [f64; N] = std::array::from_fn(|_| {
        let sign = if rng.next() < 0.5 { -1.0 } else { 1.0 };
        sign * 0.5f64.to_radians() / 60.0
    });
    let (mean, last_rest, worst, _) = session(&drift, correct, disturbed);
    (mean, last_rest, worst)
}

/// [`ten_minutes`] with the given drift per node (rad/s); also returns each node's signed
/// heading error at the end, degrees.
fn session(drift: &[f64; N], correct: bool, disturbed: bool) -> (f64, f64, f64, [f64; N]) {
    let mut end = [0.0; N];
    let mut c = DriftCorrector::default();
    let live = [true; N];
    let rate = 100.0;
    let (mut sum, mut frames, mut last_rest, mut last_frames, mut worst) =
        (0.0, 0usize, 0.0, 0usize, 0.0f64);
    let total = 600.0;
    let mut k = 0u64;
    loop {
        let t = k as f64 / rate;
        if t > total {
            break;
        }
        k += 1;
        let cycle = (t / 60.0).floor();
        let phase = t - 60.0 * cycle;
        let base = 70f64.to_radians() * cycle + 0.3;
        let (truth, rates) = if phase < 40.0 {
            (standing(base, t), [0.01; N])
        } else {
            let u = (phase - 40.0) / 20.0;
            (moving(base + 70f64.to_radians() * u, u), [1.5; N])
        };
        let measured: [Rotation; N] = std::array::from_fn(|i| {
            let d = if disturbed { disturbance(i, t) } else { 0.0 };
            yaw_rotation(drift[i] * t + d) * truth[i]
        });
        let corr = if correct {
            *c.update(t, &measured, &live, &rates)
        } else {
            [0.0; N]
        };
        let mut err = 0.0;
        let mut m = 0;
        for i in 0..N {
            if let Some(e) = heading_error_deg(&(yaw_rotation(corr[i]) * measured[i]), &truth[i]) {
                err += e.abs();
                m += 1;
                end[i] = e;
            }
        }
        let mean = err / m.max(1) as f64;
        sum += mean;
        frames += 1;
        worst = worst.max(mean);
        if t > total - 20.0 - 40.0 && phase < 40.0 {
            last_rest += mean;
            last_frames += 1;
        }
    }
    (
        sum / frames as f64,
        last_rest / last_frames.max(1) as f64,
        worst,
        end,
    )
}

#[test]
fn a_majority_drifting_one_way_does_not_carry_the_body() {
    // Twelve nodes drift +0.5 deg/min and five -0.5: their mean, 2.06 deg in ten minutes,
    // is what no corrector can see. A consensus that follows the majority turns the body
    // by the majority's 5 deg instead (3 deg, mean over the nodes, before the corrections
    // were made to sum to zero).
    let minority = [
        Segment::Sternum,
        Segment::Head,
        Segment::LeftForearm,
        Segment::RightForearm,
        Segment::RightHand,
    ];
    let per_s = 0.5f64.to_radians() / 60.0;
    let drift: [f64; N] = std::array::from_fn(|i| {
        if minority.iter().any(|s| s.index() == i) {
            -per_s
        } else {
            per_s
        }
    });
    let common = drift.iter().sum::<f64>() / N as f64 * 600.0;
    let (_, _, _, end) = session(&drift, true, false);
    let mean_signed = end.iter().sum::<f64>() / N as f64;
    let mean_abs = end.iter().map(|e| e.abs()).sum::<f64>() / N as f64;
    eprintln!(
        "common {:.2} deg; at the end, mean {mean_signed:.2}, mean |e| {mean_abs:.2}: {end:.1?}",
        common.to_degrees()
    );
    assert!(
        (mean_signed - common.to_degrees()).abs() < 0.3,
        "{mean_signed}"
    );
    assert!(mean_abs < common.to_degrees() + 0.5, "{mean_abs}");
}

#[test]
fn ten_minutes_of_drift_stay_within_three_degrees() {
    let (with_mean, with_end, with_worst) = ten_minutes(true, false);
    let (without_mean, without_end, without_worst) = ten_minutes(false, false);
    eprintln!(
        "drift only, mean heading error over 10 min: with correction {with_mean:.2} deg \
         (last rest {with_end:.2}, worst frame {with_worst:.2}); without {without_mean:.2} \
         deg (last rest {without_end:.2}, worst frame {without_worst:.2})"
    );
    assert!(with_mean <= 3.0, "{with_mean}");
    assert!(with_worst <= 3.0, "{with_worst}");
    assert!(with_end < 0.5 * without_end, "{with_end} vs {without_end}");
    let (with_mean, with_end, with_worst) = ten_minutes(true, true);
    let (without_mean, without_end, without_worst) = ten_minutes(false, true);
    eprintln!(
        "drift and disturbances, mean heading error over 10 min: with correction \
         {with_mean:.2} deg (last rest {with_end:.2}, worst frame {with_worst:.2}); without \
         {without_mean:.2} deg (last rest {without_end:.2}, worst frame {without_worst:.2})"
    );
    assert!(with_mean <= 3.0, "{with_mean}");
    assert!(with_mean < without_mean, "{with_mean} vs {without_mean}");
}

#[test]
fn a_step_during_rest_is_pulled_back_gradually() {
    let rate = 200.0;
    let live = [true; N];
    let rates = [0.02; N];
    let mut c = DriftCorrector::default();
    let step_at = 5.0;
    let sternum = Segment::Sternum.index();
    let mut prev = [0.0; N];
    let mut largest_change = 0.0f64;
    let mut err_at = Vec::new();
    for k in 0..(150.0 * rate) as u64 {
        let t = k as f64 / rate;
        let truth = standing(1.0, t);
        let mut measured = truth;
        if t >= step_at {
            measured[sternum] = yaw_rotation(30f64.to_radians()) * truth[sternum];
        }
        let corr = *c.update(t, &measured, &live, &rates);
        for i in 0..N {
            largest_change = largest_change.max(wrap(corr[i] - prev[i]).abs().to_degrees());
        }
        prev = corr;
        if k % (10 * rate as u64) == 0 {
            let e = heading_error_deg(
                &(yaw_rotation(corr[sternum]) * measured[sternum]),
                &truth[sternum],
            )
            .unwrap_or(f64::NAN);
            err_at.push((t, e));
        }
    }
    eprintln!("sternum error after a 30 deg step (t, deg): {err_at:.1?}");
    eprintln!("largest change of a correction in one frame: {largest_change:.4} deg");
    assert!(largest_change <= 0.1, "{largest_change}");
    let (_, end) = err_at.last().copied().unwrap_or((0.0, f64::NAN));
    assert!(end.abs() < 1.0, "sternum still {end} deg off");
    // Gradually: still most of the step a few seconds after it.
    let early = err_at.iter().find(|(t, _)| *t >= 10.0).map_or(0.0, |e| e.1);
    assert!(early > 20.0, "{early}");
    // The others were not dragged along.
    for s in Segment::ALL {
        if s != Segment::Sternum {
            assert!(c.corrections()[s.index()].abs().to_degrees() < 0.5, "{s}");
        }
    }
}

#[test]
fn a_head_turned_far_is_left_alone() {
    let live = [true; N];
    let rates = [0.02; N];
    let mut c = DriftCorrector::default();
    for k in 0..(60.0 * 100.0) as u64 {
        let t = k as f64 / 100.0;
        let mut w = standing(-2.0, t);
        let h = Segment::Head.index();
        w[h] *= rot_z(35.0);
        c.update(t, &w, &live, &rates);
    }
    assert!(c.at_rest());
    assert_eq!(c.corrections()[Segment::Head.index()], 0.0);
}

#[test]
fn a_gesturing_hand_keeps_its_correction_and_does_not_end_the_rest() {
    let live = [true; N];
    let mut c = DriftCorrector::default();
    let (lf, rh) = (Segment::LeftUpperLeg.index(), Segment::RightHand.index());
    let mut t = 0.0;
    let mut hand = None;
    while t < 20.0 {
        let mut w = standing(0.5, t);
        w[lf] = yaw_rotation(0.17) * w[lf];
        w[rh] = yaw_rotation(0.2 * (t * 3.0).sin()) * w[rh];
        let mut rates = [0.01; N];
        rates[rh] = 0.6;
        c.update(t, &w, &live, &rates);
        hand.get_or_insert(c.corrections()[rh]);
        t += 0.005;
    }
    assert!(c.at_rest());
    assert!(c.corrections()[lf].abs() > 0.01, "{:?}", c.corrections());
    assert_eq!(Some(c.corrections()[rh]), hand);
}

#[test]
fn a_hand_that_faces_elsewhere_in_a_walk_is_not_dragged_to_its_rest_heading() {
    // No drift at all; in slow motion the left hand faces 4 deg off the body (it trails),
    // at rest it faces forward. Its posture in motion is learned, so it keeps no correction.
    let live = [true; N];
    let mut c = DriftCorrector::default();
    let lh = Segment::LeftHand.index();
    let mut t = 0.0;
    while t < 600.0 {
        let walking = (t % 60.0) >= 10.0;
        let mut w = standing(0.5, t);
        let mut rates = [0.01; N];
        if walking {
            w[lh] = yaw_rotation(4f64.to_radians()) * w[lh];
            rates[Segment::Pelvis.index()] = 1.0;
        }
        c.update(t, &w, &live, &rates);
        t += 0.01;
    }
    let hand = c.corrections()[lh].to_degrees();
    assert!(hand.abs() < 1.0, "the hand was dragged by {hand} deg");
}

#[test]
fn in_slow_motion_the_trunk_is_pulled_slowly_and_never_jumps() {
    let live = [true; N];
    let mut c = DriftCorrector::default();
    let lf = Segment::LeftUpperLeg.index();
    let mut rates = [0.01; N];
    rates[Segment::Sternum.index()] = 1.0; // walking: moving, but slowly
    let mut t = 0.0;
    let mut last = 0.0f64;
    while t < 120.0 {
        let mut w = standing(0.5, t);
        w[lf] = yaw_rotation(0.17) * w[lf];
        let now = c.update(t, &w, &live, &rates)[lf];
        assert!((now - last).abs() < 0.01f64.to_radians(), "a jump at {t}");
        last = now;
        t += 0.005;
    }
    assert!(!c.at_rest());
    // 0.17 rad pulled with a 40 s time constant for 120 s: most of it.
    assert!(last < -0.12 && last > -0.18, "{last}");
}

#[test]
fn in_motion_the_corrections_are_frozen() {
    let live = [true; N];
    let mut c = DriftCorrector::default();
    let lf = Segment::LeftUpperLeg.index();
    // Rest with a 10 deg offset on one leg: corrections move.
    let mut t = 0.0;
    while t < 20.0 {
        let mut w = standing(0.5, t);
        w[lf] = yaw_rotation(0.17) * w[lf];
        c.update(t, &w, &live, &[0.01; N]);
        t += 0.005;
    }
    let frozen = *c.corrections();
    assert!(frozen[lf].abs() > 0.01, "{frozen:?}");
    // Fast motion (one trunk segment is enough), with the headings all over the place:
    // nothing moves, nor in the settle time after it.
    while t < 40.0 {
        let u = (t - 20.0) / 20.0;
        let mut w = moving(0.5 + 2.0 * u, u);
        w[lf] = yaw_rotation(0.5) * w[lf];
        let mut rates = [0.01; N];
        rates[Segment::Sternum.index()] = 5.0;
        assert_eq!(c.update(t, &w, &live, &rates), &frozen);
        assert!(!c.correcting());
        t += 0.005;
    }
    let end = t;
    while t < end + 0.7 {
        let w = standing(0.5, t);
        assert_eq!(c.update(t, &w, &live, &[0.01; N]), &frozen);
        t += 0.005;
    }
    while t < end + 1.0 {
        c.update(t, &standing(0.5, t), &live, &[0.01; N]);
        t += 0.005;
    }
    assert_ne!(
        c.corrections(),
        &frozen,
        "corrections resume after the settle time"
    );
    c.reset();
    assert_eq!(c.corrections(), &[0.0; N]);
    assert!(!c.at_rest());
}

#[test]
fn nan_and_missing_inputs_are_harmless() {
    let mut c = DriftCorrector::default();
    let nan_q = Rotation::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
    let inf_q = Rotation::new_unchecked(nalgebra::Quaternion::new(f64::INFINITY, 1.0, 0.0, 0.0));
    let mut rng = Lcg(99);
    let mut t = 0.0;
    for k in 0..20_000u64 {
        let mut w = standing(0.1, t);
        let mut live = [true; N];
        let mut rates = [0.01; N];
        for i in 0..N {
            let r = rng.next();
            if r < 0.1 {
                w[i] = nan_q;
            } else if r < 0.15 {
                w[i] = inf_q;
            } else if r < 0.2 {
                rates[i] = f64::NAN;
            } else if r < 0.25 {
                rates[i] = f64::INFINITY;
            } else if r < 0.35 {
                live[i] = false;
            } else if r < 0.4 {
                w[i] = yaw_rotation(0.3) * w[i];
            }
        }
        if k % 997 == 0 {
            live = [false; N];
        }
        let tt = match k % 1500 {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => t - 1.0,
            _ => t,
        };
        let out = c.update(tt, &w, &live, &rates);
        assert!(
            out.iter().all(|v| v.is_finite() && v.abs() <= PI),
            "{out:?}"
        );
        let mut applied = w;
        c.apply(&mut applied, &live);
        for i in 0..N {
            if live[i] && finite_rotation(&w[i]) {
                assert!(finite_rotation(&applied[i]));
            }
        }
        t += 0.005;
    }
    // Nothing live at all, and every segment pointing straight up (no heading).
    let up = [rot_x(90.0); N];
    for k in 0..400 {
        let out = c.update(200.0 + k as f64 * 0.005, &up, &[true; N], &[0.0; N]);
        assert!(out.iter().all(|v| v.is_finite()));
    }
    let out = c.update(300.0, &[nan_q; N], &[false; N], &[f64::NAN; N]);
    assert!(out.iter().all(|v| v.is_finite()));
    let _ = rate_between(&nan_q, &nan_q, 0.005); // no panic (NaN, left out by update)
    assert!(rate_between(&rot_x(0.0), &rot_x(1.0), 0.0).is_nan());
    let r = rate_between(&rot_x(0.0), &rot_x(1.0), 0.01);
    assert!((r - 1f64.to_radians() / 0.01).abs() < 1e-9, "{r}");
}
