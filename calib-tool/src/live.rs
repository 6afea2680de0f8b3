//! `flextrack-calib run`: the guided procedure against a running service.
//!
//! 1. Listen to the node samples until the declared number of nodes is streaming.
//! 2. For the T-pose and each gesture: publish the prompt, show the instruction, wait until the
//!    subject has moved and then every node has been still for the hold time (stillness
//!    detection, not a timer), capture the mean orientation of every node.
//! 3. Classify. A gesture the model does not trust is asked for again (up to three times).
//! 4. Write the calibration file atomically, send it to the service, print the answer.

use crate::classify::{NodeResult, Outcome, classify};
use crate::features::{Capture, max_deviation_deg, mean_rotation};
use crate::model::{Model, gestures_for};
use flextrack_app::{unix_ns, write_atomic};
use flextrack_ipc::{Ipc, IpcError, Publishing, Subscribing};
use flextrack_shared::body::{BodyModel, Segment};
use flextrack_shared::calibration::{Calibration, CalibrationError, NodeBinding};
use flextrack_shared::math::{Rotation, quat_from_wxyz_f32};
use flextrack_shared::payload::{
    CalibrationPrompt, NodeAddr, NodeSamples, Topics, prompt_state, sample_flags,
};
use flextrack_shared::pose::Gesture;
use std::collections::{HashMap, VecDeque};
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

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
}

