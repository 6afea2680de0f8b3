//! The estimator's public face and its bookkeeping: construction, new bodies and re-centring,
//! the frame entry point, inputs sanitised, leg chains and rejoining legs, the start.

use super::*;
use flextrack_shared::body::{BodyModel, SEGMENT_COUNT, Segment};
use flextrack_shared::math::Rotation;
use nalgebra::{Point3, Vector3};

impl RootEstimator {
    /// An estimator for `body` with the default tuning. The first frame puts the lowest foot on
    /// the floor at z = 0 with the pelvis above the world origin (for a subject standing in the
    /// T-pose that is `body.standing_pelvis_position()`).
    pub fn new(body: &BodyModel) -> RootEstimator {
        RootEstimator::with_config(body, LocomotionConfig::default())
    }

    /// The same with a tuning of one's own.
    pub fn with_config(body: &BodyModel, cfg: LocomotionConfig) -> RootEstimator {
        let standing = body.standing_pelvis_position();
        let pose = body.forward_kinematics(&standing, &[Rotation::identity(); SEGMENT_COUNT]);
        let foot = FootState {
            contact: true,
            lock: Point3::origin(),
            pivot: Pivot::Flat,
        };
        let foot_point = [
            pose.tips[Segment::LeftFoot.index()],
            pose.tips[Segment::RightFoot.index()],
        ];
        RootEstimator {
            body: body.clone(),
            cfg,
            geom: Geometry::of(body, &cfg),
            start: Some(Start::Floor {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            }),
            clock: false,
            time: 0.0,
            pelvis: standing,
            floor_z: 0.0,
            feet: [foot; 2],
            leader: 0,
            leader_since: f64::NEG_INFINITY,
            flight: None,
            last_pelvis_rotation: Rotation::identity(),
            prev_sole: [Sole::ZERO; 2],
            rel_velocity: Vector3::zeros(),
            prev_thigh_foot: [[Rotation::identity(); 2]; 2],
            hip_rate: [0.0; 2],
            foot_rate: [0.0; 2],
            foot_still_since: [None; 2],
            swinging: false,
            swing_cue_since: None,
            velocity: Vector3::zeros(),
            inertial: None,
            prev_force: None,
            prev_pelvis: standing,
            prev_pelvis_shown: standing,
            history: [(0.0, Point3::origin()); HISTORY],
            history_len: 0,
            history_head: 0,
            supported_since: None,
            landing_until: f64::NEG_INFINITY,
            landed_at: f64::NEG_INFINITY,
            off_level_since: None,
            crouching: false,
            pin: [Vector3::zeros(); 2],
            pin_speed: [0.0; 2],
            leg_sources: [0; 2],
            out: RootOutput {
                time_s: 0.0,
                pelvis_position: standing,
                pelvis_velocity: Vector3::zeros(),
                floor_z: 0.0,
                contact: [true; 2],
                contact_weight: [0.5; 2],
                pivot: [Pivot::Flat; 2],
                foot_point,
                phase: Phase::Standing,
                world_from_segment: [Rotation::identity(); SEGMENT_COUNT],
                pose,
            },
        }
    }

    pub fn config(&self) -> &LocomotionConfig {
        &self.cfg
    }

    /// The body model in use.
    pub fn body(&self) -> &BodyModel {
        &self.body
    }

    /// A new body model (a new calibration). The feet in contact stay where they are and the
    /// pelvis follows from the new leg lengths at the next frame; the floor is kept. Does not
    /// allocate.
    pub fn set_body(&mut self, body: &BodyModel) {
        self.body.clone_from(body);
        self.geom = Geometry::of(body, &self.cfg);
        self.history_len = 0;
        self.restart_velocity();
    }

    /// Re-centres: at the next frame the pelvis is at `pelvis` and the floor is where the lowest
    /// foot is then; contacts start afresh. A non-finite position is ignored.
    pub fn reset(&mut self, pelvis: Point3<f64>) {
        if pelvis.coords.iter().all(|c| c.is_finite()) {
            self.start = Some(Start::Pelvis(pelvis));
        }
    }

    /// Re-centres: at the next frame the pelvis is above `(x, y)` with the lowest foot on a floor
    /// at height `floor_z`. Non-finite values are ignored.
    pub fn reset_on_floor(&mut self, x: f64, y: f64, floor_z: f64) {
        if x.is_finite() && y.is_finite() && floor_z.is_finite() {
            self.start = Some(Start::Floor { x, y, z: floor_z });
        }
    }

    /// The last estimate.
    pub fn output(&self) -> &RootOutput {
        &self.out
    }

