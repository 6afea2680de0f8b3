//! Evaluation on held-out virtual subjects: the whole pipeline (features, turn compensation,
//! SVM scores, assignment, trust check) on sessions whose seeds training never used.

use crate::LabError;
use crate::session::{Conditions, simulate};
use crate::train::evaluation_seed;
use flextrack_calib::classify::{Outcome, classify};
use flextrack_calib::model::{Model, gestures_for};
use flextrack_shared::body::{BodyModel, Segment};
use serde::Serialize;
use std::collections::BTreeMap;

#[derive(Debug, Clone, Default, Serialize)]
pub struct Tally {
    pub condition: String,
    pub sessions: usize,
    /// Bound, every node on its true segment.
    pub fully_correct: usize,
    /// Nodes bound to their true segment (sessions that were bound).
    pub nodes_correct: usize,
    pub nodes_bound: usize,
    /// Nodes bound to the mirror of their true segment.
    pub left_right_swaps: usize,
    /// Sessions where the tool asked for a gesture again.
    pub asked_to_repeat: usize,
    /// Sessions bound with at least one wrong node: a wrong calibration written.
    pub wrong_bindings_written: usize,
    /// Smallest margin of a bound session.
    pub smallest_margin: f64,
    /// Largest strapping error over all correctly bound nodes, degrees.
    pub worst_strapping_deg: f64,
    /// Mean strapping error, degrees.
    pub mean_strapping_deg: f64,
    /// Why sessions were asked to repeat: the segments the trust check could not tell apart
    /// (or the one a node lay outside of), and how often.
    pub repeat_reasons: BTreeMap<String, usize>,
    /// The wrong bindings written: which segments' nodes went where ("LeftHand on
    /// RightHand, ..."), with the session's smallest margin.
    pub wrong: Vec<String>,
    /// Sessions bound with the 3-D check's binding over the SVM's.
    pub overruled: usize,
    /// The 3-D check of every session.
    #[serde(skip)]
    pub checks: Vec<CheckRecord>,
}

/// What the 3-D check said about one session, and the truth.
#[derive(Debug, Clone, Copy)]
pub struct CheckRecord {
    pub svm_right: bool,
    pub margin: f64,
    pub best_same: bool,
    pub best_right: bool,
}

fn record(
    c: &flextrack_calib::classify::ShapeCheck,
    segments: &[Segment],
    truth: &[(Segment, flextrack_shared::math::Rotation)],
) -> CheckRecord {
    let right = |b: &[usize]| b.iter().zip(truth).all(|(&j, t)| segments[j] == t.0);
    CheckRecord {
        svm_right: right(&c.svm),
        margin: c.margin,
        best_same: c.best == c.svm,
        best_right: right(&c.best),
    }
}

/// The segments a repeat's reason names, without node numbers or margins: "swap: A and B",
/// "cycle: A, B and C", "outside: A".
pub fn reason_kind(reason: &str) -> String {
    if let Some((_, seg)) = reason.split_once("outside the region of ") {
        return format!("outside: {seg}");
    }
    if let Some((_, rest)) = reason.split_once(" could be ") {
        if let Some((segs, _)) = rest.split_once(" either way round") {
            return format!("swap: {segs}");
        }
        if let Some((segs, _)) = rest.split_once(" in another order") {
            return format!("cycle: {segs}");
        }
        if let Some((segs, _)) = rest.split_once(" (the features say") {
            return format!("judges differ: {segs}");
        }
    }
    reason.to_owned()
}

