//! The performer's timeline: activities made from the subject's body and execution, pushed
//! with their transitions, and [`Performer::sample`], the truth at any time.

use super::*;
use flextrack_shared::body::{BodyModel, SEGMENT_COUNT, Segment};
use flextrack_shared::math::{Rotation, heading_of, wrap_pi, yaw_rotation};
use flextrack_shared::pose::{BodyPose, Gesture, GestureShape, gesture_pose, rot_axis, slerp};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::{PI, TAU};
use std::sync::{Arc, Mutex, RwLock};

impl Performer {
    /// A performer of `body` standing at the origin facing `heading` (radians, 0 = north).
    pub fn new(body: BodyModel, heading: f64, execution: Execution, rng: ChaCha8Rng) -> Performer {
        let first = Step {
            start: 0.0,
            activity: Activity::Idle,
            transition: 0.0,
            origin: Vector3::zeros(),
            heading,
        };
        Performer {
            dims: Dims::of(&body),
            body,
            execution,
            steps: RwLock::new(vec![first]),
            rng: Mutex::new(rng),
        }
    }

    /// A deterministic session of about `minutes` for offline benchmarks: a subject drawn from
    /// `seed` (height 1.55-1.95 m, any heading) standing at the origin, then
    /// [`Performer::session_script`] from t = 0 (grounded from the first instant). Sample it
    /// with [`Performer::sample`]; [`Performer::end`] says when it is over.
    pub fn session(seed: u64, minutes: f64) -> Performer {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let height = rng.random_range(1.55..1.95);
        let heading = rng.random_range(-PI..PI);
        Performer::session_with(BodyModel::from_height(height), heading, seed, minutes)
    }

    /// [`Performer::session`] for a given body and initial heading (radians, 0 = north).
    pub fn session_with(body: BodyModel, heading: f64, seed: u64, minutes: f64) -> Performer {
        let p = Performer::new(
            body,
            heading,
            Execution::default(),
            ChaCha8Rng::seed_from_u64(seed ^ 0x5E55_10F0_0D00),
        );
        let s = p.session_script(minutes);
        p.push(0.0, s, 0.0, 0.0);
        p
    }

    /// The heading the performer faced at the start, radians (0 = north, counter-clockwise).
    pub fn initial_heading(&self) -> f64 {
        read(&self.steps).first().map_or(0.0, |s| s.heading)
    }

    /// When the timeline's last step ends by itself (`None` when it is endless).
    pub fn end(&self) -> Option<f64> {
        let steps = read(&self.steps);
        let last = steps.last()?;
        last.activity.duration().map(|d| last.start + d)
    }

    /// A new held-gesture activity with this execution's own variation.
    pub fn hold(&self, gesture: Gesture) -> Activity {
        let mut rng = lock(&self.rng);
        let e = self.execution;
        let n = |rng: &mut ChaCha8Rng, sd: f64| -> f64 {
            Normal::new(0.0, sd.max(1e-9)).map_or(0.0, |d| d.sample(rng))
        };
        let base = GestureShape::default();
        let shape = GestureShape {
            elbow_deg: (base.elbow_deg + n(&mut rng, e.shape_sd_deg)).clamp(100.0, 175.0),
            head_down_deg: base.head_down_deg + n(&mut rng, e.shape_sd_deg),
            thigh_out_deg: base.thigh_out_deg + n(&mut rng, e.shape_sd_deg),
            hip_flexion_deg: base.hip_flexion_deg + n(&mut rng, e.shape_sd_deg),
            arms_down_deg: base.arms_down_deg + n(&mut rng, e.shape_sd_deg),
            bow_deg: base.bow_deg + n(&mut rng, e.shape_sd_deg),
        };
        let mut joint_error = [Rotation::identity(); SEGMENT_COUNT];
        for j in joint_error.iter_mut() {
            let axis = Vector3::new(n(&mut rng, 1.0), n(&mut rng, 1.0), n(&mut rng, 1.0));
            if axis.norm() > 1e-6 {
                *j = rot_axis(axis, n(&mut rng, e.joint_sd_deg));
            }
        }
        let pose = gesture_pose(gesture, &shape, &self.body).perturbed(&joint_error);
        Activity::Hold {
            gesture,
            shape,
            pose,
            sway_phase: rng.random_range(0.0..TAU),
        }
    }

