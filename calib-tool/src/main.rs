//! `flextrack-calib`: parses flags and hands over to the library.

use anyhow::Context;
use clap::{Parser, Subcommand};
use flextrack_calib::evaluate::{Tally, evaluate};
use flextrack_calib::model::Model;
use flextrack_calib::session::Conditions;
use flextrack_calib::train::train;
use flextrack_shared::body::Segment;
use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

/// The flextrack calibration tool: binds nodes to body segments and measures how each is
/// strapped on, from a T-pose and a few gestures.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Guide the subject through the T-pose and gestures, bind nodes to segments, write the
    /// calibration and send it to the running service.
    Run {
        /// Segments worn, one node each: full, upper, lower, or a list such as
        /// Pelvis,Sternum,Head.
        #[arg(long, default_value = "full")]
        segments: flextrack_sim::List<Segment>,
        /// The subject's body height, metres (segment lengths scale with it).
        #[arg(long, default_value_t = 1.75)]
        height: f64,
        /// Where to write the calibration.
        #[arg(long, default_value = "calibration.json")]
        out: PathBuf,
        /// Model file (default: the model shipped with the tool).
        #[arg(long)]
        model: Option<PathBuf>,
        /// No keyboard: start as soon as the nodes stream.
        #[arg(long)]
        auto: bool,
        /// Only write the file; do not send it to the service.
        #[arg(long)]
        no_send: bool,
        /// Seconds every node must be still for a pose to be captured.
        #[arg(long, default_value_t = 0.4)]
        hold: f64,
        /// Prefix of the iceoryx2 service names (default: $FLEXTRACK_TOPICS or "flextrack").
        #[arg(long)]
        topics: Option<String>,
    },
    /// Train the SVM model on virtual calibration sessions and save it as JSON.
    Train {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 300)]
        sessions: usize,
        #[arg(long, default_value = "calib-tool/models/default.json")]
        out: PathBuf,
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
        segments: flextrack_sim::List<Segment>,
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

fn load_model(path: Option<&PathBuf>) -> anyhow::Result<Model> {
    match path {
        None => Model::default_model().context("the built-in model"),
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{} is not a model file", p.display()))
        }
    }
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

fn print_tally(t: &Tally) {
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
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("flextrack-calib: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Run {
            segments,
            height,
            out,
            model,
            auto,
            no_send,
            hold,
            topics,
        } => {
            anyhow::ensure!(
                (0.5..=2.5).contains(&height),
                "--height {height}: expected metres, 0.5 to 2.5"
            );
            anyhow::ensure!(
                hold > 0.05 && hold < 10.0,
                "--hold {hold}: expected seconds, 0.05 to 10"
            );
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            {
                let stop = stop.clone();
                ctrlc::set_handler(move || stop.store(true, std::sync::atomic::Ordering::Relaxed))
                    .context("installing the Ctrl-C handler")?;
            }
            let cfg = flextrack_calib::live::RunConfig {
                topics: topics
                    .map(|t| flextrack_shared::frame::Topics::new(&t))
                    .unwrap_or_else(flextrack_ipc::default_topics),
                segments: segments.0,
                model: load_model(model.as_ref())?,
                body_height_m: height,
                out,
                send: !no_send,
                auto,
                hold: std::time::Duration::from_secs_f64(hold),
                still_deg: 1.5,
                moved_deg: 10.0,
                pose_timeout: std::time::Duration::from_secs(60),
                wait_nodes: std::time::Duration::from_secs(20),
                max_attempts: 3,
            };
            let r = flextrack_calib::live::run(&cfg, &stop)?;
            println!(
                "calibration {} bindings in {:.1} s ({} repeats){}",
                r.calibration.bindings.len(),
                r.wall_time.as_secs_f64(),
                r.repeats,
                match r.accepted {
                    Some(true) => ", accepted by the service".to_owned(),
                    Some(false) => format!(
                        ", REJECTED by the service: {}",
                        r.service_answer.unwrap_or_default()
                    ),
                    None => String::new(),
                }
            );
            if r.accepted == Some(false) {
                anyhow::bail!("the service rejected the calibration");
            }
        }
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
            let tmp = out.with_extension("json.tmp");
            std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
            std::fs::rename(&tmp, &out).with_context(|| format!("writing {}", out.display()))?;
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
        Cmd::Evaluate {
            subjects,
            seed,
            model,
            segments,
            json,
        } => {
            let model = load_model(model.as_ref())?;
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
                "model {}; {} held-out subjects per condition, seed {seed}",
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
                "min marg",
                "strap deg"
            );
            let mut all = Vec::new();
            for (name, c) in conditions {
                let t = evaluate(
                    &model,
                    name,
                    &c,
                    subjects,
                    seed,
                    &segments.0,
                    progress(name, subjects),
                )?;
                print_tally(&t);
                all.push(t);
            }
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&all)?)
                    .with_context(|| format!("writing {}", p.display()))?;
            }
        }
    }
    Ok(())
}
