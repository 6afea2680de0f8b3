//! The walk method on real recordings (issue 29), and the lab's virtual walks measured beside
//! them: `flextrack-calib-lab evaluate --from-motion --recordings DIR`, and `flextrack-bench
//! real`'s walk rows.
//!
//! A recording is cut into windows of the tool's walk length; each window is analysed and bound
//! to the segments its labels name, its nodes in an order unrelated to the labels, and judged
//! against the labels: bound by the walk alone (every node sure and right), needs gestures (some
//! node not sure), refused (not a walk the method reads), and sure-but-wrong nodes (must be 0).
//! Beside the verdicts, what the walk looks like ([`WalkStats`]): the measure of the lab's
//! virtual sensors against real ones.

use crate::LabError;
use crate::walks::{WalkConditions, simulate_walk};
use flextrack_calib::walk::{MotionModel, Recording as Walk, UNARY, analyse, bind, problems};
use flextrack_recordings::{ReadOptions, Recording};
use flextrack_shared::body::Segment;
use flextrack_shared::math::{GRAVITY, Rotation};
use nalgebra::Vector3;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// The recording files under `paths` (files as given; directories searched for `.mvnx`,
/// `.csv` and `.txt`, licences left out), in name order.
pub fn recording_files(paths: &[PathBuf]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(p)
                .map(|d| d.flatten().map(|e| e.path()).collect())
                .unwrap_or_default();
            v.sort();
            for f in v {
                let name = f
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                if f.is_dir() {
                    out.extend(recording_files(&[f]));
                } else if (name.ends_with(".mvnx")
                    || name.ends_with(".csv")
                    || name.ends_with(".txt"))
                    && !name.starts_with("LICENSE")
                {
                    out.push(f);
                }
            }
        } else {
            out.push(p.clone());
        }
    }
    out
}

/// A segment's name in five characters (`LFt`, `RUA`, `Pel`), for tables.
pub fn short_name(s: Segment) -> String {
    let n = s.name();
    let side = if n.starts_with("Left") {
        "L"
    } else if n.starts_with("Right") {
        "R"
    } else {
        ""
    };
    let abbrev = match n.trim_start_matches("Left").trim_start_matches("Right") {
        "Pelvis" => "Pel",
        "Sternum" => "Ste",
        "Head" => "Hea",
        "Shoulder" => "Sh",
        "UpperArm" => "UA",
        "Forearm" => "FA",
        "Hand" => "Ha",
        "UpperLeg" => "UL",
        "LowerLeg" => "LL",
        "Foot" => "Ft",
        _ => "?",
    };
    format!("{side}{abbrev}")
}

/// What walks look like to the walk method and to a sensor person.
#[derive(Debug, Default, Clone, Serialize)]
pub struct WalkStats {
    /// Per walk: the stride frequency (Hz) and the true binding's score per node.
    pub stride_hz: Vec<f64>,
    pub score_per_node: Vec<f64>,
    /// Per node: its true segment, RMS angular rate (deg/s, the shared turn removed), the
    /// accelerometer's RMS deviation from 1 g, the share of its variance above 5 Hz, and each
    /// per-node feature's distance from the model's distribution for that segment (|z|).
    pub nodes: Vec<(Segment, f64, f64, f64, [f64; UNARY])>,
    /// Per node (as `nodes`): the share of the accelerometer's variance above 10 Hz (impacts
    /// and the skin's wobble: soft-tissue motion).
    pub above_10hz: Vec<f64>,
}

fn acc_stats(acc: &[Vector3<f64>], rate_hz: f64) -> (f64, f64, f64) {
    if acc.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let m: Vec<f64> = acc.iter().map(|a| a.norm()).collect();
    let dev = (m.iter().map(|v| (v - 1.0).powi(2)).sum::<f64>() / m.len() as f64).sqrt();
    // High-pass by a 0.2 s moving average (5 Hz): the share of the variance left.
    let half = ((0.1 * rate_hz).round() as usize).max(1);
    let smooth = flextrack_calib::walk::moving_average(&m, half);
    let mean = m.iter().sum::<f64>() / m.len() as f64;
    let var: f64 = m.iter().map(|v| (v - mean).powi(2)).sum();
    let hf: f64 = m.iter().zip(&smooth).map(|(v, s)| (v - s).powi(2)).sum();
    // And by a 0.1 s moving average (10 Hz).
    let half10 = ((0.05 * rate_hz).round() as usize).max(1);
    let smooth10 = flextrack_calib::walk::moving_average(&m, half10);
    let hf10: f64 = m.iter().zip(&smooth10).map(|(v, s)| (v - s).powi(2)).sum();
    let share = |x: f64| if var > 0.0 { x / var } else { f64::NAN };
    (dev, share(hf), share(hf10))
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n.max(1) as f64
}

