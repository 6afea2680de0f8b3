//! Fixtures written here (the real recordings are not the project's to ship): a small MVNX of
//! the same shape as MVN's exports, the CSV layout and HuGaDB's layout, each read whole and
//! then broken one way at a time.

use super::*;
use flextrack_shared::math::{GRAVITY, angle_between};
use std::io::Cursor;

/// A sensor's orientation in Xsens's global frame at frame `i`: a slow turn about z.
fn xsens_q(k: usize, i: usize) -> Rotation {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.01 * i as f64 + 0.3 * k as f64)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.1 * k as f64)
}

fn fmt_q(q: &Rotation) -> String {
    let q = q.quaternion();
    format!("{:.6} {:.6} {:.6} {:.6}", q.w, q.i, q.j, q.k)
}

/// An MVNX file with `labels` as sensors, `frames` normal frames at 60 Hz; `version` 3 writes
/// sensorAcceleration, 4 sensorFreeAcceleration.
fn mvnx(version: u8, labels: &[&str], frames: usize) -> String {
    let mut s = format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<mvnx version=\"{version}\">\n\
         <subject label=\"test\" frameRate=\"60\" segmentCount=\"2\">\n\
         <segments>\n<segment label=\"Pelvis\" id=\"1\"><points><point label=\"pHipOrigin\"/></points></segment>\n\
         <segment label=\"T8\" id=\"2\"/>\n</segments>\n<sensors>\n"
    );
    for l in labels {
        s += &format!("<sensor label=\"{l}\"/>\n");
    }
    s += &format!(
        "</sensors>\n<frames segmentCount=\"2\" sensorCount=\"{}\">\n\
         <frame time=\"0\" type=\"tpose\"><orientation>1 0 0 0 1 0 0 0</orientation></frame>\n",
        labels.len()
    );
    for i in 0..frames {
        let ms = (i as f64 * 1000.0 / 60.0).floor();
        s += &format!("<frame time=\"{ms}\" index=\"{i}\" type=\"normal\">\n");
        s += "<orientation>1 0 0 0 0.707107 0 0 0.707107</orientation>\n";
        s += "<position>0 0 1 0 0 1.3</position>\n";
        let qs: Vec<String> = (0..labels.len()).map(|k| fmt_q(&xsens_q(k, i))).collect();
        s += &format!("<sensorOrientation>{}</sensorOrientation>\n", qs.join(" "));
        if version == 3 {
            let a: Vec<String> = (0..labels.len())
                .map(|k| {
                    let f = xsens_q(k, i).inverse() * Vector3::new(0.0, 0.0, GRAVITY);
                    format!("{:.6} {:.6} {:.6}", f.x, f.y, f.z)
                })
                .collect();
            s += &format!("<sensorAcceleration>{}</sensorAcceleration>\n", a.join(" "));
        } else {
            let a = vec!["0 0 0"; labels.len()].join(" ");
            s += &format!("<sensorFreeAcceleration>{a}</sensorFreeAcceleration>\n");
        }
        let w = vec!["0 0 0.6"; labels.len()].join(" ");
        s += &format!("<sensorAngularVelocity>{w}</sensorAngularVelocity>\n");
        s += "</frame>\n";
    }
    s += "</frames>\n</subject>\n</mvnx>\n";
    s
}

fn read_mvnx(s: &str) -> Result<Recording, RecordingError> {
    mvnx::read("t.mvnx", Cursor::new(s.as_bytes()))
}

