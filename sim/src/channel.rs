//! `--channel wifi`: one shared radio medium for all virtual nodes, so that loopback behaves
//! like the paper's router (section 4: TP-Link TL-WR886N, nodes about 4 m away).
//!
//! Every query and every reply occupies the medium for its air time: a fixed `overhead_us`
//! (preamble and PLCP header, DIFS and backoff, SIFS and the MAC acknowledgement: what a packet
//! costs whatever its length) plus its bytes at the PHY rate, the UDP payload and
//! [`FRAMING_BYTES`] of headers (IPv4 20, UDP 8, 802.11 MAC 24, LLC/SNAP 8, FCS 4) at
//! `phy_mbps`. Two transmissions that overlap in time collide and are both lost. A node takes
//! `proc_delay_us ± proc_jitter_us` (uniform) from the end of a query to the start of its reply
//! (ESP-12S: UART read, UDP stack). Every packet that does not collide is still lost with
//! probability `loss` (fading, interference).
//!
//! Fitting (defaults, [`ChannelParams::wifi`]):
//! - `loss` is pinned by Figure 8a. Round robin at 1 ms never overlaps two exchanges, so every
//!   loss there is random: a query and its reply both arrive with `(1 - loss)^2`. 815 Hz
//!   received of 1000 Hz sent with one node gives `(1 - loss)^2 = 0.815`, `loss = 0.097`; the
//!   same predicts 1000 / 17 * 0.815 = 47.9 Hz with 17 nodes (paper: 49 Hz).
//! - The air time of the paper's packets is pinned by Figure 8b. Seventeen nodes auto-sending
//!   at 40 Hz with random delays collide like ALOHA: a reply survives the other 16 nodes'
//!   replies with `(1 - 2 T f)^16` and random loss with `1 - loss`. 32 Hz received of 40 Hz sent
//!   gives `(1 - 2 T f)^16 = 0.8 / 0.903`, `T = 89 µs` for a reply of one to three JY901 frames.
//! - How that splits into fixed and per-byte cost is not in the paper. The ESP8266 sends
//!   802.11g/n at up to 54 / 72 Mbit/s; at 54 Mbit/s (0.148 µs a byte) a 22-byte reply is 86
//!   bytes on the air, 12.7 µs, so `overhead_us = 76` keeps the fitted 89 µs for the paper's
//!   packets (a 1-byte query: 85 µs; a 33-byte reply: 90.5 µs) and charges a 1,200-byte ring
//!   reply what it would cost: 76 + 1,264 x 0.148 = 263 µs. 76 µs is also what the standard's
//!   timing gives without contention: DIFS 28 + PLCP 20 + SIFS 10 + an ACK at 24 Mbit/s ~ 20 µs.
//! - `proc_delay_us` is not pinned by Figure 8 beyond `T + d + T < 1 ms` (round robin never
//!   collides, as the paper's flat loss shows); 100 ± 25 µs is what an ESP8266 takes to answer
//!   a UDP datagram from its UART buffer.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Parameters of the shared medium.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelParams {
    /// Time every packet occupies the medium whatever its length, µs.
    pub overhead_us: f64,
    /// PHY rate, Mbit/s: each byte on the air costs `8 / phy_mbps` µs.
    pub phy_mbps: f64,
    /// Probability that a packet that did not collide is lost anyway.
    pub loss: f64,
    /// Mean time from the end of a query to the start of the reply, µs.
    pub proc_delay_us: f64,
    /// Half-width of the uniform jitter of the processing delay, µs.
    pub proc_jitter_us: f64,
}

impl ChannelParams {
    /// Fitted to the paper's Figure 8 (see the module documentation).
    pub fn wifi() -> ChannelParams {
        ChannelParams {
            overhead_us: 76.0,
            phy_mbps: 54.0,
            loss: 0.097,
            proc_delay_us: 100.0,
            proc_jitter_us: 25.0,
        }
    }
}

/// Header bytes every UDP datagram carries on the air: IPv4 20, UDP 8, 802.11 MAC header 24,
/// LLC/SNAP 8, FCS 4.
pub const FRAMING_BYTES: usize = 64;

impl ChannelParams {
    /// Air time of a datagram of `payload` bytes, µs.
    pub fn air_time_us(&self, payload: usize) -> f64 {
        let per_byte = if self.phy_mbps > 0.0 {
            8.0 / self.phy_mbps
        } else {
            0.0
        };
        self.overhead_us.max(0.0) + (payload + FRAMING_BYTES) as f64 * per_byte
    }
}

#[derive(Debug, Clone, Copy)]
struct Tx {
    id: u64,
    start: Instant,
    end: Instant,
}

/// A transmission in progress.
#[derive(Debug, Clone, Copy)]
pub struct Transmission(Tx);

impl Transmission {
    /// When its last bit leaves the air.
    pub fn end(&self) -> Instant {
        self.0.end
    }
}

/// What the medium did.
#[derive(Debug, Default)]
pub struct MediumCounters {
    pub transmissions: AtomicU64,
    pub collisions: AtomicU64,
    pub random_losses: AtomicU64,
}