    /// One frame. `time_s`: seconds, monotonic (a frame at the same or an earlier time, or at a
    /// non-finite time, is taken at the last time: the pose is re-evaluated but nothing
    /// time-dependent advances). `world_from_segment`: every segment's orientation (ENU);
    /// `live`: whether it comes from a live node (a segment that is not live, or whose
    /// quaternion is not finite, follows its parent; see [`RootOutput::world_from_segment`]).
    /// `force`: specific force for flight detection ([`SpecificForce::NONE`] without
    /// accelerometers).
    pub fn update(
        &mut self,
        time_s: f64,
        world_from_segment: &[Rotation; SEGMENT_COUNT],
        live: &[bool; SEGMENT_COUNT],
        force: &SpecificForce,
    ) -> &RootOutput {
        let (world, whole, sources) = self.sanitise(world_from_segment, live);
        let sole = [self.sole(&world, 0), self.sole(&world, 1)];
        for leg in 0..2 {
            if sources[leg] != self.leg_sources[leg] && self.start.is_none() {
                self.rejoin(leg, &world, &sole[leg]);
            }
        }
        self.leg_sources = sources;

        let mut dt = 0.0;
        let mut restarted = false;
        if time_s.is_finite() {
            if !self.clock {
                self.time = time_s;
                self.clock = true;
            } else if time_s > self.time {
                dt = time_s - self.time;
                self.time = time_s;
            } else if time_s < self.time - self.cfg.max_gap_s {
                // The clock restarted (a replay from its beginning): a gap on a new time base.
                self.rebase(time_s - self.time);
                restarted = true;
            }
        }
        let now = self.time;
        let gap = dt > self.cfg.max_gap_s || restarted;
        // The step the filters and the flight integrate over.
        let step = if gap { 0.0 } else { dt };
        if gap {
            self.history_len = 0;
            self.restart_velocity();
        }

        self.leg_rates(&world, step);
        for (since, rate) in self.foot_still_since.iter_mut().zip(self.foot_rate) {
            if step > 0.0 && rate < FOOT_STILL_RAD_S {
                since.get_or_insert(now);
            } else {
                *since = None;
            }
        }
        if let Some(start) = self.start.take() {
            self.begin(start, &sole, now);
        } else {
            self.track(&sole, whole, force, now, step, gap);
        }
        self.finish(&world, &sole, now, step);
        &self.out
    }

    /// Moves every stored time by `delta` (a new time base).
    fn rebase(&mut self, delta: f64) {
        self.time += delta;
        self.leader_since += delta;
        self.landing_until += delta;
        self.landed_at += delta;
        for t in [
            &mut self.supported_since,
            &mut self.off_level_since,
            &mut self.swing_cue_since,
        ]
        .into_iter()
        .flatten()
        {
            *t += delta;
        }
        if let Some(fl) = &mut self.flight {
            fl.start += delta;
        }
        for h in &mut self.history {
            h.0 += delta;
        }
    }

    /// A leg whose chain jumped because a node of it came or went (a node's first sample after
    /// start-up, a node lost): what the frames before showed of that leg says nothing of where
    /// its foot is now. Its foot is locked again where the chain puts it now (so the body does
    /// not move), its pin and rates start again, and its pivot's motion is not taken as the
    /// foot sliding.
    fn rejoin(&mut self, leg: usize, world: &[Rotation; SEGMENT_COUNT], sole: &Sole) {
        let [thigh, _, foot] = LEGS[leg];
        self.prev_thigh_foot[leg] = [world[thigh.index()], world[foot.index()]];
        self.hip_rate[leg] = 0.0;
        self.foot_rate[leg] = 0.0;
        self.foot_still_since[leg] = None;
        let f = &mut self.feet[leg];
        f.lock = self.pelvis + sole.point(f.pivot);
        self.prev_sole[leg] = *sole;
        self.pin[leg] = Vector3::zeros();
        // Not pinned until its speed is known again.
        self.pin_speed[leg] = 1.0;
    }

    /// Orientations with the fallbacks, whether each leg's three segments are live, and per
    /// leg which of the pelvis, thigh, shank and foot are (bits 0-3).
    fn sanitise(
        &mut self,
        input: &[Rotation; SEGMENT_COUNT],
        live: &[bool; SEGMENT_COUNT],
    ) -> ([Rotation; SEGMENT_COUNT], [bool; 2], [u8; 2]) {
        let mut world = [Rotation::identity(); SEGMENT_COUNT];
        let mut good = [false; SEGMENT_COUNT];
        for seg in Segment::ALL {
            let i = seg.index();
            let q = input[i].quaternion();
            let n = q.norm();
            good[i] = live[i] && q.coords.iter().all(|c| c.is_finite()) && n > 0.5 && n < 2.0;
            world[i] = if good[i] {
                Rotation::new_normalize(*q)
            } else {
                match seg.parent() {
                    Some(p) => world[p.index()],
                    None => self.last_pelvis_rotation,
                }
            };
        }
        if good[Segment::Pelvis.index()] {
            self.last_pelvis_rotation = world[Segment::Pelvis.index()];
        }
        // A shank without a node between a live thigh and foot: halfway between them (the knee
        // and the ankle share the bend) rather than a straight knee.
        for [thigh, shank, foot] in LEGS {
            let (t, f) = (thigh.index(), foot.index());
            if !good[shank.index()] && good[t] && good[f] {
                world[shank.index()] = world[t].slerp(&world[f], 0.5);
            }
        }
        let whole = LEGS.map(|leg| leg.iter().all(|s| good[s.index()]));
        let sources = LEGS.map(|leg| {
            let mut bits = u8::from(good[Segment::Pelvis.index()]);
            for (k, s) in leg.iter().enumerate() {
                bits |= u8::from(good[s.index()]) << (k + 1);
            }
            bits
        });
        (world, whole, sources)
    }

