//! The tests' own walker: a scripted gait whose feet are planted exactly (a foot in contact
//! does not move), its sole shapes, noise, and the figures a run is judged by (error per distance,
//! skate, jumps). Apart from the emulator's performer on purpose: the estimator is judged on a
//! subject whose truth is known to the millimetre.

use super::*;
use std::f64::consts::TAU;

pub(super) const LIVE: [bool; SEGMENT_COUNT] = [true; SEGMENT_COUNT];
/// Truth is integrated at 1 kHz.
pub(super) const TRUTH_HZ: f64 = 1000.0;

pub(super) fn rx(deg: f64) -> Rotation {
    Rotation::from_axis_angle(&Vector3::x_axis(), deg.to_radians())
}
pub(super) fn ry(deg: f64) -> Rotation {
    Rotation::from_axis_angle(&Vector3::y_axis(), deg.to_radians())
}
pub(super) fn rz(deg: f64) -> Rotation {
    Rotation::from_axis_angle(&Vector3::z_axis(), deg.to_radians())
}

/// Degrees: hip flexion (thigh forward of vertical), knee flexion, ankle dorsiflexion (toes
/// up), relative to an upright frame.
#[derive(Clone, Copy)]
pub(super) struct Leg {
    pub(super) hip: f64,
    pub(super) knee: f64,
    pub(super) ankle: f64,
}

/// Orientations of the whole body: `frame` is the legs' upright frame (heading), `pelvis`
/// the pelvis (and trunk) orientation, `feet` the heading frames of the feet (the foot
/// pitch is `hip - knee + ankle` about their x axis).
pub(super) fn body_pose(
    frame: Rotation,
    pelvis: Rotation,
    legs: [Leg; 2],
    feet: [Rotation; 2],
) -> [Rotation; SEGMENT_COUNT] {
    let mut w = [pelvis; SEGMENT_COUNT];
    for ((leg, a), foot) in LEGS.iter().zip(legs).zip(feet) {
        let thigh = frame * rx(a.hip);
        let shank = thigh * rx(-a.knee);
        w[leg[0].index()] = thigh;
        w[leg[1].index()] = shank;
        w[leg[2].index()] = foot * rx(a.hip - a.knee + a.ankle);
    }
    for s in [LeftUpperArm, LeftForearm, LeftHand] {
        w[s.index()] = pelvis * ry(-80.0);
    }
    for s in [RightUpperArm, RightForearm, RightHand] {
        w[s.index()] = pelvis * ry(80.0);
    }
    w
}

/// The truth: the lowest sole point of either foot is on the floor (z = 0) and does not
/// slide; when another point becomes lower it takes over where it is (a rigid body rolling
/// on the floor). Between a scripted take-off and the first touch the pelvis is ballistic.
pub(super) struct Planter {
    pub(super) body: BodyModel,
    /// Sole points of the truth's feet, foot frame (not the estimator's).
    pub(super) sole: Vec<Vector3<f64>>,
    pub(super) anchor: (usize, usize),
    pub(super) anchor_world: Point3<f64>,
    pub(super) pelvis: Point3<f64>,
    pub(super) prev: Point3<f64>,
    pub(super) flight: Option<Vector3<f64>>,
}

impl Planter {
    pub(super) fn new(
        body: &BodyModel,
        sole: Vec<Vector3<f64>>,
        world: &[Rotation; SEGMENT_COUNT],
    ) -> Planter {
        let mut p = Planter {
            body: body.clone(),
            sole,
            anchor: (0, 0),
            anchor_world: Point3::origin(),
            pelvis: Point3::origin(),
            prev: Point3::origin(),
            flight: None,
        };
        let (foot, k, rel) = p.lowest(world);
        p.anchor = (foot, k);
        p.pelvis = Point3::new(0.0, 0.0, -rel.z);
        p.anchor_world = p.pelvis + rel;
        p.prev = p.pelvis;
        p
    }

    /// Sole point `k` of `foot` relative to the pelvis.
    pub(super) fn rel(
        &self,
        world: &[Rotation; SEGMENT_COUNT],
        foot: usize,
        k: usize,
    ) -> Vector3<f64> {
        let fk = self.body.forward_kinematics(&Point3::origin(), world);
        let f = FEET[foot].index();
        fk.origins[f].coords + world[f] * self.sole[k]
    }

    pub(super) fn lowest(&self, world: &[Rotation; SEGMENT_COUNT]) -> (usize, usize, Vector3<f64>) {
        let mut best = (0, 0, Vector3::new(0.0, 0.0, f64::INFINITY));
        for foot in 0..2 {
            for k in 0..self.sole.len() {
                let r = self.rel(world, foot, k);
                if r.z < best.2.z - 1e-12 {
                    best = (foot, k, r);
                }
            }
        }
        best
    }