#[test]
fn mvnx_v3_reads_every_sensor_in_enu() {
    let r = read_mvnx(&mvnx(3, &["Pelvis", "T8", "RightForeArm"], 30)).unwrap();
    assert_eq!(r.format, Format::Mvnx(3));
    assert_eq!(r.rate_hz, 60.0);
    assert_eq!(r.sensors.len(), 3);
    assert_eq!(r.sensors[1].segment, Some(Segment::Sternum));
    assert_eq!(r.sensors[2].segment, Some(Segment::RightForearm));
    let t = &r.sensors[2];
    assert_eq!(t.samples.len(), 30);
    assert!((t.samples[29].t - 29.0 / 60.0).abs() < 1e-12);
    let f = t.fields();
    assert!(f.orientation && f.specific_force && f.angular_velocity && !f.magnetic);
    // ENU from Xsens's global: a quarter turn about z.
    let want = enu_from_xsens_global() * xsens_q(2, 10);
    let got = t.samples[10].world_from_sensor.unwrap();
    assert!(angle_between(&want, &got) < 1e-4);
    // At rest the specific force, turned into the world, points up.
    let up = got * t.samples[10].specific_force_mps2.unwrap();
    assert!((up - Vector3::new(0.0, 0.0, GRAVITY)).norm() < 1e-3, "{up}");
    // Xsens's segments in flextrack's frames: T8 turned 90 deg about z in Xsens's global is
    // turned 90 deg about z in ENU too.
    let reference = r.reference.as_ref().unwrap();
    let t8 = reference.segments[Segment::Sternum.index()]
        .as_ref()
        .unwrap();
    assert_eq!(t8.len(), 30);
    let z90 = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    assert!(angle_between(&t8[0].world_from_segment, &z90) < 1e-4);
    // Position: Xsens x (north) is ENU y.
    assert!((reference.segments[0].as_ref().unwrap()[0].origin_m.z - 1.0).abs() < 1e-9);
}

#[test]
fn mvnx_v4_free_acceleration_becomes_the_sensor_frames_specific_force() {
    let r = read_mvnx(&mvnx(4, &["Pelvis", "LeftFoot"], 5)).unwrap();
    assert_eq!(r.format, Format::Mvnx(4));
    let s = &r.sensors[1].samples[3];
    let up = s.world_from_sensor.unwrap() * s.specific_force_mps2.unwrap();
    assert!((up - Vector3::new(0.0, 0.0, GRAVITY)).norm() < 1e-3, "{up}");
    assert!(r.notes.iter().any(|n| n.contains("sensorFreeAcceleration")));
}

fn refused(s: &str) -> RecordingError {
    match read_mvnx(s) {
        Ok(_) => panic!("accepted"),
        Err(e) => e,
    }
}

#[test]
fn mvnx_bad_input_is_refused_with_the_line_frame_and_reason() {
    let good = mvnx(3, &["Pelvis", "T8"], 6);
    // Not XML at all.
    let e = refused("this is not xml");
    assert!(
        e.reason.contains("not an MVNX") || e.reason.contains("XML"),
        "{e}"
    );
    // Truncated mid-frame.
    let cut = &good[..good.find("index=\"4\"").unwrap() + 60];
    let e = refused(cut);
    assert!(e.reason.contains("truncated"), "{e}");
    assert_eq!(e.frame, Some(4), "{e}");
    // A frame with fewer sensors than the header.
    let i = good.find("index=\"2\"").unwrap();
    let j = i + good[i..].find("<sensorOrientation>").unwrap() + "<sensorOrientation>".len();
    let k = j + good[j..].find(' ').unwrap();
    // Drop the first quaternion's w (one value short).
    let short = format!("{}{}", &good[..j], &good[k + 1..]);
    let e = refused(&short);
    assert!(e.reason.contains("sensorOrientation has 7 values"), "{e}");
    assert_eq!(e.frame, Some(2));
    let line = good[..i].lines().count();
    assert_eq!(e.line, Some(line), "{e}");
    // Unknown sensor label.
    let e = refused(&good.replace("label=\"T8\"/>", "label=\"Prop1\"/>"));
    assert!(e.reason.contains("unknown sensor label \"Prop1\""), "{e}");
    // NaN.
    let nan = good.replacen("0 0 0.6", "NaN 0 0.6", 3);
    let e = refused(&nan);
    assert!(e.reason.contains("not a finite number"), "{e}");
    // A quaternion that is not unit: frame 3's first w halved.
    let i = good.find("index=\"3\"").unwrap();
    let j = i + good[i..].find("<sensorOrientation>").unwrap() + "<sensorOrientation>".len();
    let k = j + good[j..].find(' ').unwrap();
    let e = refused(&format!("{}0.5{}", &good[..j], &good[k..]));
    assert!(e.reason.contains("not a unit quaternion"), "{e}");
    assert_eq!(e.frame, Some(3));
    // Time going backwards.
    let back = good.replace("index=\"4\"", "index=\"1\"");
    let e = refused(&back);
    assert!(e.reason.contains("backwards"), "{e}");
    let back = good.replace("time=\"66\"", "time=\"10\"");
    let e = refused(&back);
    assert!(
        e.reason.contains("backwards") || e.reason.contains("index"),
        "{e}"
    );
    // A bad number.
    let e = refused(&good.replacen("0 0 0.6", "0 zero 0.6", 2));
    assert!(e.reason.contains("\"zero\" is not a number"), "{e}");
    // Not MVNX.
    let e = refused("<?xml version=\"1.0\"?><html></html>");
    assert!(e.reason.contains("<html>"), "{e}");
    // A field in some frames only.
    let i = good.rfind("<sensorAngularVelocity>").unwrap();
    let j = good[i..].find("\n").unwrap();
    let e = refused(&format!("{}{}", &good[..i], &good[i + j..]));
    assert!(
        e.reason.contains("sensorAngularVelocity missing here"),
        "{e}"
    );
}