pub fn evaluate(
    model: &Model,
    name: &str,
    cond: &Conditions,
    sessions: usize,
    seed: u64,
    segments: &[Segment],
    mut progress: impl FnMut(usize),
) -> Result<Tally, LabError> {
    let gestures = gestures_for(segments);
    let mut t = Tally {
        condition: name.to_owned(),
        sessions,
        smallest_margin: f64::INFINITY,
        ..Tally::default()
    };
    let mut strap_sum = 0.0;
    let mut strap_n = 0usize;
    for k in 0..sessions {
        let s = simulate(evaluation_seed(seed, k), segments, &gestures, cond)?;
        let body = BodyModel::from_height(s.body_height_m);
        match classify(model, segments, &s.tpose, &s.gestures, &gestures, &body)? {
            Outcome::Repeat {
                reason,
                shape_check,
                ..
            } => {
                t.checks.push(record(&shape_check, segments, &s.truth));
                t.asked_to_repeat += 1;
                *t.repeat_reasons.entry(reason_kind(&reason)).or_default() += 1;
            }
            Outcome::Bound {
                nodes,
                smallest_margin,
                shape_check,
                overruled,
                ..
            } => {
                t.overruled += usize::from(!overruled.is_empty());
                t.smallest_margin = t.smallest_margin.min(smallest_margin);
                let mut all = true;
                let mut misplaced = Vec::new();
                for r in &nodes {
                    let (truth, strap) = s.truth[r.node];
                    t.nodes_bound += 1;
                    if r.segment == truth {
                        t.nodes_correct += 1;
                        let err = r.segment_from_sensor.angle_to(&strap).to_degrees();
                        t.worst_strapping_deg = t.worst_strapping_deg.max(err);
                        strap_sum += err;
                        strap_n += 1;
                    } else {
                        all = false;
                        misplaced
                            .push(format!("{truth} on {} (margin {:.3})", r.segment, r.margin));
                        if r.segment == truth.mirror() {
                            t.left_right_swaps += 1;
                        }
                    }
                }
                t.checks.push(record(&shape_check, segments, &s.truth));
                if all {
                    t.fully_correct += 1;
                } else {
                    t.wrong_bindings_written += 1;
                    t.wrong.push(format!(
                        "session {k}: {}; smallest margin {smallest_margin:.3}; 3-D check {:.4}",
                        misplaced.join(", "),
                        shape_check.margin
                    ));
                }
            }
        }
        progress(k + 1);
    }
    t.mean_strapping_deg = if strap_n > 0 {
        strap_sum / strap_n as f64
    } else {
        0.0
    };
    Ok(t)
}

/// The 3-D check's figures of a condition: how the thresholds of
/// [`flextrack_calib::model::ShapeRule`] were chosen, and whether they still hold.
pub fn print_check_analysis(t: &Tally) {
    let q = |mut v: Vec<f64>| -> String {
        if v.is_empty() {
            return "-".into();
        }
        v.sort_by(f64::total_cmp);
        let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        format!(
            "min {:.3} p1 {:.3} p50 {:.3} (n {})",
            at(0.0),
            at(0.01),
            at(0.5),
            v.len()
        )
    };
    let c = &t.checks;
    let differ = c.iter().filter(|r| !r.best_same).count();
    println!(
        "3-D check, {}: SVM binding right: 3-D margin {}; wrong: {}; the judges differed in {differ} sessions (3-D right in {}, SVM right in {}), the 3-D binding taken in {}",
        t.condition,
        q(c.iter().filter(|r| r.svm_right).map(|r| r.margin).collect()),
        q(c.iter()
            .filter(|r| !r.svm_right)
            .map(|r| r.margin)
            .collect()),
        c.iter().filter(|r| !r.best_same && r.best_right).count(),
        c.iter().filter(|r| !r.best_same && r.svm_right).count(),
        t.overruled,
    );
}

#[cfg(test)]
mod tests {
    use super::reason_kind;

    #[test]
    fn repeat_reasons_name_the_segments_only() {
        assert_eq!(
            reason_kind(
                "nodes 3 and 7 could be LeftUpperArm and LeftForearm either way round (margin 0.012)"
            ),
            "swap: LeftUpperArm and LeftForearm"
        );
        assert_eq!(
            reason_kind(
                "nodes 1, 2 and 9 could be Head, Pelvis and Sternum in another order (margin 0.020)"
            ),
            "cycle: Head, Pelvis and Sternum"
        );
        assert_eq!(
            reason_kind("node 4 lies 0.210 outside the region of RightHand"),
            "outside: RightHand"
        );
        assert_eq!(
            reason_kind(
                "node 5 could be LeftShoulder or Pelvis (the features say LeftShoulder, by 0.002; the 3-D shapes Pelvis, by 0.185)"
            ),
            "judges differ: LeftShoulder or Pelvis"
        );
        assert_eq!(reason_kind("something else"), "something else");
    }
}
