//! Foot contact while on the floor: which foot carries the body, each foot's weight,
//! the pelvis from the locked soles, the floor and its levels.

use super::*;
use flextrack_shared::math::GRAVITY;
use nalgebra::{Point3, Vector3};

impl RootEstimator {
    /// Every frame after the first.
    pub(crate) fn track(
        &mut self,
        sole: &[Sole; 2],
        whole: [bool; 2],
        force: &SpecificForce,
        now: f64,
        step: f64,
        gap: bool,
    ) {
        let cfg = self.cfg;
        // Relative velocity of the pivots (the same material points in both frames).
        if step > 0.0 {
            let moved = |i: usize| {
                let p = self.feet[i].pivot;
                sole[i].point(p) - self.prev_sole[i].point(p)
            };
            let d = moved(0) - moved(1);
            let k = 1.0 - (-step / cfg.slip_tau_s.max(1e-6)).exp();
            self.rel_velocity += (d / step - self.rel_velocity) * k;
        }
        let support = self.support(force);

        if self.flight.is_some() {
            self.fly(sole, whole, force, support, now, step, gap);
            return;
        }

        let lo = sole[0].lowest_z().min(sole[1].lowest_z());
        let rel = [sole[0].lowest_z() - lo, sole[1].lowest_z() - lo];
        let (w, _) = self.weights(&rel, now);
        let pelvis = self.blend(sole, &w);

        // Contacts on and off; the lowest foot is always in contact. New locks are where the
        // feet are now, so the pelvis does not move.
        let slow = self.rel_velocity.norm() < cfg.contact_on_speed;
        for i in 0..2 {
            let h = pelvis.z + sole[i].lowest_z() - self.floor_z;
            let foot = &mut self.feet[i];
            if !foot.contact
                && rel[i] <= cfg.contact_on_rel_m
                && h <= cfg.contact_on_height_m
                && (slow || rel[i] <= 0.0)
            {
                foot.contact = true;
                foot.lock = pelvis + sole[i].point(foot.pivot);
            }
        }
        for (i, &r) in rel.iter().enumerate() {
            if self.feet[i].contact && self.feet[1 - i].contact && r > cfg.contact_off_rel_m {
                self.feet[i].contact = false;
            }
        }
        let lowest = usize::from(rel[1] < rel[0]);
        if !self.feet[lowest].contact {
            let foot = &mut self.feet[lowest];
            foot.contact = true;
            foot.lock = pelvis + sole[lowest].point(foot.pivot);
        }
        // One degraded leg: its foot's height says nothing; the whole leg's swing decides.
        if whole[0] != whole[1] {
            let good = usize::from(whole[1]);
            let cue = self.hip_rate[good] > cfg.swing_hip_rate
                && self.foot_rate[good] > cfg.swing_foot_rate;
            if cue == self.swinging {
                self.swing_cue_since = None;
            } else if now - *self.swing_cue_since.get_or_insert(now) >= cfg.swing_hold_s {
                self.swinging = cue;
                self.swing_cue_since = None;
            }
            let stance = if self.swinging { 1 - good } else { good };
            let foot = &mut self.feet[stance];
            if !foot.contact {
                foot.contact = true;
                foot.lock = pelvis + sole[stance].point(foot.pivot);
            }
            self.feet[1 - stance].contact = false;
        } else {
            self.swinging = false;
            self.swing_cue_since = None;
        }
        // The stance leader: the lower foot, with hysteresis.
        let other = 1 - self.leader;
        if !self.feet[self.leader].contact
            || (self.feet[other].contact
                && sole[other].lowest_z() < sole[self.leader].lowest_z() - cfg.leader_margin_m)
        {
            self.lead(other, now, false);
        }
        self.pelvis = pelvis;

        // No foot deeper than allowed: lift the body.
        let depth = self.floor_z - (pelvis.z + trusted_lowest(sole, whole));
        if depth > cfg.penetration_max_m {
            self.shift_up(depth - cfg.penetration_max_m);
        }

        // The inertial velocity: the specific force integrated, drawn to the legs' velocity.
        let pelvis_force = force.pelvis.filter(|f| f.iter().all(|c| c.is_finite()));
        match (pelvis_force, step > 0.0) {
            (Some(f), true) => {
                let legs = (self.pelvis - self.prev_pelvis) / step;
                let v = match self.inertial {
                    Some(v) => {
                        // Trapezoidal; the legs' velocity is that of the middle of the step.
                        let mean = (f + self.prev_force.unwrap_or(f)) * 0.5;
                        let dv = (mean + Vector3::new(0.0, 0.0, -GRAVITY)) * step;
                        let k = 1.0 - (-step / cfg.inertial_tau_s.max(1e-6)).exp();
                        v + dv + (legs - (v + dv * 0.5)) * k
                    }
                    None => legs,
                };
                self.inertial = v.iter().all(|c| c.is_finite()).then_some(v);
            }
            (None, _) => self.inertial = None,
            _ => {}
        }
        if step > 0.0 || pelvis_force.is_none() {
            self.prev_force = pelvis_force;
        }

        // Take-off.
        if support == Some(false) && !gap && now - self.landed_at >= cfg.flight_refractory_s {
            self.push_history(now);
            let v = self.inertial.unwrap_or_else(|| self.takeoff_velocity(now));
            self.flight = Some(Flight {
                start: now,
                position: self.pelvis,
                velocity: v,
                held: None,
            });
            for f in &mut self.feet {
                f.contact = false;
            }
            self.supported_since = None;
        }
    }

    /// Whether a landing impact shows in the specific force.
    pub(crate) fn impact(&self, force: &SpecificForce) -> bool {
        [force.pelvis, force.left_foot, force.right_foot]
            .iter()
            .flatten()
            .any(|f| f.iter().all(|c| c.is_finite()) && f.norm() > self.cfg.landing_impact)
    }