impl WalkStats {
    /// Adds one walk (`truth`: every node's segment, in node order).
    pub fn add(&mut self, model: &MotionModel, walk: &Walk, truth: &[Segment]) {
        if let Ok(a) = analyse(walk) {
            self.add_analysed(model, walk, &a, truth);
        }
    }

    /// [`WalkStats::add`] for a walk already analysed (`a`, of `walk`).
    pub fn add_analysed(
        &mut self,
        model: &MotionModel,
        walk: &Walk,
        a: &flextrack_calib::walk::Analysis,
        truth: &[Segment],
    ) {
        self.stride_hz.push(a.stride_hz);
        self.score_per_node
            .push(model.score(a, truth) / truth.len().max(1) as f64);
        for (i, seg) in truth.iter().enumerate() {
            let d = &model.unary[seg.index()];
            let z: [f64; UNARY] =
                std::array::from_fn(|k| ((a.unary[i][k] - d.mean[k]) / d.sd[k]).abs());
            let (dev, hf, hf10) = walk
                .acc_sensor_g
                .get(i)
                .map_or((f64::NAN, f64::NAN, f64::NAN), |acc| {
                    acc_stats(acc, walk.rate_hz)
                });
            self.nodes.push((*seg, a.rate_dps[i], dev, hf, z));
            self.above_10hz.push(hf10);
        }
    }

    /// One line: stride, score, mean |z| per feature, and per segment rate / acc dev / HF share.
    pub fn line(&self, label: &str, segments: &[Segment]) -> String {
        let mut cells = Vec::new();
        for seg in segments {
            let of: Vec<usize> = (0..self.nodes.len())
                .filter(|&k| self.nodes[k].0 == *seg)
                .collect();
            if of.is_empty() {
                continue;
            }
            cells.push(format!(
                "{}:{:.0}/{:.2}/{:.2}/{:.2}",
                short_name(*seg),
                mean(of.iter().map(|&k| self.nodes[k].1)),
                mean(of.iter().map(|&k| self.nodes[k].2)),
                mean(of.iter().map(|&k| self.nodes[k].3)),
                mean(
                    of.iter()
                        .map(|&k| self.above_10hz.get(k).copied().unwrap_or(f64::NAN))
                ),
            ));
        }
        let z: Vec<String> = (0..UNARY)
            .map(|k| format!("{:.1}", mean(self.nodes.iter().map(|n| n.4[k]))))
            .collect();
        format!(
            "{label:<34} stride {:.2} Hz  score/node {:>6.1}  |z| per feature {}  per segment rate dps/acc dev g/share >5 Hz/>10 Hz: {}",
            mean(self.stride_hz.iter().copied()),
            mean(self.score_per_node.iter().copied()),
            z.join(" "),
            cells.join(" ")
        )
    }
}

/// A sensor at rest, over the stillest second of a recording (least gyroscope RMS, or without
/// a gyroscope least orientation spread): what noise, bias and drift look like there.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct RestStats {
    /// Where the second starts, seconds.
    pub at_s: f64,
    /// The gyroscope's mean over the second, deg/s (its bias if the sensor is still), and its
    /// standard deviation per axis (noise), deg/s; NaN without a gyroscope.
    pub gyro_mean_dps: f64,
    pub gyro_sd_dps: f64,
    /// The accelerometer's standard deviation per axis, g (noise if still).
    pub acc_sd_g: f64,
    /// The orientation's RMS angle from its mean over the second, degrees.
    pub orientation_sd_deg: f64,
    /// Still: the gyroscope under 3 deg/s RMS (without one: orientation within 0.5 deg).
    pub still: bool,
}

