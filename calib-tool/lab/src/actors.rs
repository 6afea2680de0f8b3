//! Several actors in the lab (issue 30): two virtual walkers at once, their nodes mixed, split
//! back into actors by [`flextrack_calib::walk::split_actors`], against the truth.

use crate::LabError;
use crate::walks::{WalkConditions, WalkSession, simulate_walk};
use flextrack_calib::walk::{Recording, split_actors};
use flextrack_shared::body::Segment;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// How the split fared over sessions of two actors.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SplitTally {
    pub condition: String,
    pub sessions: usize,
    /// Every node given to its own actor.
    pub split_right: usize,
    /// Refused (nothing written): the reasons, first few.
    pub refused: usize,
    /// Sessions with a node given to the other actor (must be 0).
    pub wrong_sessions: usize,
    pub wrong_nodes: usize,
    /// With a motion model: sessions whose every node of both actors the walk bound, sure and
    /// right; nodes bound sure to a wrong segment (must be 0); nodes sure, of all nodes split.
    pub bound_by_walk: usize,
    pub sure_but_wrong: usize,
    pub nodes_sure: usize,
    pub nodes: usize,
    /// With a motion model and a pose model: then each actor's T-pose and the gestures the
    /// walk left (`walk::settle`, as the live tool does): sessions whose calibration of both
    /// actors is written right, written with a wrong segment (must be 0), not written.
    pub written_right: usize,
    pub written_wrong: usize,
    pub not_written: usize,
    pub reasons: Vec<String>,
}

/// Two walks as one recording: both actors' nodes, in an order drawn from `seed`; returns the
/// recording and each node's actor.
pub fn two_actor_walk(a: &Recording, b: &Recording, seed: u64) -> (Recording, Vec<usize>) {
    let (rec, who) = two_actor_walk_nodes(a, b, seed);
    (rec, who.iter().map(|w| w.0).collect())
}

/// [`two_actor_walk`] with each node's actor and its index in that actor's walk.
pub fn two_actor_walk_nodes(
    a: &Recording,
    b: &Recording,
    seed: u64,
) -> (Recording, Vec<(usize, usize)>) {
    let ticks = a.ticks().min(b.ticks());
    let mut nodes: Vec<(usize, usize)> = (0..a.nodes())
        .map(|i| (0, i))
        .chain((0..b.nodes()).map(|i| (1, i)))
        .collect();
    nodes.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let of = |actor: usize| if actor == 0 { a } else { b };
    let with_acc = !a.acc_sensor_g.is_empty() && !b.acc_sensor_g.is_empty();
    let rec = Recording {
        rate_hz: a.rate_hz,
        world_from_sensor: nodes
            .iter()
            .map(|&(actor, i)| of(actor).world_from_sensor[i][..ticks].to_vec())
            .collect(),
        acc_sensor_g: if with_acc {
            nodes
                .iter()
                .map(|&(actor, i)| {
                    of(actor).acc_sensor_g[i][..ticks.min(of(actor).acc_sensor_g[i].len())].to_vec()
                })
                .collect()
        } else {
            Vec::new()
        },
    };
    (rec, nodes)
}

