//! The motion method's evaluation table: virtual walks under several conditions, then every
//! BVH clip of a folder played through the performer.

use crate::walks::{MotionTally, WalkConditions, evaluate_motion};
use flextrack_bvh::Bvh;
use flextrack_calib::model::Model;
use flextrack_calib::walk::MotionModel;
use flextrack_shared::body::Segment;
use std::io::Write as _;
use std::path::Path;
use std::sync::Arc;

fn header() {
    println!(
        "{:<40} {:>8} {:>9} {:>9} {:>10} {:>6} {:>6} {:>6} {:>7} {:>11}",
        "condition",
        "sessions",
        "by walk",
        "+gesture",
        "nodes sure",
        "sure✗",
        "not",
        "wrong",
        "time s",
        "strap deg"
    );
}

fn row(t: &MotionTally) {
    println!(
        "{:<40} {:>8} {:>9} {:>9} {:>10} {:>6} {:>6} {:>6} {:>7.1} {:>11}",
        t.condition,
        t.sessions,
        format!(
            "{:.1}%",
            100.0 * t.bound_by_motion as f64 / t.sessions.max(1) as f64
        ),
        t.bound_after_gestures,
        format!(
            "{:.1}%",
            100.0 * t.nodes_sure as f64 / t.nodes.max(1) as f64
        ),
        t.sure_but_wrong,
        t.not_bound,
        t.wrong_bindings_written,
        t.mean_time_s,
        format!("{:.1}/{:.1}", t.mean_strapping_deg, t.worst_strapping_deg),
    );
    println!(
        "    score per node {:.1} to {:.1}",
        t.score_range.0, t.score_range.1
    );
    for r in t.reasons.iter().take(3) {
        println!("    {r}");
    }
}

fn progress(label: String, total: usize) -> impl FnMut(usize) {
    move |k| {
        if k % 25 == 0 || k == total {
            eprint!("\r{label}: {k}/{total}");
            let _ = std::io::stderr().flush();
            if k == total {
                eprintln!();
            }
        }
    }
}