/// [`RestStats`] of one sensor's orientations, specific force (g) and angular velocity
/// (deg/s, when recorded), all at `rate_hz`; `None` under a second of samples.
pub fn rest_stats(
    q: &[Rotation],
    acc_g: &[Vector3<f64>],
    gyro_dps: &[Vector3<f64>],
    rate_hz: f64,
) -> Option<RestStats> {
    let w = rate_hz.round() as usize;
    let n = q.len();
    if w < 2 || n < w {
        return None;
    }
    let sd3 = |v: &[Vector3<f64>]| -> (f64, f64) {
        let m = v.iter().sum::<Vector3<f64>>() / v.len() as f64;
        let var = v.iter().map(|x| (x - m).norm_squared()).sum::<f64>() / v.len() as f64;
        (m.norm(), (var / 3.0).sqrt())
    };
    let spread = |qs: &[Rotation]| -> f64 {
        let m = flextrack_calib::features::mean_rotation(qs);
        (qs.iter()
            .map(|x| flextrack_shared::math::angle_between(x, &m).powi(2))
            .sum::<f64>()
            / qs.len() as f64)
            .sqrt()
            .to_degrees()
    };
    let step = (w / 4).max(1);
    let mut best: Option<(f64, usize)> = None;
    let mut t = 0;
    while t + w <= n {
        let cost = if gyro_dps.len() >= t + w {
            let g = &gyro_dps[t..t + w];
            (g.iter().map(|x| x.norm_squared()).sum::<f64>() / w as f64).sqrt()
        } else {
            spread(&q[t..t + w])
        };
        if best.is_none_or(|(c, _)| cost < c) {
            best = Some((cost, t));
        }
        t += step;
    }
    let (cost, t) = best?;
    let (gm, gs) = if gyro_dps.len() >= t + w {
        sd3(&gyro_dps[t..t + w])
    } else {
        (f64::NAN, f64::NAN)
    };
    let acc_sd = if acc_g.len() >= t + w {
        sd3(&acc_g[t..t + w]).1
    } else {
        f64::NAN
    };
    Some(RestStats {
        at_s: t as f64 / rate_hz,
        gyro_mean_dps: gm,
        gyro_sd_dps: gs,
        acc_sd_g: acc_sd,
        orientation_sd_deg: spread(&q[t..t + w]),
        still: if gyro_dps.len() >= t + w {
            cost < 3.0
        } else {
            cost < 0.5
        },
    })
}

/// [`rest_stats`] of every sensor of a recording that has orientations, by label.
pub fn recording_rest(rec: &Recording) -> Vec<(String, RestStats)> {
    rec.sensors
        .iter()
        .filter_map(|t| {
            let q: Option<Vec<Rotation>> = t.samples.iter().map(|s| s.world_from_sensor).collect();
            let acc: Vec<Vector3<f64>> = t
                .samples
                .iter()
                .filter_map(|s| s.specific_force_mps2.map(|a| a / GRAVITY))
                .collect();
            let gyro: Vec<Vector3<f64>> = t
                .samples
                .iter()
                .filter_map(|s| s.angular_velocity_rps.map(|w| w.map(f64::to_degrees)))
                .collect();
            let n = t.samples.len();
            let acc = if acc.len() == n { acc } else { Vec::new() };
            let gyro = if gyro.len() == n { gyro } else { Vec::new() };
            Some((t.label.clone(), rest_stats(&q?, &acc, &gyro, rec.rate_hz)?))
        })
        .collect()
}

