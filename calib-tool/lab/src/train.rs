//! Training: many virtual subjects (heights 1.50-2.00 m, random heading, random strapping,
//! several degrees of variation per joint per execution, sensor noise, turns between poses)
//! perform the calibration; the features of every node, labelled with its true segment's class,
//! train one linear SVM per pair of classes in each gesture's plane.
//!
//! Seeds: training session `k` of seed `S` uses `S << 32 | k`; evaluation sessions set the top
//! bit (`1 << 63 | S << 32 | k`), so no evaluation subject was ever seen in training.

use crate::LabError;
use crate::session::{Conditions, simulate};
use flextrack_calib::features::features;
use flextrack_calib::model::{Line, MODEL_FORMAT, Model, TRAINED, class_of, classes};
use flextrack_shared::body::Segment;
use linfa::prelude::*;
use linfa_svm::Svm;
use ndarray::{Array1, Array2, array};
use std::collections::BTreeMap;

pub fn training_seed(seed: u64, k: usize) -> u64 {
    ((seed & 0x7FFF_FFFF) << 32) | k as u64
}

pub fn evaluation_seed(seed: u64, k: usize) -> u64 {
    (1 << 63) | training_seed(seed, k)
}

/// Most points per class and line (a random but fixed subsample keeps training fast).
const MAX_POINTS_PER_CLASS: usize = 500;

/// The conditions training sessions are drawn under: somewhat harder than the default, so that
/// the lines sit in the middle of what subjects do.
pub fn training_conditions() -> Conditions {
    let mut c = Conditions {
        max_turn_deg: 30.0,
        ..Conditions::default()
    };
    c.execution.shape_sd_deg = 5.0;
    c.execution.joint_sd_deg = 3.5;
    c
}

pub fn train(
    seed: u64,
    sessions: usize,
    mut progress: impl FnMut(usize),
) -> Result<Model, LabError> {
    let cond = training_conditions();
    let segments = Segment::ALL.to_vec();
    // (gesture index, class) -> points
    let mut points: BTreeMap<(usize, &'static str), Vec<[f64; 2]>> = BTreeMap::new();
    for k in 0..sessions {
        let s = simulate(training_seed(seed, k), &segments, &TRAINED, &cond)?;
        for (gi, capture) in s.gestures.iter().enumerate() {
            let (f, _) = features(&s.tpose, capture);
            for (node, (seg, _)) in s.truth.iter().enumerate() {
                if let Some(c) = class_of(TRAINED[gi], *seg) {
                    points.entry((gi, c)).or_default().push(f[node].as_array());
                }
            }
        }
        progress(k + 1);
    }
    let mut lines = Vec::new();
    for (gi, g) in TRAINED.iter().enumerate() {
        let cls = classes(*g, &segments);
        for (x, a) in cls.iter().enumerate() {
            for b in &cls[x + 1..] {
                let pa = subsample(points.get(&(gi, *a)).map_or(&[][..], |v| v), seed);
                let pb = subsample(points.get(&(gi, *b)).map_or(&[][..], |v| v), seed ^ 1);
                if pa.is_empty() || pb.is_empty() {
                    continue;
                }
                lines.push(fit_line(*g, a, b, &pa, &pb)?);
            }
        }
    }
    Ok(Model {
        format: MODEL_FORMAT.into(),
        id: format!("linear-svm-pairwise-v1/seed-{seed}/sessions-{sessions}"),
        kernel: "linear".into(),
        seed,
        sessions,
        margin_threshold: 0.05,
        outside_tolerance: 0.25,
        lines,
        shape: flextrack_calib::model::ShapeRule::default(),
    })
}

fn subsample(v: &[[f64; 2]], seed: u64) -> Vec<[f64; 2]> {
    if v.len() <= MAX_POINTS_PER_CLASS {
        return v.to_vec();
    }
    // Deterministic stride with a seed-dependent offset.
    let step = v.len() as f64 / MAX_POINTS_PER_CLASS as f64;
    let off = (seed % 7) as f64 / 7.0 * step;
    (0..MAX_POINTS_PER_CLASS)
        .map(|i| v[((off + i as f64 * step) as usize).min(v.len() - 1)])
        .collect()
}

fn fit_line(
    g: flextrack_shared::pose::Gesture,
    a: &str,
    b: &str,
    pa: &[[f64; 2]],
    pb: &[[f64; 2]],
) -> Result<Line, LabError> {
    let n = pa.len() + pb.len();
    let mut records = Array2::<f64>::zeros((n, 2));
    let mut targets = Array1::<bool>::from_elem(n, false);
    for (i, p) in pa.iter().chain(pb).enumerate() {
        records[[i, 0]] = p[0];
        records[[i, 1]] = p[1];
        targets[i] = i < pa.len();
    }
    let ds = Dataset::new(records, targets);
    let svm: Svm<f64, bool> = Svm::<f64, bool>::params()
        .linear_kernel()
        .pos_neg_weights(10.0, 10.0)
        .fit(&ds)
        .map_err(|e| LabError::Svm {
            what: format!("training {a} vs {b} in {g}"),
            detail: e.to_string(),
        })?;
    let w = [
        svm.weighted_sum(&array![1.0, 0.0]),
        svm.weighted_sum(&array![0.0, 1.0]),
    ];
    let mut line = Line::new(g, a, b, w, svm.rho, 0.0);
    // linfa's sign convention, checked on the data: `a` must be on the positive side.
    let mean_a: f64 = pa.iter().map(|p| line.distance(*p)).sum::<f64>() / pa.len() as f64;
    if mean_a < 0.0 {
        line = Line::new(g, a, b, [-w[0], -w[1]], -svm.rho, 0.0);
    }
    let margin = pa
        .iter()
        .map(|p| line.distance(*p))
        .chain(pb.iter().map(|p| -line.distance(*p)))
        .fold(f64::INFINITY, f64::min);
    line.training_margin = margin;
    Ok(line)
}