/// The BVH files of `dir`, sorted by name.
pub fn clips_in(dir: &Path) -> anyhow::Result<Vec<(String, Arc<Bvh>)>> {
    let mut out = Vec::new();
    let mut paths: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| anyhow::anyhow!("reading {}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("bvh")))
        .collect();
    paths.sort();
    anyhow::ensure!(
        !paths.is_empty(),
        "{} holds no .bvh files (scripts/fetch-clips.sh fetches some)",
        dir.display()
    );
    for p in paths {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        match flextrack_app::read_input_to_string(&p, flextrack_app::limits::BVH)
            .map_err(|e| e.to_string())
            .and_then(|t| Bvh::parse_lenient(&t).map_err(|e| e.to_string()))
        {
            Ok((b, note)) => {
                if let Some(note) = note {
                    println!("{name}: {note}");
                }
                out.push((name, Arc::new(b)))
            }
            Err(e) => println!("{name}: skipped: {e}"),
        }
    }
    Ok(out)
}

/// Prints the table (and writes it as JSON).
#[allow(clippy::too_many_arguments)]
pub fn evaluate_motion_table(
    motion: &MotionModel,
    pose: &Model,
    subjects: usize,
    seed: u64,
    segments: &[Segment],
    clips: Option<&Path>,
    per_clip: usize,
    json: Option<&Path>,
    six_axis: bool,
) -> anyhow::Result<Vec<MotionTally>> {
    println!(
        "binding from motion{}: model {} (pose model {} for the gestures that settle unsure nodes); {} held-out subjects per condition, seed {seed}; {} segments",
        if six_axis {
            " (6-axis sensors: every node a heading of its own)"
        } else {
            ""
        },
        motion.id,
        pose.id,
        subjects,
        segments.len()
    );
    header();
    let mut conditions = vec![
        ("walk 15 s", WalkConditions::default()),
        (
            "walk 10 s",
            WalkConditions {
                walk_s: 10.0,
                ..WalkConditions::default()
            },
        ),
        (
            "walk 15 s, sensor noise x2, drift x2",
            WalkConditions::noise_and_drift_doubled(),
        ),
        (
            "walk 15 s, the gait's chirality reversed",
            WalkConditions {
                reverse_chirality: true,
                ..WalkConditions::default()
            },
        ),
    ];
    if six_axis {
        for (_, c) in &mut conditions {
            c.six_axis = true;
        }
        conditions.push((
            "walk 15 s, accelerometer ±2 g",
            WalkConditions::six_axis_2g(),
        ));
    }
    let mut all = Vec::new();
    for (name, c) in conditions {
        let t = evaluate_motion(
            motion,
            pose,
            name,
            &c,
            subjects,
            seed,
            segments,
            progress(name.to_owned(), subjects),
        )?;
        row(&t);
        all.push(t);
    }
    if let Some(dir) = clips {
        for (name, bvh) in clips_in(dir)? {
            let cond = WalkConditions {
                clip: Some((name.clone(), bvh)),
                ..WalkConditions::default()
            };
            match evaluate_motion(
                motion,
                pose,
                &format!("clip {name}"),
                &cond,
                per_clip,
                seed,
                segments,
                progress(name.clone(), per_clip),
            ) {
                Ok(t) => {
                    row(&t);
                    all.push(t);
                }
                Err(e) => println!("clip {name}: cannot play: {e}"),
            }
        }
    }
    if let Some(p) = json {
        flextrack_app::write_atomic(p, serde_json::to_string_pretty(&all)?.as_bytes())
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", p.display()))?;
    }
    Ok(all)
}

/// The pose procedure's table: bound / repeat / wrong over held-out subjects in the four
/// conditions (default, turns, doubled execution variation, both).
pub fn evaluate_pose_table(
    model: &Model,
    subjects: usize,
    seed: u64,
    segments: &[Segment],
    json: Option<&Path>,
) -> anyhow::Result<Vec<crate::evaluate::Tally>> {
    use crate::evaluate::evaluate;
    use crate::session::Conditions;
    let mut hard = Conditions::default();
    hard.execution.shape_sd_deg *= 2.0;
    hard.execution.joint_sd_deg *= 2.0;
    let conditions = [
        ("default", Conditions::default()),
        (
            "turns up to +-30 deg",
            Conditions {
                max_turn_deg: 30.0,
                ..Conditions::default()
            },
        ),
        ("double execution noise", hard),
        (
            "double noise and turns +-30 deg",
            Conditions {
                max_turn_deg: 30.0,
                ..hard
            },
        ),
    ];
    println!(
        "pose procedure: model {}; {} held-out subjects per condition, seed {seed}",
        model.id, subjects
    );
    println!(
        "{:<34} {:>8} {:>13} {:>13} {:>6} {:>7} {:>6} {:>9} {:>9}",
        "condition",
        "sessions",
        "fully correct",
        "nodes",
        "swaps",
        "repeat",
        "wrong",
        "SVM marg",
        "strap deg"
    );
    let mut all = Vec::new();
    for (name, c) in conditions {
        let t = evaluate(
            model,
            name,
            &c,
            subjects,
            seed,
            segments,
            progress(name.to_owned(), subjects),
        )?;
        println!(
            "{:<34} {:>8} {:>13} {:>13} {:>6} {:>7} {:>6} {:>9} {:>9}",
            t.condition,
            t.sessions,
            format!(
                "{} ({:.1}%)",
                t.fully_correct,
                100.0 * t.fully_correct as f64 / t.sessions.max(1) as f64
            ),
            format!("{}/{}", t.nodes_correct, t.nodes_bound),
            t.left_right_swaps,
            t.asked_to_repeat,
            t.wrong_bindings_written,
            format!("{:.3}", t.smallest_margin),
            format!("{:.1}/{:.1}", t.mean_strapping_deg, t.worst_strapping_deg),
        );
        all.push(t);
    }
    for t in &all {
        if t.repeat_reasons.is_empty() {
            continue;
        }
        let mut reasons: Vec<(&String, &usize)> = t.repeat_reasons.iter().collect();
        reasons.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
        let top: Vec<String> = reasons
            .iter()
            .take(6)
            .map(|(r, n)| format!("{r} ({n})"))
            .collect();
        println!("repeats, {}: {}", t.condition, top.join("; "));
    }
    for t in &all {
        for w in &t.wrong {
            println!("WRONG, {}: {w}", t.condition);
        }
        crate::evaluate::print_check_analysis(t);
    }
    if let Some(p) = json {
        flextrack_app::write_atomic(p, serde_json::to_string_pretty(&all)?.as_bytes())
            .map_err(|e| anyhow::anyhow!("writing {}", p.display()).context(e))?;
    }
    Ok(all)
}
