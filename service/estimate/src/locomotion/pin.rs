//! The output: the pose from the estimate, with a foot in contact pinned where it stands
//! (the thigh and shank turned by two-bone inverse kinematics).

use super::*;
use flextrack_shared::body::SEGMENT_COUNT;
use flextrack_shared::math::Rotation;
use nalgebra::Vector3;

impl RootEstimator {
    /// Pivots, locks, floor, velocity, phase and the output of a frame.
    pub(crate) fn finish(
        &mut self,
        world: &[Rotation; SEGMENT_COUNT],
        sole: &[Sole; 2],
        now: f64,
        step: f64,
    ) {
        let cfg = self.cfg;
        if !self.pelvis.coords.iter().all(|c| c.is_finite()) || !self.floor_z.is_finite() {
            // Not reached with finite geometry; start again where the output was.
            let last = self.out.pelvis_position;
            let p = if last.coords.iter().all(|c| c.is_finite()) {
                last
            } else {
                self.body.standing_pelvis_position()
            };
            self.begin(Start::Pelvis(p), sole, now);
        }
        let lo = sole[0].lowest_z().min(sole[1].lowest_z());
        let rel = [sole[0].lowest_z() - lo, sole[1].lowest_z() - lo];
        let in_flight = self.flight.is_some();
        let (mut w, planted) = if in_flight {
            ([0.0; 2], [0.0; 2])
        } else {
            self.weights(&rel, now)
        };
        let total = w[0] + w[1];
        if total > 0.0 {
            w = w.map(|x| x / total);
        }

        for (foot, s) in self.feet.iter_mut().zip(sole) {
            let p = s.pivot_after(foot.pivot, cfg.pivot_on_m, cfg.pivot_off_m);
            if p != foot.pivot {
                // The new pivot is locked where it is now.
                foot.pivot = p;
                foot.lock = self.pelvis + s.point(p);
            }
        }
        // How far each foot's pivot moved since the last frame as the orientations show it.
        let moved: [Vector3<f64>; 2] = std::array::from_fn(|i| {
            let p = self.feet[i].pivot;
            (self.pelvis + sole[i].point(p)) - (self.prev_pelvis_shown + self.prev_sole[i].point(p))
        });
        if !in_flight {
            let landing = now < self.landing_until;
            let tau = if landing {
                cfg.landing_pull_tau_s
            } else {
                cfg.floor_pull_tau_s
            };
            let pull = 1.0 - (-step / tau.max(1e-6)).exp();
            let relax = 1.0 - (-step / cfg.relax_tau_s.max(1e-6)).exp();
            for i in 0..2 {
                let foot = &mut self.feet[i];
                if !foot.contact {
                    continue;
                }
                // A foot that carries little follows where it is; locks that disagree with the
                // estimate beyond the dead band are drawn to it.
                let off = self.pelvis + sole[i].point(foot.pivot) - foot.lock;
                let follow = (1.0 - 2.0 * planted[i]).clamp(0.0, 1.0);
                let n = off.norm();
                let beyond = if n > cfg.relax_dead_band_m {
                    relax * (1.0 - cfg.relax_dead_band_m / n)
                } else {
                    0.0
                };
                foot.lock += off * follow.max(beyond);
                if landing || (foot.lock.z - self.floor_z).abs() <= cfg.floor_band_m {
                    foot.lock.z += (self.floor_z - foot.lock.z) * pull;
                }
            }
            // Another level: the stance foot stays locked away from the floor.
            let stance = &self.feet[self.leader];
            if !landing && stance.contact && (stance.lock.z - self.floor_z).abs() > cfg.floor_band_m
            {
                let since = *self.off_level_since.get_or_insert(now);
                if now - since >= cfg.level_hold_s {
                    self.floor_z = stance.lock.z;
                    self.off_level_since = None;
                }
            } else {
                self.off_level_since = None;
            }
            if step > 0.0 {
                self.push_history(now);
            }
        }

        // Velocity and phase.
        if step > 0.0 {
            let v = (self.pelvis - self.prev_pelvis) / step;
            let k = 1.0 - (-step / cfg.velocity_tau_s.max(1e-6)).exp();
            self.velocity += (v - self.velocity) * k;
        }
        if let Some(fl) = self.flight {
            self.velocity = fl.velocity;
        }
        self.prev_pelvis = self.pelvis;
        self.prev_sole = *sole;
        let height = self.pelvis.z - self.floor_z;
        let standing = self.geom.standing.max(1e-6);
        if height < cfg.crouch_ratio * standing {
            self.crouching = true;
        } else if height > (cfg.crouch_ratio + 0.03) * standing {
            self.crouching = false;
        }
        let phase = if in_flight {
            Phase::Flight
        } else if self.crouching {
            Phase::Crouch
        } else if self.velocity.xy().norm() > cfg.walking_speed {
            Phase::Walking
        } else {
            Phase::Standing
        };
        let together = self.still_together_for(now).is_some();

        let out = &mut self.out;
        out.time_s = now;
        out.pelvis_position = self.pelvis;
        out.pelvis_velocity = self.velocity;
        out.floor_z = self.floor_z;
        out.contact = [self.feet[0].contact, self.feet[1].contact];
        out.contact_weight = w;
        out.pivot = [self.feet[0].pivot, self.feet[1].pivot];
        out.foot_point = [
            self.pelvis + sole[0].lowest(),
            self.pelvis + sole[1].lowest(),
        ];
        out.phase = phase;
        out.world_from_segment = *world;
        // Pinned feet: a planted foot stays where it was although the two legs' chains do not
        // quite agree (the pelvis is their weighted mean, and the weights move).
        for (i, moved) in moved.iter().enumerate() {
            if step > 0.0 {
                let v = moved.xy().norm() / step;
                let k = 1.0 - (-step / PIN_SPEED_TAU_S).exp();
                self.pin_speed[i] += (v - self.pin_speed[i]) * k;
                if !self.pin_speed[i].is_finite() {
                    // Not known: not pinned now, and the filter starts again from there.
                    self.pin_speed[i] = 1.0;
                }
            }
        }
        let standing =
            |i: usize| !in_flight && self.feet[i].contact && self.pin_speed[i] < cfg.pin_speed;
        let contact = [standing(0), standing(1)];
        let cap = if contact[0] && contact[1] && together {
            cfg.pin_max_double_m.max(cfg.pin_max_m)
        } else {
            cfg.pin_max_m
        };
        for (i, moved) in moved.iter().enumerate() {
            let pin = &mut self.pin[i];
            if contact[i] && step > 0.0 && cfg.pin_max_m > 0.0 {
                // A foot that stands keeps what it was pinned by when the cap comes down (the
                // other foot lifting): only its growth is capped.
                let limit = cap.max(pin.norm());
                *pin -= Vector3::new(moved.x, moved.y, 0.0);
                let n = pin.norm();
                if n > limit {
                    *pin *= limit / n;
                }
            } else if step > 0.0 {
                *pin *= (-step / cfg.pin_release_tau_s.max(1e-6)).exp();
            }
            if !pin.iter().all(|c| c.is_finite()) || cfg.pin_max_m <= 0.0 {
                *pin = Vector3::zeros();
            }
            if pin.norm() > 1e-5 {
                reach(
                    &mut out.world_from_segment,
                    &self.geom.joints[i],
                    i,
                    &self.pin[i],
                );
            }
        }
        self.prev_pelvis_shown = self.pelvis;
        out.pose = self
            .body
            .forward_kinematics(&self.pelvis, &out.world_from_segment);
    }
}

