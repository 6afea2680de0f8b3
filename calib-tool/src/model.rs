//! The SVM model: in every gesture's feature plane (abscissa `Rx² + Ry²`, ordinate `Rz`), one
//! straight dividing line per pair of classes that gesture tells apart, trained by linfa-svm with
//! the linear kernel (paper, section 3.3, equations 6-9).
//!
//! Which segments a gesture tells apart (its classes):
//! - upper limbs: Head, each arm segment, each shoulder, and "Still" (trunk and legs);
//! - left leg: the three left-leg segments and "Still" (everything else); right leg likewise;
//! - bow (this project's extra gesture): Pelvis and Sternum, which every other gesture leaves
//!   still; other segments are not judged in it;
//! - left-leg-reach (this project's merged gesture, the upper-limb and left-leg gestures at
//!   once): the classes of both, with "Still" for the trunk and the right leg;
//! - right-leg-bow (the right leg and the bow at once): the three right-leg segments, Sternum,
//!   and "Low" for the pelvis and the standing left leg; head, shoulders and arms not judged.
//!
//! A node belongs to a segment when, in every gesture that judges that segment, it lies on the
//! segment's class side of each of that class's lines: the class regions are convex and cannot
//! overlap, so a point belongs to one class at most, as with the paper's lines. The score of a
//! node for a segment is the smallest signed distance to those lines (negative: outside).

use flextrack_shared::body::Segment;
use flextrack_shared::math::Feature;
use flextrack_shared::pose::Gesture;
use serde::{Deserialize, Serialize};

use Segment::*;

/// The gestures of the full-body calibration, after the T-pose, in the order they are asked
/// for: the upper-limb and left-leg gestures done at once, then the right leg and the bow at
/// once ([`Gesture::FULL_BODY`]).
pub const GESTURES: [Gesture; 2] = Gesture::FULL_BODY;

/// Every gesture the model has lines for: the paper's four, the bow, and the two merged
/// gestures. Fewer segments worn need fewer of them ([`gestures_for`]).
pub const TRAINED: [Gesture; 6] = [
    Gesture::UpperLimbs,
    Gesture::LeftLeg,
    Gesture::RightLeg,
    Gesture::Bow,
    Gesture::LeftLegReach,
    Gesture::RightLegBow,
];

/// The class of `s` in `g`'s plane, or `None` when `g` does not judge `s`.
pub fn class_of(g: Gesture, s: Segment) -> Option<&'static str> {
    match g {
        Gesture::UpperLimbs => Some(match s {
            Pelvis | Sternum | LeftUpperLeg | LeftLowerLeg | LeftFoot | RightUpperLeg
            | RightLowerLeg | RightFoot => "Still",
            other => other.name(),
        }),
        Gesture::LeftLeg => Some(match s {
            LeftUpperLeg | LeftLowerLeg | LeftFoot => s.name(),
            _ => "Still",
        }),
        Gesture::RightLeg => Some(match s {
            RightUpperLeg | RightLowerLeg | RightFoot => s.name(),
            _ => "Still",
        }),
        Gesture::Bow => match s {
            Pelvis | Sternum => Some(s.name()),
            _ => None,
        },
        Gesture::LeftLegReach => Some(match s {
            Pelvis | Sternum | RightUpperLeg | RightLowerLeg | RightFoot => "Still",
            other => other.name(),
        }),
        // The pelvis tips a little and the standing leg not at all: one class, which the
        // merged left-leg gesture splits. Head, shoulders and arms follow the chest or hang,
        // as in the bow: not judged.
        Gesture::RightLegBow => match s {
            RightUpperLeg | RightLowerLeg | RightFoot | Sternum => Some(s.name()),
            Pelvis | LeftUpperLeg | LeftLowerLeg | LeftFoot => Some("Low"),
            _ => None,
        },
        Gesture::TPose | Gesture::ArmsDown => None,
    }
}

