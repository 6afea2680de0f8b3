//! Receiving: datagrams from the socket, matched to the table's nodes, decoded, checked for
//! freshness, batched; everything else counted (unknown senders, malformed datagrams) and
//! handed to detection or node control.

use super::{Latest, PROBE_ANSWER_WINDOW, QueryLoop, RATE_BASELINE, Strategy, decode};
use crate::table::{self, pack};
use flextrack_app::unix_ns;
use flextrack_estimate::force_world;
use flextrack_shared::math::{angle_between, quat_from_wxyz_f32};
use flextrack_shared::payload::Validate;
use flextrack_shared::payload::{NodeSample, sample_flags};
use flextrack_shared::wire::OutputRate;
use rustix::event::{PollFd, PollFlags, Timespec, poll};
use std::net::{SocketAddr, SocketAddrV4};
use std::time::{Duration, Instant};

impl QueryLoop<'_> {
    /// Receives and handles datagrams until `deadline`; with `publish_each`, every datagram's
    /// samples are published at once (round robin: one reply per tick, so no reason to hold it).
    pub(super) fn receive_until(&mut self, deadline: Instant, publish_each: bool) {
        loop {
            let now = Instant::now();
            if now >= deadline {
                // Drain what is already there without waiting.
                while self.receive_one(None) {
                    if publish_each {
                        self.flush();
                    }
                }
                return;
            }
            if self.receive_one(Some(deadline - now)) && publish_each {
                self.flush();
            }
        }
    }

    /// Receives at most one datagram, waiting until `deadline`.
    pub(super) fn receive_one_until(&mut self, deadline: Instant) {
        let now = Instant::now();
        let wait = deadline
            .saturating_duration_since(now)
            .max(Duration::from_micros(1));
        self.receive_one(Some(wait));
    }

    /// Waits up to `wait` for one datagram; true if one was handled. Waiting is `ppoll` with a
    /// nanosecond timeout (`SO_RCVTIMEO` counts in scheduler ticks of several milliseconds).
    pub(super) fn receive_one(&mut self, wait: Option<Duration>) -> bool {
        if let Some(w) = wait {
            let mut fds = [PollFd::new(self.socket, PollFlags::IN)];
            let ts = Timespec {
                tv_sec: w.as_secs() as _,
                tv_nsec: w.subsec_nanos() as _,
            };
            if !matches!(poll(&mut fds, Some(&ts)), Ok(n) if n > 0) {
                return false;
            }
        }
        match self.socket.recv_from(&mut self.buf[..]) {
            Ok((n, SocketAddr::V4(from))) => {
                self.handle(from, n);
                true
            }
            Ok((_, SocketAddr::V6(_))) => {
                self.table.count_unknown_sender();
                true
            }
            Err(_) => false,
        }
    }

    fn handle(&mut self, from: SocketAddrV4, n: usize) {
        let now = Instant::now();
        let packed = pack(from);
        let Some(i) = self.slots.iter().position(|s| s.active && s.addr == packed) else {
            // Not in the table: count it, and tell detection if it looks like a node.
            if self.probe.is_some_and(|p| p.0 == packed) {
                self.probe = None;
            }
            self.scratch.reset();
            let valid = self.scratch.feed(&self.buf[..n]).count();
            // Which of our recent probes this answers, if any: a node answering a probe
            // (about to join) is not an unknown sender, and detection learns that it answered.
            let probe = (valid > 0)
                .then(|| {
                    self.recent_probes.iter_mut().find(|(a, at)| {
                        *a == packed && now.duration_since(*at) <= PROBE_ANSWER_WINDOW
                    })
                })
                .flatten();
            let flag = match probe {
                Some(p) => {
                    // One answer per probe.
                    p.0 = u64::MAX;
                    table::ANSWERED_PROBE
                }
                None => {
                    self.table.count_unknown_sender();
                    0
                }
            };
            if valid > 0 {
                // Detection decides.
                self.table.candidates.push(packed | flag);
            } else {
                self.table.count_malformed();
            }
            return;
        };
        let sent = self.slots[i].sent_at.take();
        if sent.is_some() {
            self.answered += 1;
        }
        // A node-level reply of the firmware (identify, version ...): for node control.
        if let [0xFE, b'F', b'T', opcode, rest @ ..] = &self.buf[..n] {
            let mut data = [0u8; 7];
            let k = rest.len().min(7);
            data[..k].copy_from_slice(&rest[..k]);
            self.table.replies.push(
                from,
                table::NodeReply::NodeLevel {
                    opcode: *opcode,
                    data,
                },
            );
            self.table.slot(i).seen(self.table.now_ns());
            return;
        }
        let rtt_us = sent.map_or(0, |t| now.duration_since(t).as_micros() as u32);
        let solicited = rtt_us > 0 || self.cfg.strategy != Strategy::Passive;
        let slot = &mut self.slots[i];
        let template = NodeSample {
            addr: slot.node_addr,
            receive_time_ns: unix_ns(),
            rtt_us,
            slot: i as u16,
            flags: if solicited {
                0
            } else {
                sample_flags::UNSOLICITED
            },
            ..NodeSample::default()
        };
        let decoded = decode::decode(&mut slot.decoder, &self.buf[..n], template);
        let shared = self.table.slot(i);
        shared.count_rejected(decoded.rejected);
        for _ in 0..decoded.bad_quaternions {
            self.table.count_malformed();
        }
        if decoded.frames == 0 {
            self.table.count_malformed();
            return;
        }
        shared.seen(self.table.now_ns());
        if rtt_us > 0 {
            shared.push_rtt(rtt_us);
            slot.update_rtt(f64::from(rtt_us));
        }
        let min_gap = self.cfg.min_query_gap;
        if let Some(regs) = decoded.registers {
            self.table
                .replies
                .push(from, table::NodeReply::Registers(regs));
        }
        if let Some(regs) = decoded.registers
            && slot.rate_reads > 0
            && !slot.rate_known
            && let Some(hz) = OutputRate::from_value(regs[0] as u16).and_then(OutputRate::hz)
        {
            slot.set_sensor_rate(hz, min_gap);
            shared.set_sensor_hz(hz);
        }
        let mut any_fresh = false;
        for &sample in decoded.samples() {
            // What the JY901 decoder built passes the same validator as every other way in
            // (a time frame of hour 200 checksums as well as a real one).
            if sample.validate().is_err() {
                self.table.count_malformed();
                continue;
            }
            let mut sample = sample;
            sample.sequence = slot.sequence;
            slot.sequence += 1;
            let key = decode::sample_key(&sample);
            let fresh = slot.last_key != Some(key);
            slot.last_key = Some(key);
            if !fresh {
                sample.flags |= sample_flags::REPEAT;
            }
            any_fresh |= fresh;
            shared.count_reply(fresh);
            if let Some(hz) = slot.note_sample(now, fresh, min_gap) {
                shared.set_sensor_hz(hz);
            }
            if fresh && sample.has(sample_flags::HAS_QUATERNION) {
                let world_from_sensor = quat_from_wxyz_f32(sample.quat_wxyz);
                let (mut rate_rad_s, rate_from) = match slot.latest {
                    Some(l) if now.duration_since(l.rate_from.1) >= RATE_BASELINE => (
                        angle_between(&l.rate_from.0, &world_from_sensor)
                            / now.duration_since(l.rate_from.1).as_secs_f64(),
                        (world_from_sensor, now),
                    ),
                    Some(l) => (l.rate_rad_s, l.rate_from),
                    None => (0.0, (world_from_sensor, now)),
                };
                if let Some(r) = sample.gyro_rate_rad_s() {
                    rate_rad_s = r;
                }
                slot.latest = Some(Latest {
                    world_from_sensor,
                    rate_rad_s,
                    rate_from,
                    force_world: sample
                        .has(sample_flags::HAS_ACCELERATION)
                        .then(|| force_world(&world_from_sensor, sample.acc_g)),
                    at: now,
                });
            }
            self.batch.push(sample, &self.out.samples, self.table);
        }
        // Windowed loops lock each node's schedule onto its sensor's phase: a repeat means
        // the query came before the next cycle, so the schedule moves a quarter period later;
        // a fresh sample moves it a thirty-second earlier, so that the queries stay just after
        // each cycle arrives (young samples) at the cost of a repeat now and then.
        if decoded.count > 0
            && slot.rate_known
            && let Some(due) = slot.due
        {
            slot.due = Some(if any_fresh {
                due.checked_sub(slot.gap / 32).unwrap_or(due).max(now)
            } else {
                now + slot.gap / 4
            });
        }
    }
}
