//! Walking a path: the path's pieces, the footsteps planned on it, the gait that moves the
//! pelvis between them and swings each foot to its next step.

use super::*;
use flextrack_shared::math::{wrap_pi, yaw_rotation};
use flextrack_shared::pose::{rot_y, rot_z};
use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};

/// A path on the floor: straight pieces and arcs, tangent-continuous, from the origin facing
/// `+y`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Path {
    pub(crate) pieces: Vec<Piece>,
    pub(crate) length: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Piece {
    /// Arc length where the piece starts.
    pub(crate) s0: f64,
    pub(crate) start: Vector2<f64>,
    pub(crate) heading: f64,
    /// Signed curvature (1/radius, positive turning left), 0 for a straight piece.
    pub(crate) curvature: f64,
}

/// Forward and right on the floor for a heading (0 = `+y`, counter-clockwise).
fn forward(h: f64) -> Vector2<f64> {
    Vector2::new(-h.sin(), h.cos())
}

fn right(h: f64) -> Vector2<f64> {
    Vector2::new(h.cos(), h.sin())
}

impl Path {
    fn empty() -> Path {
        Path {
            pieces: Vec::new(),
            length: 0.0,
        }
    }

    fn add(&mut self, len: f64, curvature: f64) {
        let (start, heading) = self.at(self.length);
        self.pieces.push(Piece {
            s0: self.length,
            start,
            heading,
            curvature,
        });
        self.length += len.max(0.0);
    }

    /// Position and heading at arc length `s` (clamped to the path).
    fn at(&self, s: f64) -> (Vector2<f64>, f64) {
        let s = s.clamp(0.0, self.length);
        let i = self.pieces.partition_point(|p| p.s0 <= s).saturating_sub(1);
        let Some(p) = self.pieces.get(i) else {
            return (Vector2::zeros(), 0.0);
        };
        let ds = s - p.s0;
        if p.curvature == 0.0 {
            return (p.start + forward(p.heading) * ds, p.heading);
        }
        let radius = 1.0 / p.curvature;
        let h = p.heading + ds * p.curvature;
        let centre = p.start - right(p.heading) * radius;
        (centre + right(h) * radius, h)
    }

    /// Straight legs of 3-10 m (the first 3-8 m) joined by turns of 45-120 degrees either way
    /// on arcs of 0.8-1.6 m radius, until `length` metres; it ends with a straight leg.
    pub(crate) fn random(rng: &mut impl Rng, length: f64) -> Path {
        let mut p = Path::empty();
        p.add(rng.random_range(3.0f64..8.0).min(length), 0.0);
        while p.length < length {
            let turn = rng.random_range(45f64..120.0).to_radians();
            let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let radius = rng.random_range(0.8..1.6);
            p.add(radius * turn, sign / radius);
            p.add(rng.random_range(3.0..10.0), 0.0);
        }
        p
    }

    /// `legs` of (straight metres, turn degrees) on arcs of `radius`; the last turn is ignored.
    pub(crate) fn from_legs(legs: &[(f64, f64)], radius: f64) -> Path {
        let mut p = Path::empty();
        for (i, (len, turn)) in legs.iter().enumerate() {
            p.add(len.clamp(0.0, 10_000.0), 0.0);
            let turn = turn.clamp(-360.0, 360.0).to_radians();
            if i + 1 < legs.len() && turn.abs() > 1e-9 {
                p.add(radius * turn.abs(), turn.signum() / radius);
            }
        }
        if p.pieces.is_empty() || p.length <= 0.0 {
            p.add(0.5, 0.0);
        }
        p
    }
}

/// One step of a foot: it lifts at `lift`, swings from `from` to `to` and is down at `land`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Footstep {
    pub(crate) lift: f64,
    pub(crate) land: f64,
    pub(crate) from: Place,
    pub(crate) to: Place,
    /// Heel raise at lift-off, radians (reached during the stance before).
    pub(crate) heel: f64,
    /// Toes up at heel strike, radians: the foot lands on its heel and rolls flat after.
    pub(crate) strike: f64,
    /// Highest toe point of the swing above the floor, metres.
    pub(crate) clearance: f64,
}

