//! `flextrack-bench motion`: offline (no network, no service), virtual subjects sampled from the
//! performer for a whole session: what the service's skeleton would show after heading drift,
//! with and without drift correction, and how well the root walks from foot contact.
//!
//! Each frame: the performer's truth (`world_from_segment`, pelvis, feet) -> each node's heading
//! drifted by its own rate (`--drift` deg/min, either sign) and, with `--disturbance`, magnetic
//! disturbance episodes on a few nodes -> the service's own skeleton pipeline
//! (`flextrack_estimate::SkeletonEstimator`: smoothing, drift correction when on, root from
//! foot contact), every node's sample current (age 0), with the pelvis and feet specific force
//! from the truth's accelerations. Figures:
//! - segment orientation error against the truth at 1, 5 and 10 minutes (mean, p95 over the
//!   segments and the 10 s before each mark);
//! - root horizontal error at the end as a percentage of the distance walked (a 100 m walk with
//!   turns, and the mixed session), and the largest error on the way;
//! - foot skate per stance: how far the skeleton's toe point slides, against the true toe,
//!   while the true foot is planted (cm);
//! - floor penetration: the lowest sole point below the true floor (cm);
//! - crouch and sitting depth: pelvis height error while the true pelvis is below 80 % of its
//!   standing height (cm).

use flextrack_estimate::{EstimatorConfig, FrameInputs, SegmentInput, SkeletonEstimator};
use flextrack_shared::body::{SEGMENT_COUNT, Segment};
use flextrack_shared::math::{GRAVITY, Rotation, angle_between, yaw_rotation};
use flextrack_shared::payload::NodeAddr;
use flextrack_sim::performer::{Execution, LEFT, Performer, RIGHT, WorldPose};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;

use crate::pct;

/// How each node's orientation is wrong at time `t`.
struct HeadingErrors {
    /// rad/s, per segment.
    drift: [f64; SEGMENT_COUNT],
    /// A constant mounting (strapping) error per node, what a calibration leaves.
    mounting: [Rotation; SEGMENT_COUNT],
    /// White orientation noise, rad (standard deviation per axis).
    noise: f64,
    /// Disturbance episodes: segment, start, end, size (rad); 2 s ramps.
    episodes: Vec<(usize, f64, f64, f64)>,
}

impl HeadingErrors {
    fn new(
        seed: u64,
        drift_deg_per_min: f64,
        disturbance: bool,
        duration: f64,
        (mounting_deg, noise_deg): (f64, f64),
    ) -> HeadingErrors {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xD81F7);
        let per_s = drift_deg_per_min.to_radians() / 60.0;
        let drift = std::array::from_fn(|_| if rng.random_bool(0.5) { per_s } else { -per_s });
        let mounting = std::array::from_fn(|_| {
            let axis = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            Rotation::from_scaled_axis(axis.normalize() * mounting_deg.to_radians())
        });
        let mut episodes = Vec::new();
        if disturbance {
            // One episode a minute on a random node: 10-40 deg for 10-40 s.
            let mut t = 20.0;
            while t < duration - 45.0 {
                let seg = rng.random_range(0..SEGMENT_COUNT);
                let len = rng.random_range(10.0..40.0);
                let size = rng.random_range(10f64..40.0).to_radians()
                    * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                episodes.push((seg, t, t + len, size));
                t += 60.0;
            }
        }
        HeadingErrors {
            drift,
            mounting,
            noise: noise_deg.to_radians(),
            episodes,
        }
    }

    /// The node's reading of `truth` (`world_from_segment`) at `t`.
    fn measure(&self, i: usize, t: f64, truth: &Rotation, rng: &mut ChaCha8Rng) -> Rotation {
        let n = if self.noise > 0.0 {
            let normal = rand_distr::Normal::new(0.0, self.noise)
                .unwrap_or_else(|_| rand_distr::Normal::new(0.0, 0.0).expect("a zero normal"));
            use rand_distr::Distribution;
            Rotation::from_scaled_axis(Vector3::new(
                normal.sample(rng),
                normal.sample(rng),
                normal.sample(rng),
            ))
        } else {
            Rotation::identity()
        };
        yaw_rotation(self.yaw(i, t)) * truth * self.mounting[i] * n
    }

    fn yaw(&self, i: usize, t: f64) -> f64 {
        let mut y = self.drift[i] * t;
        for &(seg, a, b, size) in &self.episodes {
            if seg == i && t > a && t < b + 2.0 {
                let ramp = ((t - a) / 2.0).clamp(0.0, 1.0) * ((b + 2.0 - t) / 2.0).clamp(0.0, 1.0);
                y += size * ramp;
            }
        }
        y
    }
}

