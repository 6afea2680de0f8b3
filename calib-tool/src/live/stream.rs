//! The node samples as the live procedures read them: every node's fresh orientations for the
//! poses' holds ([`crate::session::SampleWindow`]) and, for the walk, its fresh samples by the
//! service's receive time, resampled on one clock.

use crate::session::SampleWindow;
use flextrack_shared::math::{Rotation, quat_from_wxyz_f32};
use flextrack_shared::payload::{NodeAddr, NodeSamples, sample_flags};
use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

pub(crate) struct Stream {
    pub(crate) nodes: Vec<NodeAddr>,
    pub(crate) index: HashMap<NodeAddr, usize>,
    /// Every node's fresh orientations over the last two seconds (the poses' holds).
    pub(crate) window: SampleWindow,
    /// Fresh samples of every node over the last half second, by the service's receive time
    /// (unix ns): orientation and specific force (g, sensor frame), when the sample had it (a
    /// node answering mid-cycle may return a quaternion without its acceleration).
    pub(crate) fresh: Vec<VecDeque<FreshSample>>,
}

/// A node's sample: the service's receive time (unix ns), orientation, and specific force (g,
/// sensor frame) when the sample had it.
type FreshSample = (u64, Rotation, Option<nalgebra::Vector3<f64>>);

impl Stream {
    pub(crate) fn push(&mut self, batch: &NodeSamples, now: Instant) {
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
                // On the sensor's own timeline (a ring node's cycles come in bursts that share
                // a receive time): sample times only move forward per node; an older one is
                // dropped.
                let t = s.sample_time_ns;
                if f.back().is_none_or(|b| t > b.0) {
                    f.push_back((t, quat_from_wxyz_f32(s.quat_wxyz), acc));
                }
                while f
                    .front()
                    .is_some_and(|x| t.saturating_sub(x.0) > 500_000_000)
                {
                    f.pop_front();
                }
            }
        }
        self.window.push(batch, now);
    }

    /// Every node's orientation and specific force at `t_ns` (unix ns), interpolated between
    /// its fresh samples around it (nodes are sampled at different instants: taking each one's
    /// latest would skew them by up to a sample period); the force between the nearest samples
    /// that had one, `None` when none on either side did. `None` until every node has a sample
    /// after `t_ns`, except that a node silent for `stall_ns` past it is held at its latest.
    pub(crate) fn at(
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

    pub(crate) fn latest(&self) -> Option<Vec<Rotation>> {
        self.window.latest()
    }

    /// Mean and deviation of every node over the last `hold`, if every node's fresh samples
    /// cover nine tenths of it.
    pub(crate) fn window(&self, hold: Duration, now: Instant) -> Option<(Vec<Rotation>, f64)> {
        self.window.window(hold, now, 0.9)
    }
}
