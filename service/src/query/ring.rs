//! Protocol-2 nodes (the firmware's ring, `flextrack_shared::wire::ring`): what the loop holds
//! of each node's cycles, what it acknowledges, and what a reply may change.
//!
//! Every cycle is published once per node, in counter order. A reply is checked whole before
//! any cycle of it is used (`ring::parse_reply`), then against what the loop holds:
//! - same boot: cycles at or below the one held are duplicates (a late reply, a retry that
//!   crossed its answer) and are dropped; a gap before the first new cycle is exactly the
//!   cycles the ring overwrote before anyone asked (lost for good). A reply whose newest
//!   counter is further ahead than the sensor could have counted since the last accepted reply,
//!   or far behind what is held, is refused whole: it cannot make the loop skip real cycles.
//! - another boot (the node restarted: its counter started again): the loop starts afresh and
//!   counts nothing lost; the previous boot is remembered, so that a reply of it still on its
//!   way (or a forged boot id in between) resumes where it stood instead of publishing its
//!   cycles again.

use flextrack_shared::wire::ring::{Ack, RING_CYCLES, ReplyHeader};
use std::time::Instant;

/// What the node answered to ring queries so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Protocol {
    /// Not known yet: ask with the ring query (old firmware answers it as a plain query).
    Unknown,
    /// Protocol 1: one-byte queries, the latest cycle.
    Plain,
    /// Protocol 2: the ring.
    Ring,
}

impl Protocol {
    /// The id the statistics carry: 0 unknown, 1, 2.
    pub(crate) fn id(self) -> u8 {
        match self {
            Protocol::Unknown => 0,
            Protocol::Plain => 1,
            Protocol::Ring => 2,
        }
    }
}

/// Why a reply was refused after it parsed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Refused {
    /// Its newest counter is further ahead than the sensor could have counted.
    Ahead,
    /// Its newest counter is far behind what is held (same boot).
    Behind,
}

/// A far-behind reply: newest more than this below the counter held.
const MAX_BEHIND: u32 = 4 * RING_CYCLES;
/// Cycles a sensor may count per second at most, for the plausibility of a jump (the JY901's
/// fastest output is 200 Hz; half as much again for its clock and ours).
const MAX_CYCLE_RATE: f64 = 300.0;

/// The loop's view of one node's ring.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RingSync {
    pub protocol: Protocol,
    /// The last query to the node was a ring query.
    pub asked_ring: bool,
    boot: u16,
    /// The newest counter published (of `boot`).
    held: Option<u32>,
    /// The boot before, and the counter held of it.
    previous: Option<(u16, u32)>,
    /// When a reply was last accepted.
    accepted_at: Option<Instant>,
    /// When the oldest query lost since the last reply went out: cycles completed before then
    /// come back only because the ring kept them (the one-shot protocol loses them).
    pub lost_since: Option<Instant>,
}

/// What [`RingSync::admit`] decided for a reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Admitted {
    /// Go on with the cycles.
    Same,
    /// The node restarted (or is heard for the first time): start afresh, nothing lost.
    Resynced,
}

/// What one cycle of an admitted reply is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Take {
    /// Already published.
    Duplicate,
    /// New; `lost` cycles before it were overwritten before anyone asked.
    New { lost: u32 },
}

impl RingSync {
    pub(crate) fn new() -> RingSync {
        RingSync {
            protocol: Protocol::Unknown,
            asked_ring: false,
            boot: 0,
            held: None,
            previous: None,
            accepted_at: None,
            lost_since: None,
        }
    }

    /// What the next ring query acknowledges.
    pub(crate) fn ack(&self) -> Option<Ack> {
        self.held.map(|counter| Ack {
            boot: self.boot,
            counter,
        })
    }

    /// Checks a parsed reply's header against what is held; `sensor_hz` is the node's rate
    /// when known (0 when not).
    pub(crate) fn admit(
        &mut self,
        h: &ReplyHeader,
        now: Instant,
        sensor_hz: f64,
    ) -> Result<Admitted, Refused> {
        let held = match (self.held, self.previous) {
            (Some(held), _) if h.boot == self.boot => held,
            // The boot before, still held: resume where it stood (a late reply of it, or a
            // forged boot id in between), remembering the one it leaves.
            (Some(held), Some((boot, counter))) if boot == h.boot => {
                self.previous = Some((self.boot, held));
                self.boot = boot;
                self.held = Some(counter);
                counter
            }
            (held, _) => {
                if let Some(c) = held {
                    self.previous = Some((self.boot, c));
                }
                self.boot = h.boot;
                self.held = None;
                self.accepted_at = Some(now);
                return Ok(Admitted::Resynced);
            }
        };
        if h.newest.saturating_add(MAX_BEHIND) < held {
            return Err(Refused::Behind);
        }
        let elapsed = self
            .accepted_at
            .map_or(0.0, |t| now.saturating_duration_since(t).as_secs_f64());
        let rate = if sensor_hz > 0.0 {
            (1.5 * sensor_hz).min(MAX_CYCLE_RATE * 2.0)
        } else {
            MAX_CYCLE_RATE
        };
        let allowed = f64::from(RING_CYCLES) + 8.0 + elapsed * rate;
        if f64::from(h.newest) > f64::from(held) + allowed {
            return Err(Refused::Ahead);
        }
        self.accepted_at = Some(now);
        Ok(Admitted::Same)
    }

