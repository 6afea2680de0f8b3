//! What the motion examples share: a held-out walk as the evaluation draws it, under the
//! conditions the environment asks for (`WALK_S=10`: a 10 s walk, 15 s by default;
//! `NOISE2=1`: sensor noise and drift doubled).
use flextrack_calib_lab::train::evaluation_seed;
use flextrack_calib_lab::walks::{WalkConditions, WalkSession, simulate_walk};
use flextrack_shared::body::Segment;

pub fn held_out_walk(seed: u64, k: usize) -> anyhow::Result<WalkSession> {
    let base = if std::env::var("NOISE2").is_ok() {
        WalkConditions::noise_and_drift_doubled()
    } else {
        WalkConditions::default()
    };
    let cond = WalkConditions {
        walk_s: std::env::var("WALK_S")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(base.walk_s),
        ..base
    };
    Ok(simulate_walk(
        evaluation_seed(seed, k),
        &Segment::ALL,
        &cond,
    )?)
}
