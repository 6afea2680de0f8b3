//! Grounded activities other than walking: crouch, sit, jump.

use super::*;
use flextrack_shared::math::GRAVITY;
use flextrack_shared::pose::rot_x;
use nalgebra::{Vector2, Vector3};
use std::f64::consts::{PI, TAU};

/// A squat: the pelvis goes down by `depth_m` and a quarter of that back, the trunk leans
/// forward and the arms reach forward for balance; both feet stay flat.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crouch {
    /// How much lower the pelvis goes than in the relaxed stance, metres.
    pub depth_m: f64,
    pub down_s: f64,
    pub hold_s: f64,
    pub up_s: f64,
}

impl Crouch {
    pub fn duration(&self) -> f64 {
        SETTLE_S + self.down_s + self.hold_s + self.up_s + SETTLE_S
    }

    pub(crate) fn rig(&self, d: &Dims, t: f64) -> Rig {
        let e = bump(t - SETTLE_S, self.down_s, self.hold_s, self.up_s);
        let deep = (self.depth_m / (0.5 * d.scale())).min(1.4);
        let u = Upper {
            lean: 30.0 * deep * e,
            flex: [70.0 * e; 2],
            elbow: [10.0 * e; 2],
            head_down: -10.0 * e,
            ..Upper::default()
        };
        Rig {
            pelvis: Vector3::new(0.0, -0.25 * self.depth_m * e, d.neutral - self.depth_m * e),
            body: upper_body(rot_x(-12.0 * deep * e), &u),
            feet: d.stance(),
        }
    }
}

/// Sitting down on a chair behind the subject: the pelvis goes back by a thigh length and down
/// until the thighs are horizontal (pelvis at ankle height + shank above the floor), the trunk
/// leaning forward on the way down and up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sit {
    pub down_s: f64,
    pub seated_s: f64,
    pub up_s: f64,
    /// Pelvis height when seated, metres.
    pub seat_m: f64,
}

impl Sit {
    pub fn duration(&self) -> f64 {
        SETTLE_S + self.down_s + self.seated_s + self.up_s + SETTLE_S
    }

    pub(crate) fn rig(&self, d: &Dims, t: f64) -> Rig {
        let t = t - SETTLE_S;
        let e = bump(t, self.down_s, self.seated_s, self.up_s);
        // Trunk: forward on the way down and (more) on the way up, upright when seated.
        let lean = if t <= 0.0 {
            0.0
        } else if t < self.down_s {
            35.0 * (PI * t / self.down_s).sin()
        } else if t < self.down_s + self.seated_s {
            0.0
        } else {
            let u = ((t - self.down_s - self.seated_s) / self.up_s).clamp(0.0, 1.0);
            45.0 * (PI * u).sin()
        };
        let seated = if t > self.down_s && t < self.down_s + self.seated_s {
            let ts = t - self.down_s;
            smoother(ts / 1.0) * smoother((self.seated_s - ts) / 1.0)
        } else {
            0.0
        };
        let u = Upper {
            lean,
            flex: [40.0 * e + 0.5 * lean; 2],
            elbow: [45.0 * e; 2],
            head_yaw: 15.0 * seated * (TAU * 0.09 * t).sin(),
            head_down: 5.0 * e,
            ..Upper::default()
        };
        Rig {
            pelvis: Vector3::new(0.0, -d.thigh * e, d.neutral - (d.neutral - self.seat_m) * e),
            body: upper_body(rot_x(10.0 * e), &u),
            feet: d.stance(),
        }
    }
}

/// A jump: countermovement, push-off rising onto the toes at constant acceleration, flight as
/// one rigid body on a parabola, landing on the toes and absorbing (the push-off in reverse),
/// standing up. `distance_m` forward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jump {
    /// Rise of the pelvis in flight above its take-off height, metres.
    pub height_m: f64,
    /// How far forward the jump carries, metres.
    pub distance_m: f64,
    counter_s: f64,
    push_s: f64,
    flight_s: f64,
    recover_s: f64,
    /// Pelvis at the bottom of the countermovement and at take-off (y, z).
    bottom: Vector2<f64>,
    takeoff: Vector2<f64>,
    /// Heel raise at take-off, radians.
    heel: f64,
    v_up: f64,
    v_fwd: f64,
}