    pub(super) fn step(
        &mut self,
        world: &[Rotation; SEGMENT_COUNT],
        take_off: bool,
    ) -> Point3<f64> {
        let dt = 1.0 / TRUTH_HZ;
        let before = self.pelvis;
        if take_off && self.flight.is_none() {
            self.flight = Some((self.pelvis - self.prev) / dt);
        }
        if let Some(mut v) = self.flight {
            self.pelvis += v * dt - Vector3::new(0.0, 0.0, 0.5 * GRAVITY * dt * dt);
            v.z -= GRAVITY * dt;
            self.flight = Some(v);
            let (foot, k, rel) = self.lowest(world);
            if v.z < 0.0 && self.pelvis.z + rel.z <= 0.0 {
                self.flight = None;
                self.anchor = (foot, k);
                self.anchor_world = self.pelvis + rel;
                self.anchor_world.z = 0.0;
                self.pelvis = self.anchor_world - rel;
            }
        } else {
            let (af, ak) = self.anchor;
            let rel_a = self.rel(world, af, ak);
            self.pelvis = self.anchor_world - rel_a;
            let (foot, k, rel) = self.lowest(world);
            if (foot, k) != self.anchor && rel.z < rel_a.z - 1e-12 {
                self.anchor = (foot, k);
                self.anchor_world = self.pelvis + rel;
                self.anchor_world.z = 0.0;
                self.pelvis = self.anchor_world - rel;
            }
        }
        self.prev = before;
        self.pelvis
    }
}

/// The estimator's own sole (heel, toe) for a truth that matches its model.
pub(super) fn model_sole(body: &BodyModel) -> Vec<Vector3<f64>> {
    let toe = body.tip(LeftFoot);
    vec![Vector3::new(0.0, -0.038 * body.height_m, toe.z), toe]
}

/// A different foot: rounder heel further forward, the ball of the foot, toe tip raised
/// (toe spring).
pub(super) fn other_sole(body: &BodyModel) -> Vec<Vector3<f64>> {
    let h = body.height_m;
    let toe = body.tip(LeftFoot);
    vec![
        Vector3::new(0.0, -0.030 * h, toe.z + 0.004),
        Vector3::new(0.0, -0.022 * h, toe.z),
        Vector3::new(0.0, 0.085 * h, toe.z),
        Vector3::new(0.0, toe.y, toe.z + 0.008),
    ]
}

/// One recorded run: truth at 1 kHz.
pub(super) struct Run {
    pub(super) world: Vec<[Rotation; SEGMENT_COUNT]>,
    pub(super) pelvis: Vec<Point3<f64>>,
    /// Anchor (foot, point) of the truth, `None` in flight.
    pub(super) anchor: Vec<Option<(usize, usize)>>,
    pub(super) sole: Vec<Vector3<f64>>,
}

pub(super) fn record(
    body: &BodyModel,
    sole: Vec<Vector3<f64>>,
    seconds: f64,
    pose: impl Fn(f64) -> ([Rotation; SEGMENT_COUNT], bool),
) -> Run {
    let n = (seconds * TRUTH_HZ) as usize;
    let (w0, _) = pose(0.0);
    let mut planter = Planter::new(body, sole.clone(), &w0);
    let mut run = Run {
        world: Vec::with_capacity(n),
        pelvis: Vec::with_capacity(n),
        anchor: Vec::with_capacity(n),
        sole,
    };
    for k in 0..n {
        let t = k as f64 / TRUTH_HZ;
        let (w, take_off) = pose(t);
        let p = planter.step(&w, take_off);
        run.world.push(w);
        run.pelvis.push(p);
        run.anchor
            .push(planter.flight.is_none().then_some(planter.anchor));
    }
    run
}

/// Orientation noise: a rotation of `sd_deg` per axis, deterministic.
pub(super) fn noisy(
    w: &[Rotation; SEGMENT_COUNT],
    seed: &mut u64,
    sd_deg: f64,
) -> [Rotation; SEGMENT_COUNT] {
    let mut out = *w;
    if sd_deg <= 0.0 {
        return out;
    }
    let mut gauss = || {
        // Sum of uniforms, variance 1.
        let mut s = 0.0;
        for _ in 0..12 {
            *seed ^= *seed << 13;
            *seed ^= *seed >> 7;
            *seed ^= *seed << 17;
            s += (*seed >> 11) as f64 / (1u64 << 53) as f64;
        }
        s - 6.0
    };
    for r in out.iter_mut() {
        let v = Vector3::new(gauss(), gauss(), gauss()) * sd_deg.to_radians();
        *r *= Rotation::from_scaled_axis(v);
    }
    out
}