#[derive(Debug, Default, Clone)]
struct RunOut {
    /// (minute, mean deg, p95 deg).
    orientation: Vec<(f64, f64, f64)>,
    distance_m: f64,
    root_err_end_m: f64,
    root_err_max_m: f64,
    skate_cm: Vec<f64>,
    penetration_cm: f64,
    crouch_err_cm: Vec<f64>,
    /// Share of the frames the drift corrector saw the body at rest.
    rest_share: f64,
    /// Mean error per segment (deg) in the window of the last mark.
    per_segment: [f64; SEGMENT_COUNT],
}

fn horizontal(v: Vector3<f64>) -> f64 {
    v.x.hypot(v.y)
}

/// One subject's session through their own estimator, a frame at a time ([`Run::step`]), so
/// that several actors' sessions advance together as the service runs them (one estimator per
/// actor, `service/src/skeletons.rs`).
struct Run<'a> {
    p: &'a Performer,
    errors: &'a HeadingErrors,
    duration: f64,
    dt: f64,
    estimator: SkeletonEstimator,
    standing: f64,
    out: RunOut,
    window: Vec<f64>,
    per_segment: [f64; SEGMENT_COUNT],
    next_mark: usize,
    prev: Option<WorldPose>,
    rng: ChaCha8Rng,
    rests: u64,
    frames: u64,
    // Per foot: the estimated toe less the true toe where the true stance began, and the
    // largest slide of that difference since (what the skeleton's foot does that the subject's
    // does not; the subject's own planted toe may settle by a centimetre or two).
    stance: [Option<(Vector3<f64>, f64)>; 2],
}

const MARKS: [f64; 5] = [1.0, 5.0, 10.0, 30.0, 60.0];

