//! What every live procedure shares (the guided run, the walk run and the reset): whether a
//! service runs on the topics, the prompts published for the viewer and other front ends, and
//! the window of recent node samples a pose is captured from.
//!
//! The one REPEAT rule: a sample flagged `REPEAT` (the service published a node's previous
//! sample again because the node had nothing new) is left out of every window. It is a sample
//! already counted; kept, it would weigh twice in a mean and make a node whose sensor stopped
//! look as if it still covered the hold.

use crate::features::{max_deviation_deg, mean_rotation};
use flextrack_app::unix_ns;
use flextrack_ipc::Publishing;
use flextrack_shared::math::{Rotation, quat_from_wxyz_f32};
use flextrack_shared::payload::{
    CalibrationPrompt, MAX_NODES, NodeAddr, NodeSamples, Topics, prompt_state, sample_flags,
};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Whether a live flextrack-service (or a replay) has iceoryx2 nodes on `topics`.
pub fn service_running(topics: &Topics) -> bool {
    flextrack_ipc::nodes_of(topics).is_ok_and(|nodes| {
        nodes
            .iter()
            .any(|(name, alive)| *alive && name.starts_with("flextrack-service"))
    })
}

/// The least time between two `HOLDING` prompts.
const HOLDING_EVERY: Duration = Duration::from_millis(50);

/// The prompts of one procedure (topic `calibration/prompt`): a sequence number that moves on
/// with every new prompt, the step of how many.
pub struct Prompter {
    out: Publishing<CalibrationPrompt>,
    seq: u64,
    steps: u16,
    /// The actor asked ([`CalibrationPrompt::actor`]).
    actor: u8,
    /// [`CalibrationPrompt::turn_deg`] of the prompts that follow.
    turn_deg: i16,
    last: Option<Instant>,
}

impl Prompter {
    pub fn new(out: Publishing<CalibrationPrompt>, steps: u16) -> Prompter {
        Prompter {
            out,
            seq: 0,
            steps,
            actor: flextrack_shared::payload::EVERY_ACTOR,
            turn_deg: 0,
            last: None,
        }
    }

    pub fn steps(&self) -> u16 {
        self.steps
    }

    pub fn set_steps(&mut self, steps: u16) {
        self.steps = steps;
    }

    /// The prompts that follow ask `actor` (0-based), or every actor
    /// ([`flextrack_shared::payload::EVERY_ACTOR`], the default).
    pub fn set_actor(&mut self, actor: u8) {
        self.actor = actor;
    }

    /// The prompts that follow ask for a turn on the spot of `deg` before the pose (0: none,
    /// the default).
    pub fn set_turn(&mut self, deg: i16) {
        self.turn_deg = deg.clamp(-180, 180);
    }

    /// Publishes a prompt for pose `pose` (a gesture id, or `WALK_PROMPT_POSE`); `new`: a new
    /// prompt (the sequence number moves on), else an update of the current one.
    pub fn send(&mut self, pose: u8, state: u8, step: u16, attempt: u8, progress: f64, new: bool) {
        if new {
            self.seq += 1;
        }
        self.last = Some(Instant::now());
        let _ = self.out.send_copy(CalibrationPrompt {
            seq: self.seq,
            time_ns: unix_ns(),
            progress: progress.clamp(0.0, 1.0) as f32,
            step,
            steps: self.steps,
            pose,
            state,
            attempt,
            actor: self.actor,
            turn_deg: self.turn_deg,
            ..CalibrationPrompt::default()
        });
    }

    /// The `HOLDING` update of the current prompt, at most every [`HOLDING_EVERY`].
    pub fn holding(&mut self, pose: u8, step: u16, attempt: u8, progress: f64) {
        if self.last.is_none_or(|l| l.elapsed() >= HOLDING_EVERY) {
            self.send(pose, prompt_state::HOLDING, step, attempt, progress, false);
        }
    }
}