#[test]
fn an_mvnx_without_sensor_data_says_so() {
    let s = mvnx(3, &["Pelvis"], 3);
    let s = regex_free_remove(&s, "<sensorOrientation>", "</sensorOrientation>");
    let e = refused(&s);
    assert!(e.reason.contains("no sensorOrientation"), "{e}");
}

fn regex_free_remove(s: &str, open: &str, close: &str) -> String {
    let mut out = String::new();
    let mut rest = s;
    while let Some(i) = rest.find(open) {
        out.push_str(&rest[..i]);
        let j = rest[i..].find(close).unwrap() + i + close.len();
        rest = &rest[j..];
    }
    out.push_str(rest);
    out
}

const CSV: &str = "flextrack-recording 1\n# two sensors\nsensor,S1,LeftForearm\nsensor,S2,-\n\
time_s,sensor,qw,qx,qy,qz,ax,ay,az,gx,gy,gz,mx,my,mz\n\
0.00,S1,1,0,0,0,0,0,9.81,0,0,0,,,\n\
0.00,S2,0.7071068,0,0,0.7071068,0,0,9.81,0,0,0.1,,,\n\
0.01,S1,1,0,0,0,0,0,9.81,0,0,0,,,\n\
0.01,S2,0.7071068,0,0,0.7071068,0,0,9.81,0,0,0.1,,,\n";

#[test]
fn csv_reads_sensors_segments_and_fields() {
    let r = csv::read("t.csv", Cursor::new(CSV)).unwrap();
    assert_eq!(r.sensors.len(), 2);
    assert_eq!(r.sensors[0].segment, Some(Segment::LeftForearm));
    assert_eq!(r.sensors[1].segment, None);
    assert_eq!(r.sensors[1].samples.len(), 2);
    assert!((r.rate_hz - 100.0).abs() < 1e-9);
    let f = r.sensors[0].fields();
    assert!(f.orientation && f.specific_force && f.angular_velocity && !f.magnetic);
    assert!(r.sensors[1].at(0.005).is_some_and(|s| s.t == 0.0));
    assert!(r.sensors[1].at(-1.0).is_none());
}

#[test]
fn csv_bad_input_names_the_line() {
    let e = csv::read("t.csv", Cursor::new(CSV.replace(",gx,", ",gq,"))).unwrap_err();
    assert!(e.reason.contains("missing column gx"), "{e}");
    assert_eq!(e.line, Some(5));
    let e = csv::read(
        "t.csv",
        Cursor::new(CSV.replacen("0,0,9.81,0,0,0.1", "0,0,9.8x1,0,0,0.1", 1)),
    )
    .unwrap_err();
    assert!(
        e.reason.contains("az: \"9.8x1\" is not a finite number"),
        "{e}"
    );
    assert_eq!(e.line, Some(7));
    let e = csv::read("t.csv", Cursor::new(CSV.replace("0.01,S1", "0.00,S1"))).unwrap_err();
    assert!(e.reason.contains("backwards"), "{e}");
    let e = csv::read(
        "t.csv",
        Cursor::new(CSV.replacen("1,0,0,0,0,0,9.81", "2,0,0,0,0,0,9.81", 1)),
    )
    .unwrap_err();
    assert!(e.reason.contains("not a unit quaternion"), "{e}");
    let e = csv::read(
        "t.csv",
        Cursor::new(CSV.replacen("0.00,S1,1,0,0,0,", "0.00,S9,1,0,0,0,", 1)),
    )
    .unwrap_err();
    assert!(e.reason.contains("unknown sensor \"S9\""), "{e}");
    let e = csv::read("t.csv", Cursor::new(CSV.replacen(",,,\n", ",1,,\n", 1))).unwrap_err();
    assert!(e.reason.contains("some empty"), "{e}");
    let e = csv::read("t.csv", Cursor::new("flextrack-recording 2\n")).unwrap_err();
    assert!(e.reason.contains("expected"), "{e}");
}