/// The classes of `g` that some segment of `declared` falls in.
pub fn classes(g: Gesture, declared: &[Segment]) -> Vec<&'static str> {
    let mut out: Vec<&'static str> = Vec::new();
    for s in declared {
        if let Some(c) = class_of(g, *s)
            && !out.contains(&c)
        {
            out.push(c);
        }
    }
    out
}

/// The gestures a set of segments needs, in the order they are asked for: of the paper's four
/// and the bow, those in which two declared segments fall in different classes; the upper-limb
/// and left-leg gestures, when both are needed, as the one merged gesture, and so the right leg
/// and the bow.
pub fn gestures_for(declared: &[Segment]) -> Vec<Gesture> {
    let needed = |g: Gesture| classes(g, declared).len() >= 2;
    let mut out = Vec::new();
    let pairs = [
        (Gesture::UpperLimbs, Gesture::LeftLeg, Gesture::LeftLegReach),
        (Gesture::RightLeg, Gesture::Bow, Gesture::RightLegBow),
    ];
    for (a, b, both) in pairs {
        match (needed(a), needed(b)) {
            (true, true) => out.push(both),
            (true, false) => out.push(a),
            (false, true) => out.push(b),
            (false, false) => {}
        }
    }
    out
}

/// One dividing line: `w · x - rho > 0` on the side of class `a`, `< 0` on the side of `b`,
/// written as the paper's Table 2 does: `y = k x + b` (`k`, `b` absent for a vertical line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Line {
    pub gesture: Gesture,
    pub a: String,
    pub b: String,
    pub w: [f64; 2],
    pub rho: f64,
    pub k: Option<f64>,
    #[serde(rename = "b_intercept")]
    pub intercept: Option<f64>,
    /// Smallest distance of a training point to the line.
    pub training_margin: f64,
}

impl Line {
    pub fn new(
        gesture: Gesture,
        a: &str,
        b: &str,
        w: [f64; 2],
        rho: f64,
        training_margin: f64,
    ) -> Line {
        let (k, intercept) = if w[1].abs() > 1e-12 {
            (Some(-w[0] / w[1]), Some(rho / w[1]))
        } else {
            (None, None)
        };
        Line {
            gesture,
            a: a.to_owned(),
            b: b.to_owned(),
            w,
            rho,
            k,
            intercept,
            training_margin,
        }
    }

    /// Signed distance of `x` from the line, positive on `a`'s side.
    pub fn distance(&self, x: [f64; 2]) -> f64 {
        let n = (self.w[0] * self.w[0] + self.w[1] * self.w[1]).sqrt();
        if n < 1e-12 {
            return 0.0;
        }
        (self.w[0] * x[0] + self.w[1] * x[1] - self.rho) / n
    }

    /// Distance towards `class` (which must be `a` or `b`).
    pub fn distance_towards(&self, class: &str, x: [f64; 2]) -> f64 {
        if class == self.a {
            self.distance(x)
        } else {
            -self.distance(x)
        }
    }
}

/// The trained model, as saved to JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Model {
    pub format: String,
    pub id: String,
    pub kernel: String,
    pub seed: u64,
    pub sessions: usize,
    /// The SVM is sure of a binding that beats every swap of two nodes by this much (feature
    /// units). Reported beside the 3-D check, which decides (see [`ShapeRule`]).
    pub margin_threshold: f64,
    /// How far outside its segment's class region a node may lie (feature units) and still
    /// count towards the SVM's margin as inside by that much less.
    pub outside_tolerance: f64,
    pub lines: Vec<Line>,
    /// When a binding is trusted (see [`crate::classify`]): the 3-D check beside the SVM.
    #[serde(default)]
    pub shape: ShapeRule,
}

