//! Virtual walks for binding from motion: a subject drawn from a seed stands, walks a short
//! path with turns (arms swinging), stops and stands still, wearing nodes with random strapping,
//! drift and noise. Sampled directly from the performer (no network), at the rate the live tool
//! resamples the stream to.

use crate::LabError;
use flextrack_bvh::Bvh;
use flextrack_calib::features::{Capture, max_deviation_deg, mean_rotation};
use flextrack_calib::walk::Recording;
use flextrack_shared::body::Segment;
use flextrack_shared::math::GRAVITY;
use flextrack_shared::math::{Rotation, yaw_rotation};
use flextrack_shared::pose::Gesture;
use flextrack_sim::clip::Clip;
use flextrack_sim::performer::{Activity, Execution, Performer};
use flextrack_sim::{SimConfig, draw_session};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// How a virtual walk is made.
#[derive(Debug, Clone)]
pub struct WalkConditions {
    /// Seconds of walking (the path is drawn to take about this long).
    pub walk_s: f64,
    pub noise_deg: f64,
    pub drift_deg_per_min: f64,
    /// Accelerometer noise (g, per axis); infinite: no accelerations recorded.
    pub acc_noise_g: f64,
    /// Accelerometer bias (g, standard deviation per axis), fixed per node.
    pub acc_bias_g: f64,
    /// Where a node sits on its segment: up to this fraction of the segment's length from its
    /// middle along it (uniform), and off its axis by a normal offset of this standard
    /// deviation (metres) across it (the node is on the skin, not on the bone).
    pub placement_along: f64,
    pub placement_across_m: f64,
    /// Every node's samples are up to this old (seconds, uniform, fixed per node) against the
    /// recording's clock: when the sensor took them vs when the service stamped them.
    pub clock_offset_s: f64,
    /// Play this BVH file (looping) instead of the performer's own walk.
    pub clip: Option<(String, Arc<Bvh>)>,
    /// Sensors without a magnetometer (6-axis fusion, as the JY901's AXIS6 mode or any
    /// accelerometer + gyroscope recording fused offline): every node's heading starts at a
    /// zero of its own, a constant yaw drawn per node (uniform), beside its drift.
    pub six_axis: bool,
    /// The accelerometer's range, g per axis (HuGaDB's sensors: 2): readings beyond it clip;
    /// infinite: none.
    pub acc_range_g: f64,
    /// A walker whose gait has the other chirality: the walk method's one side feature
    /// (unary 4, how the sagittal swing couples with roll: a mirror image reverses it) negated
    /// for every node after the analysis. The 6-axis model bound real walkers' legs to the
    /// wrong sides on it; this asks whether the 9-axis model would too (the sides there also come
    /// from the shared heading and the lever arms).
    pub reverse_chirality: bool,
}

impl Default for WalkConditions {
    fn default() -> WalkConditions {
        WalkConditions {
            walk_s: 15.0,
            noise_deg: 0.2,
            drift_deg_per_min: 0.5,
            acc_noise_g: 0.01,
            acc_bias_g: 0.02,
            placement_along: 0.25,
            placement_across_m: 0.04,
            clock_offset_s: 0.01,
            clip: None,
            six_axis: false,
            acc_range_g: f64::INFINITY,
            reverse_chirality: false,
        }
    }
}

impl WalkConditions {
    /// The default walk with sensor noise and drift doubled (the evaluation's third condition).
    pub fn noise_and_drift_doubled() -> WalkConditions {
        let d = WalkConditions::default();
        WalkConditions {
            noise_deg: 2.0 * d.noise_deg,
            drift_deg_per_min: 2.0 * d.drift_deg_per_min,
            ..d
        }
    }

    /// Sensors like HuGaDB's: 6-axis fusion (a heading of its own per node) and a ±2 g
    /// accelerometer.
    pub fn six_axis_2g() -> WalkConditions {
        WalkConditions {
            six_axis: true,
            acc_range_g: 2.0,
            ..WalkConditions::default()
        }
    }
}