#[derive(Debug, Default)]
pub(super) struct Figures {
    /// Largest horizontal pelvis error, m.
    pub(super) max_error: f64,
    pub(super) final_error: f64,
    /// Truth and estimated horizontal path lengths (sampled every second), m.
    pub(super) truth_path: f64,
    pub(super) est_path: f64,
    /// Largest horizontal slide of a truth-stance foot point in the estimate, per stance, m.
    pub(super) max_skate: f64,
    pub(super) mean_skate: f64,
    /// Largest vertical pelvis error, m.
    pub(super) max_height_error: f64,
    /// Deepest foot point of the estimate below the true floor (z = 0), m (positive = below).
    pub(super) max_penetration: f64,
    /// Largest difference between the estimate's and the truth's motion in one frame, m.
    pub(super) max_step: f64,
    /// When the deepest penetration happened, s.
    pub(super) penetration_at: f64,
    pub(super) nan: bool,
}

/// Feeds `run` to a fresh estimator at `hz` and measures it.
pub(super) fn evaluate(
    body: &BodyModel,
    run: &Run,
    hz: f64,
    noise_deg: f64,
    force: impl Fn(usize) -> SpecificForce,
) -> (Figures, Vec<RootOutput>) {
    let mut est = RootEstimator::new(body);
    let every = (TRUTH_HZ / hz).round() as usize;
    let mut fig = Figures::default();
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut outs = Vec::new();
    let mut last_sample: Option<(Point3<f64>, Point3<f64>)> = None;
    let mut prev_out: Option<(Point3<f64>, Point3<f64>)> = None;
    // Skate: per truth stance (contiguous anchor foot), per anchor point the estimate's
    // excursion from where it was when the point took over.
    let mut stance: Option<(usize, usize, Point3<f64>, f64, f64)> = None;
    let mut skates = Vec::new();
    for k in (0..run.world.len()).step_by(every) {
        let t = k as f64 / TRUTH_HZ;
        let w = noisy(&run.world[k], &mut seed, noise_deg);
        let out = est.update(t, &w, &LIVE, &force(k)).clone();
        let truth = run.pelvis[k];
        let p = out.pelvis_position;
        fig.nan |= !p.coords.iter().all(|c| c.is_finite());
        let e = (p.xy() - truth.xy()).norm();
        fig.max_error = fig.max_error.max(e);
        fig.final_error = e;
        fig.max_height_error = fig.max_height_error.max((p.z - truth.z).abs());
        if let Some((q, tq)) = prev_out {
            fig.max_step = fig.max_step.max(((p - q) - (truth - tq)).norm());
        }
        prev_out = Some((p, truth));
        for foot in FEET {
            let fk = &out.pose;
            let fi = foot.index();
            for s in &run.sole {
                let z = fk.origins[fi].z + (out.world_from_segment[fi] * s).z;
                if -z > fig.max_penetration {
                    fig.max_penetration = -z;
                    fig.penetration_at = t;
                }
            }
        }
        if k % (TRUTH_HZ as usize) == 0 {
            if let Some((tp, ep)) = last_sample {
                fig.truth_path += (truth.xy() - tp.xy()).norm();
                fig.est_path += (p.xy() - ep.xy()).norm();
            }
            last_sample = Some((truth, p));
        }
        // Skate of the truth's anchor point, seen in the estimate.
        match run.anchor[k] {
            Some((foot, point)) => {
                let fi = FEET[foot].index();
                let here = out.pose.origins[fi] + out.world_from_segment[fi] * run.sole[point];
                stance = match stance {
                    Some((sf, sp, start, sub, total)) if sf == foot => {
                        if sp == point {
                            let d = (here.xy() - start.xy()).norm();
                            Some((sf, sp, start, sub.max(d), total))
                        } else {
                            Some((sf, point, here, 0.0, total + sub))
                        }
                    }
                    other => {
                        if let Some((_, _, _, sub, total)) = other {
                            skates.push(sub + total);
                        }
                        Some((foot, point, here, 0.0, 0.0))
                    }
                };
            }
            None => {
                if let Some((_, _, _, sub, total)) = stance.take() {
                    skates.push(sub + total);
                }
            }
        }
        outs.push(out);
    }
    if !skates.is_empty() {
        fig.max_skate = skates.iter().copied().fold(0.0, f64::max);
        fig.mean_skate = skates.iter().sum::<f64>() / skates.len() as f64;
    }
    (fig, outs)
}

/// Heading of the walk (degrees): straight stretches and turns of both directions.
pub(super) fn walk_heading(t: f64) -> f64 {
    let turns = [
        (12.0, 90.0, 4.0),
        (27.0, -90.0, 3.0),
        (40.0, 180.0, 6.0),
        (55.0, -45.0, 2.0),
        (66.0, -120.0, 5.0),
    ];
    turns
        .iter()
        .map(|&(at, deg, dur)| deg * smoothstep((t - at) / dur))
        .sum()
}

