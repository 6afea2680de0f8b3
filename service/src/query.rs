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

/// The adaptive strategy's window: epochs of `EPOCH` at windows 1, 2, 4, ... and finally
/// every active node (what in-flight does), then the best, checked every `CHECK` and measured
/// again around it on a drop or after `HOLD`. No allocation: a fixed array of candidates.
struct Window {
    adaptive: bool,
    /// Index of the candidate being measured, or `None` when holding the best.
    measuring: Option<usize>,
    /// First and last candidate of the current measurement: the first measurement tries them
    /// all, the later ones only the neighbours of the best.
    first: usize,
    last: usize,
    epoch_start: Instant,
    successes: u64,
    rates: [f64; CANDIDATES],
    best: usize,
    /// Active nodes when the last measurement started: a change starts a new one.
    nodes: usize,
    /// How long the best has been held since it was measured.
    held: Duration,
}

/// Candidates 1, 2, 4, 8, 16 and 32 (= `MAX_NODES`) queries on the air.
const CANDIDATES: usize = MAX_NODES.trailing_zeros() as usize + 1;
const EPOCH: Duration = Duration::from_millis(200);
/// While holding, the rate is checked over this span (longer than an epoch: less noise).
const CHECK: Duration = Duration::from_secs(1);
const HOLD: Duration = Duration::from_secs(20);
/// While holding, a `CHECK` span below this fraction of the best window's measured rate
/// starts a new measurement.
const DROP: f64 = 0.9;
/// Windows whose rates differ by less than this fraction count as equally good.
const TIE: f64 = 0.02;
/// The same where no exchange is lost: differences of a few percent there are the machine's
/// load during the epochs, and a larger window is never worse for the medium.
const TIE_LOSSLESS: f64 = 0.06;

/// Candidate `k`'s window for `nodes` active nodes: 2^k, the last one all the nodes.
fn candidate_window(k: usize, nodes: usize) -> usize {
    (1usize << k).min(nodes.max(1))
}

/// Index of the last useful candidate for `nodes` nodes: the first that puts all on the air.
fn last_candidate(nodes: usize) -> usize {
    (nodes
        .clamp(1, MAX_NODES)
        .next_power_of_two()
        .trailing_zeros() as usize)
        .min(CANDIDATES - 1)
}

impl Window {
    fn new(adaptive: bool) -> Window {
        Window {
            adaptive,
            measuring: adaptive.then_some(0),
            epoch_start: Instant::now(),
            successes: 0,
            rates: [0.0; CANDIDATES],
            best: 0,
            nodes: 0,
            first: 0,
            last: 0,
            held: Duration::ZERO,
        }
    }

    fn success(&mut self) {
        self.successes += 1;
    }

    /// Ends a measurement whose last candidate was `top`: among the windows measured this time
    /// whose rates are within `TIE` (`TIE_LOSSLESS`; the measurement's noise) of the best rate, the smallest
    /// where exchanges get lost, the largest where none do. On a medium that loses exchanges
    /// more queries on the air risk collisions once the node schedules drift, so fewer is
    /// safe; on one that loses none (a switched network), more queries on the air cost
    /// nothing and leave headroom when the machine gets busier (fewer wake-ups per reply).
    fn choose(&mut self, top: usize, lossless: bool) {
        let max = self.rates[self.first..=top]
            .iter()
            .copied()
            .fold(0.0, f64::max);
        let tie = if lossless { TIE_LOSSLESS } else { TIE };
        let good = |c: &usize| self.rates[*c] >= (1.0 - tie) * max;
        let best = if lossless {
            (self.first..=top).rev().find(good)
        } else {
            (self.first..=top).find(good)
        };
        self.best = best.unwrap_or(self.first);
        self.measuring = None;
        self.held = Duration::ZERO;
    }

