//! Virtual calibration sessions without a network: the emulator's performer and sensor model,
//! sampled directly. Used to train the model and to evaluate the whole pipeline on held-out
//! subjects.

use crate::LabError;
use flextrack_calib::features::{Capture, max_deviation_deg, mean_rotation};
use flextrack_shared::body::Segment;
use flextrack_shared::math::{Rotation, yaw_rotation};
use flextrack_shared::pose::Gesture;
use flextrack_sim::performer::{Execution, Performer};
use flextrack_sim::{SimConfig, draw_session};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How hard the sessions are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conditions {
    pub execution: Execution,
    /// The subject turns up to this much (either way) between the T-pose and each gesture.
    pub max_turn_deg: f64,
    pub noise_deg: f64,
    pub drift_deg_per_min: f64,
}

impl Default for Conditions {
    fn default() -> Conditions {
        Conditions {
            execution: Execution::default(),
            max_turn_deg: 0.0,
            noise_deg: 0.2,
            drift_deg_per_min: 0.5,
        }
    }
}

/// One virtual session: what the tool would capture, and the truth.
#[derive(Debug, Clone)]
pub struct SyntheticSession {
    pub seed: u64,
    pub body_height_m: f64,
    pub heading: f64,
    /// Segment and `segment_from_sensor` of every node.
    pub truth: Vec<(Segment, Rotation)>,
    pub tpose: Capture,
    pub gestures: Vec<Capture>,
}

const HOLD_SAMPLES: usize = 8;

/// Three independent normal draws of standard deviation `sd` (Box-Muller: rand_distr is not
/// needed for this), in the order the lab has always drawn them.
pub fn gaussian3(rng: &mut ChaCha8Rng, sd: f64) -> Vector3<f64> {
    let mut v = Vector3::zeros();
    for k in 0..3 {
        let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
        v[k] = sd * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
    }
    v
}

/// Simulates the T-pose and `gestures` for a subject drawn from `seed`, wearing one node on
/// each of `segments`.
pub fn simulate(
    seed: u64,
    segments: &[Segment],
    gestures: &[Gesture],
    cond: &Conditions,
) -> Result<SyntheticSession, LabError> {
    let cfg = SimConfig {
        nodes: segments.len(),
        segments: segments.to_vec(),
        seed: Some(seed),
        noise_deg: cond.noise_deg,
        drift_deg_per_min: cond.drift_deg_per_min,
        execution: cond.execution,
        ..SimConfig::default()
    };
    let (body, heading, specs) = draw_session(&cfg, seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xCA11_B0A7);
    let performer = Performer::new(
        body.clone(),
        heading,
        cond.execution,
        ChaCha8Rng::seed_from_u64(seed.wrapping_mul(31) ^ 7),
    );
    performer.push(0.0, performer.hold(Gesture::TPose), 0.0, 0.0);
    let mut windows = vec![(Gesture::TPose, 1.2)];
    let mut t = 2.0;
    for g in gestures {
        let turn = if cond.max_turn_deg > 0.0 {
            rng.random_range(-cond.max_turn_deg..=cond.max_turn_deg)
                .to_radians()
        } else {
            0.0
        };
        performer.push(t, performer.hold(*g), 1.0, turn);
        windows.push((*g, t + 1.5));
        t += 3.0;
    }
    let noise = |rng: &mut ChaCha8Rng| {
        Rotation::from_scaled_axis(gaussian3(rng, cond.noise_deg.to_radians()))
    };
    let mut captures = Vec::new();
    for (g, start) in windows {
        let mut per_node: Vec<Vec<Rotation>> = vec![Vec::new(); specs.len()];
        for k in 0..HOLD_SAMPLES {
            let ts = start + 0.4 * k as f64 / (HOLD_SAMPLES - 1) as f64;
            let pose = performer.sample(ts);
            for (i, spec) in specs.iter().enumerate() {
                let m = &spec.model;
                let q = yaw_rotation(m.drift_rad_per_s * ts)
                    * pose.world_from_segment[m.segment.index()]
                    * m.segment_from_sensor
                    * noise(&mut rng);
                per_node[i].push(q);
            }
        }
        let means: Vec<Rotation> = per_node.iter().map(|q| mean_rotation(q)).collect();
        let dev = per_node
            .iter()
            .zip(&means)
            .map(|(q, m)| max_deviation_deg(q, m))
            .fold(0.0, f64::max);
        captures.push(Capture {
            pose: g,
            world_from_sensor: means,
            max_deviation_deg: dev,
        });
    }
    let tpose = captures.remove(0);
    Ok(SyntheticSession {
        seed,
        body_height_m: body.height_m,
        heading,
        truth: specs
            .iter()
            .map(|s| (s.model.segment, s.model.segment_from_sensor))
            .collect(),
        tpose,
        gestures: captures,
    })
}