/// The split on `sessions` pairs of held-out virtual walks (each actor its own seed, body,
/// heading and path), or walking together as `together` says.
/// With `model`, each actor's nodes (as split) are then bound by the walk method.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_split(
    name: &str,
    cond: &WalkConditions,
    segments: &[Segment],
    sessions: usize,
    seed: u64,
    together: Together,
    model: Option<(
        &flextrack_calib::walk::MotionModel,
        &flextrack_calib::model::Model,
    )>,
    mut progress: impl FnMut(usize),
) -> Result<SplitTally, LabError> {
    use flextrack_calib::features::Capture;
    use flextrack_calib::walk::{Settled, settle};
    let mut t = SplitTally {
        condition: name.to_owned(),
        sessions,
        ..SplitTally::default()
    };
    for k in 0..sessions {
        let sa = crate::train::evaluation_seed(seed, 2 * k);
        let sb = if together == Together::InStep {
            sa
        } else {
            crate::train::evaluation_seed(seed, 2 * k + 1)
        };
        let a = simulate_walk(sa, segments, cond)?;
        let b = simulate_walk(sb, segments, cond)?;
        let b_rec = match together {
            Together::InStepFor(s) => in_step_for(&a, &b, s),
            _ => b.recording.clone(),
        };
        let (rec, who) = two_actor_walk_nodes(&a.recording, &b_rec, sa ^ 0xAC70);
        let truth: Vec<usize> = who.iter().map(|w| w.0).collect();
        match split_actors(&rec, 2) {
            Ok(actor) => {
                if let Some((m, pose_model)) = model {
                    // Each group as the split gave it, bound to the segments an actor wears.
                    let mut all_right = true;
                    // Then settled: None when nothing is written.
                    let mut written: Option<bool> = Some(true);
                    for g in 0..2 {
                        let which: Vec<usize> =
                            (0..actor.len()).filter(|&i| actor[i] == g).collect();
                        let sub = rec.subset(&which);
                        let Ok(an) = flextrack_calib::walk::analyse(&sub) else {
                            all_right = false;
                            written = None;
                            continue;
                        };
                        let bindings = flextrack_calib::walk::bind(m, &an, segments);
                        // The T-pose and gestures the group's nodes held (each node in its
                        // own actor's session), as the live tool captures them.
                        let held = |c: &dyn Fn(&WalkSession) -> &Capture| Capture {
                            pose: c(&a).pose,
                            world_from_sensor: which
                                .iter()
                                .map(|&i| {
                                    let (act, idx) = who[i];
                                    c(if act == 0 { &a } else { &b }).world_from_sensor[idx]
                                })
                                .collect(),
                            max_deviation_deg: c(&a).max_deviation_deg,
                        };
                        let tpose = held(&|s: &WalkSession| &s.tpose);
                        let gestures: Vec<Capture> = (0..a.gestures.len())
                            .map(|k| held(&|s: &WalkSession| &s.gestures[k]))
                            .collect();
                        let own = who[which[0]].0;
                        let body = flextrack_shared::body::BodyModel::from_height(if own == 0 {
                            a.body_height_m
                        } else {
                            b.body_height_m
                        });
                        match settle(
                            pose_model,
                            &sub,
                            &an,
                            &bindings,
                            &tpose,
                            &gestures,
                            &body,
                            !cond.six_axis,
                        ) {
                            Ok(Settled::Bound { nodes, .. }) => {
                                let right = nodes.iter().all(|r| {
                                    let (act, idx) = who[which[r.node]];
                                    let s = if act == 0 { &a } else { &b };
                                    act == own && s.truth[idx].0 == r.segment
                                });
                                if let Some(w) = &mut written {
                                    *w &= right;
                                }
                            }
                            _ => written = None,
                        }
                        for r in bindings {
                            let (act, idx) = who[which[r.node]];
                            let true_seg = if act == 0 {
                                a.truth[idx].0
                            } else {
                                b.truth[idx].0
                            };
                            t.nodes += 1;
                            if r.sure {
                                t.nodes_sure += 1;
                                if r.segment != true_seg {
                                    t.sure_but_wrong += 1;
                                    t.reasons.push(format!(
                                        "session {k}: a node of {true_seg} bound sure to {} (margin {:.1})",
                                        r.segment, r.margin
                                    ));
                                }
                            }
                            all_right &= r.sure && r.segment == true_seg;
                        }
                    }
                    match written {
                        Some(true) => t.written_right += 1,
                        Some(false) => t.written_wrong += 1,
                        None => t.not_written += 1,
                    }
                    if all_right {
                        t.bound_by_walk += 1;
                    }
                }
                // Labels are arbitrary: the split is right when it is the truth or its swap.
                let same = actor.iter().zip(&truth).filter(|(x, y)| x == y).count();
                let wrong = same.min(truth.len() - same);
                if wrong == 0 {
                    t.split_right += 1;
                } else {
                    t.wrong_sessions += 1;
                    t.wrong_nodes += wrong;
                }
            }
            Err(e) => {
                t.refused += 1;
                if t.reasons.len() < 4 {
                    t.reasons.push(format!("session {k}: {e}"));
                }
            }
        }
        progress(k + 1);
    }
    Ok(t)
}

