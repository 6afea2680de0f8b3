//! `flextrack-bench real`: real recordings (issue 29). Per file: what it holds, and for files
//! with the recording's own solution (Xsens MVNX), flextrack's skeleton against it.
//!
//! The comparison: bindings from the sensor labels; a reset at the recording's first still
//! half second, as `flextrack-calib reset` does it (`segment_from_sensor = P⁻¹ · Rz(-h) ·
//! world_from_sensor`, with `P` the I-pose or T-pose and `h` the subject's heading); then every
//! frame of sensor orientations (and the pelvis and feet's specific force) through
//! `SkeletonEstimator` (smoothing and drift correction on, as the service runs it), and each
//! segment's orientation against the one Xsens's solver wrote into the same file. A still
//! pose says nothing of the subject's heading (`flextrack-calib` learns it from the gestures or
//! a walk), so `h` is taken from Xsens's pelvis at the reset: one number, which turns every
//! segment alike. A second row puts in Xsens's own segment poses at the reset instead of the
//! pose `P` (`segment_from_sensor = X(t₀)⁻¹ · world_from_sensor(t₀)`): the difference between
//! the two rows is what the assumed pose and the segment axes cost, the second row what the
//! tracking costs.

use flextrack_calib::reset::ResetPose;
use flextrack_calib::walk::MotionModel;
use flextrack_estimate::{EstimatorConfig, FrameInputs, SegmentInput, SkeletonEstimator};
use flextrack_recordings::{ReadOptions, Recording};
use flextrack_shared::body::{BodyModel, SEGMENT_COUNT, Segment};
use flextrack_shared::math::{GRAVITY, Rotation, angle_between, heading_of, yaw_rotation};
use flextrack_shared::payload::NodeAddr;
use serde_json::json;
use std::path::{Path, PathBuf};

/// A segment's rate below this over the whole window is still (rad/s, about 17 deg/s).
const STILL_RAD_S: f64 = 0.3;
const STILL_WINDOW_S: f64 = 0.5;

/// Each track's angular rate at sample `i`: the gyroscope's, or the turn since the sample before.
fn rate(rec: &Recording, k: usize, i: usize) -> f64 {
    rec.sensors[k].angular_velocity(i).norm()
}

/// The first window of [`STILL_WINDOW_S`] in which every sensor is still: its start and end
/// sample, and whether it met the threshold (else the stillest window in the first half).
fn still_window(rec: &Recording) -> (usize, usize, bool, f64) {
    let n = rec
        .sensors
        .iter()
        .map(|t| t.samples.len())
        .min()
        .unwrap_or(0);
    let w = ((STILL_WINDOW_S * rec.rate_hz).round() as usize).clamp(1, n.max(1));
    let worst = |i: usize| {
        (0..rec.sensors.len())
            .map(|k| rate(rec, k, i))
            .fold(0.0, f64::max)
    };
    let rates: Vec<f64> = (0..n).map(worst).collect();
    let mut best = (0usize, f64::INFINITY);
    for s in 0..n.saturating_sub(w).max(1) {
        let m = rates[s..(s + w).min(n)].iter().copied().fold(0.0, f64::max);
        if m < STILL_RAD_S {
            return (s, (s + w).min(n), true, m);
        }
        if s <= n / 2 && m < best.1 {
            best = (s, m);
        }
    }
    (best.0, (best.0 + w).min(n), false, best.1)
}

struct Row {
    label: String,
    per_segment: Vec<(Segment, f64, f64)>,
    mean: f64,
    worst: f64,
    pelvis_m: Option<(f64, f64)>,
    /// The feet (ankle: the foot segment's origin), 3-D, flextrack's against Xsens's: mean
    /// and max, metres.
    feet_m: Option<(f64, f64)>,
}

