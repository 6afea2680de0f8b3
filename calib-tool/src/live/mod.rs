//! `flextrack-calib run`: the guided procedure against a running service.
//!
//! 1. Listen to the node samples until the declared number of nodes is streaming.
//! 2. For the T-pose and each gesture: publish the prompt, show the instruction, wait until the
//!    subject has moved and then every node has been still for the hold time (stillness
//!    detection, not a timer), capture the mean orientation of every node.
//! 3. Classify. A gesture the model does not trust is asked for again (up to three times).
//! 4. Write the calibration file atomically, send it to the service, print the answer.

use crate::classify::{Outcome, classify};
use crate::features::Capture;
use crate::model::{Model, gestures_for};
use crate::session::{Prompter, SampleWindow, service_running};
use flextrack_ipc::{Ipc, IpcError};
use flextrack_shared::body::{BodyModel, Segment};
use flextrack_shared::calibration::{Calibration, CalibrationError};
use flextrack_shared::payload::{NodeAddr, Topics, prompt_state};
use flextrack_shared::pose::Gesture;
use std::collections::{HashMap, VecDeque};
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

mod stream;
use stream::*;
mod pose;
use pose::*;
mod walk;
use walk::*;
mod actors;
use actors::*;
mod pose_actors;
use pose_actors::*;

/// `run --from-recording`: every node matched to the recorded sensor it plays, the strapping
/// from the file's own segment orientations; a few tries over three seconds for a snapshot in
/// which every node has sent.
fn run_from_recording(
    cfg: &RunConfig,
    rec: &flextrack_recordings::Recording,
    ipc: &Ipc,
    samples: &flextrack_ipc::Subscribing<flextrack_shared::payload::NodeSamples>,
    stop: &AtomicBool,
    stream: &mut Stream,
    prompter: &mut Prompter,
) -> Result<RunResult, LiveError> {
    let mut err = std::io::stderr();
    let started = Instant::now();
    let mut batches = Vec::new();
    let mut last = String::from("no orientation from every node yet");
    while started.elapsed() < Duration::from_secs(3) {
        if stop.load(Ordering::Relaxed) {
            return Err(LiveError::Interrupted);
        }
        batches.clear();
        samples.receive_all(Duration::from_millis(200), &mut batches)?;
        let now = Instant::now();
        for b in &batches {
            stream.push(b, now);
        }
        let Some(snapshot) = stream.latest() else {
            continue;
        };
        match crate::from_recording::match_nodes(rec, &snapshot) {
            Ok(m) => {
                for (addr, &(k, i)) in stream.nodes.iter().zip(&m.nodes) {
                    let t = &rec.sensors[k];
                    let _ = writeln!(
                        err,
                        "  {:<18} {:<14} sensor {} (sample {i}, {:.2} s)",
                        addr.to_string(),
                        t.segment.map_or("?", |s| s.name()),
                        t.label,
                        t.samples[i].t
                    );
                }
                let _ = writeln!(
                    err,
                    "flextrack-calib: every node matched a sensor of {} (within {:.3} deg); strapping from its segment orientations",
                    rec.name, m.worst_deg
                );
                let (calibration, from_head) = crate::from_recording::calibration_from(
                    rec,
                    &stream.nodes,
                    &m,
                    cfg.body_height_m,
                    flextrack_app::unix_ns() / 1_000_000,
                )
                .map_err(LiveError::Procedure)?;
                let _ = writeln!(
                    err,
                    "flextrack-calib: {:.2} m ({}), facing {:.0} deg (the file's pelvis)",
                    calibration.body_height_m(),
                    if from_head {
                        "from the file's head height"
                    } else {
                        "--height: the file's head height is not a standing subject's"
                    },
                    calibration.heading_deg()
                );
                return deliver(cfg, ipc, calibration, started, 0, prompter);
            }
            Err(e) => last = e,
        }
    }
    Err(LiveError::Procedure(format!("nothing written: {last}")))
}