/// How two lab walkers walk together.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Together {
    /// Each on a path of their own.
    Apart,
    /// The same walk the whole time (one subject twice: the split must refuse).
    InStep,
    /// Side by side for the first this many seconds of the recording, each turn of one the
    /// other's at the same time, then each their own way.
    InStepFor(f64),
}

/// The heading of every tick of `s`'s walk (radians, unwrapped): its pelvis's, else its first
/// node's segment.
fn headings(s: &WalkSession) -> Vec<f64> {
    let i = s
        .truth
        .iter()
        .position(|t| t.0 == Segment::Pelvis)
        .unwrap_or(0);
    let sensor_from_segment = s.truth[i].1.inverse();
    let mut out: Vec<f64> = Vec::with_capacity(s.recording.ticks());
    for q in &s.recording.world_from_sensor[i] {
        let h = flextrack_shared::math::heading_of(&(q * sensor_from_segment)).unwrap_or(0.0);
        let h = match out.last() {
            Some(prev) => prev + flextrack_shared::math::wrap_pi(h - prev),
            None => h,
        };
        out.push(h);
    }
    out
}

/// `b`'s walk turned about the vertical, tick by tick, so that for the first `seconds` its
/// heading changes exactly as `a`'s does (two people walking side by side, in step), and from
/// there on by `b`'s own turns (the turn it had then is kept). `b`'s gait and its nodes'
/// accelerations in their own frames are `b`'s own (the few centripetal mg a changed turn
/// would add are left out).
pub fn in_step_for(a: &WalkSession, b: &WalkSession, seconds: f64) -> Recording {
    let (ha, hb) = (headings(a), headings(b));
    let ticks = b.recording.ticks().min(ha.len()).min(hb.len());
    let until = ((seconds * b.recording.rate_hz) as usize).min(ticks.saturating_sub(1));
    let offset = |k: usize| {
        let k = k.min(until);
        (ha[k] - ha[0]) - (hb[k] - hb[0])
    };
    let mut rec = b.recording.clone();
    for series in &mut rec.world_from_sensor {
        for (k, q) in series.iter_mut().enumerate().take(ticks) {
            *q = flextrack_shared::math::yaw_rotation(offset(k)) * *q;
        }
    }
    rec
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn two_walkers_split_and_walkers_in_step_are_refused() {
        let cond = WalkConditions::default();
        let model = flextrack_calib::walk::MotionModel::default_model().unwrap();
        let t = evaluate_split(
            "apart",
            &cond,
            &Segment::ALL,
            6,
            5,
            Together::Apart,
            Some((
                &model,
                &flextrack_calib::model::Model::default_model().unwrap(),
            )),
            |_| {},
        )
        .unwrap();
        assert_eq!(t.sure_but_wrong, 0, "{t:?}");
        assert_eq!(t.written_wrong, 0, "{t:?}");
        assert!(t.written_right >= 1, "{t:?}");
        assert!(t.bound_by_walk >= 1, "{t:?}");
        assert_eq!(t.wrong_sessions, 0, "{t:?}");
        assert_eq!(t.split_right + t.refused, 6, "{t:?}");
        assert!(t.split_right >= 4, "{t:?}");
        let t = evaluate_split(
            "in step",
            &cond,
            &Segment::ALL,
            2,
            5,
            Together::InStep,
            None,
            |_| {},
        )
        .unwrap();
        assert_eq!(t.wrong_sessions, 0, "{t:?}");
        assert_eq!(t.refused, 2, "{t:?}");
        assert!(t.reasons[0].contains("walk apart"), "{:?}", t.reasons);
    }

    #[test]
    fn in_step_for_a_while_turns_one_walker_as_the_other_then_lets_go() {
        let cond = WalkConditions::default();
        let a = simulate_walk(11, &Segment::ALL, &cond).unwrap();
        let b = simulate_walk(12, &Segment::ALL, &cond).unwrap();
        let together = in_step_for(&a, &b, 6.0);
        let mut b2 = b.clone();
        b2.recording = together;
        let (ha, hb, hb2) = (headings(&a), headings(&b), headings(&b2));
        let k = (6.0 * b.recording.rate_hz) as usize;
        // Until 6 s: b's heading changes as a's does; after it, as b's own.
        for j in [k / 3, k / 2, k - 1] {
            assert!(
                ((hb2[j] - hb2[0]) - (ha[j] - ha[0])).abs() < 1e-6,
                "tick {j}"
            );
        }
        for j in [k + 100, hb.len() - 1] {
            let own = (hb[j] - hb[k]) - (hb2[j] - hb2[k]);
            assert!(own.abs() < 1e-6, "tick {j}: {own}");
        }
    }
}

