//! Raw accelerometer and gyroscope recordings without orientation, fused here as the JY901
//! fuses on board, with VQF (D. Laidig and T. Seel, "VQF: Highly accurate IMU orientation
//! estimation with bias estimation and magnetic disturbance rejection", Information Fusion 91,
//! 2023; the `vqf-rs` crate, a port of the authors' C++).
//!
//! - **HuGaDB** (Chereshnev and Kertész-Farkas, 2017): six leg sensors (right/left foot, shin,
//!   thigh: `RF_`, `RS_`, `RT_`, `LF_`, `LS_`, `LT_`, or `acc_rf_x` ... in some files), raw
//!   int16 at the nominal ±2 g (16,384 LSB per g) and ±2000 deg/s (16.4 LSB per deg/s), tab
//!   separated, no time column: the rate is the file's nominal 56 Hz unless told
//!   ([`crate::ReadOptions::raw_rate_hz`]). A value at the converter's limit (-32768 or
//!   32767) is saturated: the accelerometer's is left out of the fusion's tilt correction (the
//!   gyroscope carries the orientation through), the gyroscope's is used clipped; both are
//!   counted and reported ([`crate::SensorTrack::saturated`], [`crate::Recording::notes`]).
//!   Without a magnetometer the fusion is 6D: each sensor's heading starts at its own zero
//!   and drifts with its gyroscope's bias.
//!   **The gyroscope's range is decided per sensor**: at ±2000 deg/s a leg sensor does not
//!   saturate while walking (no leg segment turns that fast), yet in three of HuGaDB's walking
//!   files some sensors' gyroscopes sit at their limit in 5-13% of the samples and read eight
//!   times the rates of the same segment on the other leg: those sensors were left at the
//!   MPU-6050's power-on range, ±250 deg/s (131 LSB per deg/s). A sensor whose gyroscope
//!   saturates in [`GYRO_250_SHARE`] of its samples or more is read at ±250 deg/s, said in the
//!   notes; its rates beyond 250 deg/s stay clipped (its orientation lags in fast swings).
//! - **Xsens MT Manager's text export** of one sensor (`// Sample rate: 120.0Hz`, columns
//!   `Acc_X ... Gyr_X ... Mag_X ...` in m/s², rad/s, a.u.): 9D fusion (heading from the
//!   magnetometer, East-North-Up).

use crate::{Format, ReadOptions, Recording, RecordingError, Sample, SensorTrack};
use flextrack_shared::body::Segment;
use flextrack_shared::math::GRAVITY;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::io::BufRead;

/// HuGaDB's nominal rate, Hz (the files carry no time).
pub const HUGADB_RATE_HZ: f64 = 56.0;
/// HuGaDB's accelerometer: LSB per g at ±2 g.
pub const HUGADB_ACC_LSB_PER_G: f64 = 16384.0;
/// HuGaDB's gyroscope: LSB per deg/s at ±2000 deg/s.
pub const HUGADB_GYRO_LSB_PER_DPS: f64 = 16.4;

/// The MPU-6050's gyroscope at its power-on range, ±250 deg/s: LSB per deg/s.
pub const MPU6050_GYRO_250_LSB_PER_DPS: f64 = 131.0;
/// The share of saturated gyroscope samples from which a HuGaDB sensor is read at ±250 deg/s.
pub const GYRO_250_SHARE: f64 = 0.005;

/// The six HuGaDB sensors: prefix and segment.
const HUGADB_SENSORS: [(&str, Segment); 6] = [
    ("RF", Segment::RightFoot),
    ("RS", Segment::RightLowerLeg),
    ("RT", Segment::RightUpperLeg),
    ("LF", Segment::LeftFoot),
    ("LS", Segment::LeftLowerLeg),
    ("LT", Segment::LeftUpperLeg),
];

/// Fuses a track's specific force and angular velocity (and magnetic field when `mag`) into
/// `world_from_sensor` with VQF at the track's sample time `ts`; `acc_ok[i]` false leaves
/// sample `i`'s accelerometer out (saturated).
pub fn fuse(samples: &mut [Sample], ts: f64, acc_ok: &[bool], mag: bool) {
    let mut vqf = vqf_rs::VQF::new(ts, None, None, None);
    for (i, s) in samples.iter_mut().enumerate() {
        let g = s.angular_velocity_rps.unwrap_or_else(Vector3::zeros);
        vqf.update_gyr([g.x, g.y, g.z]);
        if acc_ok.get(i).copied().unwrap_or(true)
            && let Some(a) = s.specific_force_mps2
        {
            vqf.update_acc([a.x, a.y, a.z]);
        }
        if mag && let Some(m) = s.magnetic {
            vqf.update_mag([m.x, m.y, m.z]);
        }
        let q = if mag { vqf.quat_9d() } else { vqf.quat_6d() };
        s.world_from_sensor = Some(UnitQuaternion::from_quaternion(Quaternion::new(
            q.0, q.1, q.2, q.3,
        )));
    }
}