/// One line of rest figures over sensors: the range of each figure over the still ones.
pub fn rest_line(label: &str, rest: &[(String, RestStats)]) -> String {
    let still: Vec<&RestStats> = rest.iter().map(|r| &r.1).filter(|r| r.still).collect();
    if still.is_empty() {
        return format!(
            "{label}: at rest: no still second in any of {} sensors (the stillest: {})",
            rest.len(),
            rest.iter()
                .map(|(l, r)| format!(
                    "{l} {:.1} deg/s or {:.2} deg",
                    r.gyro_mean_dps.max(r.gyro_sd_dps),
                    r.orientation_sd_deg
                ))
                .take(3)
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let range = |f: &dyn Fn(&RestStats) -> f64, digits: usize| -> String {
        let v: Vec<f64> = still
            .iter()
            .map(|r| f(r))
            .filter(|x| x.is_finite())
            .collect();
        if v.is_empty() {
            return "-".into();
        }
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        format!("{lo:.digits$}-{hi:.digits$}")
    };
    format!(
        "{label}: at rest ({} of {} sensors still for a second): gyro mean {} deg/s, gyro noise {} deg/s, acc noise {} g, orientation noise {} deg",
        still.len(),
        rest.len(),
        range(&|r| r.gyro_mean_dps, 2),
        range(&|r| r.gyro_sd_dps, 2),
        range(&|r| r.acc_sd_g, 4),
        range(&|r| r.orientation_sd_deg, 3),
    )
}

/// The walk method's verdicts on one recording.
#[derive(Debug, Default, Clone, Serialize)]
pub struct WalkTally {
    pub window_s: f64,
    pub windows: usize,
    pub bound_by_walk: usize,
    pub need_gestures: usize,
    pub refused: usize,
    /// Nodes bound sure to a segment their label does not name (must be 0).
    pub sure_but_wrong: usize,
    /// Lateral nodes whose best binding, sure or not, is on the side their label names.
    pub sides_right: usize,
    pub lateral_nodes: usize,
    pub nodes_sure: usize,
    pub nodes: usize,
    /// Windows whose best binding scores like the training walks.
    pub familiar_windows: usize,
    pub lowest_score_per_node: f64,
    pub reasons: Vec<String>,
    pub stats: WalkStats,
    /// The segments the labels name.
    pub segments: Vec<Segment>,
    /// Per window, the turns' word on the legs as the labels group them
    /// ([`flextrack_calib::walk::sides_from_turns`], `a` the left leg's nodes): slope's t and
    /// degrees turned.
    pub turn_tests: Vec<(f64, f64)>,
    /// Windows whose best binding is the truth or the truth with left and right exchanged
    /// (every node's segment right but for its side).
    pub right_but_side: usize,
    /// 6-axis: windows where every leg node was sure of all but its side, so the turns were
    /// asked; of them, where the turns decided, and decided right.
    pub turns_asked: usize,
    pub turns_decided: usize,
    pub turns_right: usize,
    /// Windows where the walk leaves only the sides to settle, by one gesture (the left leg
    /// lifted), and every segment is right but perhaps the sides.
    pub one_side_gesture: usize,
    /// Windows where the walk left only the sides to the gesture but grouped the legs wrong
    /// (a node sure in the other leg's chain): the gesture's check must refuse them
    /// ([`flextrack_calib::walk::lifted_leg`]).
    pub legs_mixed: usize,
}

impl WalkTally {
    pub fn line(&self) -> String {
        format!(
            "walk method, {:.0} s windows: {} windows: {} bound by the walk alone, {} need gestures, {} refused; sure but wrong: {}; every segment right but perhaps the sides in {} windows; the turns asked in {}, decided {} ({} right); only the sides left to one gesture (the left leg lifted), all else right, in {} (legs grouped wrong, for the gesture to refuse: {}); side (left/right) of the best binding right for {} of {} lateral nodes; {} of {} nodes sure; {} windows like the training walks (lowest score per node {:.1}){}",
            self.window_s,
            self.windows,
            self.bound_by_walk,
            self.need_gestures,
            self.refused,
            self.sure_but_wrong,
            self.right_but_side,
            self.turns_asked,
            self.turns_decided,
            self.turns_right,
            self.one_side_gesture,
            self.legs_mixed,
            self.sides_right,
            self.lateral_nodes,
            self.nodes_sure,
            self.nodes,
            self.familiar_windows,
            self.lowest_score_per_node,
            if self.reasons.is_empty() {
                String::new()
            } else {
                format!(" (refused: {})", self.reasons.join("; "))
            }
        )
    }
}

/// The walk method on `rec` in windows of `window_s`; `None` when fewer than two of its
/// sensors have a segment and an orientation.
pub fn evaluate_recording(
    rec: &Recording,
    model: &MotionModel,
    window_s: f64,
) -> Option<WalkTally> {
    let tracks: Vec<_> = rec
        .sensors
        .iter()
        .filter(|t| t.segment.is_some() && t.fields().orientation)
        .collect();
    if tracks.len() < 2 {
        return None;
    }
    let n = tracks.iter().map(|t| t.samples.len()).min().unwrap_or(0);
    let w = ((window_s * rec.rate_hz).round() as usize).max(1);
    let declared: Vec<Segment> = tracks.iter().filter_map(|t| t.segment).collect();
    let mut t = WalkTally {
        window_s,
        lowest_score_per_node: f64::INFINITY,
        segments: declared.clone(),
        ..WalkTally::default()
    };
    let with_acc = tracks.iter().all(|t| t.fields().specific_force);
    let mut start = 0;
    while t.windows == 0 || start + w <= n {
        let end = (start + w).min(n);
        t.windows += 1;
        // Nodes in an order unrelated to the labels (a rotation by the window number).
        let order: Vec<usize> = (0..tracks.len())
            .map(|i| (i + t.windows) % tracks.len())
            .collect();
        let walk = Walk {
            rate_hz: rec.rate_hz,
            world_from_sensor: order
                .iter()
                .map(|&k| {
                    tracks[k].samples[start..end]
                        .iter()
                        .map(|s| s.world_from_sensor.unwrap_or_else(Rotation::identity))
                        .collect()
                })
                .collect(),
            acc_sensor_g: if with_acc {
                order
                    .iter()
                    .map(|&k| {
                        tracks[k].samples[start..end]
                            .iter()
                            .map(|s| s.specific_force_mps2.unwrap_or_default() / GRAVITY)
                            .collect()
                    })
                    .collect()
            } else {
                Vec::new()
            },
        };
        start += w;
        let truth: Vec<Segment> = order.iter().filter_map(|&k| tracks[k].segment).collect();
        let a = match analyse(&walk) {
            Ok(a) => {
                t.stats.add_analysed(model, &walk, &a, &truth);
                a
            }
            Err(e) => {
                t.refused += 1;
                if t.reasons.len() < 3 {
                    t.reasons.push(e.to_string());
                }
                continue;
            }
        };
        if let Some(ts) = turns_on_true_legs(&a, &truth) {
            t.turn_tests.push((ts.t, ts.turned_deg));
        }
        let p = problems(&walk, &a);
        if !p.is_empty() {
            t.refused += 1;
            if t.reasons.len() < 3 {
                t.reasons.push(format!("{p:?}"));
            }
            continue;
        }
        let b = bind(model, &a, &declared);
        let bound: Vec<Segment> = b.iter().map(|r| r.segment).collect();
        let per_node = model.score(&a, &bound) / bound.len().max(1) as f64;
        t.familiar_windows += usize::from(model.familiar(per_node));
        t.lowest_score_per_node = t.lowest_score_per_node.min(per_node);
        t.nodes_sure += b.iter().filter(|r| r.sure).count();
        t.nodes += b.len();
        let mut all_sure = true;
        for r in &b {
            let truth = truth[r.node];
            if r.sure {
                t.sure_but_wrong += usize::from(r.segment != truth);
            } else {
                all_sure = false;
            }
            if truth.side() != 0 {
                t.lateral_nodes += 1;
                t.sides_right += usize::from(truth.side() == r.segment.side());
            }
        }
        let right = b.iter().all(|r| r.segment == truth[r.node]);
        t.right_but_side +=
            usize::from(right || b.iter().all(|r| r.segment == truth[r.node].mirror()));
        let side_gesture = flextrack_calib::walk::gestures_to_settle(&b)
            == [flextrack_shared::pose::Gesture::LeftLeg];
        let mirror = b.iter().all(|r| r.segment == truth[r.node].mirror());
        if side_gesture {
            if right || mirror {
                t.one_side_gesture += 1;
            } else {
                t.legs_mixed += 1;
            }
        }
        if let Some(test) = b.iter().find_map(|r| r.turn_test) {
            t.turns_asked += 1;
            if test.a_is_left().is_some() {
                t.turns_decided += 1;
                t.turns_right += usize::from(
                    b.iter()
                        .all(|r| !r.segment.is_leg() || r.segment.side() == truth[r.node].side()),
                );
            }
        }
        if all_sure && right {
            t.bound_by_walk += 1;
        } else {
            t.need_gestures += 1;
        }
    }
    Some(t)
}

/// The lab's virtual walks on `segments`: `walks` of them from `seed`, under `cond`.
pub fn virtual_walk_stats(
    model: &MotionModel,
    cond: &WalkConditions,
    segments: &[Segment],
    walks: usize,
    seed: u64,
) -> Result<WalkStats, LabError> {
    let mut stats = WalkStats::default();
    for k in 0..walks as u64 {
        let s = simulate_walk(seed + k, segments, cond)?;
        let truth: Vec<Segment> = s.truth.iter().map(|t| t.0).collect();
        stats.add(model, &s.recording, &truth);
    }
    Ok(stats)
}

/// The turns' word ([`flextrack_calib::walk::sides_from_turns`]) on the legs as `truth` (every
/// node's segment) groups them, `a` the left leg's nodes.
pub fn turns_on_true_legs(
    a: &flextrack_calib::walk::Analysis,
    truth: &[Segment],
) -> Option<flextrack_calib::walk::TurnSides> {
    let legs = |side: i8| -> Vec<usize> {
        (0..truth.len())
            .filter(|&i| truth[i].side() == side && truth[i].is_leg())
            .collect()
    };
    flextrack_calib::walk::sides_from_turns(a, &legs(-1), &legs(1))
}

/// The turns' word on the legs of `walks` virtual walks on `segments` from `seed` under `cond`
/// (`a` the truly left leg's nodes): one per walk that analyses.
pub fn virtual_turn_tests(
    cond: &WalkConditions,
    segments: &[Segment],
    walks: usize,
    seed: u64,
) -> Result<Vec<flextrack_calib::walk::TurnSides>, LabError> {
    let mut out = Vec::new();
    for k in 0..walks as u64 {
        let s = simulate_walk(seed + k, segments, cond)?;
        let truth: Vec<Segment> = s.truth.iter().map(|t| t.0).collect();
        let Ok(a) = analyse(&s.recording) else {
            continue;
        };
        if let Some(ts) = turns_on_true_legs(&a, &truth) {
            out.push(ts);
        }
    }
    Ok(out)
}

/// The lab's virtual walks on `segs` measured like a recording, one line each: with 6-axis
/// sensors (plain, and at HuGaDB's ±2 g) under `six_axis_model` when `six_axis`, else the
/// default and doubled-noise conditions under `model`; 6 walks each from seed 91,000.
pub fn virtual_rows(
    model: &MotionModel,
    six_axis_model: &MotionModel,
    segs: &[Segment],
    six_axis: bool,
) -> Vec<String> {
    let (m, conditions) = if six_axis {
        (
            six_axis_model,
            [
                (
                    "lab: 6-axis sensors",
                    WalkConditions {
                        six_axis: true,
                        ..WalkConditions::default()
                    },
                ),
                (
                    "lab: 6-axis, ±2 g (HuGaDB's)",
                    WalkConditions::six_axis_2g(),
                ),
            ],
        )
    } else {
        (
            model,
            [
                ("lab: default conditions", WalkConditions::default()),
                (
                    "lab: noise and drift doubled",
                    WalkConditions::noise_and_drift_doubled(),
                ),
            ],
        )
    };
    let mut rows: Vec<String> = conditions
        .iter()
        .map(
            |(name, cond)| match virtual_walk_stats(m, cond, segs, 6, 91_000) {
                Ok(s) => s.line(&format!("{name} (6 walks, {} segments)", segs.len()), segs),
                Err(e) => format!("{name}: {e}"),
            },
        )
        .collect();
    if six_axis {
        let (name, cond) = &conditions[1];
        rows.push(match virtual_turn_tests(cond, segs, 40, 91_000) {
            Ok(v) => {
                let decided = v.iter().filter(|t| t.a_is_left().is_some()).count();
                let right = v.iter().filter(|t| t.a_is_left() == Some(true)).count();
                let neg = v.iter().filter(|t| t.slope < 0.0).count();
                format!(
                    "{name}: the turns on the true legs (40 walks): decided {decided} ({right} right), \
                     the left leg slower in left turns in {neg}"
                )
            }
            Err(e) => format!("{name}: {e}"),
        });
    }
    // The lab's sensors at rest are its parameters (its walks hold no still second).
    let (name, c) = &conditions[0];
    rows.push(format!(
        "{name}: at rest (the lab's parameters): orientation noise {} deg per axis per sample \
         (white, {:.2} deg RMS angle), drift {} deg/min, acc noise {} g per axis, acc bias {} g \
         (sd per axis, fixed per node), clocks up to {} ms behind (fixed per node); no \
         gyroscope (the walk method reads orientations and accelerations)",
        c.noise_deg,
        c.noise_deg * 3f64.sqrt(),
        c.drift_deg_per_min,
        c.acc_noise_g,
        c.acc_bias_g,
        c.clock_offset_s * 1e3
    ));
    rows
}

/// One recording's row of the table: what the file holds and the walk method's verdicts.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingRow {
    pub file: String,
    pub summary: String,
    pub refused: Option<String>,
    pub notes: Vec<String>,
    pub walk: Option<WalkTally>,
    /// Judged by the 6-axis model (its sensors share no heading).
    pub six_axis: bool,
    /// Every sensor over its stillest second.
    pub rest: Vec<(String, RestStats)>,
}

/// `evaluate --from-motion --recordings`: every recording under `paths`, and the lab's virtual
/// walks on the same segments beside them; prints as it goes.
/// Recordings whose sensors share no heading (6-axis fusion) are judged by `six_axis_model`.
pub fn evaluate_recordings(
    paths: &[PathBuf],
    opts: &ReadOptions,
    model: &MotionModel,
    six_axis_model: &MotionModel,
    window_s: f64,
) -> Vec<RecordingRow> {
    let mut rows = Vec::new();
    let mut worn_sets: Vec<(Vec<Segment>, bool)> = Vec::new();
    for path in recording_files(paths) {
        let row = evaluate_path(&path, opts, model, six_axis_model, window_s);
        println!("{}", row.summary);
        for n in &row.notes {
            println!("  note: {n}");
        }
        if !row.rest.is_empty() {
            println!("  {}", rest_line("sensors", &row.rest));
        }
        if let Some(w) = &row.walk {
            println!("  {}", w.line());
            if !w.stats.nodes.is_empty() {
                println!("  {}", w.stats.line("this recording", &w.segments));
            }
            let key = (w.segments.clone(), row.six_axis);
            if !worn_sets.contains(&key) {
                worn_sets.push(key);
            }
        }
        rows.push(row);
    }
    for (segs, six) in worn_sets {
        for line in virtual_rows(model, six_axis_model, &segs, six) {
            println!("  {line}");
        }
    }
    rows
}

fn evaluate_path(
    path: &Path,
    opts: &ReadOptions,
    model: &MotionModel,
    six_axis_model: &MotionModel,
    window_s: f64,
) -> RecordingRow {
    match flextrack_recordings::read(path, opts) {
        Ok(rec) => {
            let (m, which) = if rec.common_heading {
                (model, &model.id)
            } else {
                (six_axis_model, &six_axis_model.id)
            };
            RecordingRow {
                file: rec.name.clone(),
                summary: format!("{} (walk model {which})", rec.summary()),
                refused: None,
                notes: rec.notes.clone(),
                walk: evaluate_recording(&rec, m, window_s),
                six_axis: !rec.common_heading,
                rest: recording_rest(&rec),
            }
        }
        Err(e) => RecordingRow {
            file: path.display().to_string(),
            summary: format!("{}: refused: {e}", path.display()),
            refused: Some(e.to_string()),
            notes: Vec::new(),
            walk: None,
            six_axis: false,
            rest: Vec::new(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flextrack_recordings::{Format, Sample, SensorTrack};

    /// A virtual walk written as a recording with labels: the plumbing from a recording to the
    /// walk method, checked where the truth is known.
    #[test]
    fn a_virtual_walk_as_a_recording_binds_by_its_labels() {
        let segs = [
            Segment::Pelvis,
            Segment::LeftUpperLeg,
            Segment::LeftLowerLeg,
            Segment::LeftFoot,
            Segment::RightUpperLeg,
            Segment::RightLowerLeg,
            Segment::RightFoot,
        ];
        let s = simulate_walk(4242, &segs, &WalkConditions::default()).unwrap();
        let rate = s.recording.rate_hz;
        let sensors: Vec<SensorTrack> = s
            .truth
            .iter()
            .enumerate()
            .map(|(i, (seg, _))| SensorTrack {
                label: format!("n{i}"),
                segment: Some(*seg),
                samples: s.recording.world_from_sensor[i]
                    .iter()
                    .zip(&s.recording.acc_sensor_g[i])
                    .enumerate()
                    .map(|(k, (q, a))| Sample {
                        t: k as f64 / rate,
                        world_from_sensor: Some(*q),
                        specific_force_mps2: Some(a * GRAVITY),
                        angular_velocity_rps: None,
                        magnetic: None,
                    })
                    .collect(),
                saturated: 0,
            })
            .collect();
        let rec = Recording {
            name: "virtual".into(),
            format: Format::Csv,
            rate_hz: rate,
            sensors,
            reference: None,
            notes: Vec::new(),
            common_heading: true,
        };
        let model = MotionModel::default_model().unwrap();
        let t = evaluate_recording(&rec, &model, 12.0).unwrap();
        assert_eq!(t.windows, 1);
        assert_eq!(t.sure_but_wrong, 0);
        assert_eq!(t.refused, 0, "{:?}", t.reasons);
        assert_eq!(t.familiar_windows, 1, "{}", t.line());
        assert_eq!(t.sides_right, t.lateral_nodes, "{}", t.line());
        assert_eq!(t.stats.nodes.len(), segs.len());
        // The turns' test on the legs as the labels group them ran (and, the turns of one
        // walk being few, decided nothing or decided right).
        assert_eq!(t.turn_tests.len(), 1);
        // A recording with one placed sensor is not a walk to bind.
        let mut one = rec.clone();
        for t in &mut one.sensors[1..] {
            t.segment = None;
        }
        assert!(evaluate_recording(&one, &model, 12.0).is_none());
    }

    fn mirrored(segs: &[Segment]) -> Vec<Segment> {
        segs.iter().map(|s| s.mirror()).collect()
    }

    /// The two chirality-free side cues on virtual walks: the pelvis turns forward with the
    /// swinging leg, and in turns the inner leg swings slower.
    #[test]
    fn the_pelvis_and_the_turns_tell_left_from_right() {
        let mut slopes = Vec::new();
        for seed in 5100..5104 {
            let s = simulate_walk(seed, &Segment::ALL, &WalkConditions::default()).unwrap();
            let truth: Vec<Segment> = s.truth.iter().map(|t| t.0).collect();
            let a = analyse(&s.recording).unwrap();
            let cue = flextrack_calib::walk::pelvis_rotation_cue(&a, &truth).unwrap();
            assert!(
                cue > flextrack_calib::walk::PELVIS_CUE,
                "seed {seed}: {cue}"
            );
            let m = flextrack_calib::walk::pelvis_rotation_cue(&a, &mirrored(&truth)).unwrap();
            assert!(m < -flextrack_calib::walk::PELVIS_CUE, "seed {seed}: {m}");
            let t = turns_on_true_legs(&a, &truth).unwrap();
            // Whatever it decides, it never decides the wrong way.
            assert_ne!(t.a_is_left(), Some(false), "seed {seed}: {t:?}");
            slopes.push(t.slope);
        }
        // The inner leg swings slower: the left leg's turn slope is negative.
        assert!(
            slopes.iter().filter(|s| **s < 0.0).count() >= 3,
            "{slopes:?}"
        );
    }

    /// A walker whose limbs couple roll with swing the other way round than the lab's (the one
    /// side feature negated): the pelvis disagrees with the model's sides, so no lateral node is
    /// bound by the walk; and a 6-axis model takes no side from itself.
    #[test]
    fn sides_are_not_taken_from_the_gaits_chirality_alone() {
        let s = simulate_walk(5200, &Segment::ALL, &WalkConditions::default()).unwrap();
        let truth: Vec<Segment> = s.truth.iter().map(|t| t.0).collect();
        let mut a = analyse(&s.recording).unwrap();
        let model = MotionModel::default_model().unwrap();
        let b = bind(&model, &a, &Segment::ALL);
        assert!(b.iter().all(|r| r.sure && r.segment == truth[r.node]));
        for u in &mut a.unary {
            u[4] = -u[4];
        }
        let b = bind(&model, &a, &Segment::ALL);
        for r in &b {
            assert!(
                !(r.sure && r.segment.side() != 0),
                "node {} sure on {} (truth {})",
                r.node,
                r.segment,
                truth[r.node]
            );
            if r.sure {
                assert_eq!(r.segment, truth[r.node]);
            }
        }
        let legs = [
            Segment::LeftUpperLeg,
            Segment::LeftLowerLeg,
            Segment::LeftFoot,
            Segment::RightUpperLeg,
            Segment::RightLowerLeg,
            Segment::RightFoot,
        ];
        let s = simulate_walk(5201, &legs, &WalkConditions::six_axis_2g()).unwrap();
        let a = analyse(&s.recording).unwrap();
        let six = MotionModel::six_axis_model().unwrap();
        assert!(six.six_axis);
        let b = bind(&six, &a, &legs);
        for r in &b {
            if r.sure {
                // Only when the turns decided.
                assert!(r.turn_test.and_then(|t| t.a_is_left()).is_some(), "{r:?}");
                assert_eq!(r.segment, s.truth[r.node].0);
            }
        }
        // What is left is the sides: one gesture, the left leg lifted, settles them.
        assert_eq!(
            flextrack_calib::walk::gestures_to_settle(&b),
            [flextrack_shared::pose::Gesture::LeftLeg]
        );
        let pose = flextrack_calib::model::Model::default_model().unwrap();
        let body = flextrack_shared::body::BodyModel::from_height(s.body_height_m);
        let settled = flextrack_calib::walk::settle(
            &pose,
            &s.recording,
            &a,
            &b,
            &s.tpose,
            &s.gestures,
            &body,
            false,
        )
        .unwrap();
        let flextrack_calib::walk::Settled::Bound { nodes, .. } = settled else {
            panic!("not bound: {settled:?}")
        };
        for r in &nodes {
            assert_eq!(r.segment, s.truth[r.node].0);
        }
        // A leg grouping the walk got wrong (the shanks exchanged) is refused by the gesture.
        let mut mixed = b.clone();
        let (i, j) = (
            mixed
                .iter()
                .position(|r| r.segment == Segment::LeftLowerLeg)
                .unwrap(),
            mixed
                .iter()
                .position(|r| r.segment == Segment::RightLowerLeg)
                .unwrap(),
        );
        mixed[i].segment = Segment::RightLowerLeg;
        mixed[j].segment = Segment::LeftLowerLeg;
        let c = s
            .gestures
            .iter()
            .find(|c| c.pose == flextrack_shared::pose::Gesture::LeftLeg)
            .unwrap();
        assert_eq!(flextrack_calib::walk::lifted_leg(&mixed, &s.tpose, c), None);
    }
}