impl<'a> Run<'a> {
    fn new(
        p: &'a Performer,
        duration: f64,
        rate: f64,
        errors: &'a HeadingErrors,
        (correct, smooth): (bool, bool),
    ) -> Run<'a> {
        let mut estimator = SkeletonEstimator::new(
            EstimatorConfig {
                smoothing: smooth,
                drift_correction: correct,
            },
            &p.body,
        );
        estimator.set_calibration(&p.body);
        let first = p.sample(0.0);
        estimator.place(first.pelvis_position.x, first.pelvis_position.y, 0.0);
        Run {
            p,
            errors,
            duration,
            dt: 1.0 / rate,
            estimator,
            standing: p.body.offset(Segment::Pelvis).z,
            out: RunOut::default(),
            window: Vec::new(),
            per_segment: [0.0; SEGMENT_COUNT],
            next_mark: 0,
            prev: None,
            rng: ChaCha8Rng::seed_from_u64(0x0015E),
            rests: 0,
            frames: 0,
            stance: [None, None],
        }
    }

    /// The frame at `t` seconds.
    fn step(&mut self, t: f64) -> anyhow::Result<()> {
        let (p, dt, h) = (self.p, self.dt, 0.005);
        let pos = |w: &WorldPose, which: usize| match which {
            0 => w.pelvis_position.coords,
            1 => w.feet[LEFT].ankle.coords,
            _ => w.feet[RIGHT].ankle.coords,
        };
        let truth = p.sample(t);
        let (before, after) = (p.sample((t - h).max(0.0)), p.sample(t + h));
        let force = |k: usize| {
            let a = (pos(&after, k) - 2.0 * pos(&truth, k) + pos(&before, k)) / (h * h);
            Some(a + Vector3::new(0.0, 0.0, GRAVITY))
        };
        let mut inputs: FrameInputs = [None; SEGMENT_COUNT];
        for seg in Segment::ALL {
            let i = seg.index();
            inputs[i] = Some(SegmentInput {
                world_from_segment: self.errors.measure(
                    i,
                    t,
                    &truth.world_from_segment[i],
                    &mut self.rng,
                ),
                source: NodeAddr::UNSET,
                age_us: 0,
                rate_rad_s: self.prev.as_ref().map_or(0.0, |q| {
                    angle_between(&q.world_from_segment[i], &truth.world_from_segment[i]) / dt
                }),
                force_world: match seg {
                    Segment::Pelvis => force(0),
                    Segment::LeftFoot => force(1),
                    Segment::RightFoot => force(2),
                    _ => None,
                },
            });
        }
        let estimate = self.estimator.update(t, &inputs);
        if estimate.at_rest {
            self.rests += 1;
        }
        self.frames += 1;
        let Some(est) = estimate.root.as_ref() else {
            anyhow::bail!("the estimator pinned the root although every leg node is live");
        };
        let out = &mut self.out;

        // Orientation error, in the 10 s before each mark.
        if self.next_mark < MARKS.len() && MARKS[self.next_mark] * 60.0 <= self.duration + 1e-9 {
            let m = MARKS[self.next_mark] * 60.0;
            if t >= m - 10.0 {
                // What the skeleton shows: the estimator's orientations (legs turned onto
                // their planted feet).
                for (i, (m, t)) in est
                    .world_from_segment
                    .iter()
                    .zip(&truth.world_from_segment)
                    .enumerate()
                {
                    let e = angle_between(m, t).to_degrees();
                    self.window.push(e);
                    self.per_segment[i] += e;
                }
            }
            if t >= m - 1e-9 {
                self.window.sort_by(f64::total_cmp);
                let mean = self.window.iter().sum::<f64>() / self.window.len().max(1) as f64;
                out.orientation
                    .push((MARKS[self.next_mark], mean, pct(&self.window, 0.95)));
                let frames = (self.window.len() / SEGMENT_COUNT).max(1) as f64;
                out.per_segment = self.per_segment.map(|e| e / frames);
                self.per_segment = [0.0; SEGMENT_COUNT];
                self.window.clear();
                self.next_mark += 1;
            }
        }
        // Root.
        if let Some(q) = &self.prev {
            out.distance_m += horizontal(truth.pelvis_position - q.pelvis_position);
        }
        let err = horizontal(est.pelvis_position - truth.pelvis_position);
        out.root_err_max_m = out.root_err_max_m.max(err);
        out.root_err_end_m = err;
        // Skate: the skeleton's toe against the true toe while the true foot is planted
        // (grounded activities only).
        for (k, foot, seg) in [(0, LEFT, Segment::LeftFoot), (1, RIGHT, Segment::RightFoot)] {
            let toe = est.pose.tips[seg.index()].coords - truth.feet[foot].toe.coords;
            let planted = truth.grounded && truth.feet[foot].contact;
            match (&mut self.stance[k], planted) {
                (None, true) => self.stance[k] = Some((toe, 0.0)),
                (Some((start, worst)), true) => *worst = worst.max(horizontal(toe - *start)),
                (Some((_, worst)), false) => {
                    out.skate_cm.push(*worst * 100.0);
                    self.stance[k] = None;
                }
                (None, false) => {}
            }
            out.penetration_cm = out
                .penetration_cm
                .max(-est.foot_point[k].z * 100.0)
                .max(0.0);
        }
        // Crouch and sitting depth.
        if truth.pelvis_position.z < 0.8 * self.standing && truth.grounded {
            out.crouch_err_cm
                .push((est.pelvis_position.z - truth.pelvis_position.z).abs() * 100.0);
        }
        self.prev = Some(truth);
        Ok(())
    }

    fn finish(mut self) -> RunOut {
        self.out.rest_share = self.rests as f64 / self.frames.max(1) as f64;
        self.out
    }
}

/// Several subjects' sessions advanced together, a frame of each actor per tick, each through
/// their own estimator; each runs for their own duration.
fn run_together(
    subjects: &[(&Performer, f64, &HeadingErrors)],
    rate: f64,
    flags: (bool, bool),
) -> anyhow::Result<Vec<RunOut>> {
    let mut runs: Vec<Run> = subjects
        .iter()
        .map(|(p, duration, errors)| Run::new(p, *duration, rate, errors, flags))
        .collect();
    let longest = subjects.iter().map(|s| s.1).fold(0.0, f64::max);
    let dt = 1.0 / rate;
    let mut t = 0.0;
    while t <= longest {
        for r in runs.iter_mut().filter(|r| t <= r.duration) {
            r.step(t)?;
        }
        t += dt;
    }
    Ok(runs.into_iter().map(Run::finish).collect())
}