impl Jump {
    pub(crate) fn new(d: &Dims, height_m: f64, distance_m: f64) -> Jump {
        let heel = 35f64.to_radians();
        let toe = Place::new(d.hip, 0.0, 0.0).toe(d);
        let ankle = FootTarget::on_toe(toe, 0.0, heel, true).ankle(d);
        // Take-off: legs almost straight, the pelvis over the ankles.
        let takeoff = Vector2::new(ankle.y, ankle.z + 0.995 * d.reach());
        let v_up = (2.0 * GRAVITY * height_m).sqrt();
        let bottom_z = d.neutral - 0.20 * d.scale();
        let push_s = 2.0 * (takeoff.y - bottom_z) / v_up;
        let flight_s = 2.0 * v_up / GRAVITY;
        let v_fwd = distance_m / flight_s;
        Jump {
            height_m,
            distance_m,
            counter_s: 0.55,
            push_s,
            flight_s,
            recover_s: 0.9,
            bottom: Vector2::new(takeoff.x - v_fwd * push_s / 2.0, bottom_z),
            takeoff,
            heel,
            v_up,
            v_fwd,
        }
    }

    pub fn duration(&self) -> f64 {
        SETTLE_S + self.counter_s + 2.0 * self.push_s + self.flight_s + self.recover_s + SETTLE_S
    }

    /// When the feet leave the floor and when they touch it again, seconds into the jump.
    pub fn flight(&self) -> (f64, f64) {
        let off = SETTLE_S + self.counter_s + self.push_s;
        (off, off + self.flight_s)
    }

    /// The push-off `s` seconds in (0 at the bottom, `push_s` at take-off); `landing` for the
    /// arms' way on landing.
    fn push(&self, d: &Dims, s: f64, landing: bool) -> Rig {
        let q = (s / self.push_s).clamp(0.0, 1.0);
        let q2 = q * q;
        let y = self.bottom.x + (self.takeoff.x - self.bottom.x) * q2;
        let z = self.bottom.y + (self.takeoff.y - self.bottom.y) * q2;
        let heel = self.heel * q2;
        let arm = if landing {
            130.0 - 100.0 * (1.0 - q)
        } else {
            -40.0 + 170.0 * q
        };
        let u = Upper {
            lean: 30.0 * (1.0 - q) + 5.0 * q,
            flex: [arm; 2],
            elbow: [15.0; 2],
            head_down: -5.0,
            ..Upper::default()
        };
        let mut feet = d.stance();
        for (i, f) in feet.iter_mut().enumerate() {
            let x = if i == LEFT { -d.hip } else { d.hip };
            *f = FootTarget::on_toe(Place::new(x, 0.0, 0.0).toe(d), 0.0, heel, true);
        }
        Rig {
            pelvis: Vector3::new(0.0, y, z),
            body: upper_body(rot_x(-15.0 * (1.0 - q)), &u),
            feet,
        }
    }

    pub(crate) fn rig(&self, d: &Dims, t: f64) -> Rig {
        let mut t = t - SETTLE_S;
        if t <= 0.0 {
            return neutral_rig(d);
        }
        if t < self.counter_s {
            let e = smoother(t / self.counter_s);
            return neutral_rig(d).blend(&self.push(d, 0.0, false), e);
        }
        t -= self.counter_s;
        if t < self.push_s {
            return self.push(d, t, false);
        }
        t -= self.push_s;
        if t < self.flight_s {
            let mut r = self.push(d, self.push_s, false).shifted(Vector3::new(
                0.0,
                self.v_fwd * t,
                self.v_up * t - 0.5 * GRAVITY * t * t,
            ));
            for f in r.feet.iter_mut() {
                f.contact = false;
            }
            return r;
        }
        t -= self.flight_s;
        let ahead = Vector3::new(0.0, self.distance_m, 0.0);
        // Landing: the push-off backwards in time, still moving forward.
        let landing = |s: f64| {
            let mut r = self.push(d, self.push_s - s, true).shifted(ahead);
            let y = r.pelvis.y - self.distance_m;
            r.pelvis.y = self.distance_m + 2.0 * self.takeoff.x - y;
            r
        };
        if t < self.push_s {
            return landing(t);
        }
        t -= self.push_s;
        let e = smoother(t / self.recover_s);
        landing(self.push_s).blend(&neutral_rig(d).shifted(ahead), e)
    }
}