/// What the pelvis follows while the feet step.
#[derive(Debug, Clone, PartialEq)]
enum Track {
    /// Along a path: speed ramps up over `ramp` seconds, cruises, ramps down to stop at the
    /// path's end at `stop`.
    Path {
        path: Path,
        speed: f64,
        ramp: f64,
        stop: f64,
    },
    /// Turning on the spot by `angle` from `from` to `to` seconds.
    Spin { angle: f64, from: f64, to: f64 },
}

/// A planned gait: the pelvis track and every footstep of both feet.
#[derive(Debug, Clone, PartialEq)]
pub struct Gait {
    track: Track,
    /// Steps of the left and the right foot, in time order.
    steps: [Vec<Footstep>; 2],
    start: [Place; 2],
    /// Seconds per step (half a stride).
    step_s: f64,
    /// How long a heel takes to come up before the foot lifts.
    heel_off_s: f64,
    /// Pelvis height at mid-stance and its drop at double support while cruising.
    top: f64,
    bob: f64,
    pub(crate) duration: f64,
    /// Final stance: floor point and heading, in the gait's frame.
    pub(crate) end: (Vector2<f64>, f64),
    /// How this walker swings arms, pelvis and head.
    style: GaitStyle,
}

/// How one walker moves above the legs: people differ in how much they swing their arms and
/// pelvis, how loosely the hands hang and how often they look about.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GaitStyle {
    /// Arm swing at the shoulder, degrees (each way).
    pub(crate) arm_swing_deg: f64,
    /// Pelvis rotation about the vertical, degrees (each way).
    pub(crate) pelvis_yaw_deg: f64,
    /// Shoulder girdle protraction per degree of arm swing.
    pub(crate) girdle: f64,
    /// How far the hands trail the swing, degrees.
    pub(crate) wrist_deg: f64,
    /// Looking about: amplitude (degrees), frequency and phase of the head's turn.
    pub(crate) look_deg: f64,
    pub(crate) look_hz: f64,
    pub(crate) look_phase: f64,
    /// Heel raise at toe-off and toes up at heel strike, degrees (a full stride's step).
    pub(crate) toe_off_deg: f64,
    pub(crate) strike_deg: f64,
}

impl GaitStyle {
    const TYPICAL: GaitStyle = GaitStyle {
        arm_swing_deg: ARM_SWING_DEG,
        pelvis_yaw_deg: PELVIS_YAW_DEG,
        girdle: 0.25,
        wrist_deg: 6.0,
        look_deg: 0.0,
        look_hz: 0.1,
        look_phase: 0.0,
        toe_off_deg: TOE_OFF_DEG,
        strike_deg: STRIKE_DEG,
    };

    /// A walker's style from a seed of its own (so that drawing it leaves the performer's
    /// random stream, and every activity after it, as it was).
    fn draw(seed: u64) -> GaitStyle {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        GaitStyle {
            arm_swing_deg: rng.random_range(9.0..24.0),
            pelvis_yaw_deg: rng.random_range(2.5..6.5),
            girdle: rng.random_range(0.12..0.35),
            wrist_deg: rng.random_range(2.0..10.0),
            look_deg: rng.random_range(0.0..12.0),
            look_hz: rng.random_range(0.05..0.2),
            look_phase: rng.random_range(0.0..TAU),
            toe_off_deg: rng.random_range(50.0..72.0),
            strike_deg: rng.random_range(14.0..28.0),
        }
    }
}

/// Walking: fraction of a step the foot is in the air.
const SWING: f64 = 0.8;
/// Walking: heel raise at toe-off and toes up at heel strike, typical (each walker draws their
/// own, [`GaitStyle`]). Fitted to real feet (issue 29): with 35 deg at toe-off and a flat landing
/// the lab's feet turned at a third of the rate HuGaDB's feet do.
const TOE_OFF_DEG: f64 = 60.0;
const STRIKE_DEG: f64 = 20.0;
/// Walking: how long the foot takes to roll flat after heel strike, in steps.
const SLAP_STEPS: f64 = 0.2;
/// Walking: pelvis sway to the stance side, metres, and its turn and drop, degrees.
const SWAY_M: f64 = 0.02;
const PELVIS_YAW_DEG: f64 = 4.0;
const PELVIS_DROP_DEG: f64 = 3.0;
/// Walking: arm swing at the shoulder, degrees.
const ARM_SWING_DEG: f64 = 16.0;

impl Gait {
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// Length of the path walked, metres (0 for a turn on the spot).
    pub fn length(&self) -> f64 {
        match &self.track {
            Track::Path { path, .. } => path.length,
            Track::Spin { .. } => 0.0,
        }
    }