    /// The thighs' flexion rates and the feet's angular speeds, filtered.
    fn leg_rates(&mut self, world: &[Rotation; SEGMENT_COUNT], step: f64) {
        let lateral = world[Segment::Pelvis.index()] * Vector3::x();
        for (leg, [thigh, _, foot]) in LEGS.iter().enumerate() {
            let now = [world[thigh.index()], world[foot.index()]];
            if step > 0.0 {
                let k = 1.0 - (-step / self.cfg.slip_tau_s.max(1e-6)).exp();
                let turn = |i: usize| {
                    (now[i] * self.prev_thigh_foot[leg][i].inverse()).scaled_axis() / step
                };
                let hip = turn(0).dot(&lateral);
                let foot = turn(1).norm();
                if hip.is_finite() && foot.is_finite() {
                    self.hip_rate[leg] += (hip - self.hip_rate[leg]) * k;
                    self.foot_rate[leg] += (foot - self.foot_rate[leg]) * k;
                }
            }
            self.prev_thigh_foot[leg] = now;
        }
    }

    /// The sole of leg `leg` relative to the pelvis origin, world axes.
    fn sole(&self, world: &[Rotation; SEGMENT_COUNT], leg: usize) -> Sole {
        let [thigh, shank, foot] = LEGS[leg];
        let [hip_o, knee_o, ankle_o] = self.geom.joints[leg];
        let hip = world[Segment::Pelvis.index()] * hip_o;
        let knee = hip + world[thigh.index()] * knee_o;
        let ankle = knee + world[shank.index()] * ankle_o;
        let r = world[foot.index()];
        Sole {
            heel: ankle + r * self.geom.sole[0],
            flat: ankle + r * self.geom.sole[1],
            toe: ankle + r * self.geom.sole[2],
        }
    }

    /// The first frame, or the first after a reset.
    pub(crate) fn begin(&mut self, start: Start, sole: &[Sole; 2], now: f64) {
        let lo = sole[0].lowest_z().min(sole[1].lowest_z());
        let (pelvis, floor) = match start {
            Start::Pelvis(p) => (p, p.z + lo),
            Start::Floor { x, y, z } => (Point3::new(x, y, z - lo), z),
        };
        self.pelvis = pelvis;
        self.floor_z = floor;
        self.flight = None;
        for (foot, s) in self.feet.iter_mut().zip(sole) {
            foot.pivot = s.pivot_after(Pivot::Flat, self.cfg.pivot_on_m, self.cfg.pivot_off_m);
            foot.contact = s.lowest_z() - lo <= self.cfg.contact_on_rel_m;
            foot.lock = pelvis + s.point(foot.pivot);
        }
        self.lead(
            usize::from(sole[1].lowest_z() < sole[0].lowest_z()),
            now,
            true,
        );
        self.history_len = 0;
        self.prev_sole = *sole;
        self.pin = [Vector3::zeros(); 2];
        self.pin_speed = [0.0; 2];
        self.prev_pelvis_shown = pelvis;
        self.supported_since = None;
        self.landing_until = f64::NEG_INFINITY;
        self.off_level_since = None;
        self.restart_velocity();
    }

    /// A new stance leader; `settled`: as if after a long double support (equal weights).
    pub(crate) fn lead(&mut self, foot: usize, now: f64, settled: bool) {
        self.leader = foot;
        self.leader_since = if settled {
            now - 4.0 * self.cfg.share_after_s.max(self.cfg.transfer_s)
        } else {
            now
        };
    }

    fn restart_velocity(&mut self) {
        self.rel_velocity = Vector3::zeros();
        self.hip_rate = [0.0; 2];
        self.foot_rate = [0.0; 2];
        self.foot_still_since = [None; 2];
        self.velocity = Vector3::zeros();
        self.inertial = None;
        self.prev_pelvis = self.pelvis;
    }
}
