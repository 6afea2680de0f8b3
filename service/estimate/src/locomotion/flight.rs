//! Flights: the take-off velocity from the pelvis history and its specific force, the
//! ballistic pelvis, landing.

use super::*;
use flextrack_shared::math::GRAVITY;
use nalgebra::{Matrix3, Vector3};

impl RootEstimator {
    pub(crate) fn push_history(&mut self, now: f64) {
        if self.history_len > 0 {
            let last = (self.history_head + HISTORY - 1) % HISTORY;
            if self.history[last].0 >= now {
                self.history[last] = (now, self.pelvis);
                return;
            }
        }
        self.history[self.history_head] = (now, self.pelvis);
        self.history_head = (self.history_head + 1) % HISTORY;
        self.history_len = (self.history_len + 1).min(HISTORY);
    }

    /// The pelvis velocity at `now` from a least-squares quadratic of its last positions (linear
    /// with few samples; the smoothed velocity with fewer).
    pub(crate) fn takeoff_velocity(&self, now: f64) -> Vector3<f64> {
        let window = self.cfg.takeoff_window_s.max(1e-3);
        // Normal equations of x(τ) = c0 + c1 τ + c2 τ², τ = t - now (scaled by the window).
        let mut m = Matrix3::<f64>::zeros();
        let mut b = [Vector3::zeros(); 3];
        let mut n = 0;
        for k in 0..self.history_len {
            let (t, p) = self.history[(self.history_head + HISTORY - 1 - k) % HISTORY];
            let tau = (t - now) / window;
            if tau < -1.0 - 1e-9 {
                break;
            }
            let basis = [1.0, tau, tau * tau];
            for r in 0..3 {
                for c in 0..3 {
                    m[(r, c)] += basis[r] * basis[c];
                }
                b[r] += p.coords * basis[r];
            }
            n += 1;
        }
        let quadratic = if n >= 3 {
            m.try_inverse()
                .map(|inv| (b[0] * inv[(1, 0)] + b[1] * inv[(1, 1)] + b[2] * inv[(1, 2)]) / window)
        } else {
            None
        };
        let v = quadratic.or_else(|| {
            let (s0, s1, s2) = (m[(0, 0)], m[(0, 1)], m[(1, 1)]);
            let det = s0 * s2 - s1 * s1;
            (n >= 2 && det.abs() > 1e-12).then(|| (b[1] * s0 - b[0] * s1) / (det * window))
        });
        v.filter(|v| v.iter().all(|c| c.is_finite()))
            .unwrap_or(self.velocity)
    }

    /// A frame in flight.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn fly(
        &mut self,
        sole: &[Sole; 2],
        whole: [bool; 2],
        force: &SpecificForce,
        support: Option<bool>,
        now: f64,
        step: f64,
        gap: bool,
    ) {
        let cfg = self.cfg;
        let Some(mut fl) = self.flight else {
            return;
        };
        let measured = force
            .pelvis
            .filter(|f| f.iter().all(|c| c.is_finite()) && f.norm() < cfg.free_fall_exit);
        let acc = Vector3::new(0.0, 0.0, -GRAVITY) + measured.unwrap_or_else(Vector3::zeros);
        fl.position += fl.velocity * step + acc * (0.5 * step * step);
        fl.velocity += acc * step;
        self.pelvis = fl.position;
        self.flight = Some(fl);

        if support == Some(true) {
            self.supported_since.get_or_insert(now);
        } else {
            self.supported_since = None;
        }
        let depth = self.floor_z - (self.pelvis.z + trusted_lowest(sole, whole));
        let aloft = now - fl.start;
        let held_long = fl.held.is_some_and(|h| now - h > cfg.flight_held_s);
        if gap || aloft > cfg.flight_max_s || held_long {
            self.shift_up(depth.max(0.0));
            self.land(sole, now, true);
        } else if depth >= 0.0 && support == Some(false) && aloft > cfg.flight_confirm_s {
            // A foot reached the floor while the body still falls freely: the flight was lower
            // than the estimate; it goes on (for a while), the feet no lower than the floor.
            self.shift_up(depth);
            fl.position = self.pelvis;
            fl.held.get_or_insert(now);
            self.flight = Some(fl);
        } else if depth >= 0.0 && (fl.velocity.z <= 0.0 || aloft > cfg.flight_confirm_s) {
            // A foot reached the floor: it lands there.
            self.shift_up(depth);
            self.land(sole, now, false);
        } else if let Some(since) = self.supported_since {
            // Supported again: a short flight was none (the feet stay where they are); a real
            // one lands where the feet are, drawn down to the floor quickly.
            if aloft < cfg.flight_confirm_s || now - since >= 0.01 || self.impact(force) {
                self.land(sole, now, aloft >= cfg.flight_confirm_s);
            }
        }
    }

    /// Ends a flight: the lowest foot (and the other if it is as low) in contact where they are.
    fn land(&mut self, sole: &[Sole; 2], now: f64, pull_fast: bool) {
        self.flight = None;
        self.landed_at = now;
        self.supported_since = None;
        let lo = sole[0].lowest_z().min(sole[1].lowest_z());
        let lowest = usize::from(sole[1].lowest_z() < sole[0].lowest_z());
        for (i, (foot, s)) in self.feet.iter_mut().zip(sole).enumerate() {
            foot.contact = i == lowest || s.lowest_z() - lo <= self.cfg.contact_on_rel_m;
            foot.lock = self.pelvis + s.point(foot.pivot);
        }
        let both = self.feet[0].contact && self.feet[1].contact;
        self.lead(lowest, now, both);
        if pull_fast {
            self.landing_until = now + self.cfg.landing_s;
        }
        self.history_len = 0;
        self.inertial = None;
    }
}