fn compare(
    rec: &Recording,
    strapping: &[Rotation],
    from: usize,
    body: &BodyModel,
    label: &str,
) -> Row {
    let reference = rec.reference.as_ref().expect("checked by the caller");
    let mut est = SkeletonEstimator::new(EstimatorConfig::default(), body);
    est.set_calibration(body);
    let pelvis0 = reference.segments[Segment::Pelvis.index()]
        .as_ref()
        .map(|v| v[from].origin_m);
    if let Some(p) = pelvis0 {
        // Xsens's floor is z = 0.
        est.place(p.x, p.y, 0.0);
    }
    let n = rec
        .sensors
        .iter()
        .map(|t| t.samples.len())
        .min()
        .unwrap_or(0)
        .min(reference.times.len());
    let mut sums = [0.0f64; SEGMENT_COUNT];
    let mut worst = [0.0f64; SEGMENT_COUNT];
    let mut count = 0usize;
    let (mut pelvis_sum, mut pelvis_max) = (0.0, 0.0f64);
    let (mut feet_sum, mut feet_max, mut feet_n) = (0.0, 0.0f64, 0usize);
    // Worn feet only: an unworn foot stays at the rest pose.
    let worn_feet: Vec<Segment> = [Segment::LeftFoot, Segment::RightFoot]
        .into_iter()
        .filter(|f| rec.on(*f).is_some())
        .collect();
    for i in from..n {
        let t = rec.sensors[0].samples[i].t;
        let mut inputs: FrameInputs = [None; SEGMENT_COUNT];
        for (k, track) in rec.sensors.iter().enumerate() {
            let Some(seg) = track.segment else { continue };
            let s = &track.samples[i];
            let Some(q) = s.world_from_sensor else {
                continue;
            };
            inputs[seg.index()] = Some(SegmentInput {
                world_from_segment: q * strapping[k].inverse(),
                source: NodeAddr::UNSET,
                age_us: 0,
                rate_rad_s: rate(rec, k, i),
                force_world: match seg {
                    Segment::Pelvis | Segment::LeftFoot | Segment::RightFoot => {
                        s.specific_force_mps2.map(|f| q * f)
                    }
                    _ => None,
                },
            });
        }
        let e = est.update(t, &inputs);
        for seg in Segment::ALL {
            let Some(x) = &reference.segments[seg.index()] else {
                continue;
            };
            let d = angle_between(&e.world_from_segment[seg.index()], &x[i].world_from_segment)
                .to_degrees();
            sums[seg.index()] += d;
            worst[seg.index()] = worst[seg.index()].max(d);
        }
        if let (Some(x), Some(p0)) = (&reference.segments[Segment::Pelvis.index()], pelvis0) {
            // Horizontal displacement from the reset, ours against Xsens's.
            let ours = e.positions.origins[Segment::Pelvis.index()];
            let theirs = x[i].origin_m;
            let d = ((ours.x - theirs.x).powi(2) + (ours.y - theirs.y).powi(2)).sqrt();
            let _ = p0;
            pelvis_sum += d;
            pelvis_max = pelvis_max.max(d);
        }
        for &foot in &worn_feet {
            if let Some(x) = &reference.segments[foot.index()] {
                let d = (e.positions.origins[foot.index()] - x[i].origin_m).norm();
                feet_sum += d;
                feet_max = feet_max.max(d);
                feet_n += 1;
            }
        }
        count += 1;
    }
    let per_segment: Vec<(Segment, f64, f64)> = Segment::ALL
        .iter()
        .filter(|s| reference.segments[s.index()].is_some())
        .map(|s| (*s, sums[s.index()] / count.max(1) as f64, worst[s.index()]))
        .collect();
    let mean = per_segment.iter().map(|r| r.1).sum::<f64>() / per_segment.len().max(1) as f64;
    let worst_all = per_segment.iter().map(|r| r.2).fold(0.0, f64::max);
    Row {
        label: label.to_owned(),
        per_segment,
        mean,
        worst: worst_all,
        pelvis_m: pelvis0.map(|_| (pelvis_sum / count.max(1) as f64, pelvis_max)),
        feet_m: (feet_n > 0).then(|| (feet_sum / feet_n as f64, feet_max)),
    }
}

/// Xsens's own calibration poses (the file's `tpose` and `npose` frames) against flextrack's
/// T-pose and I-pose, per segment, with the heading of Xsens's pelvis taken out: how far the
/// two systems' segment axes and pose definitions differ.
fn poses(rec: &Recording) -> Vec<serde_json::Value> {
    let Some(reference) = rec.reference.as_ref() else {
        return Vec::new();
    };
    let body = BodyModel::from_height(1.75);
    let mut out = Vec::new();
    for (name, pose) in &reference.poses {
        let ours = match name.as_str() {
            "tpose" => ResetPose::T,
            "npose" => ResetPose::I,
            _ => continue,
        };
        let Some(pelvis) = pose[Segment::Pelvis.index()] else {
            continue;
        };
        let h = heading_of(&pelvis).unwrap_or(0.0);
        let p = ours.body_pose(&body);
        let per: Vec<(Segment, f64)> = Segment::ALL
            .iter()
            .filter_map(|s| {
                pose[s.index()].map(|x| {
                    (
                        *s,
                        angle_between(&(yaw_rotation(h) * p.get(*s)), &x).to_degrees(),
                    )
                })
            })
            .collect();
        let v: Vec<String> = per.iter().map(|(_, d)| format!("{d:>5.1}")).collect();
        println!(
            "  Xsens's {name:<6} against flextrack's {:<8}           {}",
            ours.name(),
            v.join(" ")
        );
        out.push(json!({"xsens": name, "flextrack": ours.name(),
            "per_segment": per.iter().map(|(s, d)| json!({"segment": s.name(), "deg": d})).collect::<Vec<_>>()}));
    }
    out
}

