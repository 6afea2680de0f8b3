//! The query loop (paper, section 2.2, "data collecting program"): the one job of one thread.
//!
//! After start-up it does not allocate, lock, touch files or log above TRACE: it sends query
//! bytes, decodes replies, publishes node samples and skeleton frames through iceoryx2 (which
//! never blocks: a full subscriber buffer loses its oldest sample), and writes counters into the
//! lock-free inquiry table. Deadlines are absolute (`next += period`), so the period does not
//! drift with the work done in it. Membership changes and calibrations arrive through atomics
//! and a bounded channel that is polled, never waited on.

use crate::skeleton::{self, SegmentInput};
use crate::table::{self, Table, pack};
use flextrack_ipc::Publishing;
use flextrack_shared::body::{BodyModel, SEGMENT_COUNT, Segment};
use flextrack_shared::frame::{
    MAX_NODES, NodeAddr, NodeSample, NodeSamples, SkeletonFrame, sample_flags,
};
use flextrack_shared::math::{Rotation, quat_from_wxyz_f32};
use flextrack_shared::wire::{Decoder, Frame};
use rustix::event::{PollFd, PollFlags, Timespec, poll};
use std::net::{SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// How the loop asks the nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Strategy {
    /// The paper's method: one query byte to one node every interval, walking the table.
    RoundRobin,
    /// One query outstanding per node, re-sent as soon as the node answers or its reply is
    /// overdue; replies are published every interval.
    InFlight,
    /// No queries: nodes in auto-send mode stream on their own.
    Passive,
    /// One query on the air at a time, the next sent the moment a reply arrives or an adaptive
    /// timeout (smoothed round-trip time plus four deviations) expires: no two exchanges ever
    /// overlap on a shared radio medium, and no time is wasted waiting for a fixed tick.
    Sequential,
}

impl Strategy {
    pub fn id(self) -> u32 {
        match self {
            Strategy::RoundRobin => 0,
            Strategy::InFlight => 1,
            Strategy::Passive => 2,
            Strategy::Sequential => 3,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Strategy::RoundRobin => "round-robin",
            Strategy::InFlight => "in-flight",
            Strategy::Passive => "passive",
            Strategy::Sequential => "sequential",
        }
    }
}

/// A calibration as the loop uses it, built by the control thread.
#[derive(Debug, Clone)]
pub struct LoopCalibration {
    pub id: u64,
    pub body: BodyModel,
    pub heading_deg: f32,
    /// Packed node address, segment, `segment_from_sensor⁻¹` (= `sensor_from_segment`).
    pub bindings: Vec<(u64, Segment, Rotation)>,
}

#[derive(Debug, Clone, Copy)]
pub struct LoopConfig {
    pub strategy: Strategy,
    /// Round robin: time between two query bytes. In-flight and passive: publishing period.
    pub interval: Duration,
    /// In-flight: shortest time to wait for a reply before asking again.
    pub reply_timeout: Duration,
    /// In-flight: shortest time between two queries to one node (the sensor's output period:
    /// asking faster only returns the same data again).
    pub min_query_gap: Duration,
}

#[derive(Clone, Copy)]
struct Latest {
    world_from_sensor: Rotation,
    at: Instant,
}

struct LocalSlot {
    active: bool,
    addr: u64,
    node_addr: NodeAddr,
    generation: u32,
    sequence: u64,
    sent_at: Option<Instant>,
    last_query: Option<Instant>,
    decoder: Decoder,
    latest: Option<Latest>,
    rtt_ewma_us: f64,
    /// Smoothed round-trip time and its mean deviation (Jacobson/Karels), µs; 0 before the
    /// first reply.
    srtt_us: f64,
    rttvar_us: f64,
    /// Bound segment and `sensor_from_segment` under the calibration in force.
    binding: Option<(Segment, Rotation)>,
}

impl LocalSlot {
    fn new() -> LocalSlot {
        LocalSlot {
            active: false,
            addr: 0,
            node_addr: NodeAddr::UNSET,
            generation: 0,
            sequence: 0,
            sent_at: None,
            last_query: None,
            decoder: Decoder::new(),
            latest: None,
            rtt_ewma_us: 0.0,
            srtt_us: 0.0,
            rttvar_us: 0.0,
            binding: None,
        }
    }
}