    /// Number of footsteps.
    pub fn step_count(&self) -> usize {
        self.steps[0].len() + self.steps[1].len()
    }

    pub(crate) fn walk(d: &Dims, path: Path, rng: &mut impl Rng) -> Gait {
        let s = d.scale();
        let step_len = 0.33 * d.height * rng.random_range(0.93..1.07);
        // Steps per second: 1.75-2.35 (strides of 0.875-1.175 Hz; HuGaDB's walkers stride at 1.05-1.21).
        let cadence = rng.random_range(1.75..2.35);
        let step_s = 1.0 / cadence;
        let speed = step_len * cadence;
        let ramp = (2.0 * step_s).min(path.length / speed);
        let stop = path.length / speed + ramp;
        // The pelvis is highest at mid-stance, the hip over the stance ankle (give or take the
        // sway to the side, a little fore and aft, the hip raised by the pelvis' drop on the
        // other side); lowest when the leading foot strikes half a step ahead of it.
        let reach = MAX_STRETCH * d.reach();
        let side = 0.2 * d.hip + SWAY_M * s;
        let fore = 0.15 * step_len;
        let raised = d.hip * PELVIS_DROP_DEG.to_radians().sin();
        let top = (d.ankle + (reach * reach - side * side - fore * fore).max(0.0).sqrt()
            - raised
            - 0.003 * s)
            .min(d.neutral);
        let half = 0.525 * step_len;
        let low = d.ankle + (reach * reach - half * half).max(0.0).sqrt() - 0.005 * s;
        let bob = (top - low).max(0.01 * s);
        let mut g = Gait {
            track: Track::Path {
                path,
                speed,
                ramp,
                stop,
            },
            steps: [Vec::new(), Vec::new()],
            start: [Place::new(-d.hip, 0.0, 0.0), Place::new(d.hip, 0.0, 0.0)],
            step_s,
            heel_off_s: 0.55 * step_s,
            top,
            bob,
            duration: 0.0,
            end: (Vector2::zeros(), 0.0),
            style: GaitStyle::draw(step_len.to_bits() ^ cadence.to_bits().rotate_left(17)),
        };
        let Track::Path { path, .. } = &g.track else {
            return g;
        };
        let (end_pos, end_heading) = path.at(path.length);
        let mut last = g.start;
        let mut closed = [false; 2];
        let mut steps: [Vec<Footstep>; 2] = [Vec::new(), Vec::new()];
        let mut k = 1usize;
        let mut last_land = 0.0;
        while !(closed[0] && closed[1]) && k < 100_000 {
            let side = if k % 2 == 1 { RIGHT } else { LEFT };
            let land = k as f64 * step_s;
            let lift = land - SWING * step_s;
            let closing = land + 0.5 * step_s >= stop;
            let sign = if side == LEFT { -1.0 } else { 1.0 };
            let (pos, h, off) = if closing {
                (end_pos, end_heading, d.hip)
            } else {
                let (p, h) = path.at(g.progress(land + 0.5 * step_s).0);
                (p, h, 0.8 * d.hip)
            };
            let at = pos + right(h) * (sign * off);
            let to = Place::new(at.x, at.y, h);
            let from = last[side];
            let travel = Vector2::new(to.x - from.x, to.y - from.y).norm();
            k += 1;
            if closing {
                closed[side] = true;
                if travel < 0.01 && wrap_pi(to.yaw - from.yaw).abs() < 0.03 {
                    continue;
                }
            }
            steps[side].push(Footstep {
                lift,
                land,
                from,
                to,
                heel: g.style.toe_off_deg.to_radians() * (travel / (2.0 * step_len)).min(1.0),
                strike: g.style.strike_deg.to_radians() * (travel / (2.0 * step_len)).min(1.0),
                clearance: (0.03 + 0.03 * (travel / (2.0 * step_len)).min(1.0)) * s,
            });
            last[side] = to;
            last_land = land;
        }
        g.steps = steps;
        g.duration = last_land.max(stop) + SETTLE_S;
        g.end = (end_pos, end_heading);
        g
    }

