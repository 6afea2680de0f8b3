//! The batch of node samples the loop publishes, and when listeners are woken.

use crate::table::Table;
use flextrack_app::unix_ns;
use flextrack_ipc::Publishing;
use flextrack_shared::payload::{NodeSample, NodeSamples};
use std::time::{Duration, Instant};

/// Listeners of the node samples are woken at most this often (and at every publishing tick).
pub(super) const NOTIFY_EVERY: Duration = Duration::from_micros(200);

/// Samples waiting to be published, the number of the next batch, when listeners were last
/// woken. Allocated once, at start-up.
pub(super) struct Batch {
    samples: Box<NodeSamples>,
    next_no: u64,
    last_notify: Instant,
}

impl Batch {
    pub(super) fn new() -> Batch {
        Batch {
            samples: Box::new(NodeSamples::default()),
            next_no: 0,
            last_notify: Instant::now(),
        }
    }

    pub(super) fn is_empty(&self) -> bool {
        self.samples.count == 0
    }

    /// Adds a sample; a full batch is published first.
    pub(super) fn push(&mut self, s: NodeSample, out: &Publishing<NodeSamples>, table: &Table) {
        if self.samples.push(s).is_err() {
            self.flush(out, table, false);
            let _ = self.samples.push(s);
        }
    }

    /// Publishes the batch. Waking the listeners is a system call and a context switch for
    /// each subscriber that waits, so when batches go out back to back (tens of thousands a
    /// second) they are woken at most every `NOTIFY_EVERY`, and at every publishing tick
    /// (`force`): a woken subscriber takes every batch waiting for it.
    pub(super) fn flush(&mut self, out: &Publishing<NodeSamples>, table: &Table, force: bool) {
        let now = Instant::now();
        let notify = force || now >= self.last_notify + NOTIFY_EVERY;
        if notify {
            self.last_notify = now;
        }
        if self.samples.count == 0 {
            if notify {
                out.notify();
            }
            return;
        }
        self.samples.batch = self.next_no;
        self.samples.publish_time_ns = unix_ns();
        let count = u64::from(self.samples.count);
        let batch = &*self.samples;
        match out.send_with_notify(|b| *b = *batch, notify) {
            Ok(()) => table.count_published(count),
            Err(_) => table.count_publish_error(),
        }
        self.next_no += 1;
        self.samples.clear();
    }
}
