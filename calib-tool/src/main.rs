//! `flextrack-calib`: parses flags and hands over to the library. `train` and `evaluate` are
//! the lab's (`flextrack-calib-lab`, which needs the emulator): they are passed on to it.

use anyhow::Context;
use clap::{Parser, Subcommand};
use flextrack_app::{List, StopFlag, TopicsArg, parse_duration};
use flextrack_calib::model::Model;
use flextrack_calib::reset::{ResetConfig, ResetPose, Rules};
use flextrack_shared::body::Segment;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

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
        /// Pelvis,Sternum,Head. With --actors: once for every actor, or once per actor in
        /// actor order (e.g. --segments full --segments upper).
        #[arg(long, default_value = "full")]
        segments: Vec<List<Segment>>,
        /// The subject's body height, metres (segment lengths scale with it). With --actors, a
        /// list, one per actor in actor order (e.g. 1.80,1.62); one value is every actor's.
        #[arg(long, default_value = "1.75", value_delimiter = ',')]
        height: Vec<f64>,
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
        /// Bind nodes to segments from a walk instead of the gestures: put the nodes on
        /// anywhere, walk about (arms swinging, a few turns), then stand in the T-pose; only
        /// nodes the walk cannot tell apart are settled by a gesture. Needs both legs worn.
        #[arg(long)]
        from_motion: bool,
        /// With --from-motion: how long the walk is recorded, e.g. 15s (8s to 20s).
        #[arg(long, default_value = "15s", value_parser = parse_duration)]
        walk: Duration,
        /// With --from-motion: motion model file (default: the one shipped with the tool).
        #[arg(long)]
        motion_model: Option<PathBuf>,
        /// Several actors at once, each wearing one node per segment of their --segments.
        /// With the poses, they take them one after another (actor 0 first), each turning to
        /// face the other way before their T-pose while the others stand still. With
        /// --from-motion they walk at once and the nodes are split into actors by how they turn
        /// together (walk apart, each on your own path); actor K is then the one wearing as
        /// many nodes as the K-th --segments, and actors wearing as many are numbered by their
        /// lowest node address.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=flextrack_shared::payload::MAX_ACTORS as i64))]
        actors: u8,
        /// Calibrate a recording being played as nodes (flextrack-sim --recording FILE) from
        /// the file itself, no prompts: each node is matched to the recorded sensor whose
        /// orientations it sends, bound to that sensor's labelled segment, and its strapping
        /// taken from the file's own segment orientations (an MVNX export's); heading and
        /// height from the file (--height where its head height is not a standing
        /// subject's). --segments and the poses are not used.
        #[arg(long, value_name = "FILE", conflicts_with_all = ["from_motion", "motion_model"])]
        from_recording: Option<PathBuf>,
        #[command(flatten)]
        topics: TopicsArg,
    },
    /// Re-align in about a second, bindings kept: stand still in the T-pose or the I-pose;
    /// every node's strapping and the subject's heading are re-computed from the pose and the
    /// calibration in force, and the result is sent to the running service.
    Reset {
        /// The pose held: t (arms out, thumbs forward) or i (arms hanging, thumbs forward).
        #[arg(long, default_value = "i")]
        pose: ResetPose,
        /// How long every node must be still (the capture), e.g. 1s or 800ms.
        #[arg(long, default_value = "1s", value_parser = parse_duration)]
        hold: Duration,
        /// Give up (changing nothing) when no still hold was captured this long after the
        /// start.
        #[arg(long, default_value = "2s", value_parser = parse_duration)]
        timeout: Duration,
        /// Degrees every node may stray from its mean during the hold.
        #[arg(long, default_value_t = 2.0)]
        still: f64,
        /// Degrees a node's tilt may differ from the pose before the reset is refused (a strap
        /// that slipped further needs `flextrack-calib run`).
        #[arg(long, default_value_t = 40.0)]
        max_tilt: f64,
        /// Also write the new calibration to this file (for flextrack-service --calibration).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Compute and print only; do not send to the service.
        #[arg(long)]
        dry_run: bool,
        /// Wait for a SlimeVR tracker's reset button (its user action: full, yaw or mounting
        /// reset) and reset then, every time, until Ctrl-C.
        #[arg(long)]
        on_tracker_action: bool,
        /// With several actors: reset only this actor (0-based); the others may move. Without
        /// it every actor holds the pose and each is re-aligned from their own nodes.
        #[arg(long, value_parser = clap::value_parser!(u8).range(0..flextrack_shared::payload::MAX_ACTORS as i64))]
        actor: Option<u8>,
        #[command(flatten)]
        topics: TopicsArg,
    },
    /// Train the model on virtual subjects (runs flextrack-calib-lab train; see its --help).
    #[command(disable_help_flag = true)]
    Train {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Evaluate the model on held-out virtual subjects (runs flextrack-calib-lab evaluate).
    #[command(disable_help_flag = true)]
    Evaluate {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

/// Runs `flextrack-calib-lab SUBCOMMAND ARGS` from beside this executable (else from PATH)
/// and exits with its status.
fn lab(subcommand: &str, args: &[String]) -> anyhow::Result<()> {
    let name = "flextrack-calib-lab";
    let beside = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(|d| d.join(name)))
        .filter(|p| p.exists());
    let program = beside.unwrap_or_else(|| PathBuf::from(name));
    let status = std::process::Command::new(&program)
        .arg(subcommand)
        .args(args)
        .status()
        .with_context(|| {
            format!(
                "running {} (build it with `cargo build --release -p flextrack-calib-lab`)",
                program.display()
            )
        })?;
    if !status.success() {
        std::process::exit(status.code().unwrap_or(1));
    }
    Ok(())
}

fn main() -> ExitCode {
    flextrack_app::main_with("flextrack-calib", run)
}

fn run(cli: Cli, stop: StopFlag) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Train { args } => lab("train", &args),
        Cmd::Evaluate { args } => lab("evaluate", &args),
        Cmd::Reset {
            pose,
            hold,
            timeout,
            still,
            max_tilt,
            out,
            dry_run,
            on_tracker_action,
            actor,
            topics,
        } => {
            anyhow::ensure!(
                (0.2..=5.0).contains(&hold.as_secs_f64()),
                "--hold {hold:?}: expected 200ms to 5s"
            );
            anyhow::ensure!(
                timeout >= hold && timeout <= Duration::from_secs(60),
                "--timeout {timeout:?}: expected at least --hold ({hold:?}) and at most 60s"
            );
            anyhow::ensure!(
                still > 0.0 && still <= 20.0,
                "--still {still}: expected degrees, above 0 and at most 20"
            );
            anyhow::ensure!(
                max_tilt > 0.0 && max_tilt <= 90.0,
                "--max-tilt {max_tilt}: expected degrees, above 0 and at most 90"
            );
            let cfg = ResetConfig {
                hold,
                timeout,
                rules: Rules {
                    still_deg: still,
                    max_tilt_deg: max_tilt,
                    ..Rules::default()
                },
                send: !dry_run,
                out,
                actor,
                ..ResetConfig::new(topics.topics(), pose)
            };
            if on_tracker_action {
                eprintln!(
                    "flextrack-calib reset: waiting for a tracker's reset button (Ctrl-C stops)"
                );
                while let Some((tracker, action)) =
                    flextrack_calib::reset::wait_for_tracker_action(&cfg.topics, &stop)?
                {
                    eprintln!(
                        "flextrack-calib reset: tracker {tracker} asked for a reset (action {action})"
                    );
                    match flextrack_calib::reset::reset(&cfg, &stop) {
                        Ok(r) => print_reset(&r, pose, dry_run),
                        // A failed reset changes nothing: say why and wait for the next press.
                        Err(e) => eprintln!("flextrack-calib reset: {e}"),
                    }
                }
                return Ok(());
            }
            let r = flextrack_calib::reset::reset(&cfg, &stop)?;
            print_reset(&r, pose, dry_run);
            if r.accepted == Some(false) {
                anyhow::bail!("the service rejected the re-aligned calibration");
            }
            if r.accepted.is_none() && !dry_run {
                anyhow::bail!("no service answered: nothing changed");
            }
            Ok(())
        }
        Cmd::Run {
            segments,
            height,
            out,
            model,
            auto,
            no_send,
            hold,
            from_motion,
            walk,
            motion_model,
            actors,
            from_recording,
            topics,
        } => {
            let actors = usize::from(actors);
            let from_recording = match &from_recording {
                Some(path) => {
                    anyhow::ensure!(actors == 1, "--from-recording: a recording is one actor");
                    let rec = flextrack_recordings::read(
                        path,
                        &flextrack_recordings::ReadOptions::default(),
                    )?;
                    anyhow::ensure!(
                        rec.reference.is_some(),
                        "--from-recording {}: the file holds no segment orientations (an MVNX export does), so nothing says how its sensors sit on their segments",
                        path.display()
                    );
                    Some(rec)
                }
                None => None,
            };
            anyhow::ensure!(
                segments.len() == 1 || segments.len() == actors,
                "--segments given {} times for {actors} actors (give it once, or once per actor)",
                segments.len()
            );
            anyhow::ensure!(
                height.len() == 1 || height.len() == actors,
                "--height: {} values for {actors} actors (give one, or one per actor)",
                height.len()
            );
            for h in &height {
                anyhow::ensure!(
                    (0.5..=2.5).contains(h),
                    "--height {h}: expected metres, 0.5 to 2.5"
                );
            }
            let plans: Vec<flextrack_calib::live::ActorPlan> = (0..actors)
                .map(|a| flextrack_calib::live::ActorPlan {
                    segments: segments[a.min(segments.len() - 1)].0.clone(),
                    height_m: height[a.min(height.len() - 1)],
                })
                .collect();
            let total: usize = plans.iter().map(|p| p.segments.len()).sum();
            anyhow::ensure!(
                total <= flextrack_shared::payload::MAX_NODES,
                "--actors {actors}: {total} nodes, more than a service's table holds ({})",
                flextrack_shared::payload::MAX_NODES
            );
            let names = |s: &[Segment]| s.iter().map(|s| s.name()).collect::<Vec<_>>().join(",");
            if from_motion {
                for (a, p) in plans.iter().enumerate() {
                    if let Some(b) = plans[..a]
                        .iter()
                        .find(|q| q.segments.len() == p.segments.len() && q.segments != p.segments)
                    {
                        anyhow::bail!(
                            "--from-motion --actors {actors}: two actors wear {} nodes on different segments ({} and {}); the walk tells actors apart by their count of nodes: bind with the poses (without --from-motion)",
                            p.segments.len(),
                            names(&b.segments),
                            names(&p.segments)
                        );
                    }
                }
            }
            let segments = match &from_recording {
                Some(rec) => rec.sensors.iter().filter_map(|t| t.segment).collect(),
                None => plans[0].segments.clone(),
            };
            let height = height[0];
            anyhow::ensure!(
                (8.0..=20.0).contains(&walk.as_secs_f64()),
                "--walk {walk:?}: expected 8s to 20s"
            );
            anyhow::ensure!(
                from_motion || motion_model.is_none(),
                "--motion-model needs --from-motion"
            );
            let from_motion = if from_motion {
                use Segment::*;
                for (a, p) in plans.iter().enumerate() {
                    let missing: Vec<&str> =
                        [LeftUpperLeg, LeftLowerLeg, RightUpperLeg, RightLowerLeg]
                            .into_iter()
                            .filter(|s| !p.segments.contains(s))
                            .map(|s| s.name())
                            .collect();
                    anyhow::ensure!(
                        missing.is_empty(),
                        "--from-motion needs both thighs and shanks worn (the walk's direction comes from the knees); {}{} not declared: use the pose procedure (without --from-motion)",
                        if plans.len() > 1 {
                            format!("actor {a}: ")
                        } else {
                            String::new()
                        },
                        missing.join(", ")
                    );
                }
                // 6-axis sensors (`MotionRun::six_axis`) stay in the lab: its walk method
                // wrote wrong bindings on 0.1-0.5% of virtual walks (README, issue 29).
                Some(flextrack_calib::live::MotionRun {
                    model: flextrack_calib::walk::MotionModel::load(motion_model.as_deref())?,
                    walk,
                    six_axis: false,
                })
            } else {
                None
            };
            anyhow::ensure!(
                hold > 0.05 && hold < 10.0,
                "--hold {hold}: expected seconds, 0.05 to 10"
            );
            let cfg = flextrack_calib::live::RunConfig {
                send: !no_send,
                auto,
                hold: std::time::Duration::from_secs_f64(hold),
                from_motion,
                from_recording,
                actors: if actors > 1 { plans } else { Vec::new() },
                ..flextrack_calib::live::RunConfig::new(
                    topics.topics(),
                    segments,
                    Model::load(model.as_deref())?,
                    height,
                    out,
                )
            };
            let r = flextrack_calib::live::run(&cfg, &stop)?;
            println!(
                "calibration {} bindings in {:.1} s ({} repeats){}",
                r.calibration.bindings().len(),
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
            Ok(())
        }
    }
}

