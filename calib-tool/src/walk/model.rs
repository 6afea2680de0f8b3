//! The walk model: per-segment and per-pair feature distributions, the margins a binding must
//! have, the score of a binding. Trained by `flextrack-calib-lab train-motion`.

use super::*;
use flextrack_shared::body::{SEGMENT_COUNT, Segment};
use serde::{Deserialize, Serialize};

/// A feature's distribution for one class: a Student-t (ν = 4) per feature, so that one odd
/// feature costs a bounded amount instead of overruling the rest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dist {
    pub mean: Vec<f64>,
    pub sd: Vec<f64>,
}

const NU: f64 = 4.0;

impl Dist {
    /// [`Dist::log_likelihood`] of the features from `first` on.
    pub fn log_likelihood_from(&self, x: &[f64], first: usize) -> f64 {
        self.terms(x).skip(first).sum()
    }

    /// Student-t log-likelihood of the finite features of `x` (a missing one, NaN, counts
    /// nothing).
    pub fn log_likelihood(&self, x: &[f64]) -> f64 {
        self.terms(x).sum()
    }

    /// Every feature's term of the log-likelihood, in feature order (0 for a missing one).
    fn terms<'a>(&'a self, x: &'a [f64]) -> impl Iterator<Item = f64> + 'a {
        x.iter().zip(&self.mean).zip(&self.sd).map(|((v, m), s)| {
            if !v.is_finite() {
                return 0.0;
            }
            let z = (v - m) / s;
            -0.5 * (NU + 1.0) * (1.0 + z * z / NU).ln() - s.ln()
        })
    }
}

/// The motion model: what each segment's node and each pair of segments' nodes look like in a
/// walk, learned from virtual subjects (`flextrack-calib-lab train-motion`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionModel {
    pub format: String,
    pub id: String,
    pub seed: u64,
    pub sessions: usize,
    /// A node is bound only when every other binding of it (a swap with any node, or the
    /// mirror image of its side) scores at least this much (log-likelihood) worse.
    pub sure_margin: f64,
    /// The lowest score per node of a training walk's true binding: a walk whose best binding
    /// scores below this (less [`OOD_SLACK`]) does not look like the walks the model knows,
    /// and nothing of it is trusted.
    pub lowest_training_score: f64,
    /// Per segment, in id order.
    pub unary: Vec<Dist>,
    /// Per pair of segments `a < b`, at `a * 17 + b`.
    pub pair: Vec<Option<Dist>>,
    /// The margin a binding must have over exchanging segments `a` and `b` (at `a * 17 + b`):
    /// `sure_margin`, or more where cross-validation on the training walks found the model
    /// preferring that exchange (or its mirror image) to the truth, or coming close: 1.5 times
    /// the worst case plus 2, and what its tail puts at 2e-4 per walk (`flextrack-calib-lab`'s
    /// `walk_train::tail_margin`).
    /// The model is surer than it should be of some look-alikes (the trunk's nodes).
    pub required: Vec<f64>,
    /// Trained on 6-axis sensors (`train-motion --six-axis`): no heading is shared, so no
    /// node's side is taken from the model (its one side feature is the gait's chirality,
    /// which real walks contradicted); [`crate::walk::bind`] asks the turns instead.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub six_axis: bool,
}

/// How far below [`MotionModel::lowest_training_score`] (per node) a walk may score.
pub const OOD_SLACK: f64 = 20.0;

pub const MOTION_MODEL_FORMAT: &str = "flextrack-calib-motion-model/1";

/// The motion model shipped with the tool.
pub const DEFAULT_MOTION_MODEL_JSON: &str = include_str!("../../models/motion.json");
/// The motion model for 6-axis sensors shipped with the tool.
pub const SIX_AXIS_MOTION_MODEL_JSON: &str = include_str!("../../models/motion-6d.json");

impl MotionModel {
    /// The motion model in `path`, or the shipped one.
    pub fn load(path: Option<&std::path::Path>) -> Result<MotionModel, crate::model::ModelError> {
        crate::model::load_json(path, DEFAULT_MOTION_MODEL_JSON, "(built-in motion model)")
    }