fn rest_lines<'a, R: BufRead + 'a>(
    name: &'a str,
    input: R,
) -> impl Iterator<Item = Result<(usize, String), RecordingError>> + 'a {
    input.lines().enumerate().map(move |(i, l)| {
        l.map(|l| (i + 1, l))
            .map_err(|e| RecordingError::new(name, Some(i + 1), None, format!("cannot read: {e}")))
    })
}

/// Reads a HuGaDB file.
pub fn read_hugadb<R: BufRead>(
    name: &str,
    input: R,
    opts: &ReadOptions,
) -> Result<Recording, RecordingError> {
    let rate = opts.raw_rate_hz.unwrap_or(HUGADB_RATE_HZ);
    if !(rate.is_finite() && rate > 0.0) {
        return Err(RecordingError::new(
            name,
            None,
            None,
            format!("rate {rate} Hz"),
        ));
    }
    let mut columns: Option<Vec<String>> = None;
    // Per sensor: the column of acc x (then y, z, gyro x, y, z follow by name).
    let mut cols: Vec<[usize; 6]> = Vec::new();
    let mut tracks: Vec<SensorTrack> = HUGADB_SENSORS
        .iter()
        .map(|(p, s)| SensorTrack {
            label: (*p).to_owned(),
            segment: Some(*s),
            samples: Vec::new(),
            saturated: 0,
        })
        .collect();
    let mut acc_ok: Vec<Vec<bool>> = vec![Vec::new(); 6];
    let mut gyro_clipped = [0u64; 6];
    let mut row = 0usize;
    for line in rest_lines(name, input) {
        let (n, line) = line?;
        let line = line.trim_end_matches(['\r', '\n']);
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split('\t').map(str::trim).collect();
        let Some(names) = &columns else {
            let names: Vec<String> = fields.iter().map(|s| s.to_ascii_lowercase()).collect();
            for (p, _) in HUGADB_SENSORS {
                let p = p.to_ascii_lowercase();
                let mut idx = [0usize; 6];
                for (k, (kind, axis)) in [
                    ("acc", "x"),
                    ("acc", "y"),
                    ("acc", "z"),
                    ("gyro", "x"),
                    ("gyro", "y"),
                    ("gyro", "z"),
                ]
                .into_iter()
                .enumerate()
                {
                    let a = format!("{p}_{kind}_{axis}");
                    let b = format!("{kind}_{p}_{axis}");
                    idx[k] = names.iter().position(|c| *c == a || *c == b).ok_or_else(|| {
                        RecordingError::new(
                            name,
                            Some(n),
                            None,
                            format!(
                                "missing column {}_{kind}_{axis} (HuGaDB's six sensors RF, RS, RT, LF, LS, LT)",
                                p.to_ascii_uppercase()
                            ),
                        )
                    })?;
                }
                cols.push(idx);
            }
            columns = Some(names);
            continue;
        };
        if fields.len() < names.len() {
            return Err(RecordingError::new(
                name,
                Some(n),
                Some(row),
                format!("{} columns, the header has {}", fields.len(), names.len()),
            ));
        }
        let t = row as f64 / rate;
        for (k, idx) in cols.iter().enumerate() {
            let mut raw = [0i32; 6];
            for (j, &c) in idx.iter().enumerate() {
                let s = fields[c];
                raw[j] = s
                    .parse::<i32>()
                    .ok()
                    .filter(|v| (-32768..=32767).contains(v))
                    .ok_or_else(|| {
                        RecordingError::new(
                            name,
                            Some(n),
                            Some(row),
                            format!("column {}: {s:?} is not a raw int16 value", names[c]),
                        )
                    })?;
            }
            let sat = |v: i32| v == -32768 || v == 32767;
            let acc_sat = raw[..3].iter().any(|&v| sat(v));
            let gyro_sat = raw[3..].iter().any(|&v| sat(v));
            if acc_sat || gyro_sat {
                tracks[k].saturated += 1;
            }
            if gyro_sat {
                gyro_clipped[k] += 1;
            }
            acc_ok[k].push(!acc_sat);
            let acc = Vector3::new(raw[0], raw[1], raw[2])
                .map(|v| f64::from(v) / HUGADB_ACC_LSB_PER_G * GRAVITY);
            let gyro = Vector3::new(raw[3], raw[4], raw[5])
                .map(|v| (f64::from(v) / HUGADB_GYRO_LSB_PER_DPS).to_radians());
            tracks[k].samples.push(Sample {
                t,
                world_from_sensor: None,
                specific_force_mps2: Some(acc),
                angular_velocity_rps: Some(gyro),
                magnetic: None,
            });
        }
        row += 1;
    }
    if columns.is_none() || row == 0 {
        return Err(RecordingError::new(name, None, None, "no data rows"));
    }
    let mut notes = vec![format!(
        "orientation fused from raw accelerometer and gyroscope with VQF (6D, no magnetometer: \
         each sensor's heading starts at its own zero and drifts), at the nominal {rate} Hz \
         (HuGaDB has no time column), ±2 g and ±2000 deg/s unless said below"
    )];
    for (k, t) in tracks.iter_mut().enumerate() {
        if gyro_clipped[k] as f64 >= GYRO_250_SHARE * row as f64 {
            let scale = HUGADB_GYRO_LSB_PER_DPS / MPU6050_GYRO_250_LSB_PER_DPS;
            for s in &mut t.samples {
                s.angular_velocity_rps = s.angular_velocity_rps.map(|w| w * scale);
            }
            notes.push(format!(
                "{}: gyroscope read at ±250 deg/s, not the nominal ±2000 (saturated in {:.1}% \
                 of the samples: no leg turns at 2000 deg/s; the MPU-6050's power-on range)",
                t.label,
                100.0 * gyro_clipped[k] as f64 / row as f64
            ));
        }
        fuse(&mut t.samples, 1.0 / rate, &acc_ok[k], false);
        if t.saturated > 0 {
            let acc = acc_ok[k].iter().filter(|ok| !**ok).count();
            notes.push(format!(
                "{}: {} of {} samples saturated ({acc} accelerometer, left out of the tilt \
                 correction; {} gyroscope, used clipped)",
                t.label,
                t.saturated,
                t.samples.len(),
                gyro_clipped[k]
            ));
        }
    }
    Ok(Recording {
        name: name.to_owned(),
        format: Format::Hugadb,
        rate_hz: rate,
        sensors: tracks,
        reference: None,
        notes,
        common_heading: false,
    })
}

