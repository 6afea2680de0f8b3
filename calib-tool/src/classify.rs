//! Binding nodes to segments and working out how each is strapped on.
//!
//! 1. Features of every node in every gesture (turn compensated).
//! 2. Score of every node for every declared segment (the model's smallest signed distance).
//! 3. One node per segment: the assignment that maximises the total score (Kuhn-Munkres).
//! 4. A bound node whose score is below the model's threshold, or negative, is not trusted, nor
//!    an assignment that a swap of two nodes or a cycle of three comes within the model's
//!    margin of: the gesture that tells them apart is asked for again. Nothing is written until
//!    every node is bound with margin.
//! 5. Strapping: `segment_from_sensor = Rz(-α) · Q_P`, with α the subject's heading in the
//!    T-pose (the nodes share the ENU world), found by matching the horizontal part of every
//!    measured transform's rotation vector to the nominal gesture's, pooled over all nodes.

use crate::features::{Capture, compensated_transforms, compensated_with, horizontal};
use crate::model::Model;
use flextrack_shared::body::{BodyModel, Segment};
use flextrack_shared::math::{Feature, Rotation, yaw_rotation};
use flextrack_shared::pose::{Gesture, GestureShape, gesture_pose};
use pathfinding::kuhn_munkres::kuhn_munkres;
use pathfinding::matrix::Matrix;

/// One node's result.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeResult {
    pub node: usize,
    pub segment: Segment,
    pub margin: f64,
    /// Gesture whose line gave the margin.
    pub limited_by: Option<Gesture>,
    pub segment_from_sensor: Rotation,
    /// Yaw of the node's world frame against the subject's body frame, radians.
    pub alpha: f64,
}

/// What the classification decided.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Every node bound with margin.
    Bound {
        nodes: Vec<NodeResult>,
        /// Direction the subject faced in the T-pose (radians, counter-clockwise from north).
        heading: f64,
        smallest_margin: f64,
        turns: Vec<(Gesture, f64)>,
    },
    /// A gesture must be done again.
    Repeat {
        gesture: Gesture,
        reason: String,
        smallest_margin: f64,
    },
}

/// Why nothing could be decided at all.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClassifyError {
    #[error(
        "{nodes} nodes but {segments} declared segments: every declared segment needs exactly one node"
    )]
    Count { nodes: usize, segments: usize },
    #[error("gesture {0} was not captured")]
    Missing(Gesture),
}

/// Scores below this are clipped (keeps the integer weights of the assignment finite).
const SCORE_CLIP: f64 = 100.0;

pub fn classify(
    model: &Model,
    declared: &[Segment],
    tpose: &Capture,
    captures: &[Capture],
    gestures: &[Gesture],
    body: &BodyModel,
) -> Result<Outcome, ClassifyError> {
    classify_with_turns(model, declared, tpose, captures, gestures, body, None)
}