/// A HuGaDB-layout file: every sensor at rest with z up, the right foot's accelerometer
/// saturated on row 2.
fn hugadb(rows: usize) -> String {
    let mut s = "#Activity\twalking\n#ActivityID\t1\n".to_owned();
    let mut head = Vec::new();
    for p in ["RF", "RS", "RT", "LF", "LS", "LT"] {
        for k in ["acc", "gyro"] {
            for a in ["x", "y", "z"] {
                head.push(format!("{p}_{k}_{a}"));
            }
        }
    }
    head.extend(["R_EMG".into(), "L_EMG".into(), "act".into()]);
    s += &head.join("\t");
    s += "\n";
    for r in 0..rows {
        let mut v = Vec::new();
        for p in 0..6 {
            let az = if r == 2 && p == 0 { 32767 } else { 16384 };
            v.extend([
                "0".to_owned(),
                "0".to_owned(),
                az.to_string(),
                "0".into(),
                "0".into(),
                "164".into(),
            ]);
        }
        v.extend(["100".into(), "100".into(), "1".into()]);
        s += &v.join("\t");
        s += "\n";
    }
    s
}

#[test]
fn hugadb_is_fused_and_saturation_counted() {
    let r = raw::read_hugadb("h.txt", Cursor::new(hugadb(112)), &ReadOptions::default()).unwrap();
    assert_eq!(r.sensors.len(), 6);
    assert_eq!(r.sensors[0].segment, Some(Segment::RightFoot));
    assert_eq!(r.sensors[0].saturated, 1);
    assert_eq!(r.sensors[1].saturated, 0);
    assert!(
        r.notes
            .iter()
            .any(|n| n.starts_with("RF: 1 of 112 samples saturated")),
        "{:?}",
        r.notes
    );
    // 10 deg/s about z for 2 s: the fused heading turned by about 20 deg, tilt level.
    let s = r.sensors[3].samples.last().unwrap();
    let q = s.world_from_sensor.unwrap();
    let up = q * Vector3::z();
    assert!(up.z > 0.999, "{up}");
    let (_, _, yaw) = flextrack_shared::math::euler_zyx(&q);
    assert!(
        (yaw.to_degrees() - 10.0 * 111.0 / 56.0).abs() < 0.5,
        "{}",
        yaw.to_degrees()
    );
    // The other header style (acc_rf_x).
    let mut lines: Vec<String> = hugadb(5).lines().map(str::to_owned).collect();
    lines[2] = lines[2]
        .split('\t')
        .map(|c| {
            let parts: Vec<&str> = c.split('_').collect();
            if parts.len() == 3 && parts[0].len() == 2 {
                format!(
                    "{}_{}_{}",
                    parts[1],
                    parts[0].to_ascii_lowercase(),
                    parts[2]
                )
            } else {
                c.to_owned()
            }
        })
        .collect::<Vec<_>>()
        .join("\t");
    assert!(lines[2].starts_with("acc_rf_x\t"), "{}", lines[2]);
    let other = lines.join("\n");
    let r = raw::read_hugadb("h.txt", Cursor::new(other), &ReadOptions::default()).unwrap();
    assert_eq!(r.sensors[5].samples.len(), 5);
}