/// What a capture saw of one node over the hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeHold {
    pub node: NodeAddr,
    /// Mean `world_from_sensor` (w, x, y, z on the wire; ENU).
    pub world_from_sensor: Rotation,
    /// Fresh samples in the hold.
    pub samples: usize,
    /// Largest angle any sample strayed from the mean, degrees.
    pub max_deviation_deg: f64,
}

/// Each node's fresh orientations over the last `keep`, by the sensor's sample time
/// (`sample_time_ns`, on the service's clock; the time they were received here for a sample
/// without one): a ring reply delivers several cycles at once, and by their arrival they would
/// bunch at one instant.
/// Either for a fixed list of nodes ([`SampleWindow::for_nodes`]; others are ignored) or for
/// whichever nodes send ([`SampleWindow::open`], at most [`MAX_NODES`]).
#[derive(Debug, Clone)]
pub struct SampleWindow {
    keep: Duration,
    fixed: bool,
    nodes: Vec<(NodeAddr, VecDeque<(Instant, Rotation)>)>,
}

impl SampleWindow {
    pub fn for_nodes(nodes: &[NodeAddr], keep: Duration) -> SampleWindow {
        SampleWindow {
            keep,
            fixed: true,
            nodes: nodes.iter().map(|a| (*a, VecDeque::new())).collect(),
        }
    }

    pub fn open(keep: Duration) -> SampleWindow {
        SampleWindow {
            keep,
            fixed: false,
            nodes: Vec::new(),
        }
    }

    /// Takes a batch's fresh quaternion samples (the REPEAT rule of the module documentation).
    pub fn push(&mut self, batch: &NodeSamples, now: Instant) {
        let now_ns = flextrack_app::unix_ns();
        for s in batch.as_slice() {
            if !s.has(sample_flags::HAS_QUATERNION) || s.has(sample_flags::REPEAT) {
                continue;
            }
            let i = match self.nodes.iter().position(|(a, _)| *a == s.addr) {
                Some(i) => i,
                None if !self.fixed && self.nodes.len() < MAX_NODES => {
                    self.nodes.push((s.addr, VecDeque::new()));
                    self.nodes.len() - 1
                }
                None => continue,
            };
            // When it was sampled, on this clock: at most `keep` ago, never after now.
            let at = if s.sample_time_ns > 0 {
                let age = Duration::from_nanos(now_ns.saturating_sub(s.sample_time_ns));
                now.checked_sub(age.min(self.keep)).unwrap_or(now)
            } else {
                now
            };
            let q = &mut self.nodes[i].1;
            // In order: a sample older than the node's newest (reordered on the way) is
            // placed at the newest's time.
            let at = q.back().map_or(at, |b| at.max(b.0));
            q.push_back((at, quat_from_wxyz_f32(s.quat_wxyz)));
            while q
                .front()
                .is_some_and(|f| now.duration_since(f.0) > self.keep)
            {
                q.pop_front();
            }
        }
    }

    /// Whether no node has sent a fresh sample yet.
    pub fn is_empty(&self) -> bool {
        self.nodes.iter().all(|(_, q)| q.is_empty())
    }

    /// Every node's latest orientation, in node order; `None` while a node has none.
    pub fn latest(&self) -> Option<Vec<Rotation>> {
        self.nodes
            .iter()
            .map(|(_, q)| q.back().map(|b| b.1))
            .collect()
    }