    /// Walking about `length_m` metres (1 m to 10 km) along a path drawn from the performer's
    /// random stream: straight legs of 3-10 m joined by turns of 45-120 degrees either way
    /// (arcs of 0.8-1.6 m radius), at this execution's own speed (about 1.1 m/s scaled by
    /// height) and cadence.
    pub fn walk_path(&self, length_m: f64) -> Activity {
        let mut rng = lock(&self.rng);
        let path = Path::random(&mut *rng, finite(length_m, 100.0).clamp(1.0, 10_000.0));
        Activity::WalkPath(Arc::new(Gait::walk(&self.dims, path, &mut *rng)))
    }

    /// Walking a given path: `legs` of (straight metres, then a turn in degrees, positive to
    /// the left, on an arc of 1 m radius); the last turn is ignored. For tests and scripted
    /// scenes.
    pub fn walk_legs(&self, legs: &[(f64, f64)]) -> Activity {
        let mut rng = lock(&self.rng);
        let path = Path::from_legs(legs, 1.0);
        Activity::WalkPath(Arc::new(Gait::walk(&self.dims, path, &mut *rng)))
    }

    /// Turning on the spot by `degrees` (positive to the left), a step pair per 50 degrees.
    pub fn turn(&self, degrees: f64) -> Activity {
        Activity::Turn(Arc::new(Gait::spin(
            &self.dims,
            finite(degrees, 0.0).clamp(-720.0, 720.0).to_radians(),
        )))
    }

    /// A crouch of this execution's own depth: the pelvis 0.40-0.60 m lower (scaled by body
    /// height against 1.75 m).
    pub fn crouch(&self) -> Activity {
        let depth = lock(&self.rng).random_range(0.40..0.60) * self.dims.scale();
        self.crouch_to(depth)
    }

    /// A crouch lowering the pelvis by `depth_m` (at most 70 % of the leg length).
    pub fn crouch_to(&self, depth_m: f64) -> Activity {
        let depth = finite(depth_m, 0.5).clamp(0.02, 0.7 * self.dims.reach());
        Activity::Crouch(Crouch {
            depth_m: depth,
            down_s: 1.0 + 0.6 * depth / 0.5,
            hold_s: 0.6,
            up_s: 1.0 + 0.6 * depth / 0.5,
        })
    }

    /// A jump of this execution's own height (0.12-0.28 m of flight rise), in place.
    pub fn jump(&self) -> Activity {
        let h = lock(&self.rng).random_range(0.12..0.28);
        self.jump_with(h, 0.0)
    }

    /// A jump whose flight rises `height_m` (0.02-0.6 m) and carries `distance_m` forward
    /// (0-1 m).
    pub fn jump_with(&self, height_m: f64, distance_m: f64) -> Activity {
        Activity::Jump(Jump::new(
            &self.dims,
            finite(height_m, 0.2).clamp(0.02, 0.6),
            finite(distance_m, 0.0).clamp(0.0, 1.0),
        ))
    }

    /// Sitting down on a chair for 2.5-4 s and standing up.
    pub fn sit(&self) -> Activity {
        let s = lock(&self.rng).random_range(2.5..4.0);
        self.sit_for(s)
    }

    /// Sitting down, staying `seated_s` seconds (0-600), standing up.
    pub fn sit_for(&self, seated_s: f64) -> Activity {
        Activity::Sit(Sit {
            down_s: 1.6,
            seated_s: finite(seated_s, 3.0).clamp(0.0, 600.0),
            up_s: 1.6,
            seat_m: self.dims.ankle + self.dims.shank,
        })
    }

    /// A script of grounded activities played one after the other, each `(activity, seconds)`:
    /// the seconds are how long an endless one ([`Activity::Stand`]) lasts; the others take
    /// their own time. Looping, it starts again where it ended.
    pub fn script(
        &self,
        items: Vec<(Activity, f64)>,
        looping: bool,
    ) -> Result<Activity, ScriptError> {
        Ok(Activity::Script(Arc::new(Script::new(items, looping)?)))
    }