/// The shared medium.
pub struct Medium {
    pub params: ChannelParams,
    log: Mutex<VecDeque<Tx>>,
    next_id: AtomicU64,
    rng: Mutex<ChaCha8Rng>,
    pub counters: MediumCounters,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

std::thread_local! {
    /// This thread runs under real-time scheduling: the kernel wakes it on time.
    static REALTIME: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// The calling thread asks for real-time scheduling (a virtual node on the channel model: its
/// timing is the model's, not the machine's load); true if granted.
pub fn realtime_thread() -> bool {
    use flextrack_app::realtime;
    let granted = matches!(
        realtime::request(realtime::EMULATED_NODE_PRIORITY),
        realtime::Outcome::Granted
    );
    REALTIME.with(|r| r.set(granted));
    granted
}

/// Sleeps until `t`: an ordinary thread's sleep overshoots by tens of microseconds on a loaded
/// machine, a large error against 89 µs of air time, so its last 60 µs are spent yielding; a
/// real-time thread just sleeps.
pub fn sleep_until(t: Instant) {
    const SPIN: Duration = Duration::from_micros(60);
    let now = Instant::now();
    if REALTIME.with(|r| r.get()) {
        if t > now {
            std::thread::sleep(t - now);
        }
        return;
    }
    if t > now + SPIN {
        std::thread::sleep(t - now - SPIN);
    }
    while Instant::now() < t {
        std::thread::yield_now();
    }
}

impl Medium {
    pub fn new(params: ChannelParams, seed: u64) -> Medium {
        Medium {
            params,
            log: Mutex::new(VecDeque::new()),
            next_id: AtomicU64::new(1),
            rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed ^ 0xC4A7_7E11)),
            counters: MediumCounters::default(),
        }
    }

    fn air(&self, len: usize) -> Duration {
        Duration::from_secs_f64(self.params.air_time_us(len) / 1e6)
    }

    /// A packet of `len` bytes (UDP payload) goes on the medium at `start` (which may lie a
    /// little in the future: a reply scheduled after the node's processing delay).
    pub fn begin(&self, start: Instant, len: usize) -> Transmission {
        let tx = Tx {
            id: self.next_id.fetch_add(1, Ordering::Relaxed),
            start,
            end: start + self.air(len),
        };
        let mut log = lock(&self.log);
        // Forget transmissions long over.
        while log
            .front()
            .is_some_and(|t| start.saturating_duration_since(t.end) > Duration::from_millis(50))
        {
            log.pop_front();
        }
        log.push_back(tx);
        self.counters.transmissions.fetch_add(1, Ordering::Relaxed);
        Transmission(tx)
    }

    /// Waits until the packet has been on air for its whole air time; true if it got through.
    pub fn finish(&self, t: Transmission) -> bool {
        sleep_until(t.0.end);
        let collided = lock(&self.log)
            .iter()
            .any(|o| o.id != t.0.id && o.start < t.0.end && t.0.start < o.end);
        if collided {
            self.counters.collisions.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        if lock(&self.rng).random::<f64>() < self.params.loss {
            self.counters.random_losses.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        true
    }

    /// A processing delay drawn from the parameters.
    pub fn processing_delay(&self) -> Duration {
        let j = self.params.proc_jitter_us.max(0.0);
        let d = self.params.proc_delay_us
            + if j > 0.0 {
                lock(&self.rng).random_range(-j..=j)
            } else {
                0.0
            };
        Duration::from_secs_f64(d.max(0.0) / 1e6)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlapping_packets_collide_and_separate_ones_do_not() {
        let m = Medium::new(
            ChannelParams {
                loss: 0.0,
                ..ChannelParams::wifi()
            },
            1,
        );
        let t0 = Instant::now();
        let a = m.begin(t0, 11);
        let b = m.begin(t0 + Duration::from_micros(40), 11);
        assert!(!m.finish(a));
        assert!(!m.finish(b));
        let c = m.begin(Instant::now() + Duration::from_micros(200), 11);
        assert!(m.finish(c));
        assert_eq!(m.counters.collisions.load(Ordering::Relaxed), 2);
        // A long reply stays on the air longer: one 150 µs after its start still collides.
        let d = m.begin(Instant::now() + Duration::from_micros(300), 1200);
        let e = m.begin(Instant::now() + Duration::from_micros(450), 1);
        assert!(!m.finish(d));
        assert!(!m.finish(e));
    }

    #[test]
    fn air_time_is_overhead_plus_bytes_and_keeps_the_fitted_89_us() {
        let p = ChannelParams::wifi();
        for payload in [11, 22, 33] {
            let t = p.air_time_us(payload);
            assert!((t - 89.0).abs() < 3.0, "{payload} bytes: {t} µs");
        }
        let long = p.air_time_us(1200);
        assert!((long - (76.0 + 1264.0 * 8.0 / 54.0)).abs() < 1e-9);
    }

    #[test]
    fn random_loss_has_the_configured_rate() {
        let m = Medium::new(
            ChannelParams {
                loss: 0.1,
                overhead_us: 0.0,
                phy_mbps: 0.0,
                ..ChannelParams::wifi()
            },
            2,
        );
        let mut ok = 0;
        for i in 0..5000 {
            let t = m.begin(
                Instant::now() - Duration::from_millis(100) + Duration::from_micros(i),
                1,
            );
            if m.finish(t) {
                ok += 1;
            }
        }
        let rate = 1.0 - ok as f64 / 5000.0;
        assert!((rate - 0.1).abs() < 0.02, "{rate}");
    }
}