/// Everything the loop owns.
pub struct QueryLoop<'a> {
    socket: &'a UdpSocket,
    table: &'a Table,
    cfg: LoopConfig,
    samples: Publishing<NodeSamples>,
    skeleton: Publishing<SkeletonFrame>,
    calibrations: Receiver<Box<LoopCalibration>>,
    retired: SyncSender<Box<LoopCalibration>>,
    calibration: Option<Box<LoopCalibration>>,
    slots: Box<[LocalSlot]>,
    version_seen: u64,
    batch: Box<NodeSamples>,
    batch_no: u64,
    frame_no: u64,
    scratch: Decoder,
    buf: Box<[u8; 2048]>,
    last_tick: Option<Instant>,
}

pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl<'a> QueryLoop<'a> {
    /// Start-up: every allocation the loop will ever need happens here.
    pub fn new(
        socket: &'a UdpSocket,
        table: &'a Table,
        cfg: LoopConfig,
        samples: Publishing<NodeSamples>,
        skeleton: Publishing<SkeletonFrame>,
        calibrations: Receiver<Box<LoopCalibration>>,
        retired: SyncSender<Box<LoopCalibration>>,
    ) -> QueryLoop<'a> {
        QueryLoop {
            socket,
            table,
            cfg,
            samples,
            skeleton,
            calibrations,
            retired,
            calibration: None,
            slots: (0..MAX_NODES).map(|_| LocalSlot::new()).collect(),
            version_seen: u64::MAX,
            batch: Box::new(NodeSamples::default()),
            batch_no: 0,
            frame_no: 0,
            scratch: Decoder::new(),
            buf: Box::new([0u8; 2048]),
            last_tick: None,
        }
    }

    /// Runs until `stop` is set.
    pub fn run(&mut self, stop: &AtomicBool) {
        // Wake up on time: the default 50 µs timer slack would be 5% of a 1 ms period.
        let _ = rustix::thread::set_current_timer_slack(std::num::NonZeroU64::new(1));
        match self.cfg.strategy {
            Strategy::RoundRobin => self.run_round_robin(stop),
            Strategy::InFlight => self.run_in_flight(stop),
            Strategy::Passive => self.run_passive(stop),
            Strategy::Sequential => self.run_sequential(stop),
        }
        self.flush();
    }

    fn run_round_robin(&mut self, stop: &AtomicBool) {
        let period = self.cfg.interval;
        let mut next = Instant::now();
        let mut cursor = 0usize;
        let mut last_queried = usize::MAX;
        while !stop.load(Ordering::Relaxed) {
            self.poll_control();
            self.record_tick();
            // One byte to the next node of the table.
            if let Some(i) = (0..MAX_NODES)
                .map(|step| (cursor + step) % MAX_NODES)
                .find(|&i| self.slots[i].active)
            {
                // A query cycle ends when the walk wraps around the table.
                if i <= last_queried {
                    self.publish_skeleton();
                }
                self.query(i);
                last_queried = i;
                cursor = i + 1;
            }
            next += period;
            let now = Instant::now();
            if now > next + period * 10 {
                // Far behind (the machine stalled): start again from now instead of bursting.
                next = now + period;
            }
            self.receive_until(next, true);
            self.flush();
        }
    }

    fn run_in_flight(&mut self, stop: &AtomicBool) {
        let period = self.cfg.interval;
        let mut next_publish = Instant::now() + period;
        while !stop.load(Ordering::Relaxed) {
            self.poll_control();
            let now = Instant::now();
            let mut deadline = next_publish;
            for i in 0..MAX_NODES {
                if !self.slots[i].active {
                    continue;
                }
                let timeout = self.reply_timeout(i);
                let gap_over = self.slots[i]
                    .last_query
                    .is_none_or(|t| now >= t + self.cfg.min_query_gap);
                let due = match self.slots[i].sent_at {
                    None => gap_over,
                    Some(t) => now >= t + timeout,
                };
                if due {
                    self.query(i);
                }
                match (self.slots[i].sent_at, self.slots[i].last_query) {
                    (Some(t), _) => deadline = deadline.min(t + timeout),
                    (None, Some(t)) => deadline = deadline.min(t + self.cfg.min_query_gap),
                    (None, None) => {}
                }
            }
            // Wait for the first reply (then re-query at once) or the first deadline.
            self.receive_one_until(deadline);
            if Instant::now() >= next_publish {
                self.record_tick();
                next_publish += period;
                if Instant::now() > next_publish + period * 10 {
                    next_publish = Instant::now() + period;
                }
                self.flush();
                self.publish_skeleton();
            }
        }
    }

    fn run_passive(&mut self, stop: &AtomicBool) {
        let period = self.cfg.interval;
        let mut next = Instant::now() + period;
        while !stop.load(Ordering::Relaxed) {
            self.poll_control();
            self.receive_until(next, false);
            self.record_tick();
            next += period;
            if Instant::now() > next + period * 10 {
                next = Instant::now() + period;
            }
            self.flush();
            self.publish_skeleton();
        }
    }

    fn run_sequential(&mut self, stop: &AtomicBool) {
        let period = self.cfg.interval;
        let mut next_publish = Instant::now() + period;
        let mut cursor = 0usize;
        // (slot, deadline) of the query on the air.
        let mut outstanding: Option<(usize, Instant)> = None;
        while !stop.load(Ordering::Relaxed) {
            self.poll_control();
            let now = Instant::now();
            if let Some((i, deadline)) = outstanding
                && (now >= deadline || !self.slots[i].active || self.slots[i].sent_at.is_none())
            {
                outstanding = None;
            }
            let mut wake = next_publish;
            if outstanding.is_none() {
                // The next node in table order that may be asked again.
                let mut earliest_gap: Option<Instant> = None;
                let mut chosen = None;
                for step in 0..MAX_NODES {
                    let i = (cursor + step) % MAX_NODES;
                    if !self.slots[i].active {
                        continue;
                    }
                    let ready = self.slots[i]
                        .last_query
                        .map_or(now, |t| t + self.cfg.min_query_gap);
                    if ready <= now {
                        chosen = Some(i);
                        break;
                    }
                    earliest_gap = Some(earliest_gap.map_or(ready, |e: Instant| e.min(ready)));
                }
                match chosen {
                    Some(i) => {
                        self.query(i);
                        let deadline = Instant::now() + self.sequential_timeout(i);
                        outstanding = Some((i, deadline));
                        cursor = i + 1;
                    }
                    None => {
                        if let Some(e) = earliest_gap {
                            wake = wake.min(e);
                        }
                    }
                }
            }
            if let Some((_, deadline)) = outstanding {
                wake = wake.min(deadline);
            }
            self.receive_one_until(wake);
            if Instant::now() >= next_publish {
                self.record_tick();
                next_publish += period;
                if Instant::now() > next_publish + period * 10 {
                    next_publish = Instant::now() + period;
                }
                self.flush();
                self.publish_skeleton();
            }
        }
    }

    /// Sequential: how long to wait for slot `i`'s reply.
    fn sequential_timeout(&self, i: usize) -> Duration {
        let s = &self.slots[i];
        if s.srtt_us == 0.0 {
            return self.cfg.reply_timeout;
        }
        let us = (s.srtt_us + 4.0 * s.rttvar_us).clamp(50.0, 20_000.0);
        Duration::from_micros(us as u64)
    }

    fn reply_timeout(&self, i: usize) -> Duration {
        let adaptive = Duration::from_micros((3.0 * self.slots[i].rtt_ewma_us) as u64);
        adaptive.max(self.cfg.reply_timeout)
    }

    fn record_tick(&mut self) {
        let now = Instant::now();
        if let Some(last) = self.last_tick {
            self.table
                .periods
                .record(now.duration_since(last).as_micros() as u64);
        }
        self.last_tick = Some(now);
    }

    fn query(&mut self, i: usize) {
        let s = &mut self.slots[i];
        let to = table::unpack(s.addr);
        // Stamp before sending: on loopback the reply can be queued before send_to returns.
        let now = Instant::now();
        if self.socket.send_to(&[0u8], SocketAddr::V4(to)).is_ok() {
            s.sent_at = Some(now);
            s.last_query = Some(now);
            self.table.slots[i].queries.fetch_add(1, Ordering::Relaxed);
        }
        tracing::trace!(slot = i, "query");
    }

    /// Table membership and calibration changes.
    fn poll_control(&mut self) {
        let v = self.table.version.load(Ordering::Acquire);
        if v != self.version_seen {
            self.version_seen = v;
            for i in 0..MAX_NODES {
                let shared = &self.table.slots[i];
                let active = shared.is_active();
                let generation = shared.generation.load(Ordering::Acquire);
                let local = &mut self.slots[i];
                if active != local.active || generation != local.generation {
                    local.active = active;
                    local.generation = generation;
                    local.addr = shared.addr.load(Ordering::Acquire);
                    local.node_addr = NodeAddr::from(table::unpack(local.addr));
                    local.sequence = 0;
                    local.sent_at = None;
                    local.last_query = None;
                    local.decoder.reset();
                    local.latest = None;
                    local.rtt_ewma_us = 0.0;
                    local.srtt_us = 0.0;
                    local.rttvar_us = 0.0;
                }
            }
            self.bind_slots();
        }
        if let Ok(new) = self.calibrations.try_recv() {
            self.table
                .counters
                .calibration_id
                .store(new.id, Ordering::Relaxed);
            if let Some(old) = self.calibration.replace(new) {
                // Hand the old one back so that it is freed outside the loop.
                let _ = self.retired.try_send(old);
            }
            self.bind_slots();
        }
    }

    fn bind_slots(&mut self) {
        for s in self.slots.iter_mut() {
            s.binding = None;
            if let (true, Some(cal)) = (s.active, &self.calibration) {
                s.binding = cal
                    .bindings
                    .iter()
                    .find(|b| b.0 == s.addr)
                    .map(|b| (b.1, b.2));
            }
        }
    }

    /// Receives and handles datagrams until `deadline`; with `publish_each`, every datagram's
    /// samples are published at once (round robin: one reply per tick, so no reason to hold it).
    fn receive_until(&mut self, deadline: Instant, publish_each: bool) {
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
    fn receive_one_until(&mut self, deadline: Instant) {
        let now = Instant::now();
        let wait = deadline
            .saturating_duration_since(now)
            .max(Duration::from_micros(1));
        self.receive_one(Some(wait));
    }

    /// Waits up to `wait` for one datagram; true if one was handled. Waiting is `ppoll` with a
    /// nanosecond timeout (`SO_RCVTIMEO` counts in scheduler ticks of several milliseconds).
    fn receive_one(&mut self, wait: Option<Duration>) -> bool {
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
                self.table
                    .counters
                    .unknown_sender
                    .fetch_add(1, Ordering::Relaxed);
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
            self.table
                .counters
                .unknown_sender
                .fetch_add(1, Ordering::Relaxed);
            self.scratch.reset();
            let valid = self.scratch.feed(&self.buf[..n]).count();
            if valid > 0 {
                self.table.candidates.push(packed);
            } else {
                self.table
                    .counters
                    .malformed
                    .fetch_add(1, Ordering::Relaxed);
            }
            return;
        };
        let receive_time_ns = unix_ns();
        let rtt_us = self.slots[i]
            .sent_at
            .take()
            .map_or(0, |t| now.duration_since(t).as_micros() as u32);
        let solicited = rtt_us > 0 || self.cfg.strategy != Strategy::Passive;
        let before = self.slots[i].decoder.stats();
        let mut pending = NodeSample {
            addr: self.slots[i].node_addr,
            receive_time_ns,
            rtt_us,
            slot: i as u16,
            flags: if solicited {
                0
            } else {
                sample_flags::UNSOLICITED
            },
            ..NodeSample::default()
        };
        let mut frames = 0;
        let mut emitted = 0;
        // Split borrows: the decoder lives in the slot, the bytes in the buffer.
        let bytes = &self.buf[..n];
        let slot = &mut self.slots[i];
        let mut out: [Option<NodeSample>; 8] = [None; 8];
        for f in slot.decoder.feed(bytes) {
            frames += 1;
            match f {
                Frame::Quaternion(_) => {
                    if let Some(q) = f.as_quaternion_wxyz() {
                        pending.quat_wxyz = q;
                        pending.flags |= sample_flags::HAS_QUATERNION;
                    }
                    // One sample per quaternion frame, carrying the channels before it.
                    if emitted < out.len() {
                        out[emitted] = Some(pending);
                        emitted += 1;
                    }
                    pending.flags &= sample_flags::UNSOLICITED;
                }
                Frame::Acceleration(_) => {
                    if let Some(a) = f.as_acceleration_g() {
                        pending.acc_g = a;
                        pending.flags |= sample_flags::HAS_ACCELERATION;
                    }
                }
                Frame::AngularVelocity(_) => {
                    if let Some(w) = f.as_angular_velocity_dps() {
                        pending.gyro_dps = w;
                        pending.flags |= sample_flags::HAS_ANGULAR_VELOCITY;
                    }
                }
                Frame::Angle(_) => {
                    if let Some(e) = f.as_angle_deg() {
                        pending.euler_deg = e;
                        pending.flags |= sample_flags::HAS_EULER;
                    }
                }
                _ => {}
            }
        }
        // Frames without a quaternion still make a sample.
        if emitted == 0
            && pending.flags
                & (sample_flags::HAS_ACCELERATION
                    | sample_flags::HAS_ANGULAR_VELOCITY
                    | sample_flags::HAS_EULER)
                != 0
        {
            out[0] = Some(pending);
            emitted = 1;
        }
        let after = slot.decoder.stats();
        let rejected = after.rejected() - before.rejected();
        let shared = &self.table.slots[i];
        if rejected > 0 {
            shared
                .rejected_frames
                .fetch_add(rejected, Ordering::Relaxed);
        }
        if frames == 0 {
            self.table
                .counters
                .malformed
                .fetch_add(1, Ordering::Relaxed);
            return;
        }
        shared
            .last_seen_ns
            .store(self.table.now_ns(), Ordering::Relaxed);
        if rtt_us > 0 {
            shared.push_rtt(rtt_us);
            let r = f64::from(rtt_us);
            slot.rtt_ewma_us = if slot.rtt_ewma_us == 0.0 {
                r
            } else {
                0.9 * slot.rtt_ewma_us + 0.1 * r
            };
            if slot.srtt_us == 0.0 {
                slot.srtt_us = r;
                slot.rttvar_us = r / 2.0;
            } else {
                slot.rttvar_us = 0.75 * slot.rttvar_us + 0.25 * (slot.srtt_us - r).abs();
                slot.srtt_us = 0.875 * slot.srtt_us + 0.125 * r;
            }
        }
        for s in out.iter_mut().take(emitted) {
            let Some(mut sample) = s.take() else { continue };
            sample.sequence = slot.sequence;
            slot.sequence += 1;
            shared.replies.fetch_add(1, Ordering::Relaxed);
            if sample.has(sample_flags::HAS_QUATERNION) {
                for (k, c) in sample.quat_wxyz.iter().enumerate() {
                    shared.latest_wxyz[k].store(c.to_bits(), Ordering::Relaxed);
                }
                slot.latest = Some(Latest {
                    world_from_sensor: quat_from_wxyz_f32(sample.quat_wxyz),
                    at: now,
                });
            }
            if self.batch.push(sample).is_err() {
                // Full: publish what we have and start a new batch.
                Self::flush_batch(
                    &self.samples,
                    self.table,
                    &mut self.batch,
                    &mut self.batch_no,
                );
                let _ = self.batch.push(sample);
            }
        }
    }

    fn flush(&mut self) {
        Self::flush_batch(
            &self.samples,
            self.table,
            &mut self.batch,
            &mut self.batch_no,
        );
    }

    fn flush_batch(
        samples: &Publishing<NodeSamples>,
        table: &Table,
        batch: &mut NodeSamples,
        batch_no: &mut u64,
    ) {
        if batch.count == 0 {
            return;
        }
        batch.batch = *batch_no;
        batch.publish_time_ns = unix_ns();
        let count = u64::from(batch.count);
        match samples.send_with(|b| *b = *batch) {
            Ok(()) => {
                table
                    .counters
                    .published_samples
                    .fetch_add(count, Ordering::Relaxed);
            }
            Err(_) => {
                table
                    .counters
                    .publish_errors
                    .fetch_add(1, Ordering::Relaxed);
            }
        }
        *batch_no += 1;
        batch.clear();
    }

    /// Builds and publishes the skeleton, when a calibration is in force.
    fn publish_skeleton(&mut self) {
        let Some(cal) = &self.calibration else {
            return;
        };
        let now = Instant::now();
        let mut inputs: [SegmentInput; SEGMENT_COUNT] = [None; SEGMENT_COUNT];
        for s in self.slots.iter() {
            let (Some((seg, sensor_from_segment)), Some(latest), true) =
                (s.binding, s.latest, s.active)
            else {
                continue;
            };
            inputs[seg.index()] = Some((
                latest.world_from_sensor * sensor_from_segment,
                s.node_addr,
                now.duration_since(latest.at).as_micros() as u32,
            ));
        }
        let frame_no = self.frame_no;
        let result = self
            .skeleton
            .send_with(|f| skeleton::fill(f, cal, &inputs, frame_no, unix_ns()));
        self.frame_no += 1;
        let counter = if result.is_ok() {
            &self.table.counters.published_skeletons
        } else {
            &self.table.counters.publish_errors
        };
        counter.fetch_add(1, Ordering::Relaxed);
    }
}

/// The address of a slot, for logs outside the loop.
pub fn slot_addr(table: &Table, i: usize) -> SocketAddrV4 {
    table.slots[i].addr()
}