/// One virtual walk: the recording the tool would make, and the truth.
#[derive(Debug, Clone)]
pub struct WalkSession {
    pub seed: u64,
    pub body_height_m: f64,
    /// Segment and `segment_from_sensor` of every node, in node order.
    pub truth: Vec<(Segment, Rotation)>,
    pub recording: Recording,
    /// Seconds from the walk's prompt to the end of the recording.
    pub walk_s: f64,
    /// The still T-pose after the walk.
    pub tpose: Capture,
    /// Every gesture, after the T-pose, for the follow-up of unsure nodes.
    pub gestures: Vec<Capture>,
}

/// The resampling rate of recordings, Hz.
pub const RATE_HZ: f64 = 100.0;

/// Simulates a walk for a subject drawn from `seed` wearing one node on each of `segments`.
pub fn simulate_walk(
    seed: u64,
    segments: &[Segment],
    cond: &WalkConditions,
) -> Result<WalkSession, LabError> {
    let cfg = SimConfig {
        nodes: segments.len(),
        segments: segments.to_vec(),
        seed: Some(seed),
        noise_deg: cond.noise_deg,
        drift_deg_per_min: cond.drift_deg_per_min,
        ..SimConfig::default()
    };
    let (body, heading, specs) = draw_session(&cfg, seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x3A1C_0B1D);
    let performer = Performer::new(
        body.clone(),
        heading,
        Execution::default(),
        ChaCha8Rng::seed_from_u64(seed.wrapping_mul(17) ^ 3),
    );
    let stand_s = rng.random_range(0.8..2.0);
    performer.push(0.0, Activity::Stand, 0.0, 0.0);
    let walk_end = match &cond.clip {
        None if rng.random_bool(0.5) => {
            // A path of 3-10 m legs joined by turns on 0.8-1.6 m arcs (as the prompt-following
            // performer walks).
            let walk = performer.walk_path(cond.walk_s * 1.6);
            let d = walk.duration().unwrap_or(cond.walk_s);
            performer.push(stand_s, walk, 0.0, 0.0);
            stand_s + d
        }
        None => {
            // Short straight legs joined by turns either way on 1 m arcs, about `walk_s` long
            // at ~1.1 m/s.
            let mut legs = Vec::new();
            let mut left = cond.walk_s * 1.6;
            while left > 0.5 {
                let len = rng.random_range(2.5..5.0f64).min(left);
                let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                legs.push((len, sign * rng.random_range(60.0..150.0)));
                left -= len + 1.5;
            }
            let walk = performer.walk_legs(&legs);
            let d = walk.duration().unwrap_or(cond.walk_s);
            performer.push(stand_s, walk, 0.0, 0.0);
            stand_s + d
        }
        Some((name, bvh)) => {
            let clip = Clip::from_bvh(bvh, name, &body).map_err(|e| LabError::Svm {
                what: format!("clip {name}"),
                detail: e.to_string(),
            })?;
            performer.push(stand_s, Activity::Clip(Arc::new(clip)), 0.6, 0.0);
            stand_s + cond.walk_s
        }
    };
    let sd = cond.noise_deg.to_radians();
    // 6-axis sensors: a heading zero of each node's own (drawn apart from every other draw, so
    // that the other conditions' walks stay as they were).
    let yaw0: Vec<f64> = {
        let mut r = ChaCha8Rng::seed_from_u64(seed ^ 0x6A71_5E05);
        specs
            .iter()
            .map(|_| {
                let y = r.random_range(-std::f64::consts::PI..std::f64::consts::PI);
                if cond.six_axis { y } else { 0.0 }
            })
            .collect()
    };
    let clean = |pose: &flextrack_sim::performer::WorldPose, t: f64| {
        specs
            .iter()
            .zip(&yaw0)
            .map(|(spec, y0)| {
                let m = &spec.model;
                yaw_rotation(y0 + m.drift_rad_per_s * t)
                    * pose.world_from_segment[m.segment.index()]
                    * m.segment_from_sensor
            })
            .collect::<Vec<Rotation>>()
    };
    let sensor = |rng: &mut ChaCha8Rng, pose: &flextrack_sim::performer::WorldPose, t: f64| {
        clean(pose, t)
            .into_iter()
            .map(|q| q * Rotation::from_scaled_axis(crate::session::gaussian3(rng, sd)))
            .collect::<Vec<Rotation>>()
    };
    // Every node's place on its segment, its accelerometer's bias and its clock's lag.
    let nodes: Vec<(f64, Vector3<f64>, Vector3<f64>, f64)> = specs
        .iter()
        .map(|_| {
            let along = if cond.placement_along > 0.0 {
                rng.random_range(-cond.placement_along..=cond.placement_along)
            } else {
                0.0
            };
            let across = crate::session::gaussian3(&mut rng, cond.placement_across_m);
            let bias = crate::session::gaussian3(&mut rng, cond.acc_bias_g);
            let lag = if cond.clock_offset_s > 0.0 {
                rng.random_range(0.0..cond.clock_offset_s)
            } else {
                0.0
            };
            (along, across, bias, lag)
        })
        .collect();
    // As the live tool records: from the first tick at which some node has turned more than
    // 10 degrees from where it was at the prompt, for `walk_s`.
    let walk_ticks = (cond.walk_s * RATE_HZ) as usize;
    let limit = ((walk_end + 5.0) * RATE_HZ) as usize;
    // Noise-free orientation of every node (drift included), and where the node is (on its
    // segment, as placed) and how its segment is turned, for the specific force.
    let mut series: Vec<Vec<Rotation>> = vec![Vec::with_capacity(walk_ticks + 3); specs.len()];
    let mut at: Vec<Vec<(Vector3<f64>, Rotation)>> =
        vec![Vec::with_capacity(walk_ticks + 3); specs.len()];
    let mut first: Option<Vec<Rotation>> = None;
    let mut started: Option<usize> = None;
    let mut k = 0usize;
    // One tick more than recorded: the lagging nodes are read between it and the one before.
    while series[0].len() < walk_ticks + 3 && k < limit {
        let t = k as f64 / RATE_HZ;
        let pose = performer.sample(t);
        let qs = clean(&pose, t);
        if started.is_none() {
            let f = first.get_or_insert_with(|| qs.clone());
            if qs
                .iter()
                .zip(f.iter())
                .any(|(a, b)| a.angle_to(b) > 10f64.to_radians())
            {
                started = Some(k);
            } else {
                k += 1;
                continue;
            }
        }
        let fk = performer
            .body
            .forward_kinematics(&pose.pelvis_position, &pose.world_from_segment);
        for (i, q) in qs.into_iter().enumerate() {
            series[i].push(q);
            let seg = specs[i].model.segment.index();
            let (o, tip) = (fk.origins[seg].coords, fk.tips[seg].coords);
            let (along, across, _, _) = nodes[i];
            let w_seg = pose.world_from_segment[seg];
            // Across the segment: what lies along its axis is `along`'s.
            let axis = (tip - o).try_normalize(1e-9).unwrap_or_else(Vector3::zeros);
            let off = w_seg * across;
            at[i].push((
                0.5 * (o + tip) + (tip - o) * along + off - axis * axis.dot(&off),
                w_seg * specs[i].model.segment_from_sensor,
            ));
        }
        k += 1;
    }
    let recorded = k as f64 / RATE_HZ;
    // Each node as its clock has it: `lag` seconds before the recording's tick.
    for (i, node) in nodes.iter().enumerate() {
        let f = node.3 * RATE_HZ;
        let lerp_q = |a: &Rotation, b: &Rotation| {
            *a * Rotation::from_scaled_axis((a.inverse() * b).scaled_axis() * (1.0 - f))
        };
        series[i] = series[i]
            .windows(2)
            .map(|w| lerp_q(&w[0], &w[1]))
            .map(|q| q * Rotation::from_scaled_axis(crate::session::gaussian3(&mut rng, sd)))
            .collect();
        at[i] = at[i]
            .windows(2)
            .map(|w| (w[0].0 * f + w[1].0 * (1.0 - f), lerp_q(&w[0].1, &w[1].1)))
            .collect();
    }
    // Then the T-pose and (for the lab to pick from) every gesture, as the prompts would ask
    // for them.
    let react = rng.random_range(0.5..1.5);
    let t_tpose = recorded + react;
    performer.push(t_tpose, performer.hold(Gesture::TPose), 1.0, 0.0);
    let mut windows = vec![(Gesture::TPose, t_tpose + 1.5)];
    let mut t = t_tpose + 2.4;
    for g in flextrack_calib::model::TRAINED {
        performer.push(t, performer.hold(g), 1.0, 0.0);
        windows.push((g, t + 1.5));
        t += 3.0;
    }
    let acc_sd = cond.acc_noise_g;
    let mut acc: Vec<Vec<Vector3<f64>>> = vec![Vec::with_capacity(walk_ticks); specs.len()];
    for (i, node) in at.iter().enumerate() {
        for k in 1..node.len().saturating_sub(1) {
            let (a, b, c) = (node[k - 1].0, node[k].0, node[k + 1].0);
            let a_world = (a - 2.0 * b + c) * (RATE_HZ * RATE_HZ);
            let f = node[k].1.inverse() * (a_world + Vector3::new(0.0, 0.0, GRAVITY)) / GRAVITY;
            let v = crate::session::gaussian3(&mut rng, acc_sd);
            let range = cond.acc_range_g;
            acc[i].push((f + v + nodes[i].2).map(|x| x.clamp(-range, range)));
        }
    }
    // The accelerations need a tick either side: the recording is the ticks between.
    for node in &mut series {
        node.pop();
        node.remove(0);
    }
    let mut captures = Vec::new();
    for (g, start) in windows {
        let mut per_node: Vec<Vec<Rotation>> = vec![Vec::new(); specs.len()];
        for k in 0..8 {
            let ts = start + 0.4 * k as f64 / 7.0;
            let pose = performer.sample(ts);
            for (i, q) in sensor(&mut rng, &pose, ts).into_iter().enumerate() {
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
    Ok(WalkSession {
        seed,
        body_height_m: body.height_m,
        truth: specs
            .iter()
            .map(|s| (s.model.segment, s.model.segment_from_sensor))
            .collect(),
        recording: Recording {
            rate_hz: RATE_HZ,
            world_from_sensor: series,
            acc_sensor_g: if cond.acc_noise_g.is_finite() {
                acc
            } else {
                Vec::new()
            },
        },
        walk_s: recorded,
        tpose,
        gestures: captures,
    })
}

/// Training walk `k` of `seed`: training walks vary more than the evaluation's conditions:
/// 8-20 s long, sensor noise 0.1-0.5 deg, drift up to 1.5 deg/min, accelerometer noise
/// 0.005-0.03 g and bias up to 0.04 g, nodes up to 35 % of their segment from its middle and
/// up to 6 cm off its axis, clocks up to 15 ms behind.
///
/// `six_axis`: the walks of the 6-axis model (`train-motion --six-axis`): every node with a
/// heading of its own, and accelerometer ranges of 2, 4, 8 or 16 g.
pub fn training_walk(
    seed: u64,
    k: usize,
    six_axis: bool,
) -> Result<(WalkConditions, WalkSession), LabError> {
    let mut rng = ChaCha8Rng::seed_from_u64(crate::train::training_seed(seed, k) ^ 0x7A1_4E5);
    let cond = WalkConditions {
        walk_s: rng.random_range(8.0..20.0),
        noise_deg: rng.random_range(0.1..0.5),
        drift_deg_per_min: rng.random_range(0.0..1.5),
        acc_noise_g: rng.random_range(0.005..0.03),
        acc_bias_g: rng.random_range(0.0..0.04),
        placement_along: rng.random_range(0.0..0.35),
        placement_across_m: rng.random_range(0.0..0.06),
        clock_offset_s: rng.random_range(0.0..0.015),
        clip: None,
        six_axis,
        acc_range_g: if six_axis {
            [2.0, 4.0, 8.0, 16.0][(crate::train::training_seed(seed, k) % 4) as usize]
        } else {
            f64::INFINITY
        },
        reverse_chirality: false,
    };
    let s = simulate_walk(crate::train::training_seed(seed, k), &Segment::ALL, &cond)?;
    Ok((cond, s))
}

/// Trains the motion model on `sessions` virtual walks drawn from `seed` (training seeds).
pub fn train_motion(
    seed: u64,
    sessions: usize,
    sure_margin: f64,
    six_axis: bool,
    mut progress: impl FnMut(usize),
) -> Result<flextrack_calib::walk::MotionModel, LabError> {
    let mut walks = Vec::with_capacity(sessions);
    for k in 0..sessions {
        let (_, s) = training_walk(seed, k, six_axis)?;
        let a = flextrack_calib::walk::analyse(&s.recording).map_err(|e| LabError::Svm {
            what: format!("training walk {k}"),
            detail: e.to_string(),
        })?;
        walks.push((a, s.truth.iter().map(|t| t.0).collect()));
        progress(k + 1);
    }
    let mut model = crate::walk_train::fit_walk_model(&walks, seed, sure_margin);
    if six_axis {
        model.id = format!("{}-6d", model.id);
        model.six_axis = true;
    }
    Ok(model)
}

/// Bound / unsure / wrong over held-out virtual walks.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct MotionTally {
    pub condition: String,
    pub sessions: usize,
    /// Every node sure from the walk alone.
    pub bound_by_motion: usize,
    /// Bound after the gestures that settle the unsure nodes.
    pub bound_after_gestures: usize,
    /// Nodes bound from the walk (sure), over all sessions.
    pub nodes_sure: usize,
    pub nodes: usize,
    /// Gestures asked for, over all sessions.
    pub gestures_asked: usize,
    /// Sessions where a gesture had to be repeated, or no heading came out (nothing written).
    pub not_bound: usize,
    /// Sessions written with at least one node on the wrong segment.
    pub wrong_bindings_written: usize,
    /// Nodes the walk was sure of but had wrong (caught or not).
    pub sure_but_wrong: usize,
    /// Mean seconds from the start of the walk to the result (walk, T-pose, gestures).
    pub mean_time_s: f64,
    pub mean_strapping_deg: f64,
    pub worst_strapping_deg: f64,
    /// Lowest and highest score per node of the best binding (the model's training walks
    /// score `MotionModel::lowest_training_score` or more).
    pub score_range: (f64, f64),
    /// Why sessions were not bound (first few).
    pub reasons: Vec<String>,
}

/// Runs the motion method on `sessions` held-out walks.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_motion(
    model: &flextrack_calib::walk::MotionModel,
    pose_model: &flextrack_calib::model::Model,
    name: &str,
    cond: &WalkConditions,
    sessions: usize,
    seed: u64,
    segments: &[Segment],
    mut progress: impl FnMut(usize),
) -> Result<MotionTally, LabError> {
    use flextrack_calib::walk::{Settled, analyse, bind, gestures_to_settle, settle};
    let mut t = MotionTally {
        condition: name.to_owned(),
        sessions,
        ..MotionTally::default()
    };
    let (mut strap_sum, mut strap_n, mut time_sum) = (0.0, 0usize, 0.0);
    for k in 0..sessions {
        let s = simulate_walk(crate::train::evaluation_seed(seed, k), segments, cond)?;
        let body = flextrack_shared::body::BodyModel::from_height(s.body_height_m);
        let a = match analyse(&s.recording) {
            Ok(mut a) => {
                if cond.reverse_chirality {
                    for u in &mut a.unary {
                        u[4] = -u[4];
                    }
                }
                a
            }
            Err(e) => {
                t.not_bound += 1;
                if t.reasons.len() < 8 {
                    t.reasons.push(format!("session {k}: {e}"));
                }
                progress(k + 1);
                continue;
            }
        };
        let b = bind(model, &a, segments);
        let bound: Vec<Segment> = b.iter().map(|r| r.segment).collect();
        let per_node = model.score(&a, &bound) / bound.len().max(1) as f64;
        t.score_range = if k == 0 {
            (per_node, per_node)
        } else {
            (t.score_range.0.min(per_node), t.score_range.1.max(per_node))
        };
        let gestures = gestures_to_settle(&b);
        t.nodes += b.len();
        for r in &b {
            if r.sure {
                t.nodes_sure += 1;
                if r.segment != s.truth[r.node].0 {
                    t.sure_but_wrong += 1;
                }
            }
        }
        t.gestures_asked += gestures.len();
        time_sum += s.walk_s + 1.0 + 1.9 + 3.0 * gestures.len() as f64;
        match settle(
            pose_model,
            &s.recording,
            &a,
            &b,
            &s.tpose,
            &s.gestures,
            &body,
            !cond.six_axis,
        )? {
            Settled::Bound { nodes, .. } => {
                let wrong = nodes.iter().any(|r| r.segment != s.truth[r.node].0);
                if wrong {
                    t.wrong_bindings_written += 1;
                } else if gestures.is_empty() {
                    t.bound_by_motion += 1;
                } else {
                    t.bound_after_gestures += 1;
                }
                for r in &nodes {
                    if r.segment == s.truth[r.node].0 {
                        let d = r.segment_from_sensor * s.truth[r.node].1.inverse();
                        let e = if cond.six_axis {
                            // 6-axis: the node's own heading zero is in its strapping by
                            // design; what must be right is the tilt.
                            (d * Vector3::z()).angle(&Vector3::z()).to_degrees()
                        } else {
                            r.segment_from_sensor
                                .angle_to(&s.truth[r.node].1)
                                .to_degrees()
                        };
                        strap_sum += e;
                        strap_n += 1;
                        t.worst_strapping_deg = t.worst_strapping_deg.max(e);
                    }
                }
            }
            Settled::Repeat { gesture, reason } => {
                t.not_bound += 1;
                if t.reasons.len() < 8 {
                    t.reasons
                        .push(format!("session {k}: {gesture} again: {reason}"));
                }
            }
            Settled::NoHeading(why) => {
                t.not_bound += 1;
                if t.reasons.len() < 8 {
                    t.reasons.push(format!("session {k}: {why}"));
                }
            }
        }
        progress(k + 1);
    }
    t.mean_strapping_deg = strap_sum / strap_n.max(1) as f64;
    t.mean_time_s = time_sum / sessions.max(1) as f64;
    Ok(t)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use flextrack_calib::walk::{MotionError, MotionModel, Problem, analyse, bind, problems};

    fn walk(seed: u64) -> WalkSession {
        simulate_walk(seed, &Segment::ALL, &WalkConditions::default()).unwrap()
    }

    #[test]
    fn six_axis_sensors_differ_by_a_heading_of_their_own_and_clip_at_their_range() {
        let segs = [Segment::Pelvis, Segment::LeftFoot, Segment::RightForearm];
        let plain = simulate_walk(77, &segs, &WalkConditions::default()).unwrap();
        let six = simulate_walk(77, &segs, &WalkConditions::six_axis_2g()).unwrap();
        let mut offsets = Vec::new();
        for (a, b) in plain
            .recording
            .world_from_sensor
            .iter()
            .zip(&six.recording.world_from_sensor)
        {
            assert_eq!(a.len(), b.len());
            // The same walk, each node turned by one constant yaw (noise aside).
            let d: Vec<Rotation> = a.iter().zip(b).map(|(p, q)| q * p.inverse()).collect();
            let first = d[0];
            assert!(
                (first * nalgebra::Vector3::z() - nalgebra::Vector3::z()).norm() < 0.02,
                "a yaw"
            );
            for x in &d {
                assert!(x.angle_to(&first).to_degrees() < 2.0);
            }
            offsets.push(first.angle());
        }
        assert!(offsets.iter().any(|o| o.to_degrees() > 5.0), "{offsets:?}");
        for acc in &six.recording.acc_sensor_g {
            assert!(acc.iter().all(|a| a.iter().all(|v| v.abs() <= 2.0)));
        }
        let peak = plain
            .recording
            .acc_sensor_g
            .iter()
            .flatten()
            .flat_map(|a| a.iter().copied())
            .fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(peak > 2.0, "the plain walk's feet exceed 2 g: {peak}");
    }

    #[test]
    fn a_held_out_walk_binds_only_what_is_true() {
        let model = MotionModel::default_model().unwrap();
        for seed in [9_001, 9_002] {
            let s = walk(crate::train::evaluation_seed(seed, 0));
            let a = analyse(&s.recording).unwrap();
            assert!(problems(&s.recording, &a).is_empty());
            let b = bind(&model, &a, &Segment::ALL);
            let sure: Vec<_> = b.iter().filter(|r| r.sure).collect();
            assert!(sure.len() >= 6, "{b:?}");
            for r in sure {
                assert_eq!(r.segment, s.truth[r.node].0, "{r:?}");
            }
        }
    }

    #[test]
    fn the_walks_once_bound_wrong_are_not() {
        // Held-out walks with doubled noise and drift. Seed 31, session 518: its sternum node
        // sits where a right shoulder node would, and margins from the worst case of
        // cross-validation alone let the two be exchanged, sure by 3.9. Seed 37, session 479:
        // the left shoulder node's small swing blurred out of phase with the gait, counted in
        // full through its pairs with every limb, had it taken for the sternum, sure by 15.
        let model = MotionModel::default_model().unwrap();
        for (seed, session) in [(31, 518), (37, 479)] {
            let s = simulate_walk(
                crate::train::evaluation_seed(seed, session),
                &Segment::ALL,
                &WalkConditions::noise_and_drift_doubled(),
            )
            .unwrap();
            let a = analyse(&s.recording).unwrap();
            for r in bind(&model, &a, &Segment::ALL).iter().filter(|r| r.sure) {
                assert_eq!(
                    r.segment, s.truth[r.node].0,
                    "seed {seed}, session {session}: {r:?}"
                );
            }
        }
    }

    #[test]
    fn the_shoulders_sides_come_from_where_they_sit() {
        use flextrack_calib::walk::{lateral_offset, lateral_sign};
        let s = walk(crate::train::evaluation_seed(9_003, 0));
        let truth: Vec<Segment> = s.truth.iter().map(|t| t.0).collect();
        let node = |seg: Segment| truth.iter().position(|x| *x == seg).unwrap();
        let (ls, rs) = (node(Segment::LeftShoulder), node(Segment::RightShoulder));
        let a = analyse(&s.recording).unwrap();
        let sign = lateral_sign(&a, &truth).unwrap();
        let (dx, se) = lateral_offset(&a, ls, rs, sign).unwrap();
        assert!(dx > 0.05 && dx > 4.0 * se, "{dx} +- {se}");
        // Both ways round, the same distance.
        let (back, _) = lateral_offset(&a, rs, ls, sign).unwrap();
        assert!((back + dx).abs() < 1e-9);
        // Without accelerations, no side test and no lever-arm features.
        let mut rec = s.recording.clone();
        rec.acc_sensor_g.clear();
        let a = analyse(&rec).unwrap();
        assert!(lateral_offset(&a, ls, rs, sign).is_none());
        assert!(a.pair[ls][rs][3].is_nan());
        let model = MotionModel::default_model().unwrap();
        assert!(model.score(&a, &truth).is_finite());
    }

    #[test]
    fn a_node_that_does_not_move_is_named() {
        let mut s = walk(11);
        let still = s.recording.world_from_sensor[3][0];
        for q in &mut s.recording.world_from_sensor[3] {
            *q = still;
        }
        let a = analyse(&s.recording).unwrap();
        assert_eq!(problems(&s.recording, &a), vec![Problem::Still(vec![3])]);
    }

    #[test]
    fn two_nodes_on_one_segment_are_named() {
        let mut s = walk(12);
        let other = flextrack_shared::pose::rot_x(70.0);
        let copy: Vec<Rotation> = s.recording.world_from_sensor[4]
            .iter()
            .map(|q| q * other)
            .collect();
        s.recording.world_from_sensor[9] = copy;
        let a = analyse(&s.recording).unwrap();
        assert_eq!(problems(&s.recording, &a), vec![Problem::Together(4, 9)]);
    }

    #[test]
    fn a_subject_who_stands_still_is_told_to_walk() {
        let mut s = walk(13);
        for node in &mut s.recording.world_from_sensor {
            let q = node[0];
            for v in node.iter_mut() {
                *v = q;
            }
        }
        assert!(matches!(
            analyse(&s.recording),
            Err(MotionError::NoWalking(_))
        ));
        s.recording
            .world_from_sensor
            .iter_mut()
            .for_each(|n| n.truncate(300));
        assert!(matches!(
            analyse(&s.recording),
            Err(MotionError::TooShort(_))
        ));
    }
}
