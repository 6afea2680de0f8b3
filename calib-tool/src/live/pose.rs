//! The pose procedure: capturing a held pose (stillness, not a timer), and the calibration
//! written and sent from the captures.

use super::*;
use crate::classify::NodeResult;
use crate::features::Capture;
use crate::session::Prompter;
use flextrack_app::{unix_ns, write_atomic};
use flextrack_ipc::Outcome;
use flextrack_ipc::{Ipc, Subscribing};
use flextrack_shared::calibration::{Calibration, CalibrationError, NodeBinding};
use flextrack_shared::math::Rotation;
use flextrack_shared::payload::{NodeAddr, NodeSamples, prompt_state};
use flextrack_shared::pose::Gesture;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Prompts for `g` and captures it: waits until the subject has moved and then every node has
/// been still for the hold time.
#[allow(clippy::too_many_arguments)]
pub(crate) fn capture_pose(
    cfg: &RunConfig,
    samples: &Subscribing<NodeSamples>,
    stop: &AtomicBool,
    g: Gesture,
    step: u16,
    attempt: u8,
    stream: &mut Stream,
    prompter: &mut Prompter,
) -> Result<Capture, LiveError> {
    capture_asked(
        cfg,
        samples,
        stop,
        g,
        step,
        attempt,
        stream,
        prompter,
        &Ask::default(),
    )
}

/// How a pose is asked for, beyond the gesture.
#[derive(Debug, Clone, Default)]
pub(crate) struct Ask {
    /// Said before the gesture's instruction (e.g. who is asked).
    pub lead: String,
    /// Capture a still hold even when nobody moved after the prompt (the subjects may already
    /// stand as asked).
    pub no_move_needed: bool,
    /// Capture nothing before this long after the prompt (time for everybody asked to react
    /// and move, when a still hold alone does not say that they have).
    pub min_wait: Duration,
}

/// [`capture_pose`], asked as `ask` says.
#[allow(clippy::too_many_arguments)]
pub(crate) fn capture_asked(
    cfg: &RunConfig,
    samples: &Subscribing<NodeSamples>,
    stop: &AtomicBool,
    g: Gesture,
    step: u16,
    attempt: u8,
    stream: &mut Stream,
    prompter: &mut Prompter,
    ask: &Ask,
) -> Result<Capture, LiveError> {
    let mut err = std::io::stderr();
    let _ = writeln!(
        err,
        "\n[{}/{}] {}{}{}\n{}",
        step + 1,
        prompter.steps(),
        ask.lead,
        g.instruction(),
        if attempt > 1 { " (again)" } else { "" },
        drawing(g),
    );
    prompter.send(g.id(), prompt_state::WAITING, step, attempt, 0.0, true);
    let t0 = Instant::now();
    let mut at_prompt: Option<Vec<Rotation>> = None;
    let mut moved = false;
    let mut still_since: Option<Instant> = None;
    let mut last_draw = Instant::now();
    let mut hinted = false;
    loop {
        if stop.load(Ordering::Relaxed) {
            return Err(LiveError::Interrupted);
        }
        let mut batches = Vec::new();
        samples.receive_all(Duration::from_millis(20), &mut batches)?;
        let now = Instant::now();
        for b in &batches {
            stream.push(b, now);
        }
        let Some(latest) = stream.latest() else {
            continue;
        };
        let reference = at_prompt.get_or_insert_with(|| latest.clone());
        if !moved {
            let max_move = latest
                .iter()
                .zip(reference.iter())
                .map(|(a, b)| a.angle_to(b).to_degrees())
                .fold(0.0, f64::max);
            moved = max_move > cfg.moved_deg;
        }
        // A capture needs a movement after the prompt: a subject still in the previous
        // pose (reaction time) must not be taken for the new one.
        let may_capture = (moved || ask.no_move_needed) && t0.elapsed() >= ask.min_wait;
        if !moved && !hinted && t0.elapsed() > Duration::from_secs(8) {
            let _ = writeln!(
                err,
                "  (waiting for you to move into the pose; if you are already in it, relax and take it again)"
            );
            hinted = true;
        }
        let window = stream.window(Duration::from_millis(120), now);
        let still_now = window.as_ref().is_some_and(|(_, d)| *d < cfg.still_deg);
        if may_capture && still_now {
            let since = *still_since.get_or_insert(now);
            let held = now.duration_since(since) + Duration::from_millis(120);
            let progress = held.as_secs_f64() / cfg.hold.as_secs_f64();
            prompter.send(
                g.id(),
                prompt_state::HOLDING,
                step,
                attempt,
                progress.min(1.0),
                false,
            );
            if held >= cfg.hold
                && let Some((means, dev)) = stream.window(cfg.hold, now)
                && dev < cfg.still_deg
            {
                let _ = writeln!(
                    err,
                    "\r  hold {} captured {:.1} s after the prompt ({:.1} deg max deviation)",
                    bar(1.0),
                    t0.elapsed().as_secs_f64(),
                    dev
                );
                prompter.send(g.id(), prompt_state::CAPTURED, step, attempt, 1.0, false);
                return Ok(Capture {
                    pose: g,
                    world_from_sensor: means,
                    max_deviation_deg: dev,
                });
            }
            if last_draw.elapsed() > Duration::from_millis(100) {
                let _ = write!(err, "\r  hold {}", bar(progress));
                let _ = err.flush();
                last_draw = Instant::now();
            }
        } else {
            still_since = None;
        }
        if t0.elapsed() > cfg.pose_timeout {
            return Err(LiveError::Procedure(format!(
                "no still {} pose within {:?}",
                g, cfg.pose_timeout
            )));
        }
    }
}