pub struct RunConfig {
    pub topics: Topics,
    pub segments: Vec<Segment>,
    pub model: Model,
    pub body_height_m: f64,
    pub out: PathBuf,
    /// Send the result to the running service.
    pub send: bool,
    /// No keyboard: start at once.
    pub auto: bool,
    /// How long all nodes must stay still for a capture.
    pub hold: Duration,
    /// Largest angle a node may stray from its mean during the hold, degrees.
    pub still_deg: f64,
    /// How far some node must move after a prompt before a capture counts, degrees.
    pub moved_deg: f64,
    /// Give up on a pose after this long.
    pub pose_timeout: Duration,
    pub wait_nodes: Duration,
    pub max_attempts: u8,
    /// Bind from a walk instead of the pose procedure.
    pub from_motion: Option<MotionRun>,
    /// Calibrate a recording being played as nodes from the file itself
    /// ([`crate::from_recording`]): no prompts; `segments` are the file's placed sensors'.
    pub from_recording: Option<flextrack_recordings::Recording>,
    /// Several actors (issue 30), actor 0 first: what each wears and how tall they are.
    /// Empty: one actor, wearing `segments`, `body_height_m` tall. With the poses the actors
    /// take them one after another, in this order; from a walk the nodes are split into actors
    /// by their turns and each group is the actor whose count of segments it has (actors
    /// wearing as many nodes wear the same segments, and are numbered by their lowest node).
    pub actors: Vec<ActorPlan>,
}

/// One actor of several: the segments they wear (one node each) and their body height.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorPlan {
    pub segments: Vec<Segment>,
    pub height_m: f64,
}

impl RunConfig {
    /// Every actor of the run, actor 0 first ([`RunConfig::actors`], or the one actor).
    pub fn plans(&self) -> Vec<ActorPlan> {
        if self.actors.is_empty() {
            vec![ActorPlan {
                segments: self.segments.clone(),
                height_m: self.body_height_m,
            }]
        } else {
            self.actors.clone()
        }
    }
}

impl RunConfig {
    /// `flextrack-calib run`'s defaults: send to the service, wait for Enter, hold 0.4 s
    /// within 1.5 deg after a 10 deg move, 60 s per pose, 20 s for the nodes, 3 tries, the
    /// pose procedure.
    pub fn new(
        topics: Topics,
        segments: Vec<Segment>,
        model: Model,
        body_height_m: f64,
        out: PathBuf,
    ) -> RunConfig {
        RunConfig {
            topics,
            segments,
            model,
            body_height_m,
            out,
            send: true,
            auto: false,
            hold: Duration::from_millis(400),
            still_deg: 1.5,
            moved_deg: 10.0,
            pose_timeout: Duration::from_secs(60),
            wait_nodes: Duration::from_secs(20),
            max_attempts: 3,
            from_motion: None,
            from_recording: None,
            actors: Vec::new(),
        }
    }
}

/// Binding from motion: the model and how long the walk is recorded.
pub struct MotionRun {
    pub model: crate::walk::MotionModel,
    pub walk: Duration,
    /// 6-axis sensors (no magnetometer): every node's heading from a zero of its own
    /// ([`crate::walk::settle`]).
    pub six_axis: bool,
}

/// What a finished run produced.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub calibration: Calibration,
    /// From the first prompt to the service's answer (or the file, without a service).
    pub wall_time: Duration,
    pub accepted: Option<bool>,
    pub service_answer: Option<String>,
    pub repeats: usize,
}