    /// Node `i`'s hold over the last `hold`: `None` unless its samples in it are at least three
    /// and span at least `min_cover` of it.
    fn hold_of(&self, i: usize, hold: Duration, now: Instant, min_cover: f64) -> Option<NodeHold> {
        let (node, q) = &self.nodes[i];
        let w: Vec<Rotation> = q
            .iter()
            .filter(|s| now.duration_since(s.0) <= hold)
            .map(|s| s.1)
            .collect();
        let first = q.iter().find(|s| now.duration_since(s.0) <= hold)?;
        if w.len() < 3 {
            return None;
        }
        // Covered: the samples reach back `min_cover` of the window, or to within one and a
        // half sample spacings of its start (a 100 Hz SlimeVR tracker's first sample in a
        // 120 ms window is 108-120 ms old when perfectly regular, less with its jitter).
        let span = now.duration_since(first.0);
        let last = q.back().map_or(now, |s| s.0);
        let spacing = last.saturating_duration_since(first.0) / (w.len() as u32 - 1);
        let need = hold
            .mul_f64(min_cover)
            .min(hold.saturating_sub(spacing.mul_f64(1.5)));
        if span < need {
            return None;
        }
        let mean = mean_rotation(&w);
        Some(NodeHold {
            node: *node,
            world_from_sensor: mean,
            samples: w.len(),
            max_deviation_deg: max_deviation_deg(&w, &mean),
        })
    }

    /// The hold of every node that has one ([`SampleWindow::hold_of`]).
    pub fn holds(&self, hold: Duration, now: Instant, min_cover: f64) -> Vec<NodeHold> {
        (0..self.nodes.len())
            .filter_map(|i| self.hold_of(i, hold, now, min_cover))
            .collect()
    }

    /// Every node's mean over the last `hold`, in node order, and the largest deviation of any
    /// node from its mean (degrees); `None` unless every node has a hold covering at least
    /// `min_cover` of it.
    pub fn window(
        &self,
        hold: Duration,
        now: Instant,
        min_cover: f64,
    ) -> Option<(Vec<Rotation>, f64)> {
        let mut means = Vec::with_capacity(self.nodes.len());
        let mut dev: f64 = 0.0;
        for i in 0..self.nodes.len() {
            let h = self.hold_of(i, hold, now, min_cover)?;
            dev = dev.max(h.max_deviation_deg);
            means.push(h.world_from_sensor);
        }
        Some((means, dev))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flextrack_shared::payload::NodeSample;

    fn addr(k: u8) -> NodeAddr {
        NodeAddr::from(std::net::SocketAddrV4::new(
            std::net::Ipv4Addr::new(127, 0, 1, k),
            9250,
        ))
    }

    fn batch(k: u8, flags: u32) -> NodeSamples {
        let mut b = NodeSamples::default();
        let s = NodeSample {
            addr: addr(k),
            flags: sample_flags::HAS_QUATERNION | flags,
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..NodeSample::default()
        };
        let _ = b.push(s);
        b
    }

    #[test]
    fn repeats_never_count_and_a_fixed_window_ignores_other_nodes() {
        let t0 = Instant::now();
        let mut w = SampleWindow::for_nodes(&[addr(1)], Duration::from_secs(2));
        for k in 0..50u64 {
            let now = t0 + Duration::from_millis(10 * k);
            w.push(&batch(1, 0), now);
            w.push(&batch(1, sample_flags::REPEAT), now);
            w.push(&batch(2, 0), now);
        }
        let now = t0 + Duration::from_millis(490);
        let holds = w.holds(Duration::from_millis(400), now, 0.9);
        assert_eq!(holds.len(), 1);
        assert_eq!(holds[0].node, addr(1));
        assert_eq!(holds[0].samples, 41, "fresh samples only");
        assert!(w.window(Duration::from_millis(400), now, 0.9).is_some());
        // Longer than the samples cover: no hold.
        assert!(w.window(Duration::from_millis(600), now, 0.9).is_none());
    }

    #[test]
    fn only_repeats_leave_a_node_without_a_hold() {
        let t0 = Instant::now();
        let mut w = SampleWindow::open(Duration::from_secs(2));
        for k in 0..50u64 {
            w.push(
                &batch(3, sample_flags::REPEAT),
                t0 + Duration::from_millis(10 * k),
            );
        }
        assert!(w.is_empty());
        assert!(
            w.holds(
                Duration::from_millis(100),
                t0 + Duration::from_millis(490),
                0.7
            )
            .is_empty()
        );
    }
}