/// Two-bone inverse kinematics: turns leg `leg`'s thigh and shank in `world` (the foot keeps its
/// orientation) so that its ankle moves by `by` (world, metres), as far as the leg reaches; the
/// knee bends in the plane it bends in and the leg turns by the smallest rotation. `joints`:
/// the hip, knee and ankle offsets ([`Geometry::joints`]).
pub(crate) fn reach(
    world: &mut [Rotation; SEGMENT_COUNT],
    joints: &[Vector3<f64>; 3],
    leg: usize,
    by: &Vector3<f64>,
) {
    let [thigh, shank, _] = LEGS[leg];
    let [_, knee_o, ankle_o] = joints;
    let (rt, rs) = (world[thigh.index()], world[shank.index()]);
    let upper = rt * knee_o;
    let lower = rs * ankle_o;
    let (l1, l2) = (upper.norm(), lower.norm());
    let now = upper + lower;
    let want = now + by;
    let (d0, d) = (now.norm(), want.norm());
    if !(l1 > 1e-6 && l2 > 1e-6 && d0 > 1e-6 && d > 1e-6) {
        return;
    }
    // The knee: bend (or straighten) it about its own axis so that hip-to-ankle is `d` long.
    let reachable = |x: f64| x.clamp((l1 - l2).abs() + 1e-4, l1 + l2 - 1e-4);
    let interior = |x: f64| {
        ((l1 * l1 + l2 * l2 - x * x) / (2.0 * l1 * l2))
            .clamp(-1.0, 1.0)
            .acos()
    };
    let bend = interior(reachable(d0)) - interior(reachable(d));
    let axis = upper.cross(&lower);
    let knee = if axis.norm() > 1e-9 && bend.abs() > 1e-9 {
        Rotation::from_axis_angle(&nalgebra::Unit::new_normalize(axis), bend)
    } else {
        Rotation::identity()
    };
    let lower_new = knee * lower;
    // Then the whole leg about the hip onto the wanted direction.
    let swing =
        Rotation::rotation_between(&(upper + lower_new), &want).unwrap_or_else(Rotation::identity);
    let (t, s) = (swing * rt, swing * knee * rs);
    if t.coords
        .iter()
        .chain(s.coords.iter())
        .all(|c| c.is_finite())
    {
        world[thigh.index()] = t;
        world[shank.index()] = s;
    }
}