/// What a reset changed, as `flextrack-calib reset` prints it.
fn print_reset(r: &flextrack_calib::reset::ResetResult, pose: ResetPose, dry_run: bool) {
    let re = &r.realignment;
    let several = re.calibration.actors().len() > 1;
    for n in &re.nodes {
        let actor = re
            .calibration
            .binding_of(n.node)
            .filter(|_| several)
            .map(|b| format!("actor {} ", b.actor))
            .unwrap_or_default();
        eprintln!(
            "  {:<18} {actor}{:<14} heading off {:>6} deg, strapping changed {:5.1} deg",
            n.node.to_string(),
            n.segment.name(),
            n.heading_offset_deg
                .map_or_else(|| "-".to_owned(), |d| format!("{d:+.1}")),
            n.strapping_change_deg
        );
    }
    // Each actor's heading before and after (one actor: as it always was).
    let headings = r
        .previous
        .actors()
        .iter()
        .zip(re.calibration.actors())
        .enumerate()
        .map(|(a, (before, after))| {
            format!(
                "{}{:.1} -> {:.1} deg",
                if several {
                    format!("actor {a} ")
                } else {
                    String::new()
                },
                before.heading_deg,
                after.heading_deg
            )
        })
        .collect::<Vec<_>>()
        .join(", ");
    println!(
        "reset ({}): calibration {} -> {}, {} bindings kept, heading {headings}, in {:.2} s{}",
        pose,
        r.previous.created_unix_ms(),
        r.service_id.unwrap_or(re.calibration.created_unix_ms()),
        re.calibration.bindings().len(),
        r.wall_time.as_secs_f64(),
        match (r.accepted, dry_run) {
            (_, true) => ", not sent (--dry-run)".to_owned(),
            (Some(true), _) => ", accepted by the service".to_owned(),
            (Some(false), _) => format!(
                ", REJECTED by the service: {}",
                r.service_answer.clone().unwrap_or_default()
            ),
            (None, _) => ", no service answered".to_owned(),
        }
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn the_reset_flags_parse() {
        Cli::command().debug_assert();
        let cli = Cli::try_parse_from(["flextrack-calib", "reset"]).unwrap();
        let Cmd::Reset {
            pose,
            hold,
            timeout,
            dry_run,
            ..
        } = cli.cmd
        else {
            panic!("not reset");
        };
        assert_eq!(pose, ResetPose::I);
        assert_eq!(
            (hold, timeout),
            (Duration::from_secs(1), Duration::from_secs(2))
        );
        assert!(!dry_run);
        let cli = Cli::try_parse_from([
            "flextrack-calib",
            "reset",
            "--pose",
            "t",
            "--hold",
            "800ms",
            "--dry-run",
        ])
        .unwrap();
        assert!(matches!(
            cli.cmd,
            Cmd::Reset { pose: ResetPose::T, hold, dry_run: true, .. } if hold == Duration::from_millis(800)
        ));
        assert!(Cli::try_parse_from(["flextrack-calib", "reset", "--pose", "x"]).is_err());
    }
}