    pub fn default_model() -> Result<MotionModel, serde_json::Error> {
        serde_json::from_str(DEFAULT_MOTION_MODEL_JSON)
    }

    /// The model for 6-axis sensors (no magnetometer: every node's heading from a zero of its
    /// own), trained by `flextrack-calib-lab train-motion --six-axis`.
    pub fn six_axis_model() -> Result<MotionModel, serde_json::Error> {
        serde_json::from_str(SIX_AXIS_MOTION_MODEL_JSON)
    }

    /// The margin needed against exchanging segments `a` and `b`.
    pub fn required(&self, a: Segment, b: Segment) -> f64 {
        self.required
            .get(a.index() * SEGMENT_COUNT + b.index())
            .copied()
            .unwrap_or(self.sure_margin)
            .max(self.sure_margin)
    }

    /// The distribution of the features of a pair of segments (either order), if trained.
    pub fn pair_dist(&self, a: Segment, b: Segment) -> Option<&Dist> {
        let (a, b) = if a.index() < b.index() {
            (a, b)
        } else {
            (b, a)
        };
        self.pair
            .get(a.index() * SEGMENT_COUNT + b.index())
            .and_then(Option::as_ref)
    }

    /// Whether a walk whose best binding scores `per_node` (log-likelihood per node) looks like
    /// the training walks.
    pub fn familiar(&self, per_node: f64) -> bool {
        per_node >= self.lowest_training_score - OOD_SLACK
    }

    /// Log-likelihood of binding node `i` to `segs[i]` for every node.
    pub fn score(&self, a: &Analysis, segs: &[Segment]) -> f64 {
        let mut s = 0.0;
        for (i, seg) in segs.iter().enumerate() {
            s += self.unary[seg.index()].log_likelihood(&a.unary[i]);
            for (j, t) in segs.iter().enumerate().skip(i + 1) {
                if let Some(d) = self.pair_dist(*seg, *t) {
                    // The pair's features from the lower segment id to the higher.
                    let e = if seg.index() < t.index() {
                        &a.pair[i][j]
                    } else {
                        &a.pair[j][i]
                    };
                    s += pair_weight(*seg, *t) * d.log_likelihood(e);
                }
            }
        }
        s
    }
}

/// What all features of a pair that is not a [`full_pair`] weigh. A fact about one node shows
/// in its pairs with every other node: counted in full over all sixteen, noise in it weighs
/// sixteen times. So it went wrong twice on held-out walks: with the lever arms of all pairs
/// in full, a forearm node strapped near the wrist and a hand node above it were exchanged
/// (seed 7); with only the lever arms of far pairs at a half, a left shoulder node whose small
/// swing the doubled noise had blurred out of phase with the gait was taken for the sternum,
/// sure by 15 (seed 37, session 479: +1.3 from each of its ten pairs with a limb). With every
/// feature of far pairs at a half, the cross-validated margins of the trunk fell from
/// 8.3-15.7 to the base 3, and that seed's doubled-noise walks went from 98.2 % bound by the
/// walk alone, one wrong, to 99.9 %, none.
const FAR_PAIR_WEIGHT: f64 = 0.5;

/// What a pair of segments' features weigh in [`MotionModel::score`]: 1 for a [`full_pair`],
/// [`FAR_PAIR_WEIGHT`] otherwise.
pub fn pair_weight(a: Segment, b: Segment) -> f64 {
    if full_pair(a, b) {
        1.0
    } else {
        FAR_PAIR_WEIGHT
    }
}

/// Whether a pair of segments counts in full ([`FAR_PAIR_WEIGHT`] otherwise): neighbours on the
/// body tree, and any two of the trunk group (pelvis, sternum, head, shoulders), whose
/// rotations alone look alike.
pub(crate) fn full_pair(a: Segment, b: Segment) -> bool {
    a.parent() == Some(b) || b.parent() == Some(a) || (TRUNK.contains(&a) && TRUNK.contains(&b))
}