    pub(crate) fn spin(d: &Dims, angle: f64) -> Gait {
        let pairs = (angle.abs() / 50f64.to_radians()).ceil().max(1.0) as usize;
        let lead = if angle >= 0.0 { LEFT } else { RIGHT };
        let (swing_s, gap) = (0.45, 0.1);
        let start = [Place::new(-d.hip, 0.0, 0.0), Place::new(d.hip, 0.0, 0.0)];
        let mut steps: [Vec<Footstep>; 2] = [Vec::new(), Vec::new()];
        let mut last = start;
        let mut land = 0.0;
        for j in 0..2 * pairs {
            let side = if j % 2 == 0 { lead } else { 1 - lead };
            let yaw = angle * (j / 2 + 1) as f64 / pairs as f64;
            let x = if side == LEFT { -d.hip } else { d.hip };
            let at = Vector2::new(x * yaw.cos(), x * yaw.sin());
            let to = Place::new(at.x, at.y, yaw);
            let lift = 0.2 + j as f64 * (swing_s + gap);
            land = lift + swing_s;
            steps[side].push(Footstep {
                lift,
                land,
                from: last[side],
                to,
                heel: 0.0,
                strike: 0.0,
                clearance: 0.035 * d.scale(),
            });
            last[side] = to;
        }
        Gait {
            track: Track::Spin {
                angle,
                from: 0.1,
                to: land,
            },
            steps,
            start,
            step_s: swing_s + gap,
            heel_off_s: 0.0,
            top: d.neutral,
            bob: 0.0,
            duration: land + SETTLE_S,
            end: (Vector2::zeros(), angle),
            style: GaitStyle::TYPICAL,
        }
    }

    /// Arc length walked by `t` and the speed as a fraction of cruising speed.
    fn progress(&self, t: f64) -> (f64, f64) {
        let Track::Path {
            path,
            speed,
            ramp,
            stop,
        } = &self.track
        else {
            return (0.0, 0.0);
        };
        let (v, ta, te, len) = (*speed, *ramp, *stop, path.length);
        // Distance covered `tau` seconds into a ramp whose speed follows a smoothstep.
        let ramp_dist = |tau: f64| {
            let u = (tau / ta).clamp(0.0, 1.0);
            v * ta * (u * u * u - 0.5 * u * u * u * u)
        };
        if t <= 0.0 || ta <= 0.0 {
            (0.0, 0.0)
        } else if t < ta {
            (ramp_dist(t), smoothstep(t / ta))
        } else if t < te - ta {
            (0.5 * v * ta + v * (t - ta), 1.0)
        } else if t < te {
            (len - ramp_dist(te - t), smoothstep((te - t) / ta))
        } else {
            (len, 0.0)
        }
    }

    fn foot(&self, d: &Dims, side: usize, t: f64) -> FootTarget {
        let steps = &self.steps[side];
        let i = steps.partition_point(|s| s.land <= t);
        if let Some(s) = steps.get(i)
            && t >= s.lift
        {
            return swing(d, s, (t - s.lift) / (s.land - s.lift).max(1e-9));
        }
        let (place, since) = match i.checked_sub(1).and_then(|k| steps.get(k)) {
            Some(prev) => {
                // Just after heel strike: the foot rolls flat about its heel (on the floor at its
                // heel; `contact` is the toe's, planted once the foot is flat).
                let slap = SLAP_STEPS * self.step_s;
                if prev.strike > 0.0 && t < prev.land + slap {
                    let up = prev.strike * (1.0 - smoothstep((t - prev.land) / slap));
                    return FootTarget::on_heel(heel_point(d, &prev.to), prev.to.yaw, up, d, false);
                }
                (prev.to, prev.land)
            }
            None => (self.start[side], 0.0),
        };
        let heel = steps.get(i).map_or(0.0, |next| {
            let window = (next.lift - since).min(self.heel_off_s);
            if window <= 1e-9 || next.heel == 0.0 {
                return 0.0;
            }
            next.heel * smoothstep(1.0 - (next.lift - t) / window)
        });
        FootTarget::on_toe(place.toe(d), place.yaw, heel, true)
    }