    /// The window to use now for `nodes` active nodes; `lossless` when the channel has lost
    /// (almost) no exchange lately.
    fn current(&mut self, now: Instant, nodes: usize, lossless: bool) -> usize {
        if !self.adaptive {
            return 1;
        }
        if nodes != self.nodes {
            // The table changed: what was best may not be any more.
            self.nodes = nodes;
            self.measuring = Some(0);
            self.first = 0;
            self.last = last_candidate(nodes);
            self.rates = [0.0; CANDIDATES];
            self.successes = 0;
            self.epoch_start = now;
        }
        let elapsed = now.duration_since(self.epoch_start);
        let secs = elapsed.as_secs_f64();
        match self.measuring {
            Some(k) => {
                let best_so_far = self.rates[self.first..k]
                    .iter()
                    .copied()
                    .fold(0.0, f64::max);
                // A candidate at less than half the best rate so far a quarter into its epoch
                // is abandoned at once: on a shared medium a too-large window is very much
                // worse, and every moment spent measuring it is lost.
                let hopeless =
                    elapsed >= EPOCH / 4 && (self.successes as f64) < 0.5 * best_so_far * secs;
                if elapsed >= EPOCH || hopeless {
                    self.rates[k] = self.successes as f64 / secs;
                    self.successes = 0;
                    self.epoch_start = now;
                    // A window clearly worse than a smaller one: larger ones will be worse
                    // still.
                    let worse = self.rates[k] < 0.8 * best_so_far;
                    // A measurement around the best that finds its top window clearly better
                    // goes on upwards.
                    if k == self.last
                        && k > self.first
                        && k < last_candidate(nodes)
                        && self.rates[k] > (1.0 + TIE) * best_so_far
                    {
                        self.last += 1;
                    }
                    if k < self.last && !worse {
                        self.measuring = Some(k + 1);
                    } else {
                        self.choose(k, lossless);
                    }
                }
            }
            None if elapsed >= CHECK => {
                // Holding: the rate over `CHECK` is compared with what the best window
                // measured. A rate clearly below it (the channel got worse, or the machine
                // busier) and, in any case, every `HOLD`: measure again around the best only,
                // the far windows are known to be worse.
                let rate = self.successes as f64 / secs;
                self.successes = 0;
                self.epoch_start = now;
                self.held += elapsed;
                if rate < DROP * self.rates[self.best] || self.held >= HOLD {
                    self.held = Duration::ZERO;
                    self.first = self.best.saturating_sub(1);
                    self.last = (self.best + 1).min(last_candidate(nodes));
                    self.measuring = Some(self.first);
                }
            }
            None => {}
        }
        candidate_window(self.measuring.unwrap_or(self.best), nodes)
    }
}

/// The per-node schedule of the windowed loops: the query due at `due` went out at `sent`;
/// the next is due one `gap` after `due` (so a loop that wakes late does not lower the rate),
/// but never sooner than half a gap after `sent`.
fn next_due(due: Option<Instant>, sent: Instant, gap: Duration) -> Instant {
    (due.unwrap_or(sent) + gap).max(sent + gap / 2)
}

/// True when `run` losses in a row are less likely than 1% for exchanges lost with
/// probability `loss`.
fn unlikely_run(loss: f64, run: u32) -> bool {
    run > 0 && f64::from(run) * loss.clamp(1e-3, 0.999).ln() < 0.01f64.ln()
}

/// Listeners of the node samples are woken at most this often (and at every publishing tick).
const NOTIFY_EVERY: Duration = Duration::from_micros(200);

/// Queries per update of the exchange-loss estimate.
const LOSS_BLOCK: u64 = 128;

/// Windowed loops: the longest a received sample waits before it is published.
const FLUSH_AFTER: Duration = Duration::from_micros(50);

/// How long a probe of an address that may hold no node occupies the schedule, at most.
const PROBE_TIMEOUT: Duration = Duration::from_millis(2);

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
    /// timeout (smoothed round-trip time plus two deviations) expires: no two exchanges ever
    /// overlap on a shared radio medium, and no time is wasted waiting for a fixed tick.
    Sequential,
    /// Like sequential, with a window of queries on the air that the loop sizes itself: it
    /// measures the reply rate of windows 1, 2, 4, ... up to all the nodes for 0.2 s each
    /// (abandoning a window at once when it is far worse), keeps the best, and measures the
    /// best's neighbours again every 20 s or as soon as the rate falls 10% below what it
    /// measured. On a shared radio one query at a time wins (overlapping exchanges collide);
    /// on a wired or switched network many at a time do. Each node is asked on an absolute
    /// schedule of one query per `--min-query-gap`.
    Adaptive,
}