/// Thresholds of the 3-D check (chosen on held-out lab seeds 11, 19 and 23 under doubled
/// execution variation; `flextrack-calib-lab evaluate` prints the figures they come from).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeRule {
    /// A binding both judges arrive at must beat every swap of two nodes and cycle of three
    /// by this much in 3-D (radians² of misfit per node moved).
    pub margin: f64,
    /// Where the judges differ, the 3-D check's binding is taken only if the SVM preferred its
    /// own by at most this (score per node moved)...
    pub overrule_svm_below: f64,
    /// ...the 3-D check preferred its own by at least this (radians² per node moved)...
    pub overrule_shape_above: f64,
    /// ...the 3-D check's binding beats its own rearrangements by this...
    pub overrule_margin: f64,
    /// ...and no node of it lies further outside its segment's SVM class region than this
    /// (a negative score: a 3-D binding that puts a node far from where the features put it
    /// is a subject far from the nominal gestures, not a better binding; with the upper body
    /// alone such bindings were wrong at -0.6 to -0.9).
    #[serde(default = "default_overrule_worst_svm")]
    pub overrule_worst_svm: f64,
}

fn default_overrule_worst_svm() -> f64 {
    -0.5
}

impl Default for ShapeRule {
    fn default() -> ShapeRule {
        ShapeRule {
            margin: 0.03,
            overrule_svm_below: 0.45,
            overrule_shape_above: 0.15,
            overrule_margin: 0.10,
            overrule_worst_svm: default_overrule_worst_svm(),
        }
    }
}

pub const MODEL_FORMAT: &str = "flextrack-calib-model/1";

/// The model shipped with the tool (trained with `flextrack-calib train --seed 1`).
pub const DEFAULT_MODEL_JSON: &str = include_str!("../models/default.json");

/// Why a model file was refused.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("model {0}")]
    Read(#[from] flextrack_app::InputError),
    #[error("{} is not a model file: {source}", path.display())]
    Parse {
        path: std::path::PathBuf,
        source: serde_json::Error,
    },
}

impl Model {
    pub fn default_model() -> Result<Model, serde_json::Error> {
        serde_json::from_str(DEFAULT_MODEL_JSON)
    }

    /// The model in `path`, or the shipped one.
    pub fn load(path: Option<&std::path::Path>) -> Result<Model, ModelError> {
        load_json(path, DEFAULT_MODEL_JSON, "(built-in model)")
    }

    /// The line of `g` between classes `c` and `d`, if trained.
    pub fn line(&self, g: Gesture, c: &str, d: &str) -> Option<&Line> {
        self.lines
            .iter()
            .find(|l| l.gesture == g && ((l.a == c && l.b == d) || (l.a == d && l.b == c)))
    }

    /// Score of a node (its features per gesture) for segment `s` among `declared`, and the
    /// gesture whose line limits it. `+inf` when no gesture judges `s` (nothing to tell apart).
    pub fn score(
        &self,
        features: &[(Gesture, Feature)],
        s: Segment,
        declared: &[Segment],
    ) -> (f64, Option<Gesture>) {
        let mut best = (f64::INFINITY, None);
        for (g, f) in features {
            let Some(c) = class_of(*g, s) else { continue };
            for d in classes(*g, declared) {
                if d == c {
                    continue;
                }
                let Some(line) = self.line(*g, c, d) else {
                    continue;
                };
                let m = line.distance_towards(c, f.as_array());
                if m < best.0 {
                    best = (m, Some(*g));
                }
            }
        }
        best
    }
}

/// A model file read from `path` (size-limited, refused with its path when it does not
/// parse), or `builtin` (named `builtin_name` in errors) when there is no path.
pub fn load_json<T: serde::de::DeserializeOwned>(
    path: Option<&std::path::Path>,
    builtin: &str,
    builtin_name: &str,
) -> Result<T, ModelError> {
    let Some(p) = path else {
        return serde_json::from_str(builtin).map_err(|source| ModelError::Parse {
            path: builtin_name.into(),
            source,
        });
    };
    let text = flextrack_app::read_input_to_string(p, flextrack_app::limits::MODEL)?;
    serde_json::from_str(&text).map_err(|source| ModelError::Parse {
        path: p.to_owned(),
        source,
    })
}
