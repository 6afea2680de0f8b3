//! `--channel wifi`: one shared radio medium for all virtual nodes, so that loopback behaves
//! like the paper's router (section 4: TP-Link TL-WR886N, nodes about 4 m away).
//!
//! Every query and every reply occupies the medium for `air_time_us` (preamble, MAC framing,
//! contention and the bytes at the PHY rate, lumped together). Two transmissions that overlap in
//! time collide and are both lost. A node takes `proc_delay_us ± proc_jitter_us` (uniform) from
//! the end of a query to the start of its reply (ESP-12S: UART read, UDP stack). Every packet
//! that does not collide is still lost with probability `loss` (fading, interference).
//!
//! Fitting (defaults, [`ChannelParams::wifi`]):
//! - `loss` is pinned by Figure 8a. Round robin at 1 ms never overlaps two exchanges, so every
//!   loss there is random: a query and its reply both arrive with `(1 - loss)^2`. 815 Hz
//!   received of 1000 Hz sent with one node gives `(1 - loss)^2 = 0.815`, `loss = 0.097`; the
//!   same predicts 1000 / 17 * 0.815 = 47.9 Hz with 17 nodes (paper: 49 Hz).
//! - `air_time_us` is pinned by Figure 8b. Seventeen nodes auto-sending at 40 Hz with random
//!   delays collide like ALOHA: a reply survives the other 16 nodes' replies with
//!   `(1 - 2 T f)^16` and random loss with `1 - loss`. 32 Hz received of 40 Hz sent gives
//!   `(1 - 2 T f)^16 = 0.8 / 0.903`, `T = 89 µs`.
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
    /// Time one packet (query or reply) occupies the medium, µs.
    pub air_time_us: f64,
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
            air_time_us: 89.0,
            loss: 0.097,
            proc_delay_us: 100.0,
            proc_jitter_us: 25.0,
        }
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

/// Sleeps until `t`: the kernel's sleep overshoots by tens of microseconds on a loaded
/// machine, a large error against 89 µs of air time, so the last 60 µs are spent yielding.
pub fn sleep_until(t: Instant) {
    const SPIN: Duration = Duration::from_micros(60);
    let now = Instant::now();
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

    fn air(&self) -> Duration {
        Duration::from_secs_f64(self.params.air_time_us.max(0.0) / 1e6)
    }

    /// A packet goes on the medium at `start` (which may lie a little in the future: a reply
    /// scheduled after the node's processing delay).
    pub fn begin(&self, start: Instant) -> Transmission {
        let tx = Tx {
            id: self.next_id.fetch_add(1, Ordering::Relaxed),
            start,
            end: start + self.air(),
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
        let a = m.begin(t0);
        let b = m.begin(t0 + Duration::from_micros(40));
        assert!(!m.finish(a));
        assert!(!m.finish(b));
        let c = m.begin(Instant::now() + Duration::from_micros(200));
        assert!(m.finish(c));
        assert_eq!(m.counters.collisions.load(Ordering::Relaxed), 2);
    }

    #[test]
    fn random_loss_has_the_configured_rate() {
        let m = Medium::new(
            ChannelParams {
                loss: 0.1,
                air_time_us: 0.0,
                ..ChannelParams::wifi()
            },
            2,
        );
        let mut ok = 0;
        for i in 0..5000 {
            let t = m.begin(Instant::now() - Duration::from_millis(100) + Duration::from_micros(i));
            if m.finish(t) {
                ok += 1;
            }
        }
        let rate = 1.0 - ok as f64 / 5000.0;
        assert!((rate - 0.1).abs() < 0.02, "{rate}");
    }
}