/// The node addresses of node indices, for messages.
pub(crate) fn named(nodes: &[NodeAddr], idx: &[usize]) -> String {
    idx.iter()
        .map(|&i| {
            nodes
                .get(i)
                .map_or_else(|| format!("#{i}"), |n| n.to_string())
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Writes the calibration, sends it to the service and tells the performer it is over.
#[allow(clippy::too_many_arguments)]
pub(crate) fn finish(
    cfg: &RunConfig,
    ipc: &Ipc,
    nodes: &[NodeAddr],
    results: &[NodeResult],
    heading: f64,
    started: Instant,
    repeats: usize,
    prompter: &mut Prompter,
    model_id: &str,
) -> Result<RunResult, LiveError> {
    let calibration = to_calibration(nodes, results, cfg, heading, model_id)?;
    let mut err = std::io::stderr();
    for r in results {
        let _ = writeln!(
            err,
            "  {:<18} {:<14} margin {:.3}",
            nodes[r.node].to_string(),
            r.segment.name(),
            r.margin
        );
    }
    deliver(cfg, ipc, calibration, started, repeats, prompter)
}

/// Several actors' bodies and bindings: each actor named with their nodes, height and heading,
/// then one calibration of every actor written and sent ([`deliver`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn deliver_actors(
    cfg: &RunConfig,
    ipc: &Ipc,
    bodies: Vec<flextrack_shared::calibration::Actor>,
    bindings: Vec<NodeBinding>,
    model_id: &str,
    started: Instant,
    repeats: usize,
    prompter: &mut Prompter,
) -> Result<RunResult, LiveError> {
    let mut err = std::io::stderr();
    for (a, b) in bodies.iter().enumerate() {
        let _ = writeln!(
            err,
            "flextrack-calib: actor {a}: {} nodes, {:.2} m, facing {:.0} deg",
            bindings.iter().filter(|n| n.actor == a as u8).count(),
            b.body_height_m,
            b.heading_deg
        );
    }
    let calibration =
        Calibration::of_actors(unix_ns() / 1_000_000, bodies, model_id.to_owned(), bindings)?;
    deliver(cfg, ipc, calibration, started, repeats, prompter)
}

/// Writes `calibration` to the file and sends it to the service (unless `--no-send`); the
/// run's result.
pub(crate) fn deliver(
    cfg: &RunConfig,
    ipc: &Ipc,
    calibration: Calibration,
    started: Instant,
    repeats: usize,
    prompter: &mut Prompter,
) -> Result<RunResult, LiveError> {
    let mut err = std::io::stderr();
    // 4. Write and send.
    write_atomic(&cfg.out, calibration.to_json().as_bytes()).map_err(|source| {
        LiveError::Write {
            path: cfg.out.clone(),
            source,
        }
    })?;
    let _ = writeln!(
        err,
        "flextrack-calib: calibration written to {}",
        cfg.out.display()
    );
    let (mut accepted, mut answer) = (None, None);
    if cfg.send {
        match ipc.send_calibration(&calibration.to_request(), Duration::from_secs(3))? {
            Outcome::Answered(r) => {
                accepted = Some(r.accepted == 1);
                answer = Some(r.reason());
                let _ = writeln!(
                    err,
                    "flextrack-calib: service {}: {}",
                    if r.accepted == 1 {
                        "accepted"
                    } else {
                        "REJECTED"
                    },
                    r.reason()
                );
            }
            Outcome::NoService => {
                let _ = writeln!(
                    err,
                    "flextrack-calib: no service runs on these topics; load the file with flextrack-service --calibration {}",
                    cfg.out.display()
                );
            }
            Outcome::TimedOut => {
                let _ = writeln!(
                    err,
                    "flextrack-calib: the service did not answer in time: it may have taken the calibration (flextrack-dump skeleton --count 1 shows its id); else load the file with flextrack-service --calibration {}",
                    cfg.out.display()
                );
            }
        }
    }
    let wall_time = started.elapsed();
    let steps = prompter.steps();
    prompter.send(Gesture::TPose.id(), prompt_state::DONE, steps, 1, 1.0, true);
    Ok(RunResult {
        calibration,
        wall_time,
        accepted,
        service_answer: answer,
        repeats,
    })
}

fn to_calibration(
    nodes: &[NodeAddr],
    results: &[NodeResult],
    cfg: &RunConfig,
    heading: f64,
    model_id: &str,
) -> Result<Calibration, CalibrationError> {
    Calibration::new(
        unix_ns() / 1_000_000,
        cfg.body_height_m,
        heading.to_degrees(),
        model_id.to_owned(),
        results
            .iter()
            .map(|r| NodeBinding {
                node: nodes[r.node],
                actor: 0,
                segment: r.segment,
                segment_from_sensor: r.segment_from_sensor,
            })
            .collect(),
    )
}