/// Reads an Xsens MT Manager text export of one sensor.
pub fn read_xsens_text<R: BufRead>(
    name: &str,
    input: R,
    opts: &ReadOptions,
) -> Result<Recording, RecordingError> {
    let mut rate = opts.raw_rate_hz;
    let mut idx: Option<[usize; 9]> = None;
    let mut samples = Vec::new();
    let mut row = 0usize;
    for line in rest_lines(name, input) {
        let (n, line) = line?;
        let line = line.trim_end();
        if let Some(c) = line.strip_prefix("//") {
            if let Some(r) = c.trim().strip_prefix("Sample rate:") {
                let r = r.trim().trim_end_matches("Hz").trim();
                let v: f64 = r.parse().map_err(|_| {
                    RecordingError::new(name, Some(n), None, format!("sample rate {r:?}"))
                })?;
                rate = rate.or(Some(v));
            }
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split('\t').map(str::trim).collect();
        let Some(idx) = idx else {
            let mut v = [0usize; 9];
            for (k, c) in [
                "Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z", "Mag_X", "Mag_Y", "Mag_Z",
            ]
            .iter()
            .enumerate()
            {
                v[k] = fields.iter().position(|f| f == c).ok_or_else(|| {
                    RecordingError::new(name, Some(n), None, format!("missing column {c}"))
                })?;
            }
            idx = Some(v);
            continue;
        };
        let mut x = [0f64; 9];
        for (k, &c) in idx.iter().enumerate() {
            let s = fields.get(c).copied().unwrap_or("");
            x[k] = s
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    RecordingError::new(
                        name,
                        Some(n),
                        Some(row),
                        format!("column {c}: {s:?} is not a finite number"),
                    )
                })?;
        }
        let r = rate.ok_or_else(|| {
            RecordingError::new(
                name,
                Some(n),
                None,
                "no '// Sample rate:' line before the data",
            )
        })?;
        samples.push(Sample {
            t: row as f64 / r,
            world_from_sensor: None,
            specific_force_mps2: Some(Vector3::new(x[0], x[1], x[2])),
            angular_velocity_rps: Some(Vector3::new(x[3], x[4], x[5])),
            magnetic: Some(Vector3::new(x[6], x[7], x[8])),
        });
        row += 1;
    }
    let rate = rate.unwrap_or(0.0);
    if samples.is_empty() || rate <= 0.0 {
        return Err(RecordingError::new(name, None, None, "no data rows"));
    }
    fuse(&mut samples, 1.0 / rate, &[], true);
    let label = name
        .rsplit_once('_')
        .map(|(_, l)| l.trim_end_matches(".txt"))
        .unwrap_or(name)
        .to_owned();
    Ok(Recording {
        name: name.to_owned(),
        format: Format::XsensText,
        rate_hz: rate,
        sensors: vec![SensorTrack {
            label,
            segment: None,
            samples,
            saturated: 0,
        }],
        reference: None,
        notes: vec![
            "orientation fused with VQF (9D: heading from the magnetometer, East-North-Up); the file does not say which segment or side".to_owned(),
        ],
        common_heading: true,
    })
}