/// How the pose rule ([`flextrack_calib::actors::posing_nodes`]) fared: one actor takes the
/// T-pose and the gestures while another stands still (arms down, swaying).
#[derive(Debug, Clone, Default, Serialize)]
pub struct PoseSplitTally {
    pub condition: String,
    pub sessions: usize,
    /// The posing actor's nodes found, exactly.
    pub split_right: usize,
    pub refused: usize,
    /// A node of the other actor taken, or one of the posing actor's left (must be 0).
    pub wrong: usize,
    /// Then every posing node bound to its own segment by the pose procedure.
    pub bound_right: usize,
    pub bound_wrong: usize,
    /// The least a posing node turned over the poses, and its segment; the most a still one
    /// turned, degrees.
    pub least_posing_deg: f64,
    pub least_posing_segment: String,
    pub most_still_deg: f64,
    pub reasons: Vec<String>,
}

/// `sessions` pairs of held-out virtual subjects: actor A (each session its own seed, body,
/// strapping), at rest, turns on the spot to face the other way and takes the T-pose and the
/// gestures of `segments`; actor B stands still through them, each of its captures turned by a
/// sway of `sway_deg` (sd, per axis) on top of the sensor noise. A's nodes are told as the live
/// tool tells them (the rest before and the T-pose after the turn), then classified.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_pose_split(
    name: &str,
    segments: &[Segment],
    sessions: usize,
    seed: u64,
    cond: &crate::session::Conditions,
    sway_deg: f64,
    model: &flextrack_calib::model::Model,
    mut progress: impl FnMut(usize),
) -> Result<PoseSplitTally, LabError> {
    use crate::session::{gaussian3, simulate};
    use flextrack_calib::actors::{posing_nodes, turned_deg};
    use flextrack_calib::classify::{Outcome, classify};
    use flextrack_calib::features::Capture;
    use flextrack_calib::model::gestures_for;
    use flextrack_shared::body::BodyModel;
    use flextrack_shared::math::Rotation;
    use flextrack_shared::pose::Gesture;
    use rand::Rng;
    let gestures = gestures_for(segments);
    let mut t = PoseSplitTally {
        condition: name.to_owned(),
        least_posing_deg: f64::INFINITY,
        ..PoseSplitTally::default()
    };
    for k in 0..sessions {
        let sa = seed * 1_000_003 + 2 * k as u64;
        let a = simulate(sa, segments, &gestures, cond)?;
        // A at rest before their turn (the same subject and strapping: the same seed).
        let a_rest = simulate(sa, segments, &[Gesture::ArmsDown], cond)?;
        let b = simulate(sa + 1, segments, &[Gesture::ArmsDown], cond)?;
        let mut rng = ChaCha8Rng::seed_from_u64(sa ^ 0x57A4D);
        let standing = &b.gestures[0];
        // A turns on the spot to face about the other way (within 20 deg) before the T-pose.
        let turn = flextrack_shared::math::yaw_rotation(
            (180.0 + rng.random_range(-20.0..=20.0f64)).to_radians(),
        );
        let turned = |c: &Capture| Capture {
            pose: c.pose,
            world_from_sensor: c.world_from_sensor.iter().map(|q| turn * q).collect(),
            max_deviation_deg: c.max_deviation_deg,
        };
        // The order the nodes stream in: both actors' mixed.
        let mut order: Vec<(usize, usize)> = (0..a.truth.len())
            .map(|i| (0, i))
            .chain((0..b.truth.len()).map(|i| (1, i)))
            .collect();
        order.shuffle(&mut rng);
        // Captures: everybody at rest, A's T-pose after the turn, A's gestures; B stands.
        let a_captures: Vec<Capture> = std::iter::once(a_rest.gestures[0].clone())
            .chain(std::iter::once(turned(&a.tpose)))
            .chain(a.gestures.iter().map(turned))
            .collect();
        let mixed: Vec<Capture> = a_captures
            .iter()
            .map(|c| Capture {
                pose: c.pose,
                world_from_sensor: order
                    .iter()
                    .map(|&(who, i)| {
                        if who == 0 {
                            c.world_from_sensor[i]
                        } else {
                            standing.world_from_sensor[i]
                                * Rotation::from_scaled_axis(gaussian3(
                                    &mut rng,
                                    sway_deg.to_radians(),
                                ))
                        }
                    })
                    .collect(),
                max_deviation_deg: c.max_deviation_deg,
            })
            .collect();
        // Whose nodes: from the rest before and the T-pose after the turn, as the tool does.
        let refs: Vec<&Capture> = mixed[..2].iter().collect();
        let turned = turned_deg(&refs);
        for (n, &(who, i)) in order.iter().enumerate() {
            if who == 0 {
                if turned[n] < t.least_posing_deg {
                    t.least_posing_deg = turned[n];
                    t.least_posing_segment = a.truth[i].0.name().to_owned();
                }
            } else {
                t.most_still_deg = t.most_still_deg.max(turned[n]);
            }
        }
        t.sessions += 1;
        let all: Vec<usize> = (0..order.len()).collect();
        match posing_nodes(&all, &refs, segments.len()) {
            Err(e) => {
                t.refused += 1;
                if t.reasons.len() < 5 {
                    t.reasons.push(format!("seed {sa}: {e}"));
                }
            }
            Ok(mine) => {
                if mine.iter().any(|&n| order[n].0 != 0) {
                    t.wrong += 1;
                    continue;
                }
                t.split_right += 1;
                let sub = |c: &Capture| Capture {
                    pose: c.pose,
                    world_from_sensor: mine.iter().map(|&n| c.world_from_sensor[n]).collect(),
                    max_deviation_deg: c.max_deviation_deg,
                };
                let tpose = sub(&mixed[1]);
                let caps: Vec<Capture> = mixed[2..].iter().map(sub).collect();
                let body = BodyModel::from_height(a.body_height_m);
                if let Ok(Outcome::Bound { nodes, .. }) =
                    classify(model, segments, &tpose, &caps, &gestures, &body)
                {
                    if nodes
                        .iter()
                        .all(|r| a.truth[order[mine[r.node]].1].0 == r.segment)
                    {
                        t.bound_right += 1;
                    } else {
                        t.bound_wrong += 1;
                    }
                }
            }
        }
        progress(k + 1);
    }
    Ok(t)
}
