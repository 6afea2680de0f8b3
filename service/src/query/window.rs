//! The adaptive strategy's window: how many queries may be on the air at once, measured
//! rather than configured; and the per-node schedule and timeout rules of the windowed loops.

use flextrack_shared::payload::MAX_NODES;
use std::time::{Duration, Instant};

/// The adaptive strategy's window: epochs of `EPOCH` at windows 1, 2, 4, ... and finally
/// every active node (what in-flight does), then the best, checked every `CHECK` and measured
/// again around it on a drop or after `HOLD`. No allocation: a fixed array of candidates.
pub(super) struct Window {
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
    pub(super) fn new(adaptive: bool) -> Window {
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

    pub(super) fn success(&mut self) {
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
    pub(super) fn current(&mut self, now: Instant, nodes: usize, lossless: bool) -> usize {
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
pub(super) fn next_due(due: Option<Instant>, sent: Instant, gap: Duration) -> Instant {
    (due.unwrap_or(sent) + gap).max(sent + gap / 2)
}

/// True when `run` losses in a row are less likely than 1% for exchanges lost with
/// probability `loss`.
pub(super) fn unlikely_run(loss: f64, run: u32) -> bool {
    run > 0 && f64::from(run) * loss.clamp(1e-3, 0.999).ln() < 0.01f64.ln()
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