/// A sensor whose gyroscope saturates while the others do not was left at the MPU-6050's
/// ±250 deg/s: its rates are read at 131 LSB per deg/s, and the notes say so.
#[test]
fn hugadb_a_saturating_gyroscope_is_read_at_250_dps() {
    let mut lines: Vec<String> = hugadb(200).lines().map(str::to_owned).collect();
    // Left shin (fifth sensor): gyro z at 1310 counts (10 deg/s at ±250), saturated on 2 rows.
    let z = 4 * 6 + 5;
    for (r, line) in lines.iter_mut().skip(3).enumerate() {
        let mut f: Vec<String> = line.split('\t').map(str::to_owned).collect();
        f[z] = if r < 2 { "32767".into() } else { "1310".into() };
        *line = f.join("\t");
    }
    let r = raw::read_hugadb(
        "h.txt",
        Cursor::new(lines.join("\n")),
        &ReadOptions::default(),
    )
    .unwrap();
    let w = r.sensors[4].samples[100].angular_velocity_rps.unwrap();
    assert!(
        (w.z.to_degrees() - 10.0).abs() < 0.01,
        "{}",
        w.z.to_degrees()
    );
    // The others at the nominal ±2000: 164 counts, 10 deg/s.
    let w = r.sensors[3].samples[100].angular_velocity_rps.unwrap();
    assert!(
        (w.z.to_degrees() - 10.0).abs() < 0.01,
        "{}",
        w.z.to_degrees()
    );
    assert!(
        r.notes
            .iter()
            .any(|n| n.starts_with("LS: gyroscope read at ±250 deg/s")),
        "{:?}",
        r.notes
    );
    assert!(!r.notes.iter().any(|n| n.starts_with("LF: gyroscope")));
}

#[test]
fn hugadb_bad_input_names_the_line() {
    let e = raw::read_hugadb(
        "h.txt",
        Cursor::new(hugadb(4).replace("LS_gyro_y", "LS_gyro_q")),
        &ReadOptions::default(),
    )
    .unwrap_err();
    assert!(e.reason.contains("missing column LS_gyro_y"), "{e}");
    let bad = hugadb(4).replacen("\t164\t", "\t16x4\t", 1);
    let e = raw::read_hugadb("h.txt", Cursor::new(bad), &ReadOptions::default()).unwrap_err();
    assert!(
        e.reason.contains("\"16x4\" is not a raw int16 value"),
        "{e}"
    );
    assert_eq!(e.line, Some(4));
    assert_eq!(e.frame, Some(0));
    let bad = hugadb(4).replacen("\t164\t", "\t99999\t", 1);
    assert!(raw::read_hugadb("h.txt", Cursor::new(bad), &ReadOptions::default()).is_err());
}

#[test]
fn read_tells_the_format_by_content() {
    let dir = std::env::temp_dir().join(format!("flextrack-rec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (name, body, format) in [
        ("a.mvnx", mvnx(3, &["Pelvis"], 3), Format::Mvnx(3)),
        ("b.csv", CSV.to_owned(), Format::Csv),
        ("c.txt", hugadb(3), Format::Hugadb),
    ] {
        let p = dir.join(name);
        std::fs::write(&p, body).unwrap();
        assert_eq!(read(&p, &ReadOptions::default()).unwrap().format, format);
    }
    let p = dir.join("d.bin");
    std::fs::write(&p, [0u8, 1, 2]).unwrap();
    assert!(read(&p, &ReadOptions::default()).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn csv_written_reads_back_the_same() {
    let r = read_mvnx(&mvnx(3, &["Pelvis", "T8", "LeftFoot"], 12)).unwrap();
    let mut bytes = Vec::new();
    csv::write(&r, &mut bytes).unwrap();
    let back = csv::read("back.csv", Cursor::new(bytes)).unwrap();
    assert_eq!(back.sensors.len(), 3);
    for (a, b) in r.sensors.iter().zip(&back.sensors) {
        assert_eq!(a.label, b.label);
        assert_eq!(a.segment, b.segment);
        assert_eq!(a.samples.len(), b.samples.len());
        for (x, y) in a.samples.iter().zip(&b.samples) {
            assert!((x.t - y.t).abs() < 1e-6);
            let e = angle_between(&x.world_from_sensor.unwrap(), &y.world_from_sensor.unwrap());
            assert!(e < 1e-7, "{e}");
            assert!(
                (x.specific_force_mps2.unwrap() - y.specific_force_mps2.unwrap()).norm() < 1e-5
            );
        }
    }
}