    pub(crate) fn rig(&self, d: &Dims, t: f64) -> Rig {
        let feet = [self.foot(d, LEFT, t), self.foot(d, RIGHT, t)];
        match &self.track {
            Track::Path { path, .. } => {
                let (s, f) = self.progress(t);
                let (pos, h) = path.at(s);
                let ts = self.step_s;
                // Right foot strikes at odd multiples of the step time, left at even ones.
                let right_strike = (PI * (t - ts) / ts).cos();
                let right_stance = (PI * (t - 1.6 * ts) / ts).cos();
                let at = pos + right(h) * (f * SWAY_M * d.scale() * right_stance);
                let nominal =
                    self.top - self.bob * (1.0 + (TAU * (t - 0.05 * ts) / ts).cos()) * 0.5;
                let z = d.neutral - f * (d.neutral - nominal);
                let st = &self.style;
                let yaw = f * st.pelvis_yaw_deg * right_strike;
                let pelvis =
                    yaw_rotation(h) * rot_z(yaw) * rot_y(-f * PELVIS_DROP_DEG * right_stance);
                let swing_l = f * st.arm_swing_deg * right_strike;
                // The hands trail the swing a little (a quarter cycle behind).
                let trail = f * st.wrist_deg * (PI * (t - 0.5 * ts) / ts).cos();
                // Now and then the walker looks about.
                let look = st.look_deg * (TAU * st.look_hz * t + st.look_phase).sin();
                let u = Upper {
                    lean: 3.0 * f,
                    twist: -0.8 * yaw,
                    head_yaw: -0.2 * yaw + look,
                    flex: [swing_l, -swing_l],
                    elbow: [
                        f * (12.0 + 8.0 * right_strike.max(0.0)),
                        f * (12.0 + 8.0 * (-right_strike).max(0.0)),
                    ],
                    protraction: [st.girdle * swing_l, -st.girdle * swing_l],
                    // Each shoulder rises a little as its arm swings out either way.
                    elevation: [
                        0.5 * st.girdle * swing_l.abs(),
                        0.5 * st.girdle * swing_l.abs(),
                    ],
                    wrist: [8.0 + trail, 8.0 - trail],
                    ..Upper::default()
                };
                Rig {
                    pelvis: Vector3::new(at.x, at.y, z),
                    body: upper_body(pelvis, &u),
                    feet,
                }
            }
            Track::Spin { angle, from, to } => {
                let u = ((t - from) / (to - from).max(1e-9)).clamp(0.0, 1.0);
                let yaw = angle * smoother(u);
                let dip = 0.015 * d.scale() * (PI * u).sin().powi(2);
                Rig {
                    pelvis: Vector3::new(0.0, 0.0, d.neutral - dip),
                    body: upper_body(
                        yaw_rotation(yaw),
                        &Upper {
                            head_yaw: 10.0 * (PI * u).sin() * angle.signum(),
                            ..Upper::default()
                        },
                    ),
                    feet,
                }
            }
        }
    }
}

/// A foot `u` (0..1) through its swing: the toe travels on a low arch, the heel comes down from
/// its push-off raise through a little dorsiflexion to the toes-up of heel strike, the heel
/// landing on the floor at the step's place.
fn swing(d: &Dims, s: &Footstep, u: f64) -> FootTarget {
    let e = smoother(u);
    let a = s.from.toe(d);
    // Where the toe is at heel strike: the heel on the floor at the step's place, toes up.
    let b = FootTarget::on_heel(heel_point(d, &s.to), s.to.yaw, s.strike, d, true).toe;
    let lift = s.clearance * (PI * u).sin().powi(2);
    let toe = Vector3::new(
        a.x + (b.x - a.x) * e,
        a.y + (b.y - a.y) * e,
        a.z + (b.z - a.z) * e + lift,
    );
    let yaw = s.from.yaw + wrap_pi(s.to.yaw - s.from.yaw) * e;
    let heel = s.heel * (1.0 - e) - s.strike * e - 10f64.to_radians() * (PI * u).sin().powi(2);
    // Toes up never put the heel through the floor: with the heel (Winter: 3.8 % of the
    // height behind the ankle) at least 1 cm above it until it strikes, whatever the step's
    // clearance.
    let toe_to_heel = d.tip.y + HEEL_BEHIND_ANKLE * d.height;
    let margin = 0.01 * (1.0 - e);
    let room = ((toe.z - margin) / toe_to_heel).clamp(0.0, 1.0).asin();
    FootTarget::on_toe(toe, yaw, heel.max(-room), false)
}

/// The heel's floor point of a foot flat at `place`.
fn heel_point(d: &Dims, place: &Place) -> Vector3<f64> {
    Vector3::new(place.x, place.y, 0.0)
        + yaw_rotation(place.yaw) * Vector3::new(0.0, -HEEL_BEHIND_ANKLE * d.height, 0.0)
}