    /// One cycle of an admitted reply, in order.
    pub(crate) fn take(&mut self, counter: u32) -> Take {
        match self.held {
            Some(h) if counter <= h => Take::Duplicate,
            Some(h) => {
                self.held = Some(counter);
                Take::New {
                    lost: counter - h - 1,
                }
            }
            None => {
                self.held = Some(counter);
                Take::New { lost: 0 }
            }
        }
    }

    /// The node left the table or joined again: nothing held.
    pub(crate) fn reset(&mut self) {
        *self = RingSync::new();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn header(boot: u16, first: u32, count: u8, newest: u32) -> ReplyHeader {
        ReplyHeader {
            count,
            boot,
            first,
            newest,
            lost: 0,
            now_ms: 0,
        }
    }

    fn take_all(s: &mut RingSync, h: &ReplyHeader) -> (Vec<u32>, u32, u32) {
        let (mut new, mut lost, mut dup) = (Vec::new(), 0, 0);
        for c in h.first..h.first + u32::from(h.count) {
            match s.take(c) {
                Take::Duplicate => dup += 1,
                Take::New { lost: l } => {
                    new.push(c);
                    lost += l;
                }
            }
        }
        (new, lost, dup)
    }

    #[test]
    fn every_cycle_once_in_order_with_exact_losses() {
        let mut s = RingSync::new();
        let t0 = Instant::now();
        assert_eq!(
            s.admit(&header(7, 1, 5, 5), t0, 200.0),
            Ok(Admitted::Resynced)
        );
        assert_eq!(
            take_all(&mut s, &header(7, 1, 5, 5)),
            (vec![1, 2, 3, 4, 5], 0, 0)
        );
        assert_eq!(
            s.ack(),
            Some(Ack {
                boot: 7,
                counter: 5
            })
        );
        // A retry that crossed its answer: 4..8, of which 4 and 5 are duplicates.
        let h = header(7, 4, 5, 8);
        assert_eq!(s.admit(&h, t0, 200.0), Ok(Admitted::Same));
        assert_eq!(take_all(&mut s, &h), (vec![6, 7, 8], 0, 2));
        // The ring overwrote 9..20 before anyone asked: counted exactly.
        let h = header(7, 21, 3, 23);
        assert_eq!(
            s.admit(&h, t0 + Duration::from_millis(120), 200.0),
            Ok(Admitted::Same)
        );
        assert_eq!(take_all(&mut s, &h), (vec![21, 22, 23], 12, 0));
    }

    #[test]
    fn a_reboot_resyncs_without_losses_and_a_late_reply_of_the_old_boot_repeats_nothing() {
        let mut s = RingSync::new();
        let t0 = Instant::now();
        s.admit(&header(7, 1, 3, 1000), t0, 200.0).unwrap();
        take_all(&mut s, &header(7, 998, 3, 1000));
        // Rebooted: boot 9, counters from 1.
        let h = header(9, 1, 4, 4);
        assert_eq!(s.admit(&h, t0, 200.0), Ok(Admitted::Resynced));
        assert_eq!(take_all(&mut s, &h), (vec![1, 2, 3, 4], 0, 0));
        // A reply of boot 7 still on its way: resumes at 1000, its cycles are duplicates.
        let late = header(7, 999, 2, 1000);
        assert_eq!(s.admit(&late, t0, 200.0), Ok(Admitted::Same));
        assert_eq!(take_all(&mut s, &late), (vec![], 0, 2));
        // And back on boot 9 where it stood.
        let h = header(9, 5, 1, 5);
        assert_eq!(s.admit(&h, t0, 200.0), Ok(Admitted::Same));
        assert_eq!(take_all(&mut s, &h), (vec![5], 0, 0));
    }

    #[test]
    fn implausible_counters_are_refused_and_skip_nothing() {
        let mut s = RingSync::new();
        let t0 = Instant::now();
        s.admit(&header(7, 1, 10, 10), t0, 200.0).unwrap();
        take_all(&mut s, &header(7, 1, 10, 10));
        // A million ahead 10 ms later: refused; what is held stays.
        let forged = header(7, 1_000_000, 1, 1_000_000);
        assert_eq!(
            s.admit(&forged, t0 + Duration::from_millis(10), 200.0),
            Err(Refused::Ahead)
        );
        assert_eq!(s.ack().map(|a| a.counter), Some(10));
        // Far behind, same boot: refused.
        s.admit(&header(7, 11, 1, 500), t0 + Duration::from_secs(2), 200.0)
            .unwrap();
        take_all(&mut s, &header(7, 500, 1, 500));
        assert_eq!(
            s.admit(&header(7, 1, 1, 1), t0 + Duration::from_secs(2), 200.0),
            Err(Refused::Behind)
        );
        // The real node goes on.
        let h = header(7, 501, 2, 502);
        assert_eq!(
            s.admit(&h, t0 + Duration::from_secs(2), 200.0),
            Ok(Admitted::Same)
        );
        assert_eq!(take_all(&mut s, &h), (vec![501, 502], 0, 0));
        // A node silent for 10 s at 200 Hz legitimately jumps 2,000.
        let h = header(7, 2471, 32, 2502);
        assert_eq!(
            s.admit(&h, t0 + Duration::from_secs(12), 200.0),
            Ok(Admitted::Same)
        );
        assert_eq!(take_all(&mut s, &h).1, 2471 - 503);
    }
}