impl Strategy {
    pub fn id(self) -> u32 {
        match self {
            Strategy::RoundRobin => 0,
            Strategy::InFlight => 1,
            Strategy::Passive => 2,
            Strategy::Sequential => 3,
            Strategy::Adaptive => 4,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Strategy::RoundRobin => "round-robin",
            Strategy::InFlight => "in-flight",
            Strategy::Passive => "passive",
            Strategy::Sequential => "sequential",
            Strategy::Adaptive => "adaptive",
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
    /// Windowed loops: when the node may be asked next, on an absolute schedule
    /// (`due += min_query_gap`), so that a loop that wakes a little late does not lower the
    /// node's rate below one query per gap; never sooner than half a gap after the last query.
    due: Option<Instant>,
    decoder: Decoder,
    latest: Option<Latest>,
    /// Smoothed round-trip time and its mean deviation (Jacobson/Karels), µs; 0 before the
    /// first reply.
    srtt_us: f64,
    rttvar_us: f64,
    /// Windowed loops: this slot's queries that timed out since its last reply.
    timeouts_in_row: u32,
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
            due: None,
            decoder: Decoder::new(),
            latest: None,
            srtt_us: 0.0,
            rttvar_us: 0.0,
            timeouts_in_row: 0,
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
    /// Sequential: the probe on the air (packed address, deadline).
    probe: Option<(u64, Instant)>,
    /// Queries sent and replies to them received (late ones too), since start.
    asked: u64,
    answered: u64,
    /// Fraction of exchanges that never got a reply: `loss_mark` holds `asked` and
    /// `answered` when it was last updated (every `LOSS_BLOCK` queries).
    exchange_loss: f64,
    loss_mark: (u64, u64),
    /// When the node-sample listeners were last woken.
    last_notify: Instant,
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
            probe: None,
            asked: 0,
            answered: 0,
            exchange_loss: 0.5,
            loss_mark: (0, 0),
            last_notify: Instant::now(),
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
            Strategy::Sequential => self.run_windowed(stop, false),
            Strategy::Adaptive => self.run_windowed(stop, true),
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
            let tick = next;
            next += period;
            let now = Instant::now();
            if now > next + period * 10 {
                // Far behind (the machine stalled): start again from now instead of bursting.
                next = now + period;
            }
            // Detection's probes go out in the middle of a tick, when the tick's own exchange
            // is over: on a shared radio medium they would otherwise collide with it.
            if let Some(p) = self.table.probes.pop() {
                self.receive_until(tick + period / 2, true);
                let _ = self
                    .socket
                    .send_to(&[0u8], SocketAddr::V4(table::unpack(p)));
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
                self.publish_tick(&mut next_publish, period);
            }
        }
    }

    fn run_passive(&mut self, stop: &AtomicBool) {
        let period = self.cfg.interval;
        let mut next = Instant::now() + period;
        while !stop.load(Ordering::Relaxed) {
            self.poll_control();
            self.receive_until(next, false);
            self.publish_tick(&mut next, period);
        }
    }