    /// The mixed session [`Performer::session`] plays, drawn from the performer's random
    /// stream: blocks of walking a path (100 m with turns in the first block, 20-60 m later),
    /// turns on the spot, crouches, a jump (in place, later forward), sitting on a chair and
    /// standing idle, until `minutes` (0.1 to 1440) are filled. Not looping: at the end the
    /// performer stands still.
    pub fn session_script(&self, minutes: f64) -> Activity {
        let total = finite(minutes, 10.0).clamp(0.1, 1440.0) * 60.0;
        let draw = |lo: f64, hi: f64| lock(&self.rng).random_range(lo..hi);
        let side = || {
            if lock(&self.rng).random_bool(0.5) {
                1.0
            } else {
                -1.0
            }
        };
        let mut items: Vec<(Activity, f64)> = vec![(Activity::Stand, 3.0)];
        let mut t = 3.0;
        let mut block = 0usize;
        let add = |items: &mut Vec<(Activity, f64)>, t: &mut f64, a: Activity, seconds: f64| {
            *t += a.duration().unwrap_or(seconds);
            items.push((a, seconds));
        };
        while t < total {
            let first = block == 0;
            add(
                &mut items,
                &mut t,
                self.walk_path(if first { 100.0 } else { draw(20.0, 60.0) }),
                0.0,
            );
            add(&mut items, &mut t, Activity::Stand, draw(1.0, 3.0));
            add(
                &mut items,
                &mut t,
                self.turn(side() * draw(90.0, 180.0)),
                0.0,
            );
            for _ in 0..(1 + usize::from(draw(0.0, 1.0) < 0.5)) {
                add(&mut items, &mut t, self.crouch(), 0.0);
            }
            add(&mut items, &mut t, Activity::Stand, draw(1.0, 2.0));
            if block.is_multiple_of(2) {
                let distance = if first { 0.0 } else { draw(0.2, 0.5) };
                add(
                    &mut items,
                    &mut t,
                    self.jump_with(draw(0.12, 0.28), distance),
                    0.0,
                );
                add(&mut items, &mut t, Activity::Stand, draw(1.0, 2.0));
            }
            add(&mut items, &mut t, self.walk_path(draw(10.0, 30.0)), 0.0);
            add(&mut items, &mut t, self.sit(), 0.0);
            add(&mut items, &mut t, Activity::Stand, draw(2.0, 5.0));
            add(
                &mut items,
                &mut t,
                self.turn(side() * draw(45.0, 120.0)),
                0.0,
            );
            block += 1;
        }
        match Script::new(items, false) {
            Ok(s) => Activity::Script(Arc::new(s)),
            Err(_) => Activity::Stand,
        }
    }

    /// Appends a step starting at `start` (seconds) that blends in over `transition` seconds and
    /// turns the subject by `turn` radians on the way. Steps must be appended in time order; one
    /// that starts before the last is moved to the last one's start. A grounded step after a
    /// grounded one starts in the stance the previous one is in at `start` (after it ended: its
    /// final stance, so the feet do not move; before: the blend slides the feet, which are then
    /// not in contact).
    pub fn push(&self, start: f64, activity: Activity, transition: f64, turn: f64) {
        let mut steps = write(&self.steps);
        let last_start = steps.last().map_or(0.0, |s| s.start);
        let start = start.max(last_start);
        let (origin, heading) = match steps.last() {
            Some(prev) => self.frame_after(prev, start),
            None => (Vector3::zeros(), 0.0),
        };
        steps.push(Step {
            start,
            activity,
            transition,
            origin,
            heading: heading + turn,
        });
    }

    /// Where a step leaves the performer at `t`: floor position and heading.
    fn frame_after(&self, prev: &Step, t: f64) -> (Vector3<f64>, f64) {
        let tl = (t - prev.start).max(0.0);
        if let Some(rig) = prev.activity.rig(&self.dims, tl, None) {
            // The stance: between the ankles, facing the feet's mean heading.
            let rig = rig.moved(&prev.origin, prev.heading);
            let a = rig.feet[LEFT].ankle(&self.dims);
            let b = rig.feet[RIGHT].ankle(&self.dims);
            let ha = heading_of(&rig.feet[LEFT].rot).unwrap_or(prev.heading);
            let hb = heading_of(&rig.feet[RIGHT].rot).unwrap_or(prev.heading);
            let mid = (a + b) * 0.5;
            return (Vector3::new(mid.x, mid.y, 0.0), ha + wrap_pi(hb - ha) * 0.5);
        }
        let lp = self.local(prev, t);
        let world = yaw_rotation(prev.heading) * lp.displacement;
        (prev.origin + world, prev.heading + lp.turn)
    }

    /// Start time and label of the step in force at `t` (inside a script: its current item).
    pub fn activity_at(&self, t: f64) -> (f64, String) {
        let steps = read(&self.steps);
        let k = current(&steps, t);
        (
            steps[k].start,
            steps[k].activity.label_at((t - steps[k].start).max(0.0)),
        )
    }

    /// End of the timeline: start of the last step.
    pub fn last_start(&self) -> f64 {
        read(&self.steps).last().map_or(0.0, |s| s.start)
    }

    /// The performer's world pose at `t` seconds.
    pub fn sample(&self, t: f64) -> WorldPose {
        let steps = read(&self.steps);
        let k = current(&steps, t);
        let step = &steps[k];
        let cur = self.parts(step, t);
        let parts = if k > 0 && step.transition > 0.0 && t < step.start + step.transition {
            let s = smoothstep((t - step.start) / step.transition);
            let prev = self.parts(&steps[k - 1], t);
            self.blend(prev, cur, s)
        } else {
            cur
        };
        drop(steps);
        self.finish(parts)
    }