fn xsens(rec: &Recording, pose: ResetPose) -> Option<serde_json::Value> {
    let reference = rec.reference.as_ref()?;
    let pose_rows = poses(rec);
    let (a, b, still, worst_rate) = still_window(rec);
    let mid = (a + b) / 2;
    let pelvis = reference.segments[Segment::Pelvis.index()].as_ref()?;
    let h = heading_of(&pelvis[mid].world_from_segment).unwrap_or(0.0);
    // Height from Xsens's body: head origin above the floor, over the model's ratio.
    let head_z = reference.segments[Segment::Head.index()]
        .as_ref()
        .map(|v| v[mid].origin_m.z);
    let height = head_z.map_or(1.75, |z| (z / 0.87).clamp(1.2, 2.2));
    let body = BodyModel::from_height(height);
    let p = pose.body_pose(&body);
    let world_from_body = yaw_rotation(h);
    let s0: Vec<Rotation> = rec
        .sensors
        .iter()
        .map(|t| {
            t.samples[mid]
                .world_from_sensor
                .unwrap_or_else(Rotation::identity)
        })
        .collect();
    let by_pose: Vec<Rotation> = rec
        .sensors
        .iter()
        .zip(&s0)
        .map(|(t, s)| match t.segment {
            Some(seg) => (world_from_body * p.get(seg)).inverse() * s,
            None => Rotation::identity(),
        })
        .collect();
    let by_xsens: Vec<Rotation> = rec
        .sensors
        .iter()
        .zip(&s0)
        .map(|(t, s)| {
            match t
                .segment
                .and_then(|seg| reference.segments[seg.index()].as_ref())
            {
                Some(x) => x[mid].world_from_segment.inverse() * s,
                None => Rotation::identity(),
            }
        })
        .collect();
    let t0 = rec.sensors[0].samples[a].t;
    let t1 = rec.sensors[0].samples[b.saturating_sub(1)].t;
    println!(
        "  reset at {t0:.2}-{t1:.2} s ({}: fastest segment {:.0} deg/s), heading from Xsens's pelvis {:.0} deg, body {:.2} m",
        if still {
            "still"
        } else {
            "the stillest half second: never still"
        },
        worst_rate.to_degrees(),
        h.to_degrees(),
        height
    );
    let rows = [
        compare(
            rec,
            &by_pose,
            a,
            &body,
            &format!("reset in the {}", pose.name()),
        ),
        compare(rec, &by_xsens, a, &body, "Xsens's pose at the reset"),
    ];
    let segs: Vec<String> = rows[0]
        .per_segment
        .iter()
        .map(|(s, _, _)| format!("{:>5}", flextrack_calib_lab::real::short_name(*s)))
        .collect();
    println!(
        "  {:<28} {:>6} {:>6}  per segment mean deg: {}",
        "strapping",
        "mean",
        "worst",
        segs.join(" ")
    );
    let mut out = Vec::new();
    for r in &rows {
        let v: Vec<String> = r
            .per_segment
            .iter()
            .map(|(_, m, _)| format!("{m:>5.1}"))
            .collect();
        println!(
            "  {:<28} {:>6.1} {:>6.1}  {}{}{}",
            r.label,
            r.mean,
            r.worst,
            v.join(" "),
            r.pelvis_m
                .map(|(m, x)| format!("   pelvis horizontal {:.3} / {:.3} m (mean / max)", m, x))
                .unwrap_or_default(),
            r.feet_m
                .map(|(m, x)| format!(", feet 3-D {:.3} / {:.3} m", m, x))
                .unwrap_or_default()
        );
        out.push(json!({
            "strapping": r.label, "mean_deg": r.mean, "worst_deg": r.worst,
            "per_segment": r.per_segment.iter().map(|(s, m, w)| json!({"segment": s.name(), "mean_deg": m, "worst_deg": w})).collect::<Vec<_>>(),
            "pelvis_horizontal_m": r.pelvis_m.map(|(m, x)| json!({"mean": m, "max": x})),
            "feet_3d_m": r.feet_m.map(|(m, x)| json!({"mean": m, "max": x})),
        }));
    }
    Some(
        json!({"calibration_poses": pose_rows, "reset_from_s": t0, "reset_to_s": t1, "still": still, "heading_deg": h.to_degrees(), "rows": out}),
    )
}