    /// Sequential and adaptive: at most `window` queries on the air (sequential: always one);
    /// a slot is asked again the moment its reply arrives or its adaptive timeout (smoothed
    /// round trip plus two deviations) expires, and its next due time (one gap after the
    /// last due time) has come.
    fn run_windowed(&mut self, stop: &AtomicBool, adaptive: bool) {
        let period = self.cfg.interval;
        let mut next_publish = Instant::now() + period;
        let mut cursor = 0usize;
        // Slot -> deadline of its query on the air.
        let mut deadline: [Option<Instant>; MAX_NODES] = [None; MAX_NODES];
        let mut window = Window::new(adaptive);
        // When the oldest sample of the batch was first seen.
        let mut batch_since: Option<Instant> = None;
        while !stop.load(Ordering::Relaxed) {
            self.poll_control();
            let now = Instant::now();
            let mut in_flight = 0usize;
            for (i, d) in deadline.iter_mut().enumerate() {
                if let Some(t) = *d {
                    if self.slots[i].sent_at.is_none() {
                        // Answered.
                        window.success();
                        self.slots[i].timeouts_in_row = 0;
                        *d = None;
                    } else if !self.slots[i].active {
                        *d = None;
                    } else if now >= t {
                        self.slots[i].timeouts_in_row += 1;
                        *d = None;
                    } else {
                        in_flight += 1;
                    }
                }
            }
            if let Some((_, t)) = self.probe {
                if now >= t {
                    self.probe = None;
                } else {
                    in_flight += 1;
                }
            }
            self.update_loss();
            let w = window.current(now, self.active_count(), self.exchange_loss < 0.01);
            self.table
                .counters
                .query_window
                .store(w as u64, Ordering::Relaxed);
            let mut wake = next_publish;
            // Detection's probes take turns with the queries.
            if in_flight < w
                && self.probe.is_none()
                && let Some(p) = self.table.probes.pop()
            {
                let _ = self
                    .socket
                    .send_to(&[0u8], SocketAddr::V4(table::unpack(p)));
                self.probe = Some((p, Instant::now() + self.probe_timeout()));
                in_flight += 1;
            }
            // Fill the window with the next nodes in table order that may be asked again.
            let mut earliest_gap: Option<Instant> = None;
            let mut step = 0;
            while in_flight < w && step < MAX_NODES {
                let i = (cursor + step) % MAX_NODES;
                step += 1;
                if !self.slots[i].active || deadline[i].is_some() {
                    continue;
                }
                let ready = self.slots[i].due.unwrap_or(now);
                if ready > now {
                    earliest_gap = Some(earliest_gap.map_or(ready, |e: Instant| e.min(ready)));
                    continue;
                }
                self.query(i);
                if let Some(sent) = self.slots[i].last_query {
                    let s = &mut self.slots[i];
                    s.due = Some(next_due(s.due, sent, self.cfg.min_query_gap));
                }
                deadline[i] = Some(Instant::now() + self.sequential_timeout(i));
                in_flight += 1;
                cursor = i + 1;
                step = 0;
            }
            if in_flight < w
                && let Some(e) = earliest_gap
            {
                wake = wake.min(e);
            }
            for t in deadline.iter().flatten() {
                wake = wake.min(*t);
            }
            if let Some((_, t)) = self.probe {
                wake = wake.min(t);
            }
            // Publishing happens while the queries just sent are on the air, not between a
            // reply and the next query. Samples wait at most `FLUSH_AFTER` in the batch, and
            // go out at once when the loop is about to wait longer than that (a shared radio:
            // the next reply is hundreds of microseconds away); when replies come back to back
            // (loopback, many nodes) they are published in batches, which costs less CPU.
            // The statistics tick and the skeleton: once per interval.
            let now = Instant::now();
            if now >= next_publish {
                self.publish_tick(&mut next_publish, period);
                batch_since = None;
                wake = wake.min(next_publish);
            } else if self.batch.count > 0 {
                let since = *batch_since.get_or_insert(now);
                if now >= since + FLUSH_AFTER || wake.saturating_duration_since(now) >= FLUSH_AFTER
                {
                    self.flush();
                    batch_since = None;
                } else {
                    wake = wake.min(since + FLUSH_AFTER);
                }
            }
            self.receive_one_until(wake);
        }
    }

    /// The publishing tick of the in-flight, windowed and passive loops: period statistics,
    /// the batch of samples, the skeleton; the next tick an absolute deadline.
    fn publish_tick(&mut self, next_publish: &mut Instant, period: Duration) {
        self.record_tick();
        *next_publish += period;
        if Instant::now() > *next_publish + period * 10 {
            *next_publish = Instant::now() + period;
        }
        self.flush_with(true);
        self.publish_skeleton();
    }

    /// Every `LOSS_BLOCK` queries: the fraction of them that got no reply, smoothed.
    fn update_loss(&mut self) {
        let (asked, answered) = self.loss_mark;
        let n = self.asked - asked;
        if n >= LOSS_BLOCK {
            let got = self.answered.saturating_sub(answered).min(n);
            let lost = 1.0 - got as f64 / n as f64;
            self.exchange_loss = 0.5 * self.exchange_loss + 0.5 * lost;
            self.loss_mark = (self.asked, self.answered);
        }
    }

    fn active_count(&self) -> usize {
        self.slots.iter().filter(|s| s.active).count()
    }

    /// A probe waits twice the slowest node's smoothed round trip (what a node would need), at
    /// least 300 µs and at most `PROBE_TIMEOUT`.
    fn probe_timeout(&self) -> Duration {
        let slowest = self
            .slots
            .iter()
            .filter(|s| s.active)
            .map(|s| s.srtt_us)
            .fold(0.0, f64::max);
        if slowest == 0.0 {
            return PROBE_TIMEOUT;
        }
        Duration::from_micros((2.0 * slowest).clamp(300.0, PROBE_TIMEOUT.as_micros() as f64) as u64)
    }