pub(super) fn bump(x: f64) -> f64 {
    if x.abs() < 1.0 {
        (std::f64::consts::FRAC_PI_2 * x).cos().powi(2)
    } else {
        0.0
    }
}

/// One leg at gait phase `u` (0 = heel strike, toe-off at 0.62): the thigh swings
/// sinusoidally from -13 to +25 deg, the knee flexes 10 deg in the loading response and up to
/// 63 deg in the swing, the foot lands toes up, is flat in mid-stance, rolls onto its toes.
pub(super) fn gait_leg(u: f64) -> Leg {
    let u = u.rem_euclid(1.0);
    let hip = 6.0 + 19.0 * (TAU * (u - 0.95)).cos();
    let knee = 3.0 + 10.0 * bump((u - 0.15) / 0.15) + 60.0 * bump((u - 0.70) / 0.30);
    let pitch = if u < 0.08 {
        12.0 * (1.0 - smoothstep(u / 0.08))
    } else if u < 0.40 {
        0.0
    } else if u < 0.62 {
        -20.0 * smoothstep((u - 0.40) / 0.22)
    } else if u < 0.80 {
        -20.0 + 15.0 * smoothstep((u - 0.62) / 0.18)
    } else {
        -5.0 + 17.0 * smoothstep((u - 0.80) / 0.20)
    };
    Leg {
        hip,
        knee,
        ankle: pitch - (hip - knee),
    }
}

/// Walking at `stride_hz` strides per second along `heading` (degrees, of time). A foot
/// keeps the heading it landed with until it lifts (`twist`: it turns with the legs instead,
/// about its truth pivot); the pelvis rocks and turns a little with the stride.
pub(super) fn gait(
    t: f64,
    stride_hz: f64,
    heading: impl Fn(f64) -> f64,
    twist: bool,
) -> [Rotation; SEGMENT_COUNT] {
    let u = stride_hz * t;
    let phi = TAU * u;
    let frame = rz(heading(t));
    let pelvis = frame * rz(4.0 * phi.sin()) * ry(2.0 * (2.0 * phi).sin()) * rx(-3.0);
    let foot = |offset: f64| {
        if twist {
            return frame;
        }
        let v = u + offset;
        let n = v.floor();
        let (strike, next) = ((n - offset) / stride_hz, (n + 1.0 - offset) / stride_hz);
        let s = smoothstep((v - n - 0.62) / 0.38);
        rz(heading(strike) + (heading(next) - heading(strike)) * s)
    };
    body_pose(
        frame,
        pelvis,
        [gait_leg(u), gait_leg(u + 0.5)],
        [foot(0.0), foot(0.5)],
    )
}

pub(super) fn report(name: &str, f: &Figures) {
    println!(
        "{name}: path {:.1} m (estimate {:.1} m, {:+.2} %), max error {:.3} m ({:.2} %), \
         final {:.3} m, skate max {:.1} mm mean {:.1} mm, height error max {:.1} mm, \
         penetration {:.1} mm, largest jump {:.1} mm",
        f.truth_path,
        f.est_path,
        100.0 * (f.est_path / f.truth_path.max(1e-9) - 1.0),
        f.max_error,
        100.0 * f.max_error / f.truth_path.max(1e-9),
        f.final_error,
        1e3 * f.max_skate,
        1e3 * f.mean_skate,
        1e3 * f.max_height_error,
        1e3 * f.max_penetration,
        1e3 * f.max_step,
    );
}

/// Walking about 100 m (`seconds`), with turns.
pub(super) fn walk_run(
    body: &BodyModel,
    sole: Vec<Vector3<f64>>,
    twist: bool,
    seconds: f64,
) -> Run {
    record(body, sole, seconds, |t| {
        (gait(t, 0.95, walk_heading, twist), false)
    })
}

/// `jump`: the largest difference of one frame's motion from the truth's (orientation noise
/// alone moves the pelvis by a few millimetres from frame to frame).
pub(super) fn assert_walk(f: &Figures, error: f64, skate: f64, jump: f64) {
    assert!(!f.nan);
    assert!(f.truth_path > 100.0, "{f:?}");
    assert!(f.max_error < error * f.truth_path, "{f:?}");
    assert!((f.est_path / f.truth_path - 1.0).abs() < error, "{f:?}");
    assert!(f.max_skate < skate, "{f:?}");
    assert!(f.max_penetration < 0.01, "{f:?}");
    assert!(f.max_step < jump, "{f:?}");
}
