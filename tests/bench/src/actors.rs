//! `flextrack-bench actors`: several performers through the whole pipeline (issue 30), on the
//! emulator: N actors of 17 nodes on the Wi-Fi model, one service, the live calibration from one
//! walk (`flextrack-calib run --from-motion --actors N`, in-process), then every actor tracked
//! while they walk their own paths: bindings right or wrong per (actor, segment), the time the
//! calibration took, each actor's orientation error against their performer, the fresh rate per
//! node, cycles lost, and the service's CPU per actor.

use super::*;
use flextrack_calib::live::{MotionRun, RunConfig, run};
use flextrack_calib::model::Model;
use flextrack_calib::walk::MotionModel;
use flextrack_ipc::Ipc;
use flextrack_shared::body::Segment;
use flextrack_tests::{InProcessService, degrees_from, unique};
use serde_json::json;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

struct Row {
    actors: usize,
    seed: u64,
    calibrated_s: f64,
    nodes: usize,
    right: usize,
    wrong_actor: usize,
    wrong_segment: usize,
    /// Per actor: mean and p95 segment error over the tracking window, degrees.
    error: Vec<(f64, f64)>,
    fresh_min: f64,
    fresh_mean: f64,
    lost: u64,
    service_cpu: f64,
    failure: Option<String>,
}

/// How the bench calibrates: from one walk or with the poses, and what each actor wears.
pub(crate) struct How {
    pub poses: bool,
    /// One list for every actor, or one per actor.
    pub wear: Vec<Vec<Segment>>,
}

impl How {
    fn wears(&self, actor: usize) -> &[Segment] {
        self.wear
            .get(actor)
            .or(self.wear.last())
            .map_or(&Segment::ALL[..], |w| &w[..])
    }
}

pub(crate) fn actors(
    counts: &[usize],
    seeds: &[u64],
    walk_s: f64,
    track_s: f64,
    how: &How,
) -> anyhow::Result<serde_json::Value> {
    let mut rows = Vec::new();
    for &n in counts {
        anyhow::ensure!(
            (1..=3).contains(&n),
            "--actors {n}: 1 to 3 (64 nodes at most)"
        );
        anyhow::ensure!(
            how.wear.len() <= 1 || how.wear.len() == n,
            "--segments given {} times for {n} actors (once, or once per actor)",
            how.wear.len()
        );
        for &seed in seeds {
            eprintln!(
                "actors {n}, seed {seed}: calibrating {}...",
                if how.poses {
                    "with the poses, one actor after another"
                } else {
                    "from one walk"
                }
            );
            let r = one(n, seed, walk_s, track_s, how)?;
            if let Some(f) = &r.failure {
                eprintln!("  {f}");
            }
            rows.push(r);
        }
    }
    let wear: Vec<String> = (0..counts.iter().copied().max().unwrap_or(1))
        .map(|a| how.wears(a).len().to_string())
        .collect();
    println!(
        "several actors on the emulator (Wi-Fi model, {} nodes per actor, live calibration {}, then {track_s:.0} s of each actor walking their own path)",
        wear.join("/"),
        if how.poses {
            "with the poses, one actor after another".to_owned()
        } else {
            format!("from one {walk_s:.0} s walk")
        }
    );
    println!(
        "{:>6} {:>6} {:>6} {:>6} {:>6} {:>7} {:>7} {:>22} {:>9} {:>9} {:>6} {:>9} {:>9}",
        "actors",
        "seed",
        "calib_s",
        "nodes",
        "right",
        "w_actor",
        "w_seg",
        "err_mean/p95_deg",
        "fresh_min",
        "fresh_avg",
        "lost",
        "svc_cpu",
        "cpu/actor"
    );
    for r in &rows {
        let err = r
            .error
            .iter()
            .map(|(m, p)| format!("{m:.1}/{p:.1}"))
            .collect::<Vec<_>>()
            .join(" ");
        println!(
            "{:>6} {:>6} {:>6.1} {:>6} {:>6} {:>7} {:>7} {:>22} {:>9.1} {:>9.1} {:>6} {:>9.3} {:>9.3}{}",
            r.actors,
            r.seed,
            r.calibrated_s,
            r.nodes,
            r.right,
            r.wrong_actor,
            r.wrong_segment,
            if err.is_empty() { "-".into() } else { err },
            r.fresh_min,
            r.fresh_mean,
            r.lost,
            r.service_cpu,
            r.service_cpu / r.actors as f64,
            r.failure
                .as_ref()
                .map(|_| "  (refused: nothing written)")
                .unwrap_or("")
        );
    }
    Ok(json!({"actors": rows.iter().map(|r| json!({
        "actors": r.actors, "seed": r.seed, "calibrated_s": r.calibrated_s, "nodes": r.nodes,
        "right": r.right, "wrong_actor": r.wrong_actor, "wrong_segment": r.wrong_segment,
        "error_mean_p95_deg": r.error, "fresh_min_hz": r.fresh_min, "fresh_mean_hz": r.fresh_mean,
        "lost": r.lost, "service_cpu": r.service_cpu, "failure": r.failure,
    })).collect::<Vec<_>>()}))
}