    /// Sequential and adaptive: how long to wait for slot `i`'s reply: the smoothed round trip
    /// plus two mean deviations. Every lost exchange costs this much, so it is kept tight
    /// (TCP's four deviations measured 3-10% slower on the Wi-Fi models); a reply that comes
    /// later is still taken. But only replies that come in time correct the estimate: a node
    /// that became slower than its timeout would never be heard again. So when a slot has
    /// timed out more often in a row than the channel's loss would explain (chance below 1%),
    /// its timeout is doubled until it answers (Karn's backoff, only where it is needed).
    fn sequential_timeout(&self, i: usize) -> Duration {
        let s = &self.slots[i];
        if s.srtt_us == 0.0 {
            return self.cfg.reply_timeout;
        }
        let mut us = s.srtt_us + 2.0 * s.rttvar_us;
        if unlikely_run(self.exchange_loss, s.timeouts_in_row) {
            us *= 2.0;
        }
        Duration::from_micros(us.clamp(50.0, 20_000.0) as u64)
    }

    /// In-flight: three smoothed round trips, at least `--reply-timeout`.
    fn reply_timeout(&self, i: usize) -> Duration {
        let adaptive = Duration::from_micros((3.0 * self.slots[i].srtt_us) as u64);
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
            self.asked += 1;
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
                    local.due = None;
                    local.decoder.reset();
                    local.latest = None;
                    local.srtt_us = 0.0;
                    local.rttvar_us = 0.0;
                    local.timeouts_in_row = 0;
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
            if self.probe.is_some_and(|p| p.0 == packed) {
                self.probe = None;
            }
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
        let sent = self.slots[i].sent_at.take();
        if sent.is_some() {
            self.answered += 1;
        }
        let rtt_us = sent.map_or(0, |t| now.duration_since(t).as_micros() as u32);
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
                    &mut self.last_notify,
                    false,
                );
                let _ = self.batch.push(sample);
            }
        }
    }

    /// Publishes the batch; listeners are woken at most every `NOTIFY_EVERY`.
    fn flush(&mut self) {
        self.flush_with(false);
    }

    /// Publishes the batch; with `force` (the publishing tick) the listeners are woken too.
    fn flush_with(&mut self, force: bool) {
        Self::flush_batch(
            &self.samples,
            self.table,
            &mut self.batch,
            &mut self.batch_no,
            &mut self.last_notify,
            force,
        );
    }

    /// Publishes `batch`. Waking the listeners is a system call and a context switch for each
    /// subscriber that waits, so when batches go out back to back (tens of thousands a
    /// second) they are woken at most every `NOTIFY_EVERY`, and at every publishing tick
    /// (`force`): a woken subscriber takes every batch waiting for it.
    fn flush_batch(
        samples: &Publishing<NodeSamples>,
        table: &Table,
        batch: &mut NodeSamples,
        batch_no: &mut u64,
        last_notify: &mut Instant,
        force: bool,
    ) {
        let now = Instant::now();
        let notify = force || now >= *last_notify + NOTIFY_EVERY;
        if notify {
            *last_notify = now;
        }
        if batch.count == 0 {
            if notify {
                samples.notify();
            }
            return;
        }
        batch.batch = *batch_no;
        batch.publish_time_ns = unix_ns();
        let count = u64::from(batch.count);
        match samples.send_with_notify(|b| *b = *batch, notify) {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_end_with_every_node_on_the_air() {
        let windows = |n: usize| -> Vec<usize> {
            (0..=last_candidate(n))
                .map(|k| candidate_window(k, n))
                .collect()
        };
        assert_eq!(windows(1), [1]);
        assert_eq!(windows(2), [1, 2]);
        assert_eq!(windows(6), [1, 2, 4, 6]);
        assert_eq!(windows(17), [1, 2, 4, 8, 16, 17]);
        assert_eq!(windows(32), [1, 2, 4, 8, 16, 32]);
        assert_eq!(windows(0), [1]);
    }

    #[test]
    fn each_node_is_asked_once_per_gap_on_average_and_never_twice_in_half_a_gap() {
        let gap = Duration::from_millis(1);
        let t0 = Instant::now();
        // Every query 50 µs late: still one per millisecond.
        let mut due = None;
        let mut sent = t0;
        for k in 0..1000u32 {
            let next = next_due(due, sent, gap);
            due = Some(next);
            sent = next + Duration::from_micros(50);
            assert_eq!(next, t0 + gap * (k + 1));
        }
        // Very late (the window was busy): the schedule restarts half a gap after the query.
        let late = t0 + Duration::from_millis(10);
        assert_eq!(next_due(Some(t0), late, gap), late + gap / 2);
        // First query: one gap later.
        assert_eq!(next_due(None, t0, gap), t0 + gap);
    }

    #[test]
    fn a_run_of_timeouts_is_unlikely_only_beyond_what_the_loss_explains() {
        // Wi-Fi model: about 19% of exchanges lost; 0.19^3 < 1%.
        assert!(!unlikely_run(0.19, 2));
        assert!(unlikely_run(0.19, 3));
        // Degraded channel: half lost; 0.51^7 < 1% < 0.51^6.
        assert!(!unlikely_run(0.51, 6));
        assert!(unlikely_run(0.51, 7));
        assert!(!unlikely_run(0.0, 0));
        assert!(unlikely_run(0.0, 1));
    }

    /// Runs the window against a channel whose reply rate for window `w` at simulated time
    /// `t` (s) is `rate(w, t)`, in 100 µs steps; returns the window used at each millisecond.
    fn drive(
        rate: impl Fn(usize, f64) -> f64,
        nodes: usize,
        lossless: bool,
        seconds: f64,
    ) -> Vec<usize> {
        let t0 = Instant::now();
        let mut window = Window::new(true);
        let mut credit = 0.0;
        let mut used = Vec::new();
        let steps = (seconds * 1e4) as usize;
        for step in 0..steps {
            let t = step as f64 * 1e-4;
            let w = window.current(t0 + Duration::from_secs_f64(t), nodes, lossless);
            credit += rate(w, t) * 1e-4;
            while credit >= 1.0 {
                window.success();
                credit -= 1.0;
            }
            if step % 10 == 0 {
                used.push(w);
            }
        }
        used
    }

    #[test]
    fn a_shared_medium_gets_one_query_at_a_time_and_bad_windows_are_left_quickly() {
        // Radio: overlapping exchanges collide.
        let used = drive(|w, _| if w == 1 { 2300.0 } else { 300.0 }, 17, false, 3.0);
        assert_eq!(*used.last().unwrap(), 1);
        // Larger windows are tried for a quarter epoch at most, then never again.
        let large = used.iter().filter(|&&w| w > 1).count();
        assert!(large <= EPOCH.as_millis() as usize / 4 + 1, "{large} ms");
    }

    #[test]
    fn a_lossy_flat_medium_keeps_the_smallest_window_until_it_stops_keeping_up() {
        // 32 nodes: every window reaches 26000/s (a fifth of the exchanges lost), until at
        // 2 s one query at a time manages only 21000/s. A measurement around the best
        // follows, and climbs while the top window is clearly better.
        let rate = |w: usize, t: f64| match w {
            1 if t > 2.0 => 21_000.0,
            2 if t > 2.0 => 23_000.0,
            _ => 26_000.0,
        };
        let used = drive(rate, 32, false, 6.0);
        assert_eq!(used[1900], 1);
        assert_eq!(*used.last().unwrap(), 4);
    }

    #[test]
    fn a_lossless_medium_gets_the_largest_window_that_is_as_good() {
        let used = drive(|_, _| 32_000.0, 32, true, 3.0);
        assert_eq!(*used.last().unwrap(), 32);
        let used = drive(
            |w, _| if w > 8 { 30_000.0 } else { 32_000.0 },
            32,
            true,
            3.0,
        );
        assert_eq!(*used.last().unwrap(), 8);
    }

    #[test]
    fn a_new_node_count_starts_a_new_measurement() {
        let t0 = Instant::now();
        let mut window = Window::new(true);
        // Hold window 1 after measuring a flat curve.
        let mut t = t0;
        for _ in 0..20_000 {
            window.current(t, 4, false);
            window.success();
            t += Duration::from_micros(100);
        }
        assert!(window.measuring.is_none());
        window.current(t, 5, false);
        assert_eq!(window.measuring, Some(0));
        assert_eq!(window.last, last_candidate(5));
    }

    #[test]
    fn sequential_never_opens_the_window() {
        let mut window = Window::new(false);
        assert_eq!(window.current(Instant::now(), 32, true), 1);
    }
}
