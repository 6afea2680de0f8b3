//! `flextrack-calib-lab`: parses flags and hands over to the library. Also reached as
//! `flextrack-calib train` and `flextrack-calib evaluate`.

use anyhow::Context;
use clap::{Parser, Subcommand};
use flextrack_app::List;
use flextrack_calib::model::Model;
use flextrack_calib_lab::train::train;
use flextrack_shared::body::Segment;
use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

/// The flextrack calibration lab: trains the binding model on virtual subjects and evaluates
/// it on held-out ones (no network, no service).
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Train the SVM model on virtual calibration sessions and save it as JSON.
    Train {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 300)]
        sessions: usize,
        #[arg(long, default_value = "calib-tool/models/default.json")]
        out: PathBuf,
    },
    /// Train the motion model (binding from a walk) on virtual walks and save it as JSON.
    TrainMotion {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 800)]
        sessions: usize,
        /// Log-likelihood every rival binding of a node must fall short by for it to be bound
        /// (more for look-alikes, as cross-validation on the training walks finds).
        #[arg(long, default_value_t = 3.0)]
        sure_margin: f64,
        /// Out: the default for --six-axis is calib-tool/models/motion-6d.json.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Train for sensors without a magnetometer (6-axis fusion: a heading of its own per
        /// node) and accelerometer ranges down to ±2 g, as HuGaDB's.
        #[arg(long)]
        six_axis: bool,
    },
    /// Several actors (issue 30): two virtual walkers at once on held-out seeds, their nodes
    /// mixed, split back into actors by their turns; a table of right, refused and wrong.
    EvaluateActors {
        #[arg(long, default_value_t = 1000)]
        sessions: usize,
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Segments each actor wears: full, upper, lower, or a list.
        #[arg(long, default_value = "full")]
        segments: List<Segment>,
        #[arg(long)]
        json: Option<PathBuf>,
        /// Only the conditions whose name contains this (e.g. "in step").
        #[arg(long)]
        only: Option<String>,
        /// The poses instead of the walk: one actor takes the T-pose and the gestures while
        /// the other stands still; the posing actor's nodes are the ones that moved
        /// (flextrack_calib::actors::posing_nodes).
        #[arg(long)]
        poses: bool,
        /// With --poses: how much the still actor sways between captures (sd per axis, deg).
        #[arg(long, default_value_t = 1.5)]
        sway: f64,
    },
    /// Evaluate the model on held-out virtual sessions (no network) and print a table.
    Evaluate {
        #[arg(long, default_value_t = 1000)]
        subjects: usize,
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Model file (default: the model shipped with the tool).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Segments worn: full, upper, lower, or a list.
        #[arg(long, default_value = "full")]
        segments: List<Segment>,
        #[arg(long)]
        json: Option<PathBuf>,
        /// Evaluate binding from motion (a walk, then the T-pose and only the gestures that
        /// settle unsure nodes) instead of the pose procedure.
        #[arg(long)]
        from_motion: bool,
        /// With --from-motion: also play every .bvh file of this folder through the performer
        /// (real captures), with random strapping and heading per session.
        #[arg(long)]
        clips: Option<PathBuf>,
        /// With --clips: sessions per clip.
        #[arg(long, default_value_t = 20)]
        per_clip: usize,
        /// Motion model file (default: the one shipped with the tool).
        #[arg(long)]
        motion_model: Option<PathBuf>,
        /// With --from-motion: instead of virtual walks, real recordings (files or folders of
        /// MVNX, flextrack CSV, HuGaDB, Xsens MT text), their labels as the truth, and the
        /// lab's virtual walks on the same segments measured beside them.
        #[arg(long, value_name = "PATH", num_args = 1..)]
        recordings: Vec<PathBuf>,
        /// With --recordings: the length of each walk window, seconds (the tool's walk).
        #[arg(long, default_value_t = 15.0)]
        window: f64,
        /// With --recordings: the sample rate of raw files without time (HuGaDB), Hz.
        #[arg(long)]
        raw_rate: Option<f64>,
        /// With --from-motion: the walks of 6-axis sensors (no magnetometer: every node a
        /// heading of its own), for the model of `train-motion --six-axis`.
        #[arg(long)]
        six_axis: bool,
    },
}

fn progress(label: &str, total: usize) -> impl FnMut(usize) + '_ {
    move |k| {
        if k % 50 == 0 || k == total {
            eprint!("\r{label}: {k}/{total}");
            let _ = std::io::stderr().flush();
            if k == total {
                eprintln!();
            }
        }
    }
}