fn one(actors: usize, seed: u64, walk_s: f64, track_s: f64, how: &How) -> anyhow::Result<Row> {
    let wears: Vec<Vec<Segment>> = (0..actors).map(|a| how.wears(a).to_vec()).collect();
    let u = unique("bench-actors");
    let mut emu = flextrack_sim::Emulator::start(&flextrack_sim::SimConfig {
        motion: flextrack_sim::Motion::Idle,
        seed: Some(seed),
        actors,
        actor_segments: if actors > 1 {
            wears.clone()
        } else {
            Vec::new()
        },
        segments: wears[0].clone(),
        nodes: wears[0].len(),
        channel: Some(flextrack_sim::channel::ChannelParams::wifi()),
        frames: vec![
            flextrack_shared::wire::FrameType::Acceleration,
            flextrack_shared::wire::FrameType::Quaternion,
        ],
        ..u.sim(wears[0].len())
    })?;
    emu.follow_prompts(&u.topics, flextrack_sim::follow::Reactions::default())?;
    let svc = InProcessService::start(u.service());
    let heights: Vec<f64> = if actors > 1 {
        emu.truth.actors.iter().map(|a| a.body_height_m).collect()
    } else {
        vec![emu.truth.body_height_m]
    };
    let out = std::env::temp_dir().join(format!(
        "ft-bench-actors-{}-{actors}-{seed}.json",
        std::process::id()
    ));
    let cfg = RunConfig {
        auto: true,
        pose_timeout: Duration::from_secs(30),
        wait_nodes: Duration::from_secs(20),
        from_motion: if how.poses {
            None
        } else {
            Some(MotionRun {
                model: MotionModel::default_model()?,
                walk: Duration::from_secs_f64(walk_s),
                six_axis: false,
            })
        },
        actors: if actors > 1 {
            heights
                .iter()
                .zip(&wears)
                .map(|(h, w)| flextrack_calib::live::ActorPlan {
                    segments: w.clone(),
                    height_m: *h,
                })
                .collect()
        } else {
            Vec::new()
        },
        ..RunConfig::new(
            u.topics.clone(),
            wears[0].clone(),
            Model::default_model()?,
            heights[0],
            out.clone(),
        )
    };
    let mut row = Row {
        actors,
        seed,
        calibrated_s: f64::NAN,
        nodes: wears.iter().map(Vec::len).sum(),
        right: 0,
        wrong_actor: 0,
        wrong_segment: 0,
        error: Vec::new(),
        fresh_min: f64::NAN,
        fresh_mean: f64::NAN,
        lost: 0,
        service_cpu: f64::NAN,
        failure: None,
    };
    let result = match run(&cfg, &AtomicBool::new(false)) {
        Ok(r) => r,
        Err(e) => {
            row.failure = Some(e.to_string());
            let _ = svc.stop();
            return Ok(row);
        }
    };
    let _ = std::fs::remove_file(&out);
    row.calibrated_s = result.wall_time.as_secs_f64();
    for b in result.calibration.bindings() {
        let Some(t) = emu
            .truth
            .nodes
            .iter()
            .find(|n| n.address == b.node.to_string())
        else {
            continue;
        };
        if usize::from(b.actor) != t.actor {
            row.wrong_actor += 1;
        } else if b.segment != t.segment {
            row.wrong_segment += 1;
        } else {
            row.right += 1;
        }
    }
    // Tracking: every actor walks their own path; each actor's newest frame every 100 ms
    // against their performer.
    let ipc = Ipc::new(&u.topics, "bench-actors")?;
    let mut subs = ipc.skeleton_subscribers()?;
    subs.truncate(actors);
    let stats = ipc.statistics_subscriber()?;
    std::thread::sleep(Duration::from_secs(2));
    let cpu0 = crate::cycles::thread_cpu();
    let t0 = Instant::now();
    let mut errors: Vec<Vec<f64>> = vec![Vec::new(); actors];
    let mut frames = Vec::new();
    let mut last_stats = None;
    let mut st = Vec::new();
    // The counters at the start of the window (they count since each node joined).
    let until = Instant::now() + Duration::from_secs(3);
    while st.is_empty() && Instant::now() < until {
        stats.receive_all(Duration::from_millis(200), &mut st)?;
    }
    let lost0 = st
        .last()
        .map(|s| s.nodes().iter().map(|n| n.cycles_lost).sum::<u64>());
    anyhow::ensure!(lost0.is_some(), "no statistics from the service within 3 s");
    while t0.elapsed().as_secs_f64() < track_s {
        std::thread::sleep(Duration::from_millis(100));
        for (a, s) in subs.iter().enumerate() {
            frames.clear();
            s.receive_all(Duration::ZERO, &mut frames)?;
            let Some(f) = frames.last() else { continue };
            let per_segment: f64 = wears[a]
                .iter()
                .map(|seg| degrees_from(&emu, &emu.performers[a], f, *seg, 5))
                .sum::<f64>()
                / wears[a].len() as f64;
            errors[a].push(per_segment);
        }
        st.clear();
        stats.receive_all(Duration::ZERO, &mut st)?;
        if let Some(s) = st.last() {
            last_stats = Some(*s);
        }
    }
    let dt = t0.elapsed().as_secs_f64();
    let cpu1 = crate::cycles::thread_cpu();
    row.service_cpu = cpu1.service_ns.saturating_sub(cpu0.service_ns) as f64 / 1e9 / dt;
    for e in &mut errors {
        e.sort_by(f64::total_cmp);
        let mean = e.iter().sum::<f64>() / e.len().max(1) as f64;
        row.error.push((mean, pct(e, 0.95)));
    }
    if let Some(s) = last_stats {
        let rates: Vec<f64> = s.nodes().iter().map(|n| f64::from(n.fresh_hz)).collect();
        row.fresh_min = rates.iter().copied().fold(f64::INFINITY, f64::min);
        row.fresh_mean = rates.iter().sum::<f64>() / rates.len().max(1) as f64;
        let lost: u64 = s.nodes().iter().map(|n| n.cycles_lost).sum();
        row.lost = lost.saturating_sub(lost0.unwrap_or(0));
    }
    drop(subs);
    let _ = svc.stop();
    Ok(row)
}
