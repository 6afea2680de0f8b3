//! Why a held-out walk was bound as it was: every term (weighted, log-likelihood) by which the
//! walk's best binding and its truth differ by more than 1, per node and per pair of nodes,
//! with the feature's value and what each binding's distribution expects.
//!
//!     motion_terms SESSION [SEED] [MODEL.json]
//!
//! `NOISE2=1`: sensor noise and drift doubled, as in `motion_unsure`.
mod common;

use flextrack_calib::walk::{Dist, MotionModel, PAIR, UNARY, analyse, bind, pair_weight};
use flextrack_shared::body::Segment;

fn term(d: &Dist, x: &[f64], f: usize) -> f64 {
    d.log_likelihood_from(x, f) - d.log_likelihood_from(x, f + 1)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let k: usize = args
        .get(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| anyhow::anyhow!("usage: motion_terms SESSION [SEED] [MODEL.json]"))?;
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(7);
    let model = match args.get(3) {
        Some(p) => serde_json::from_str(&std::fs::read_to_string(p)?)?,
        None => MotionModel::default_model()?,
    };
    let s = common::held_out_walk(seed, k)?;
    let a = analyse(&s.recording)?;
    let truth: Vec<Segment> = s.truth.iter().map(|t| t.0).collect();
    let best: Vec<Segment> = bind(&model, &a, &Segment::ALL)
        .iter()
        .map(|r| r.segment)
        .collect();
    println!(
        "best binding less the truth: {:.2}",
        model.score(&a, &best) - model.score(&a, &truth)
    );
    for i in (0..truth.len()).filter(|&i| best[i] != truth[i]) {
        let (db, dt) = (
            &model.unary[best[i].index()],
            &model.unary[truth[i].index()],
        );
        for f in 0..UNARY {
            let d = term(db, &a.unary[i], f) - term(dt, &a.unary[i], f);
            println!(
                "node {i:2} feature {f}: {:.3}; as {:?} {:.3} +- {:.3}, as {:?} (true) {:.3} +- {:.3}: {d:+.2}",
                a.unary[i][f], best[i], db.mean[f], db.sd[f], truth[i], dt.mean[f], dt.sd[f]
            );
        }
    }
    // A pair's features and distribution, from the lower segment id to the higher.
    let pair = |segs: &[Segment], i: usize, j: usize| {
        let e = if segs[i].index() < segs[j].index() {
            a.pair[i][j]
        } else {
            a.pair[j][i]
        };
        (
            model.pair_dist(segs[i], segs[j]),
            e,
            pair_weight(segs[i], segs[j]),
        )
    };
    for i in 0..truth.len() {
        for j in i + 1..truth.len() {
            if best[i] == truth[i] && best[j] == truth[j] {
                continue;
            }
            let ((Some(db), eb, wb), (Some(dt), et, wt)) = (pair(&best, i, j), pair(&truth, i, j))
            else {
                continue;
            };
            for f in 0..PAIR {
                let d = wb * term(db, &eb, f) - wt * term(dt, &et, f);
                if d.abs() > 1.0 {
                    println!(
                        "nodes {i:2}-{j:2} feature {f}: as {:?}-{:?} {:.3} ({:.3} +- {:.3}), as {:?}-{:?} (true) {:.3} ({:.3} +- {:.3}): {d:+.2}",
                        best[i],
                        best[j],
                        eb[f],
                        db.mean[f],
                        db.sd[f],
                        truth[i],
                        truth[j],
                        et[f],
                        dt.mean[f],
                        dt.sd[f]
                    );
                }
            }
        }
    }
    Ok(())
}