    fn parts(&self, step: &Step, t: f64) -> Parts {
        let tl = (t - step.start).max(0.0);
        if let Some(rig) = step.activity.rig(&self.dims, tl, None) {
            return Parts::Rig(rig.moved(&step.origin, step.heading));
        }
        let (body, pos, heading, height) = self.world_parts(step, t);
        Parts::Free {
            body,
            pos,
            heading,
            height,
        }
    }

    fn blend(&self, prev: Parts, cur: Parts, s: f64) -> Parts {
        match (prev, cur) {
            (
                Parts::Free {
                    body: pb,
                    pos: pp,
                    heading: ph,
                    height: phh,
                },
                Parts::Free {
                    body,
                    pos,
                    heading,
                    height,
                },
            ) => {
                let dh = wrap_pi(heading - ph);
                Parts::Free {
                    body: pb.blend(&body, s),
                    pos: pp + (pos - pp) * s,
                    heading: ph + dh * s,
                    height: phh + (height - phh) * s,
                }
            }
            (Parts::Rig(a), Parts::Rig(b)) => Parts::Rig(a.blend(&b, s)),
            (a, b) => {
                let (wa, pa) = self.world_of(a);
                let (wb, pb) = self.world_of(b);
                let mut world = wa;
                for i in 0..SEGMENT_COUNT {
                    world[i] = slerp(&wa[i], &wb[i], s);
                }
                Parts::World {
                    world,
                    pelvis: pa + (pb - pa) * s,
                }
            }
        }
    }

    /// World orientations and pelvis position of any parts (grounded ones solved).
    fn world_of(&self, p: Parts) -> ([Rotation; SEGMENT_COUNT], Vector3<f64>) {
        match p {
            Parts::Free {
                body,
                pos,
                heading,
                height,
            } => {
                let world = yaw_rotation(heading);
                let mut w = body.0;
                for r in w.iter_mut() {
                    *r = world * *r;
                }
                (w, Vector3::new(pos.x, pos.y, height))
            }
            Parts::Rig(rig) => rig.solve(&self.dims),
            Parts::World { world, pelvis } => (world, pelvis),
        }
    }

    fn finish(&self, parts: Parts) -> WorldPose {
        let contact = match &parts {
            Parts::Rig(rig) => Some([rig.feet[LEFT].contact, rig.feet[RIGHT].contact]),
            _ => None,
        };
        let (world_from_segment, pelvis) = self.world_of(parts);
        let pelvis_position = Point3::from(pelvis);
        let fk = self
            .body
            .forward_kinematics(&pelvis_position, &world_from_segment);
        let foot = |seg: Segment, side: usize| {
            let ankle = fk.origins[seg.index()];
            let toe = fk.tips[seg.index()];
            let contact = match contact {
                Some(c) => c[side],
                None => toe.z < 0.02 || ankle.z - self.dims.ankle < 0.02,
            };
            FootTruth {
                ankle,
                toe,
                contact,
            }
        };
        WorldPose {
            pelvis_position,
            world_from_segment,
            feet: [foot(LeftFoot, LEFT), foot(RightFoot, RIGHT)],
            grounded: contact.is_some(),
        }
    }

    fn world_parts(&self, step: &Step, t: f64) -> (BodyPose, Vector3<f64>, f64, f64) {
        let lp = self.local(step, t);
        let pos = step.origin + yaw_rotation(step.heading) * lp.displacement;
        (lp.body, pos, step.heading + lp.turn, lp.pelvis_height)
    }

    fn local(&self, step: &Step, t: f64) -> LocalPose {
        let tl = (t - step.start).max(0.0);
        let standing = self.body.offset(Pelvis).z;
        let still = |body: BodyPose| LocalPose {
            body,
            displacement: Vector3::zeros(),
            turn: 0.0,
            pelvis_height: standing,
        };
        match &step.activity {
            Activity::Hold {
                pose, sway_phase, ..
            } => still(sway(pose, tl, *sway_phase, self.execution.sway_deg)),
            Activity::Idle => still(idle(tl)),
            Activity::Wave => still(wave(tl)),
            Activity::Walk => walk(tl, standing),
            Activity::Clip(clip) => clip.local_pose(tl, standing),
            // Grounded activities are placed by their rigs; this is only their fallback.
            _ => still(neutral_upper(Rotation::identity())),
        }
    }
}