/// One file: what it holds, how its sensors behave at rest, and the comparison with Xsens.
/// `models`: the walk models for sensors that share a heading and for 6-axis ones.
fn one(
    path: &Path,
    opts: &ReadOptions,
    pose: ResetPose,
    write_csv: Option<&Path>,
    models: &(MotionModel, MotionModel),
) -> serde_json::Value {
    let rec = match flextrack_recordings::read(path, opts) {
        Ok(r) => r,
        Err(e) => {
            println!("{}: refused: {e}", path.display());
            return json!({"file": path.display().to_string(), "refused": e.to_string()});
        }
    };
    println!("{}", rec.summary());
    if let Some(dir) = write_csv {
        let out = dir.join(format!("{}.csv", rec.name));
        let written = std::fs::create_dir_all(dir)
            .and_then(|_| std::fs::File::create(&out))
            .and_then(|f| flextrack_recordings::csv::write(&rec, std::io::BufWriter::new(f)));
        match written {
            Ok(()) => println!("  written: {}", out.display()),
            Err(e) => println!("  not written: {}: {e}", out.display()),
        }
    }
    for n in &rec.notes {
        println!("  note: {n}");
    }
    let g: Vec<f64> = rec
        .sensors
        .iter()
        .filter_map(|t| {
            let f: Vec<f64> = t
                .samples
                .iter()
                .filter_map(|s| s.specific_force_mps2.map(|f| f.norm()))
                .collect();
            (!f.is_empty()).then(|| f.iter().sum::<f64>() / f.len() as f64 / GRAVITY)
        })
        .collect();
    if !g.is_empty() {
        println!(
            "  mean |specific force| per sensor over the recording: {:.2}..{:.2} g",
            g.iter().copied().fold(f64::INFINITY, f64::min),
            g.iter().copied().fold(0.0, f64::max)
        );
    }
    let cmp = xsens(&rec, pose);
    let model = if rec.common_heading {
        &models.0
    } else {
        &models.1
    };
    let walk = flextrack_calib_lab::real::evaluate_recording(&rec, model, 15.0);
    if let Some(w) = &walk {
        println!("  {}", w.line());
        if !w.stats.nodes.is_empty() {
            println!("  {}", w.stats.line("this recording", &w.segments));
        }
    }
    json!({"walk": walk,
        "file": rec.name, "format": rec.format.to_string(), "sensors": rec.sensors.len(),
        "seconds": rec.duration_s(), "rate_hz": rec.rate_hz, "notes": rec.notes, "xsens": cmp,
    })
}

pub(crate) fn real(
    paths: &[PathBuf],
    raw_rate_hz: Option<f64>,
    pose: ResetPose,
    write_csv: Option<&Path>,
) -> anyhow::Result<serde_json::Value> {
    let opts = ReadOptions { raw_rate_hz };
    let list = flextrack_calib_lab::real::recording_files(paths);
    anyhow::ensure!(!list.is_empty(), "no recordings in {paths:?}");
    println!(
        "real recordings: {} files; Xsens MVNX files compared with Xsens's own segments (orientation error, deg)",
        list.len()
    );
    let models = (
        MotionModel::default_model()?,
        MotionModel::six_axis_model()?,
    );
    let rows: Vec<serde_json::Value> = list
        .iter()
        .map(|p| one(p, &opts, pose, write_csv, &models))
        .collect();
    anyhow::ensure!(
        rows.iter().any(|r| r.get("refused").is_none()),
        "none of the {} recordings could be read (each refused above)",
        rows.len()
    );
    // The lab's virtual walks on HuGaDB's six leg segments, for the side-by-side.
    let legs = [
        Segment::RightFoot,
        Segment::RightLowerLeg,
        Segment::RightUpperLeg,
        Segment::LeftFoot,
        Segment::LeftLowerLeg,
        Segment::LeftUpperLeg,
    ];
    for line in flextrack_calib_lab::real::virtual_rows(&models.0, &models.1, &legs, true) {
        println!("  {line}");
    }
    Ok(json!({"real": rows}))
}