/// `verbose`: also print each run's mean error per segment at the end; `smooth`: the
/// service's orientation smoothing (`shared::smooth`), on by default as in the service.
#[allow(clippy::too_many_arguments)]
pub fn motion(
    (seeds, verbose, smooth): (&[u64], bool, bool),
    minutes: f64,
    rate: f64,
    drift_deg_per_min: f64,
    disturbance: bool,
    walk_m: f64,
    (mounting_deg, noise_deg): (f64, f64),
    actors: usize,
) -> anyhow::Result<serde_json::Value> {
    anyhow::ensure!(
        (1..=flextrack_shared::payload::MAX_ACTORS).contains(&actors),
        "--actors {actors}: 1 to {}",
        flextrack_shared::payload::MAX_ACTORS
    );
    anyhow::ensure!(
        (0.1..=120.0).contains(&minutes),
        "--minutes {minutes}: 0.1 to 120"
    );
    anyhow::ensure!(
        (20.0..=400.0).contains(&rate),
        "--rate {rate}: 20 to 400 Hz"
    );
    anyhow::ensure!(!seeds.is_empty(), "--seeds: at least one");
    println!(
        "motion: {} seeds, {minutes} min sessions at {rate} Hz, heading drift {drift_deg_per_min} deg/min per node (either sign), mounting error {mounting_deg} deg, noise {noise_deg} deg, smoothing {}{}",
        seeds.len(),
        if smooth { "on" } else { "off" },
        if disturbance {
            ", magnetic disturbance episodes (10-40 deg, 10-40 s, one a minute)"
        } else {
            ""
        }
    );
    println!(
        "{:>20} {:>10} {:>13} {:>13} {:>13} {:>7} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8}",
        if actors > 1 { "seed / actor" } else { "seed" },
        "correction",
        "err@1min",
        "err@5min",
        "err@10min",
        "common",
        "walk %",
        "session%",
        "skate95",
        "skatemax",
        "pen_cm",
        "crouch95"
    );
    let mut rows = Vec::new();
    let mut rest_share = 0.0f64;
    let mut worst: std::collections::BTreeMap<String, f64> = std::collections::BTreeMap::new();
    for &seed0 in seeds {
        // Every actor a subject of their own (the emulator's seed per actor), their sessions
        // advanced together.
        struct Subject {
            seed: u64,
            session: Performer,
            duration: f64,
            errors: HeadingErrors,
            walker: Performer,
            walk_len: f64,
        }
        let subjects: Vec<Subject> = (0..actors)
            .map(|a| {
                let seed = flextrack_sim::actor_seed(seed0, a);
                let session = Performer::session(seed, minutes);
                let duration = session.end().unwrap_or(minutes * 60.0).min(minutes * 60.0);
                let errors = HeadingErrors::new(
                    seed,
                    drift_deg_per_min,
                    disturbance,
                    duration,
                    (mounting_deg, noise_deg),
                );
                // The 100 m walk with turns, on its own, by the same subject.
                let walker = Performer::new(
                    session.body.clone(),
                    session.initial_heading(),
                    Execution::default(),
                    ChaCha8Rng::seed_from_u64(seed ^ 0x3A1C),
                );
                let walk = walker.walk_path(walk_m);
                let walk_len = walk.duration().unwrap_or(walk_m);
                walker.push(0.0, walk, 0.0, 0.0);
                Subject {
                    seed,
                    session,
                    duration,
                    errors,
                    walker,
                    walk_len,
                }
            })
            .collect();
        for correct in [false, true] {
            let sessions = run_together(
                &subjects
                    .iter()
                    .map(|x| (&x.session, x.duration, &x.errors))
                    .collect::<Vec<_>>(),
                rate,
                (correct, smooth),
            )?;
            let walks = run_together(
                &subjects
                    .iter()
                    .map(|x| (&x.walker, x.walk_len, &x.errors))
                    .collect::<Vec<_>>(),
                rate,
                (correct, smooth),
            )?;
            for (a, ((x, s), w)) in subjects.iter().zip(sessions).zip(walks).enumerate() {
                let (seed, duration, errors) = (x.seed, x.duration, &x.errors);
                if correct {
                    rest_share = rest_share.max(s.rest_share);
                }
                let mut skate = s.skate_cm.clone();
                skate.extend(&w.skate_cm);
                skate.sort_by(f64::total_cmp);
                let mut crouch = s.crouch_err_cm.clone();
                crouch.sort_by(f64::total_cmp);
                let err_at = |m: f64| {
                    s.orientation
                        .iter()
                        .find(|o| (o.0 - m).abs() < 1e-9)
                        .map_or("-".to_owned(), |o| format!("{:.2}/{:.2}", o.1, o.2))
                };
                let walk_pct = 100.0 * w.root_err_end_m / w.distance_m.max(1e-9);
                let session_pct = 100.0 * s.root_err_end_m / s.distance_m.max(1e-9);
                let (skate95, skatemax) = (pct(&skate, 0.95), skate.last().copied().unwrap_or(0.0));
                let pen = s.penetration_cm.max(w.penetration_cm);
                let crouch95 = pct(&crouch, 0.95);
                // The drift all nodes share turns the whole body: nothing inside it can see that
                // (the reset re-anchors it), so it bounds the corrected error.
                let common = (errors.drift.iter().sum::<f64>() / SEGMENT_COUNT as f64).abs()
                    * duration.min(600.0);
                println!(
                    "{:>20} {:>10} {:>13} {:>13} {:>13} {:>7.2} {walk_pct:>9.2} {session_pct:>9.2} {skate95:>9.2} {skatemax:>9.2} {pen:>8.2} {crouch95:>8.2}",
                    if actors > 1 {
                        format!("{seed0} actor {a}")
                    } else {
                        seed.to_string()
                    },
                    if correct { "on" } else { "off" },
                    err_at(1.0),
                    err_at(5.0),
                    err_at(10.0),
                    common.to_degrees(),
                );
                if verbose {
                    let mut by: Vec<(Segment, f64)> = Segment::ALL
                        .iter()
                        .map(|seg| (*seg, s.per_segment[seg.index()]))
                        .collect();
                    by.sort_by(|a, b| b.1.total_cmp(&a.1));
                    let list: Vec<String> = by.iter().map(|(g, e)| format!("{g} {e:.1}")).collect();
                    println!("{:>17} at the end, deg: {}", "", list.join(", "));
                }
                let key = if correct { "on" } else { "off" };
                let last = s.orientation.last().map_or(f64::NAN, |o| o.1);
                for (name, v) in [
                    ("mean_err_end", last),
                    ("walk_pct", walk_pct),
                    ("session_pct", session_pct),
                    ("skate95", skate95),
                    ("skatemax", skatemax),
                    ("pen", pen),
                    ("crouch95", crouch95),
                ] {
                    let e = worst
                        .entry(format!("{key}:{name}"))
                        .or_insert(f64::NEG_INFINITY);
                    *e = e.max(v);
                }
                rows.push(json!({
                "seed": seed, "actor": a, "session_seed": seed0, "drift_correction": correct,
                "common_mode_drift_deg_at_10min": common.to_degrees(),
                "orientation_err_deg": s.orientation.iter()
                    .map(|o| json!({"minute": o.0, "mean": o.1, "p95": o.2})).collect::<Vec<_>>(),
                "walk": {"distance_m": w.distance_m, "end_err_m": w.root_err_end_m,
                         "end_err_pct": walk_pct, "max_err_m": w.root_err_max_m},
                "session": {"distance_m": s.distance_m, "end_err_m": s.root_err_end_m,
                            "end_err_pct": session_pct, "max_err_m": s.root_err_max_m},
                "skate_cm": {"stances": skate.len(), "p95": skate95, "max": skatemax},
                "penetration_cm": pen,
                "segment_err_deg_end": Segment::ALL.iter()
                    .map(|g| json!({"segment": g.to_string(), "mean": s.per_segment[g.index()]}))
                    .collect::<Vec<_>>(),
                "crouch_err_cm": {"frames": crouch.len(), "p95": crouch95,
                                  "max": crouch.last().copied().unwrap_or(0.0)},
            }));
            }
        }
    }
    let keys: Vec<_> = worst.iter().collect();
    println!(
        "worst over the seeds (rest share seen by the corrector: {:.0} %):",
        100.0 * rest_share
    );
    for (k, v) in &keys {
        println!("  {k:<18} {v:.2}");
    }
    Ok(
        json!({"motion": {"minutes": minutes, "rate_hz": rate, "drift_deg_per_min": drift_deg_per_min,
        "disturbance": disturbance, "walk_m": walk_m, "runs": rows,
        "worst": keys.iter().map(|(k, v)| json!({"figure": k, "value": v})).collect::<Vec<_>>()}}),
    )
}