/// Why a calibration run ended without a calibration.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("interrupted")]
    Interrupted,
    /// The procedure could not finish: the message says why and what to do.
    #[error("{0}")]
    Procedure(String),
    #[error("writing {}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the result is not a valid calibration: {0}")]
    Calibration(#[from] CalibrationError),
    #[error(transparent)]
    Classify(#[from] crate::classify::ClassifyError),
}

/// A drawing of each pose, for the terminal.
pub fn drawing(g: Gesture) -> &'static str {
    match g {
        Gesture::TPose => "      O\n  ----|----\n      |\n     / \\\n",
        Gesture::UpperLimbs => {
            "      o   (head down)\n    \\_|_/ (hands together in front)\n      |\n     / \\\n"
        }
        Gesture::LeftLeg => {
            "      O\n  ----|----\n      |\\__  (left thigh up, turned out,\n      |  /   calf in, foot flat)\n"
        }
        Gesture::RightLeg => {
            "      O\n  ----|----\n   __/|     (right thigh up, turned out,\n   \\  |      calf in, foot flat)\n"
        }
        Gesture::Bow => "   __O\n     \\__   (bow ~50 deg, arms hanging)\n     |  |\n    / \\\n",
        Gesture::LeftLegReach => {
            "      o   (head down)\n    \\_|_/ (hands together in front)\n      |\\__  (left knee up in front,\n      |  /   calf across, foot in)\n"
        }
        Gesture::RightLegBow => {
            "   __O\n     \\__   (bow ~50 deg towards the knee, arms hanging)\n   __/|     (right thigh up,\n   \\  |      calf in, foot in)\n"
        }
        Gesture::ArmsDown => "      O\n     /|\\\n     / \\\n",
    }
}

fn bar(progress: f64) -> String {
    let n = (progress.clamp(0.0, 1.0) * 20.0).round() as usize;
    format!("[{}{}]", "#".repeat(n), "-".repeat(20 - n))
}