/// [`classify`] with the subject's turn between the T-pose and each gesture given (radians, in
/// `gestures` order) instead of estimated from these nodes: for classifying a few nodes, none
/// of which may stand still in the gestures, with the turn found from all of them.
pub fn classify_with_turns(
    model: &Model,
    declared: &[Segment],
    tpose: &Capture,
    captures: &[Capture],
    gestures: &[Gesture],
    body: &BodyModel,
    turns: Option<&[f64]>,
) -> Result<Outcome, ClassifyError> {
    let n = tpose.world_from_sensor.len();
    if n != declared.len() {
        return Err(ClassifyError::Count {
            nodes: n,
            segments: declared.len(),
        });
    }
    // 1. Features and compensated transforms per gesture.
    let mut per_gesture = Vec::new();
    for (k, g) in gestures.iter().enumerate() {
        let c = captures
            .iter()
            .find(|c| c.pose == *g)
            .ok_or(ClassifyError::Missing(*g))?;
        let (q_t, turn) = match turns.and_then(|t| t.get(k)) {
            Some(&turn) => (compensated_with(tpose, c, turn), turn),
            None => compensated_transforms(tpose, c),
        };
        per_gesture.push((*g, q_t, turn));
    }
    let node_features: Vec<Vec<(Gesture, Feature)>> = (0..n)
        .map(|i| {
            per_gesture
                .iter()
                .map(|(g, q_t, _)| (*g, Feature::of_transform(&q_t[i])))
                .collect()
        })
        .collect();
    // 2. Scores.
    let mut scores = vec![vec![(0.0, None); declared.len()]; n];
    for (i, f) in node_features.iter().enumerate() {
        for (j, s) in declared.iter().enumerate() {
            scores[i][j] = model.score(f, *s, declared);
        }
    }
    // 3. Assignment maximising the total (clipped) score.
    let weights = Matrix::from_fn(n, declared.len(), |(i, j)| {
        (scores[i][j].0.clamp(-SCORE_CLIP, SCORE_CLIP) * 1e6).round() as i64
    });
    let (_, assignment) = kuhn_munkres(&weights);
    // 4. Trust. Each node must lie near its segment's class region (a gesture not done at
    // all puts nodes far outside), and the assignment must beat every swap of two nodes, and
    // every cycle of three, by a margin (per node moved): that is what decides between
    // look-alike segments of one subject.
    let mut smallest = f64::INFINITY;
    let mut weakest: Option<(String, f64, Option<Gesture>)> = None;
    let s = |i: usize, j: usize| scores[i][j].0.min(SCORE_CLIP);
    // The gesture that tells segments `a` and `b` (indices into `declared`) apart.
    let apart = |a: usize, b: usize| {
        gestures.iter().copied().find(|g| {
            crate::model::class_of(*g, declared[a]) != crate::model::class_of(*g, declared[b])
        })
    };
    for (i, &j) in assignment.iter().enumerate() {
        let (m, g) = scores[i][j];
        let outside = m + model.outside_tolerance;
        if outside < smallest {
            smallest = outside;
            weakest = Some((
                format!(
                    "node {} lies {:.3} outside the region of {}",
                    i + 1,
                    -m,
                    declared[j]
                ),
                outside,
                g,
            ));
        }
        for (k, &l) in assignment.iter().enumerate().skip(i + 1) {
            let gain = 0.5 * (s(i, j) + s(k, l) - s(i, l) - s(k, j));
            if gain < smallest {
                smallest = gain;
                let g = apart(j, l);
                weakest = Some((
                    format!(
                        "nodes {} and {} could be {} and {} either way round (margin {gain:.3})",
                        i + 1,
                        k + 1,
                        declared[j],
                        declared[l]
                    ),
                    gain,
                    g,
                ));
            }
        }
    }
    // Three nodes passed round in a cycle: a rearrangement no swap of two is.
    let n_bound = assignment.len();
    for i in 0..n_bound {
        for k in i + 1..n_bound {
            for l in k + 1..n_bound {
                let (a, b, c) = (assignment[i], assignment[k], assignment[l]);
                let now = s(i, a) + s(k, b) + s(l, c);
                for (x, y, z) in [(b, c, a), (c, a, b)] {
                    let gain = (now - (s(i, x) + s(k, y) + s(l, z))) / 3.0;
                    if gain < smallest {
                        smallest = gain;
                        let g = apart(a, x);
                        weakest = Some((
                            format!(
                                "nodes {}, {} and {} could be {}, {} and {} in another order (margin {gain:.3})",
                                i + 1,
                                k + 1,
                                l + 1,
                                declared[a],
                                declared[b],
                                declared[c]
                            ),
                            gain,
                            g,
                        ));
                    }
                }
            }
        }
    }
    if let Some((reason, m, g)) = weakest
        && m < model.margin_threshold
    {
        return Ok(Outcome::Repeat {
            gesture: g
                .or_else(|| gestures.first().copied())
                .unwrap_or(Gesture::UpperLimbs),
            reason,
            smallest_margin: m,
        });
    }
    // 5. Strapping.
    let shape = GestureShape::default();
    let nominal: Vec<(Gesture, flextrack_shared::pose::BodyPose)> = gestures
        .iter()
        .map(|g| (*g, gesture_pose(*g, &shape, body)))
        .collect();
    // One yaw for all nodes: they share the ENU world (9-axis mode, the JY901's default), so
    // every node's alpha is the subject's heading; pooling all nodes and gestures weights the
    // large, well-defined rotations (thighs, arms in the bow) over the small ones (pelvis).
    let (mut cross, mut dot) = (0.0, 0.0);
    for (i, &j) in assignment.iter().enumerate() {
        let seg = declared[j];
        for ((_, q_t, _), (_, pose)) in per_gesture.iter().zip(&nominal) {
            let u = horizontal(&pose.get(seg));
            let v = horizontal(&q_t[i]);
            cross += u[0] * v[1] - u[1] * v[0];
            dot += u[0] * v[0] + u[1] * v[1];
        }
    }
    let heading = cross.atan2(dot);
    let nodes: Vec<NodeResult> = assignment
        .iter()
        .enumerate()
        .map(|(i, &j)| NodeResult {
            node: i,
            segment: declared[j],
            margin: scores[i][j].0,
            limited_by: scores[i][j].1,
            segment_from_sensor: yaw_rotation(-heading) * tpose.world_from_sensor[i],
            alpha: heading,
        })
        .collect();
    Ok(Outcome::Bound {
        nodes,
        heading,
        smallest_margin: smallest,
        turns: per_gesture.iter().map(|(g, _, t)| (*g, *t)).collect(),
    })
}