    /// `Some(false)` in free fall, `Some(true)` when supported, `None` without data or between.
    fn support(&self, force: &SpecificForce) -> Option<bool> {
        let magnitude = |f: Option<Vector3<f64>>| {
            f.filter(|v| v.iter().all(|c| c.is_finite()))
                .map(|v| v.norm())
        };
        let (enter, exit) = (self.cfg.free_fall_enter, self.cfg.free_fall_exit);
        let classify = |m: f64| {
            if m < enter {
                Some(false)
            } else if m > exit {
                Some(true)
            } else {
                None
            }
        };
        if let Some(m) = magnitude(force.pelvis) {
            return classify(m);
        }
        match (magnitude(force.left_foot), magnitude(force.right_foot)) {
            (Some(l), Some(r)) if classify(l) == classify(r) => classify(l),
            _ => None,
        }
    }

    /// Each foot's share of the pelvis estimate (not normalised), and the evidence that it is
    /// planted (height and slip factors, 0..1).
    pub(crate) fn weights(&self, rel: &[f64; 2], now: f64) -> ([f64; 2], [f64; 2]) {
        let cfg = &self.cfg;
        let slip = self.rel_velocity.norm() / cfg.slip_speed.max(1e-6);
        let slip_keep = (-slip * slip).exp();
        let both = self.feet[0].contact && self.feet[1].contact;
        // Two feet that have both stood still for a while both stand, whichever looks higher
        // (in a deep crouch the legs' chains disagree by centimetres): they share the body
        // evenly, so that neither shows all of the disagreement.
        let standing_together = self
            .still_together_for(now)
            .map_or(0.0, |held| smoothstep((held - BOTH_STILL_S) / BOTH_STILL_S));
        let mut w = [0.0; 2];
        let mut planted = [0.0; 2];
        for i in 0..2 {
            if !self.feet[i].contact {
                continue;
            }
            let above = (rel[i] - cfg.weight_flat_rel_m).max(0.0);
            let height = (-above / cfg.weight_rel_scale_m.max(1e-6)).exp();
            let height = height + (1.0 - height) * standing_together;
            // Of two feet that move relative to each other, the one that moves is the higher
            // one, unless it has been carrying the body and the other not (its heel can dip
            // below a planted foot's sole in a short or turning step): then the other.
            let share = self.out.contact_weight;
            let carrier = |k: usize| smoothstep((share[k] - share[1 - k]) / 0.8);
            let high = smoothstep(rel[i] / cfg.slip_rel_m.max(1e-6));
            // ... but a carrier that is itself the higher one is leaving the floor (toe-off):
            // it is the mover then.
            let mover = if both {
                let lifting = smoothstep((rel[1 - i] - LIFT_ON_M) / LIFT_ON_M);
                (high * (1.0 - carrier(i))).max(carrier(1 - i) * (1.0 - lifting))
            } else {
                high
            };
            let slip_factor = 1.0 - (1.0 - slip_keep) * mover;
            let mut recency = 1.0;
            if both && i != self.leader {
                let tau = (now - self.leader_since).max(0.0);
                let share = cfg.share_after_s.max(1e-6);
                let drop = if tau < share {
                    smoothstep(tau / cfg.transfer_s.max(1e-6))
                } else {
                    1.0 - smoothstep((tau - share) / share)
                };
                recency = 1.0 - (1.0 - cfg.old_weight.clamp(0.0, 1.0)) * drop;
            }
            // Of two feet on the floor, a still one carries a turning one (rolling off its
            // toes) over.
            let mut handover = 1.0;
            if both
                && self.foot_still_since[i].is_none()
                && let Some(since) = self.foot_still_since[1 - i]
            {
                let held = now - since - HANDOVER_HOLD_S;
                if held > 0.0 {
                    handover = (-held / HANDOVER_TAU_S).exp();
                }
            }
            planted[i] = height * slip_factor;
            w[i] = planted[i] * recency * handover;
        }
        let total = w[0] + w[1];
        if total.is_nan() || total <= 1e-9 {
            // The lowest foot in contact carries the body.
            let pick = match (self.feet[0].contact, self.feet[1].contact) {
                (true, true) => usize::from(rel[1] < rel[0]),
                (false, true) => 1,
                _ => 0,
            };
            w = [0.0; 2];
            w[pick] = 1.0;
            planted[pick] = planted[pick].max(1e-3);
        }
        (w, planted)
    }

    /// How long both feet have been in contact and still together, seconds.
    pub(crate) fn still_together_for(&self, now: f64) -> Option<f64> {
        match self.foot_still_since {
            [Some(a), Some(b)] if self.feet[0].contact && self.feet[1].contact => {
                Some(now - a.max(b))
            }
            _ => None,
        }
    }

    /// The pelvis from the locked pivots.
    fn blend(&self, sole: &[Sole; 2], w: &[f64; 2]) -> Point3<f64> {
        let mut sum = Vector3::zeros();
        let mut total = 0.0;
        for i in 0..2 {
            if w[i] > 0.0 && self.feet[i].contact {
                sum += (self.feet[i].lock.coords - sole[i].point(self.feet[i].pivot)) * w[i];
                total += w[i];
            }
        }
        if total > 0.0 {
            Point3::from(sum / total)
        } else {
            // No foot in contact (not reached on the floor): keep the pelvis.
            self.pelvis
        }
    }

    /// Lifts the pelvis and every lock by `dz`.
    pub(crate) fn shift_up(&mut self, dz: f64) {
        self.pelvis.z += dz;
        for f in &mut self.feet {
            f.lock.z += dz;
        }
    }
}