/// Runs the procedure; prompts go to stderr.
pub fn run(cfg: &RunConfig, stop: &AtomicBool) -> Result<RunResult, LiveError> {
    let ipc = Ipc::new(&cfg.topics, "flextrack-calib")?;
    let samples = ipc.node_samples_subscriber()?;
    let gestures = gestures_for(&cfg.segments);
    let mut prompter = Prompter::new(ipc.prompts_publisher()?, 1 + gestures.len() as u16);
    let body = BodyModel::from_height(cfg.body_height_m);
    let mut err = std::io::stderr();

    // 1. Nodes.
    let plans = cfg.plans();
    let actors = plans.len();
    let expected: usize = plans.iter().map(|p| p.segments.len()).sum();
    let worn = plans
        .iter()
        .map(|p| p.segments.len().to_string())
        .collect::<Vec<_>>()
        .join(" + ");
    let _ = writeln!(
        err,
        "flextrack-calib: waiting for {expected} nodes ({})...",
        if actors > 1 {
            format!("{actors} actors wearing {worn}")
        } else {
            format!("{} segments declared", cfg.segments.len())
        },
    );
    let start_wait = Instant::now();
    let mut last_seen: HashMap<NodeAddr, Instant> = HashMap::new();
    let mut batches = Vec::new();
    loop {
        if stop.load(Ordering::Relaxed) {
            return Err(LiveError::Interrupted);
        }
        batches.clear();
        samples.receive_all(Duration::from_millis(50), &mut batches)?;
        let now = Instant::now();
        for b in &batches {
            for s in b.as_slice() {
                last_seen.insert(s.addr, now);
            }
        }
        last_seen.retain(|_, t| now.duration_since(*t) < Duration::from_millis(500));
        // Nothing at all after a while: is there a service on these topics?
        if last_seen.is_empty()
            && start_wait.elapsed() > Duration::from_secs(2)
            && !service_running(&cfg.topics)
        {
            return Err(LiveError::Procedure(format!(
                "no flextrack-service runs on topics {:?}: start it first (flextrack-service --topics {}), then the nodes",
                cfg.topics.prefix(),
                cfg.topics.prefix()
            )));
        }
        if last_seen.len() == expected && start_wait.elapsed() > Duration::from_millis(600) {
            break;
        }
        if start_wait.elapsed() > cfg.wait_nodes {
            return Err(LiveError::Procedure(if actors > 1 {
                format!(
                    "{} nodes are streaming but {actors} actors wearing {worn} segments wear {expected} (--actors, --segments): is a node missing, or one too many on?",
                    last_seen.len(),
                )
            } else {
                format!(
                    "{} nodes are streaming but {} segments are declared (--segments); strap on one node per segment, or declare the segments worn",
                    last_seen.len(),
                    cfg.segments.len()
                )
            }));
        }
    }
    let mut nodes: Vec<NodeAddr> = last_seen.keys().copied().collect();
    nodes.sort_by_key(|a| (a.ip, a.port));
    let _ = writeln!(
        err,
        "flextrack-calib: {} nodes: {}",
        nodes.len(),
        nodes
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(" ")
    );
    if !cfg.auto {
        let _ = writeln!(err, "Press Enter to start the calibration.");
        let mut line = String::new();
        let _ = std::io::stdin().read_line(&mut line);
    }
    let mut stream = Stream {
        index: nodes.iter().enumerate().map(|(i, a)| (*a, i)).collect(),
        window: SampleWindow::for_nodes(&nodes, Duration::from_secs(2)),
        fresh: vec![VecDeque::new(); nodes.len()],
        nodes,
    };

    let started = Instant::now();
    let mut repeats = 0;
    if let Some(rec) = &cfg.from_recording {
        return run_from_recording(cfg, rec, &ipc, &samples, stop, &mut stream, &mut prompter);
    }
    if actors > 1 && cfg.from_motion.is_none() {
        return run_pose_actors(
            cfg,
            &ipc,
            &samples,
            stop,
            &mut stream,
            &mut prompter,
            started,
        );
    }
    if let Some(m) = &cfg.from_motion {
        if actors > 1 {
            return run_motion_actors(
                cfg,
                m,
                &ipc,
                &samples,
                stop,
                &mut stream,
                &mut prompter,
                started,
            );
        }
        return run_motion(cfg, m, &ipc, &samples, stop, &mut stream, &mut prompter);
    }

    // 2. Poses.
    let tpose = capture_pose(
        cfg,
        &samples,
        stop,
        Gesture::TPose,
        0,
        1,
        &mut stream,
        &mut prompter,
    )?;
    let mut captures: Vec<Capture> = Vec::new();
    for (k, g) in gestures.iter().enumerate() {
        captures.push(capture_pose(
            cfg,
            &samples,
            stop,
            *g,
            k as u16 + 1,
            1,
            &mut stream,
            &mut prompter,
        )?);
    }
    // 3. Classify, repeating what is not trusted.
    let mut attempts: HashMap<Gesture, u8> = gestures.iter().map(|g| (*g, 1)).collect();
    let (results, heading) = loop {
        match classify(
            &cfg.model,
            &cfg.segments,
            &tpose,
            &captures,
            &gestures,
            &body,
        )? {
            Outcome::Bound {
                nodes,
                heading,
                shape_check,
                overruled,
                ..
            } => {
                let _ = writeln!(
                    err,
                    "\nflextrack-calib: every node bound (3-D check margin {:.3})",
                    if overruled.is_empty() {
                        shape_check.margin
                    } else {
                        shape_check.best_margin
                    }
                );
                if !overruled.is_empty() {
                    let _ = writeln!(
                        err,
                        "flextrack-calib: {} bound by the 3-D check (the SVM's features alone were unsure)",
                        named(&stream.nodes, &overruled)
                    );
                }
                break (nodes, heading);
            }
            Outcome::Repeat {
                gesture, reason, ..
            } => {
                let a = attempts.entry(gesture).or_insert(1);
                *a += 1;
                if *a > cfg.max_attempts {
                    prompter.send(gesture.id(), prompt_state::FAILED, 0, *a, 0.0, true);
                    return Err(LiveError::Procedure(format!(
                        "could not bind the nodes after {} tries of the {} gesture: {reason}",
                        cfg.max_attempts, gesture
                    )));
                }
                repeats += 1;
                let _ = writeln!(
                    err,
                    "\nflextrack-calib: not sure yet: {reason}. Please do the {gesture} gesture again."
                );
                let step = gestures.iter().position(|g| *g == gesture).unwrap_or(0) as u16 + 1;
                let c = capture_pose(
                    cfg,
                    &samples,
                    stop,
                    gesture,
                    step,
                    *a,
                    &mut stream,
                    &mut prompter,
                )?;
                if let Some(slot) = captures.iter_mut().find(|c| c.pose == gesture) {
                    *slot = c;
                }
            }
        }
    };
    finish(
        cfg,
        &ipc,
        &stream.nodes,
        &results,
        heading,
        started,
        repeats,
        &mut prompter,
        &cfg.model.id,
    )
}

#[cfg(test)]
mod tests;
