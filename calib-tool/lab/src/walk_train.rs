//! Training of the walk model (`flextrack-calib-lab train-motion`): each segment's and each
//! pair's feature distributions fitted to virtual walks, and the margins a binding must have,
//! calibrated by cross-validation with an exponential tail ([`tail_margin`]). The live tool only
//! reads the model ([`flextrack_calib::walk::MotionModel`]).

use flextrack_calib::walk::{Analysis, Dist, MOTION_MODEL_FORMAT, MotionModel, PAIR, UNARY, swaps};
use flextrack_shared::body::{SEGMENT_COUNT, Segment};

const UNARY_FLOOR: [f64; UNARY] = [0.08, 0.08, 0.08, 0.08, 0.08, 0.25, 0.08];
const PAIR_FLOOR: [f64; PAIR] = [0.08, 0.1, 0.06, 0.02, 0.02];

/// Mean and spread of every feature over the samples where it is finite (a feature that is
/// never finite gets mean 0 and its floor).
pub fn fit_dist(samples: &[Vec<f64>], floor: &[f64]) -> Dist {
    let k = floor.len();
    let mut mean = vec![0.0; k];
    let mut sd = vec![0.0; k];
    for d in 0..k {
        let v: Vec<f64> = samples
            .iter()
            .filter_map(|s| s.get(d).copied().filter(|x| x.is_finite()))
            .collect();
        let n = v.len().max(1) as f64;
        mean[d] = v.iter().sum::<f64>() / n;
        sd[d] = (v.iter().map(|x| (x - mean[d]).powi(2)).sum::<f64>() / n)
            .sqrt()
            .max(floor[d]);
    }
    Dist { mean, sd }
}

/// Fits the model to analysed walks with their true segments (node order), and calibrates
/// [`MotionModel::required`] by [`cross_validation`].
pub fn fit_walk_model(
    walks: &[(Analysis, Vec<Segment>)],
    seed: u64,
    sure_margin: f64,
) -> MotionModel {
    let mut m = fit_distributions(walks, seed, sure_margin);
    m.lowest_training_score = walks
        .iter()
        .map(|(a, segs)| m.score(a, segs) / segs.len().max(1) as f64)
        .fold(f64::INFINITY, f64::min);
    let cv = cross_validation(walks, seed, sure_margin);
    // The body is its own mirror image: what the model got wrong on one side it may get
    // wrong on the other (held-out walks of seed 17 took a head for a left shoulder, sure
    // by 5.2, where cross-validation had found 9.5 needed against the right one only).
    // So a pair and its mirror image are judged together.
    m.required = (0..cv.len())
        .map(|k| {
            let (a, b) = (
                Segment::ALL[k / SEGMENT_COUNT],
                Segment::ALL[k % SEGMENT_COUNT],
            );
            let mirror = a.mirror().index() * SEGMENT_COUNT + b.mirror().index();
            let mut pooled = cv[k].clone();
            if mirror != k {
                pooled.extend(&cv[mirror]);
            }
            let worst = pooled.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            sure_margin
                .max(1.5 * worst + 2.0)
                .max(tail_margin(&mut pooled, TAIL_P))
        })
        .collect();
    m
}

/// How far the model preferred exchanging two nodes to the truth, on walks it was not
/// fitted to (fit on each half, judge the other; in-sample it never does): for every
/// ordered pair of segments (`a * SEGMENT_COUNT + b`), the score of the exchange less the
/// truth's, one per judged walk that wore both. Only exchanges: calibrated on every
/// alternative [`flextrack_calib::walk::bind`] weighs (rearrangements of look-alikes, mirror images), the margins
/// left 96.4-97.2 % of held-out walks bound by the walk alone (seeds 13 and 31), against
/// 99.2-99.6 %.
pub fn cross_validation(
    walks: &[(Analysis, Vec<Segment>)],
    seed: u64,
    sure_margin: f64,
) -> Vec<Vec<f64>> {
    let mut deltas = vec![Vec::new(); SEGMENT_COUNT * SEGMENT_COUNT];
    if walks.len() < 4 {
        return deltas;
    }
    let half = walks.len() / 2;
    for (fit_on, judge) in [
        (&walks[..half], &walks[half..]),
        (&walks[half..], &walks[..half]),
    ] {
        let fold = fit_distributions(fit_on, seed, sure_margin);
        for (a, segs) in judge {
            let truth = fold.score(a, segs);
            for alt in swaps(segs) {
                let d = fold.score(a, &alt) - truth;
                for (s, t) in segs.iter().zip(&alt).filter(|(s, t)| s != t) {
                    deltas[s.index() * SEGMENT_COUNT + t.index()].push(d);
                }
            }
        }
    }
    deltas
}