fn main() -> ExitCode {
    flextrack_app::main_with("flextrack-calib-lab", |cli: Cli, _stop| run(cli))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Train {
            seed,
            sessions,
            out,
        } => {
            let model = train(seed, sessions, progress("training sessions", sessions))?;
            for l in &model.lines {
                if l.training_margin <= 0.0 {
                    eprintln!(
                        "warning: {} vs {} in {} is not separable on the training data (margin {:.3})",
                        l.a, l.b, l.gesture, l.training_margin
                    );
                }
            }
            let text = serde_json::to_string_pretty(&model)?;
            flextrack_app::write_atomic(&out, text.as_bytes())
                .with_context(|| format!("writing {}", out.display()))?;
            let worst = model
                .lines
                .iter()
                .map(|l| l.training_margin)
                .fold(f64::INFINITY, f64::min);
            println!(
                "model {} with {} lines written to {} (smallest training margin {worst:.3})",
                model.id,
                model.lines.len(),
                out.display()
            );
        }
        Cmd::EvaluateActors {
            sessions,
            seed,
            segments,
            json,
            only,
            poses: true,
            sway,
        } => {
            use flextrack_calib_lab::actors::evaluate_pose_split;
            use flextrack_calib_lab::session::Conditions;
            println!(
                "several actors with the poses: one takes the T-pose and gestures, the other stands still (sway {sway} deg sd per capture); {sessions} held-out sessions per condition, seed {seed}, {} segments each",
                segments.0.len()
            );
            println!(
                "{:<34} {:>8} {:>12} {:>8} {:>6} {:>12} {:>11} {:>22} {:>12}",
                "condition",
                "sessions",
                "split right",
                "refused",
                "wrong",
                "bound right",
                "bound wrong",
                "least posing turn",
                "most still"
            );
            let model = Model::default_model()?;
            let base = Conditions::default();
            let conditions = [
                ("poses as the lab takes them", base, sway),
                (
                    "turning up to 30 deg between poses",
                    Conditions {
                        max_turn_deg: 30.0,
                        ..base
                    },
                    sway,
                ),
                (
                    "sensor noise x2, sway x2",
                    Conditions {
                        noise_deg: base.noise_deg * 2.0,
                        drift_deg_per_min: base.drift_deg_per_min * 2.0,
                        ..base
                    },
                    sway * 2.0,
                ),
            ];
            let mut rows = Vec::new();
            for (name, cond, sway) in conditions
                .into_iter()
                .filter(|c| only.as_ref().is_none_or(|o| c.0.contains(o.as_str())))
            {
                let t = evaluate_pose_split(
                    name,
                    &segments.0,
                    sessions,
                    seed,
                    &cond,
                    sway,
                    &model,
                    progress(name, sessions),
                )?;
                println!(
                    "{:<34} {:>8} {:>11.1}% {:>8} {:>6} {:>11.1}% {:>11} {:>12.1} {:<9} {:>11.1}",
                    t.condition,
                    t.sessions,
                    100.0 * t.split_right as f64 / t.sessions.max(1) as f64,
                    t.refused,
                    t.wrong,
                    100.0 * t.bound_right as f64 / t.sessions.max(1) as f64,
                    t.bound_wrong,
                    t.least_posing_deg,
                    t.least_posing_segment,
                    t.most_still_deg
                );
                for r in t.reasons.iter().take(2) {
                    println!("    {r}");
                }
                rows.push(t);
            }
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&rows)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
        }
        Cmd::EvaluateActors {
            sessions,
            seed,
            segments,
            json,
            only,
            ..
        } => {
            use flextrack_calib_lab::actors::{Together, evaluate_split};
            use flextrack_calib_lab::walks::WalkConditions;
            println!(
                "several actors: two virtual walkers at once, {sessions} held-out sessions per condition, seed {seed}, {} segments each; split by their turns (flextrack_calib::walk::split_actors)",
                segments.0.len()
            );
            let motion = flextrack_calib::walk::MotionModel::default_model()?;
            let pose_model = Model::default_model()?;
            println!(
                "{:<40} {:>8} {:>12} {:>9} {:>14} {:>11} {:>14} {:>11} {:>10} {:>14} {:>14} {:>12}",
                "condition",
                "sessions",
                "split right",
                "refused",
                "wrong sessions",
                "wrong nodes",
                "bound by walk",
                "nodes sure",
                "sure wrong",
                "written right",
                "written wrong",
                "not written"
            );
            let conditions = [
                (
                    "walk 15 s, each on a path of their own",
                    WalkConditions::default(),
                    Together::Apart,
                ),
                (
                    "walk 10 s",
                    WalkConditions {
                        walk_s: 10.0,
                        ..WalkConditions::default()
                    },
                    Together::Apart,
                ),
                (
                    "walk 15 s, sensor noise x2, drift x2",
                    WalkConditions::noise_and_drift_doubled(),
                    Together::Apart,
                ),
                (
                    "in step for the first 5 s, then apart",
                    WalkConditions::default(),
                    Together::InStepFor(5.0),
                ),
                (
                    "in step for the first 10 s, then apart",
                    WalkConditions::default(),
                    Together::InStepFor(10.0),
                ),
                (
                    "walking in step the whole time",
                    WalkConditions::default(),
                    Together::InStep,
                ),
            ];
            let mut rows = Vec::new();
            for (name, cond, together) in conditions
                .into_iter()
                .filter(|c| only.as_ref().is_none_or(|o| c.0.contains(o.as_str())))
            {
                let n = if together == Together::InStep {
                    sessions.min(100)
                } else {
                    sessions
                };
                let t = evaluate_split(
                    name,
                    &cond,
                    &segments.0,
                    n,
                    seed,
                    together,
                    Some((&motion, &pose_model)),
                    progress(name, n),
                )?;
                println!(
                    "{:<40} {:>8} {:>11.1}% {:>9} {:>14} {:>11} {:>13.1}% {:>10.1}% {:>10} {:>13.1}% {:>14} {:>12}",
                    t.condition,
                    t.sessions,
                    100.0 * t.split_right as f64 / t.sessions.max(1) as f64,
                    t.refused,
                    t.wrong_sessions,
                    t.wrong_nodes,
                    100.0 * t.bound_by_walk as f64 / t.sessions.max(1) as f64,
                    100.0 * t.nodes_sure as f64 / t.nodes.max(1) as f64,
                    t.sure_but_wrong,
                    100.0 * t.written_right as f64 / t.sessions.max(1) as f64,
                    t.written_wrong,
                    t.not_written
                );
                for r in t.reasons.iter().take(2) {
                    println!("    {r}");
                }
                rows.push(t);
            }
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&rows)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
        }
        Cmd::TrainMotion {
            seed,
            sessions,
            sure_margin,
            out,
            six_axis,
        } => {
            anyhow::ensure!(sessions >= 20, "--sessions {sessions}: at least 20");
            let out = out.unwrap_or_else(|| {
                PathBuf::from(if six_axis {
                    "calib-tool/models/motion-6d.json"
                } else {
                    "calib-tool/models/motion.json"
                })
            });
            let model = flextrack_calib_lab::walks::train_motion(
                seed,
                sessions,
                sure_margin,
                six_axis,
                progress("training walks", sessions),
            )?;
            let text = serde_json::to_string_pretty(&model)?;
            flextrack_app::write_atomic(&out, text.as_bytes())
                .with_context(|| format!("writing {}", out.display()))?;
            println!("motion model {} written to {}", model.id, out.display());
        }
        Cmd::Evaluate {
            json,
            from_motion: true,
            motion_model,
            recordings,
            window,
            raw_rate,
            ..
        } if !recordings.is_empty() => {
            anyhow::ensure!(
                window.is_finite() && (6.0..=600.0).contains(&window),
                "--window {window}: expected 6 to 600 seconds"
            );
            let motion = flextrack_calib::walk::MotionModel::load(motion_model.as_deref())?;
            let six_axis = flextrack_calib::walk::MotionModel::six_axis_model()?;
            let opts = flextrack_recordings::ReadOptions {
                raw_rate_hz: raw_rate,
            };
            let rows = flextrack_calib_lab::real::evaluate_recordings(
                &recordings,
                &opts,
                &motion,
                &six_axis,
                window,
            );
            anyhow::ensure!(!rows.is_empty(), "no recordings in {recordings:?}");
            anyhow::ensure!(
                rows.iter().any(|r| r.refused.is_none()),
                "none of the {} recordings could be read (each refused above)",
                rows.len()
            );
            if let Some(path) = json {
                let text = serde_json::to_string_pretty(&rows)?;
                std::fs::write(&path, text)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
        }
        Cmd::Evaluate {
            subjects,
            seed,
            model,
            segments,
            json,
            from_motion: true,
            clips,
            per_clip,
            motion_model,
            six_axis,
            ..
        } => {
            let pose = Model::load(model.as_deref())?;
            let motion = match (&motion_model, six_axis) {
                (None, true) => flextrack_calib::walk::MotionModel::six_axis_model()?,
                _ => flextrack_calib::walk::MotionModel::load(motion_model.as_deref())?,
            };
            flextrack_calib_lab::report::evaluate_motion_table(
                &motion,
                &pose,
                subjects,
                seed,
                &segments.0,
                clips.as_deref(),
                per_clip,
                json.as_deref(),
                six_axis,
            )?;
        }
        Cmd::Evaluate {
            subjects,
            seed,
            model,
            segments,
            json,
            clips,
            recordings,
            ..
        } => {
            anyhow::ensure!(
                recordings.is_empty(),
                "--recordings needs --from-motion (the walk method)"
            );
            anyhow::ensure!(
                clips.is_none(),
                "--clips needs --from-motion (the pose procedure does not walk)"
            );
            let model = Model::load(model.as_deref())?;
            flextrack_calib_lab::report::evaluate_pose_table(
                &model,
                subjects,
                seed,
                &segments.0,
                json.as_deref(),
            )?;
        }
    }
    Ok(())
}