/// Binding from motion: the model and how long the walk is recorded.
pub struct MotionRun {
    pub model: crate::motion::MotionModel,
    pub walk: Duration,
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

/// Whether a live flextrack-service (or a replay) has iceoryx2 nodes on `topics`.
fn service_running(topics: &Topics) -> bool {
    flextrack_ipc::nodes_of(topics).is_ok_and(|nodes| {
        nodes
            .iter()
            .any(|(name, alive)| *alive && name.starts_with("flextrack-service"))
    })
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

struct Stream {
    nodes: Vec<NodeAddr>,
    index: HashMap<NodeAddr, usize>,
    recent: Vec<VecDeque<(Instant, Rotation)>>,
    /// Fresh samples of every node over the last half second, by the service's receive time
    /// (unix ns): orientation and specific force (g, sensor frame), when the sample had it (a
    /// node answering mid-cycle may return a quaternion without its acceleration).
    fresh: Vec<VecDeque<FreshSample>>,
}

/// A node's sample: the service's receive time (unix ns), orientation, and specific force (g,
/// sensor frame) when the sample had it.
type FreshSample = (u64, Rotation, Option<nalgebra::Vector3<f64>>);

impl Stream {
    fn push(&mut self, batch: &NodeSamples, now: Instant) {
        for s in batch.as_slice() {
            if !s.has(sample_flags::HAS_QUATERNION) {
                continue;
            }
            let Some(&i) = self.index.get(&s.addr) else {
                continue;
            };
            if !s.has(sample_flags::REPEAT)
                && let Some(f) = self.fresh.get_mut(i)
            {
                let acc = s.has(sample_flags::HAS_ACCELERATION).then(|| {
                    nalgebra::Vector3::new(
                        f64::from(s.acc_g[0]),
                        f64::from(s.acc_g[1]),
                        f64::from(s.acc_g[2]),
                    )
                });
                // Receive times only move forward per node; an older one is dropped.
                if f.back().is_none_or(|b| s.receive_time_ns > b.0) {
                    f.push_back((s.receive_time_ns, quat_from_wxyz_f32(s.quat_wxyz), acc));
                }
                while f
                    .front()
                    .is_some_and(|x| s.receive_time_ns.saturating_sub(x.0) > 500_000_000)
                {
                    f.pop_front();
                }
            }
            let q = self.recent.get_mut(i);
            if let Some(q) = q {
                q.push_back((now, quat_from_wxyz_f32(s.quat_wxyz)));
                while q
                    .front()
                    .is_some_and(|f| now.duration_since(f.0) > Duration::from_secs(2))
                {
                    q.pop_front();
                }
            }
        }
    }

    /// Every node's orientation and specific force at `t_ns` (unix ns), interpolated between
    /// its fresh samples around it (nodes are sampled at different instants: taking each one's
    /// latest would skew them by up to a sample period); the force between the nearest samples
    /// that had one, `None` when none on either side did. `None` until every node has a sample
    /// after `t_ns`, except that a node silent for `stall_ns` past it is held at its latest.
    fn at(
        &self,
        t_ns: u64,
        now_ns: u64,
        stall_ns: u64,
    ) -> Option<Vec<(Rotation, Option<nalgebra::Vector3<f64>>)>> {
        let mut out = Vec::with_capacity(self.fresh.len());
        for f in &self.fresh {
            let last = f.back()?;
            if last.0 < t_ns {
                if now_ns.saturating_sub(t_ns) < stall_ns {
                    return None;
                }
                out.push((last.1, last.2));
                continue;
            }
            let k = f.partition_point(|x| x.0 < t_ns);
            let after = f[k];
            let Some(before) = k.checked_sub(1).map(|j| f[j]) else {
                out.push((after.1, after.2));
                continue;
            };
            let u = (t_ns - before.0) as f64 / (after.0 - before.0).max(1) as f64;
            let q = before.1.try_slerp(&after.1, u, 1e-9).unwrap_or(after.1);
            let prev = f.range(..k).rev().find_map(|x| x.2.map(|a| (x.0, a)));
            let next = f.range(k..).find_map(|x| x.2.map(|a| (x.0, a)));
            let acc = match (prev, next) {
                (Some((t0, a0)), Some((t1, a1))) => {
                    let u = (t_ns.saturating_sub(t0)) as f64 / (t1 - t0).max(1) as f64;
                    Some(a0 + (a1 - a0) * u)
                }
                _ => None,
            };
            out.push((q, acc));
        }
        Some(out)
    }

    fn latest(&self) -> Option<Vec<Rotation>> {
        self.recent.iter().map(|q| q.back().map(|b| b.1)).collect()
    }

    /// Mean and deviation of every node over the last `hold`, if every node has samples
    /// covering it.
    fn window(&self, hold: Duration, now: Instant) -> Option<(Vec<Rotation>, f64)> {
        let mut means = Vec::with_capacity(self.recent.len());
        let mut dev: f64 = 0.0;
        for q in &self.recent {
            let oldest = q.front()?;
            if now.duration_since(oldest.0) < hold {
                return None;
            }
            let w: Vec<Rotation> = q
                .iter()
                .filter(|s| now.duration_since(s.0) <= hold)
                .map(|s| s.1)
                .collect();
            if w.len() < 3 {
                return None;
            }
            let m = mean_rotation(&w);
            dev = dev.max(max_deviation_deg(&w, &m));
            means.push(m);
        }
        Some((means, dev))
    }
}

struct Prompter {
    out: Publishing<CalibrationPrompt>,
    seq: u64,
    steps: u16,
}

impl Prompter {
    fn send(&mut self, g: Gesture, state: u8, step: u16, attempt: u8, progress: f32, new: bool) {
        self.send_pose(g.id(), state, step, attempt, progress, new);
    }

    #[allow(clippy::too_many_arguments)]
    fn send_pose(&mut self, pose: u8, state: u8, step: u16, attempt: u8, progress: f32, new: bool) {
        if new {
            self.seq += 1;
        }
        let p = CalibrationPrompt {
            seq: self.seq,
            time_ns: unix_ns(),
            progress,
            step,
            steps: self.steps,
            pose,
            state,
            attempt,
            ..CalibrationPrompt::default()
        };
        let _ = self.out.send_copy(p);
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
    let mut prompter = Prompter {
        out: ipc.prompts_publisher()?,
        seq: 0,
        steps: 0,
    };
    let gestures = gestures_for(&cfg.segments);
    prompter.steps = 1 + gestures.len() as u16;
    let body = BodyModel::from_height(cfg.body_height_m);
    let mut err = std::io::stderr();

    // 1. Nodes.
    let _ = writeln!(
        err,
        "flextrack-calib: waiting for {} nodes ({} segments declared)...",
        cfg.segments.len(),
        cfg.segments.len()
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
        if last_seen.len() == cfg.segments.len()
            && start_wait.elapsed() > Duration::from_millis(600)
        {
            break;
        }
        if start_wait.elapsed() > cfg.wait_nodes {
            return Err(LiveError::Procedure(format!(
                "{} nodes are streaming but {} segments are declared (--segments); strap on one node per segment, or declare the segments worn",
                last_seen.len(),
                cfg.segments.len()
            )));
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
        recent: vec![VecDeque::new(); nodes.len()],
        fresh: vec![VecDeque::new(); nodes.len()],
        nodes,
    };

    let started = Instant::now();
    let mut repeats = 0;
    if let Some(m) = &cfg.from_motion {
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
                    prompter.send(gesture, prompt_state::FAILED, 0, *a, 0.0, true);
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

/// Prompts for `g` and captures it: waits until the subject has moved and then every node has
/// been still for the hold time.
#[allow(clippy::too_many_arguments)]
fn capture_pose(
    cfg: &RunConfig,
    samples: &Subscribing<NodeSamples>,
    stop: &AtomicBool,
    g: Gesture,
    step: u16,
    attempt: u8,
    stream: &mut Stream,
    prompter: &mut Prompter,
) -> Result<Capture, LiveError> {
    let mut err = std::io::stderr();
    let _ = writeln!(
        err,
        "\n[{}/{}] {}{}\n{}",
        step + 1,
        prompter.steps,
        g.instruction(),
        if attempt > 1 { " (again)" } else { "" },
        drawing(g),
    );
    prompter.send(g, prompt_state::WAITING, step, attempt, 0.0, true);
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
        let may_capture = moved;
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
                g,
                prompt_state::HOLDING,
                step,
                attempt,
                progress.min(1.0) as f32,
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
                prompter.send(g, prompt_state::CAPTURED, step, attempt, 1.0, false);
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
fn named(nodes: &[NodeAddr], idx: &[usize]) -> String {
    idx.iter()
        .map(|&i| {
            nodes
                .get(i)
                .map_or_else(|| format!("#{i}"), |n| n.to_string())
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// `run --from-motion`: record a walk, bind what it makes sure, settle the rest with only the
/// gestures that tell those nodes apart, strapping and heading from a still T-pose.
fn run_motion(
    cfg: &RunConfig,
    m: &MotionRun,
    ipc: &Ipc,
    samples: &Subscribing<NodeSamples>,
    stop: &AtomicBool,
    stream: &mut Stream,
    prompter: &mut Prompter,
) -> Result<RunResult, LiveError> {
    use crate::motion::{
        Problem, Recording, Settled, analyse, bind, gestures_to_settle, problems, settle,
    };
    let mut err = std::io::stderr();
    let started = Instant::now();
    let nodes = stream.nodes.clone();
    prompter.steps = 2;
    let _ = writeln!(
        err,
        "\n[1/2] Walk about for {:.0} s: at your own pace, arms swinging, with a few turns to the left and to the right.",
        m.walk.as_secs_f64()
    );
    prompter.send_pose(
        flextrack_shared::payload::WALK_PROMPT_POSE,
        prompt_state::WAITING,
        0,
        1,
        0.0,
        true,
    );
    // Resample the stream at 100 Hz on the service's receive clock, from the first movement on:
    // each tick 40 ms behind the newest data (so that every node has a sample after it), every
    // node interpolated to the tick. Woken on absolute deadlines.
    let rate_hz = 100.0;
    let period = Duration::from_millis(10);
    let tick_ns: u64 = 10_000_000;
    let lag_ns: u64 = 40_000_000;
    let ticks = (m.walk.as_secs_f64() * rate_hz) as usize;
    let mut series: Vec<Vec<Rotation>> = vec![Vec::with_capacity(ticks); nodes.len()];
    let mut acc: Vec<Vec<nalgebra::Vector3<f64>>> = vec![Vec::with_capacity(ticks); nodes.len()];
    let mut acc_missing = vec![0usize; nodes.len()];
    let mut reference: Option<Vec<Rotation>> = None;
    let mut next_tick_ns: Option<u64> = None;
    let t0 = Instant::now();
    let mut next = Instant::now();
    let mut batches = Vec::new();
    let mut last_draw = Instant::now();
    while series[0].len() < ticks {
        if stop.load(Ordering::Relaxed) {
            return Err(LiveError::Interrupted);
        }
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
        next += period;
        batches.clear();
        samples.receive_all(Duration::ZERO, &mut batches)?;
        let now = Instant::now();
        for b in &batches {
            stream.push(b, now);
        }
        let now_ns = unix_ns();
        let Some(t_next) = next_tick_ns else {
            let Some(latest) = stream.latest() else {
                continue;
            };
            let r = reference.get_or_insert_with(|| latest.clone());
            let moving = latest
                .iter()
                .zip(r.iter())
                .any(|(a, b)| a.angle_to(b).to_degrees() > cfg.moved_deg);
            if moving {
                let _ = writeln!(err, "  recording the walk...");
                next_tick_ns = Some(now_ns.saturating_sub(lag_ns));
            } else if t0.elapsed() > cfg.pose_timeout {
                return Err(LiveError::Procedure(format!(
                    "no node moved more than {} deg within {:?}: walk about, arms swinging",
                    cfg.moved_deg, cfg.pose_timeout
                )));
            }
            continue;
        };
        let mut t = t_next;
        while t + lag_ns <= now_ns && series[0].len() < ticks {
            let Some(values) = stream.at(t, now_ns, 200_000_000) else {
                break;
            };
            for (((s, a), missing), (q, f)) in series
                .iter_mut()
                .zip(acc.iter_mut())
                .zip(acc_missing.iter_mut())
                .zip(values)
            {
                s.push(q);
                // A gap is filled after the walk, from the ticks either side.
                a.push(f.unwrap_or_else(|| {
                    *missing += 1;
                    nalgebra::Vector3::new(f64::NAN, f64::NAN, f64::NAN)
                }));
            }
            t += tick_ns;
        }
        next_tick_ns = Some(t);
        let progress = series[0].len() as f64 / ticks.max(1) as f64;
        if last_draw.elapsed() > Duration::from_millis(200) {
            let _ = write!(err, "\r  walk {}", bar(progress));
            let _ = err.flush();
            prompter.send_pose(
                flextrack_shared::payload::WALK_PROMPT_POSE,
                prompt_state::HOLDING,
                0,
                1,
                progress as f32,
                false,
            );
            last_draw = Instant::now();
        }
    }
    // Accelerations count when every node had them for nine ticks in ten (a node answering
    // mid-cycle may return a quaternion without its acceleration): the gaps are filled between
    // the ticks either side.
    let short: Vec<String> = acc_missing
        .iter()
        .enumerate()
        .filter(|(_, m)| **m * 10 > ticks)
        .map(|(i, _)| stream.nodes[i].to_string())
        .collect();
    let all_acc = short.is_empty();
    if all_acc {
        for a in &mut acc {
            fill_gaps(a);
        }
    } else {
        let _ = writeln!(
            err,
            "  ({} of the nodes sent no acceleration (frame 0x51) for more than a tick in ten: {}. Without it the walk cannot tell the trunk's nodes apart, and gestures will; set RSW to include acceleration)",
            short.len(),
            short.join(", ")
        );
    }
    let _ = writeln!(err, "\r  walk {} recorded", bar(1.0));
    prompter.send_pose(
        flextrack_shared::payload::WALK_PROMPT_POSE,
        prompt_state::CAPTURED,
        0,
        1,
        1.0,
        false,
    );
    let rec = Recording {
        rate_hz,
        world_from_sensor: series,
        // Without acceleration from every node the lever arms and the side test are off (the
        // trunk and the shoulders' sides then come from the gestures).
        acc_sensor_g: if all_acc { acc } else { Vec::new() },
    };
    let fail = |prompter: &mut Prompter, msg: String| {
        prompter.send(Gesture::TPose, prompt_state::FAILED, 0, 1, 0.0, true);
        LiveError::Procedure(msg)
    };
    let a = analyse(&rec).map_err(|e| fail(prompter, e.to_string()))?;
    let issues = problems(&rec, &a);
    if !issues.is_empty() {
        let text: Vec<String> = issues
            .iter()
            .map(|p| match p {
                Problem::Still(v) => format!(
                    "{} did not move while the others walked: is it worn, and on a segment that moves?",
                    named(&nodes, v)
                ),
                Problem::Together(i, j) => format!(
                    "{} moved as one: are both strapped to the same segment?",
                    named(&nodes, &[*i, *j])
                ),
            })
            .collect();
        return Err(fail(
            prompter,
            format!("nothing written: {}", text.join("; ")),
        ));
    }
    let bindings = bind(&m.model, &a, &cfg.segments);
    let segs: Vec<Segment> = bindings.iter().map(|b| b.segment).collect();
    let per_node = m.model.score(&a, &segs) / segs.len().max(1) as f64;
    let _ = writeln!(
        err,
        "flextrack-calib: stride {:.2} Hz; the walk scores {per_node:.1} per node ({}: training walks score {:.1} or more)",
        a.stride_hz,
        if m.model.familiar(per_node) {
            "like the walks the model knows"
        } else {
            "UNLIKE the walks the model knows, so nothing of it is trusted"
        },
        m.model.lowest_training_score
    );
    for b in &bindings {
        let _ = writeln!(
            err,
            "  {:<18} {:<14} {} (margin {:.1}{}{})",
            nodes[b.node].to_string(),
            b.segment.name(),
            if b.sure { "sure" } else { "NOT SURE" },
            b.margin,
            b.rival
                .filter(|_| !b.sure)
                .map(|r| format!(", could be {r}"))
                .unwrap_or_default(),
            b.side_test
                .map(|(d, se)| format!(
                    "; side from the accelerations: {:.0} cm from its mirror, +-{:.1}",
                    100.0 * d,
                    100.0 * se
                ))
                .unwrap_or_default()
        );
    }
    let gestures = gestures_to_settle(&bindings);
    let unsure: Vec<usize> = bindings
        .iter()
        .filter(|b| !b.sure)
        .map(|b| b.node)
        .collect();
    if unsure.is_empty() {
        let _ = writeln!(err, "flextrack-calib: the walk bound every node");
    } else {
        let _ = writeln!(
            err,
            "flextrack-calib: the walk cannot tell {} apart; {} will settle them",
            named(&nodes, &unsure),
            gestures
                .iter()
                .map(|g| g.name())
                .collect::<Vec<_>>()
                .join(" and ")
        );
    }
    prompter.steps = 2 + gestures.len() as u16;
    let body = BodyModel::from_height(cfg.body_height_m);
    let tpose = capture_pose(cfg, samples, stop, Gesture::TPose, 1, 1, stream, prompter)?;
    let mut captures = Vec::new();
    for (k, g) in gestures.iter().enumerate() {
        captures.push(capture_pose(
            cfg,
            samples,
            stop,
            *g,
            k as u16 + 2,
            1,
            stream,
            prompter,
        )?);
    }
    let mut repeats = 0;
    let mut attempts: HashMap<Gesture, u8> = gestures.iter().map(|g| (*g, 1)).collect();
    loop {
        match settle(&cfg.model, &rec, &a, &bindings, &tpose, &captures, &body)? {
            Settled::Bound {
                nodes: results,
                heading,
                ..
            } => {
                return finish(
                    cfg,
                    ipc,
                    &nodes,
                    &results,
                    heading,
                    started,
                    repeats,
                    prompter,
                    &m.model.id,
                );
            }
            Settled::NoHeading(why) => {
                return Err(fail(prompter, format!("nothing written: {why}")));
            }
            Settled::Repeat { gesture, reason } => {
                let at = attempts.entry(gesture).or_insert(1);
                *at += 1;
                if *at > cfg.max_attempts {
                    return Err(fail(
                        prompter,
                        format!(
                            "nothing written: {} still unsure after {} tries of the {gesture} gesture: {reason}",
                            named(&nodes, &unsure),
                            cfg.max_attempts
                        ),
                    ));
                }
                repeats += 1;
                let _ = writeln!(
                    err,
                    "\nflextrack-calib: not sure yet about {}. Please do the {gesture} gesture again.",
                    named(&nodes, &unsure)
                );
                let step = gestures.iter().position(|g| *g == gesture).unwrap_or(0) as u16 + 2;
                let c = capture_pose(cfg, samples, stop, gesture, step, *at, stream, prompter)?;
                if let Some(slot) = captures.iter_mut().find(|c| c.pose == gesture) {
                    *slot = c;
                }
            }
        }
    }
}

/// Writes the calibration, sends it to the service and tells the performer it is over.
#[allow(clippy::too_many_arguments)]
fn finish(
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
    let mut err = std::io::stderr();
    // 4. Write and send.
    let calibration = to_calibration(nodes, results, cfg, heading, model_id)?;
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
    for r in results {
        let _ = writeln!(
            err,
            "  {:<18} {:<14} margin {:.3}",
            nodes[r.node].to_string(),
            r.segment.name(),
            r.margin
        );
    }
    let (mut accepted, mut answer) = (None, None);
    if cfg.send {
        match ipc.send_calibration(&calibration.to_request(), Duration::from_secs(3))? {
            Some(r) => {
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
            None => {
                let _ = writeln!(
                    err,
                    "flextrack-calib: no service answered; load the file with flextrack-service --calibration {}",
                    cfg.out.display()
                );
            }
        }
    }
    let wall_time = started.elapsed();
    prompter.send(
        Gesture::TPose,
        prompt_state::DONE,
        prompter.steps,
        1,
        1.0,
        true,
    );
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
                segment: r.segment,
                segment_from_sensor: r.segment_from_sensor,
            })
            .collect(),
    )
}

/// Fills the NaN gaps of a series linearly between the values either side (held at the ends;
/// left alone when the series has no value at all).
fn fill_gaps(a: &mut [nalgebra::Vector3<f64>]) {
    let known: Vec<usize> = (0..a.len()).filter(|&k| a[k].x.is_finite()).collect();
    let (Some(&first), Some(&last)) = (known.first(), known.last()) else {
        return;
    };
    for k in 0..first {
        a[k] = a[first];
    }
    for k in last + 1..a.len() {
        a[k] = a[last];
    }
    for w in known.windows(2) {
        let (i, j) = (w[0], w[1]);
        for k in i + 1..j {
            let u = (k - i) as f64 / (j - i) as f64;
            a[k] = a[i] + (a[j] - a[i]) * u;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn gaps_in_a_series_are_filled_from_either_side() {
        let nan = Vector3::new(f64::NAN, f64::NAN, f64::NAN);
        let mut a = vec![
            nan,
            Vector3::new(1.0, 0.0, 0.0),
            nan,
            nan,
            Vector3::new(4.0, 3.0, 0.0),
            nan,
        ];
        fill_gaps(&mut a);
        let x: Vec<f64> = a.iter().map(|v| v.x).collect();
        assert_eq!(x, vec![1.0, 1.0, 2.0, 3.0, 4.0, 4.0]);
        assert_eq!(a[2].y, 1.0);
        let mut none = vec![nan; 3];
        fill_gaps(&mut none);
        assert!(none.iter().all(|v| v.x.is_nan()));
    }
}