/// The distributions alone (no calibration).
fn fit_distributions(
    walks: &[(Analysis, Vec<Segment>)],
    seed: u64,
    sure_margin: f64,
) -> MotionModel {
    let mut u: Vec<Vec<Vec<f64>>> = vec![Vec::new(); SEGMENT_COUNT];
    let mut p: Vec<Vec<Vec<f64>>> = vec![Vec::new(); SEGMENT_COUNT * SEGMENT_COUNT];
    for (a, segs) in walks {
        for (i, s) in segs.iter().enumerate() {
            u[s.index()].push(a.unary[i].to_vec());
            for (j, t) in segs.iter().enumerate() {
                // Oriented from the lower segment id to the higher.
                if s.index() < t.index() {
                    p[s.index() * SEGMENT_COUNT + t.index()].push(a.pair[i][j].to_vec());
                }
            }
        }
    }
    MotionModel {
        format: MOTION_MODEL_FORMAT.to_owned(),
        id: format!("motion-seed{seed}-n{}", walks.len()),
        seed,
        sessions: walks.len(),
        sure_margin,
        lowest_training_score: f64::NEG_INFINITY,
        required: Vec::new(),
        six_axis: false,
        unary: u.iter().map(|x| fit_dist(x, &UNARY_FLOOR)).collect(),
        pair: p
            .iter()
            .map(|x| (x.len() >= 3).then(|| fit_dist(x, &PAIR_FLOOR)))
            .collect(),
    }
}

/// The exceedance probability per walk [`MotionModel::required`] is set for, by
/// [`tail_margin`]. The worst case of 800 cross-validated walks alone was too little: where it
/// left the sternum against a shoulder at the base margin (its worst -6.8), a held-out walk
/// with doubled noise (seed 31) took one for the other, sure by 3.9. The exponential tail is
/// conservative: fitted to the same walks, it puts that walk's 3.9 at about 7e-4 per walk,
/// where 15,000 held-out walks saw it once.
pub const TAIL_P: f64 = 2e-4;

/// The value that "score of an exchange less the truth's" exceeds with probability `p`, from an
/// exponential tail fitted to the highest 5 % of `deltas` (at least ten): the k-th highest
/// `u`, the mean excess over it `beta`, `u + beta ln(k / (n p))`. Minus infinity for fewer than
/// twenty. Sorts `deltas`.
pub fn tail_margin(deltas: &mut [f64], p: f64) -> f64 {
    let n = deltas.len();
    let k = (n / 20).max(10);
    if n < 2 * k || p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    deltas.sort_by(|x, y| y.total_cmp(x));
    let u = deltas[k];
    let beta = deltas[..k].iter().sum::<f64>() / k as f64 - u;
    u + beta * (k as f64 / (n as f64 * p)).ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tail_margin_finds_a_rare_exceedance_of_an_exponential_tail() {
        // Quantiles of an exponential with scale 4 (any order): P(d > x) = exp(-x / 4).
        let n = 1600;
        let mut d: Vec<f64> = (0..n)
            .map(|i| -4.0 * ((i as f64 + 0.5) / n as f64).ln())
            .rev()
            .collect();
        let x = tail_margin(&mut d, 1e-4);
        let truth = 4.0 * 1e4f64.ln();
        assert!((x - truth).abs() < 0.05 * truth, "{x} against {truth}");
        // Too few to fit a tail.
        assert_eq!(tail_margin(&mut [1.0; 19], 1e-4), f64::NEG_INFINITY);
    }

    #[test]
    fn a_missing_feature_counts_nothing() {
        let d = fit_dist(
            &[vec![1.0, f64::NAN], vec![3.0, f64::NAN], vec![2.0, 5.0]],
            &[0.1, 0.1],
        );
        assert_eq!(d.mean, vec![2.0, 5.0]);
        let with = d.log_likelihood(&[2.0, 5.0]);
        let without = d.log_likelihood(&[2.0, f64::NAN]);
        assert!(with.is_finite() && without.is_finite());
        assert!(
            (without
                - Dist {
                    mean: vec![2.0],
                    sd: vec![d.sd[0]]
                }
                .log_likelihood(&[2.0]))
            .abs()
                < 1e-12
        );
        // The head and the tail add up to the whole.
        let whole = d.log_likelihood(&[2.5, 4.0]);
        let parts = d.log_likelihood(&[2.5]) + d.log_likelihood_from(&[2.5, 4.0], 1);
        assert!((whole - parts).abs() < 1e-12);
        assert_eq!(d.log_likelihood_from(&[2.5], 3), 0.0);
    }
}
