use super::*;
use flextrack_shared::body::Segment;
use flextrack_shared::math::Rotation;

const SMALL: &str = "HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT LeftUpLeg
\t{
\t\tOFFSET 10 0 0
\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -40 0
\t\t}
\t}
\tJOINT RightUpLeg
\t{
\t\tOFFSET -10 0 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -40 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.033333
0 90 0 0 0 0 0 0 0 0 0 0
1 90 2 0 0 90 90 0 0 0 90 0
";

#[test]
fn parses_and_writes_back() {
    let b = Bvh::parse(SMALL).expect("parse");
    assert_eq!(b.joints.len(), 3);
    assert_eq!(b.channel_count(), 12);
    assert_eq!(b.frames.len(), 2);
    assert_eq!(b.joints[2].channels[0], Channel::Zrotation);
    let again = Bvh::parse(&b.to_text()).expect("reparse");
    assert_eq!(again.joints, b.joints);
    assert_eq!(again.frames.len(), 2);
    assert!((again.frame_time - 0.033333).abs() < 1e-9);
}

#[test]
fn channel_order_is_honoured() {
    let b = Bvh::parse(SMALL).expect("parse");
    let (rot, pos) = b.forward_kinematics(&b.frames[1]);
    assert!((pos[0] - Vector3::new(1.0, 90.0, 2.0)).norm() < 1e-9);
    // Root: Yrotation 90 after Z0 X0. LeftUpLeg: X90 then Y0 Z0, so the leg (-Y) turns
    // about X to -Z in the hips frame, then the hips' Y90 turns -Z into -X.
    let left_end = rot[1] * Vector3::new(0.0, -40.0, 0.0);
    let expected = rot[0] * Vector3::new(0.0, 0.0, -40.0);
    assert!(
        (left_end - expected).norm() < 1e-9,
        "{left_end} vs {expected}"
    );
    // RightUpLeg writes Z X Y: Z0, X90, Y0: the same leg rotation.
    let right_end = rot[2] * Vector3::new(0.0, -40.0, 0.0);
    assert!((right_end - expected).norm() < 1e-9);
}

#[test]
fn errors_say_what_and_where() {
    let bad = SMALL.replace(
        "Xrotation Yrotation Zrotation",
        "Xrotation Yrotation Wrotation",
    );
    assert!(matches!(
        Bvh::parse(&bad),
        Err(BvhError::UnknownChannel { line: 9, .. })
    ));
    let short = SMALL.replace("Frames: 2", "Frames: 3");
    assert!(matches!(
        Bvh::parse(&short),
        Err(BvhError::FramesBeyondFile { line: 26, .. })
    ));
    let long = SMALL.replace("Frames: 2", "Frames: 1");
    assert_eq!(
        Bvh::parse(&long),
        Err(BvhError::FrameCount {
            declared: 1,
            found: 2
        })
    );
    let padded = format!("{SMALL}0 0 0 0 0 0 0 0 0 0 0 0\n");
    assert!(matches!(
        Bvh::parse(&padded),
        Err(BvhError::FrameCount { found: 3, .. })
    ));
    // Played as a clip, a count off either way reads every complete line, and says so.
    let (b, note) = Bvh::parse_lenient(&padded).expect("one line more than declared");
    assert_eq!(b.frames.len(), 3);
    assert!(note.is_some_and(|n| n.contains("declares 2 frames but holds 3")));
    let (b, note) = Bvh::parse_lenient(&short).expect("one line fewer than declared");
    assert_eq!(b.frames.len(), 2);
    assert!(note.is_some());
    let (b, note) = Bvh::parse_lenient(SMALL).expect("a right count");
    assert_eq!((b.frames.len(), note), (2, None));
    // ... but a malformed line, or no motion at all, is still refused.
    let none = SMALL
        .split("Frames: 2")
        .next()
        .unwrap_or_default()
        .to_owned()
        + "Frames: 2\nFrame Time: 0.033333\n";
    assert!(matches!(
        Bvh::parse_lenient(&none),
        Err(BvhError::FrameCount { found: 0, .. })
    ));
    let ragged = format!("{SMALL}0 0 0\n");
    assert!(matches!(
        Bvh::parse_lenient(&ragged),
        Err(BvhError::LineLength { .. })
    ));
    assert!(Bvh::parse("").is_err());
}

/// The motion lines of SMALL replaced by `lines`, `Frames:` by `frames`.
fn with_motion(frames: &str, lines: &str) -> String {
    let head = SMALL.split("Frames: 2").next().expect("header");
    format!("{head}Frames: {frames}\nFrame Time: 0.033333\n{lines}")
}

const LINE: &str = "0 90 0 0 0 0 0 0 0 0 0 0";

#[test]
fn values_must_be_finite_and_sane() {
    assert!(Bvh::parse(&with_motion("1", LINE)).is_ok());
    for bad in [
        "NaN", "nan", "inf", "-inf", "infinity", "1e308", "-1e308", "1e7", "2e6",
    ] {
        let line = LINE.replacen("90", bad, 1);
        let e = Bvh::parse(&with_motion("1", &line)).expect_err(bad);
        assert!(
            matches!(e, BvhError::OutOfRange { line: 28, .. }),
            "{bad}: {e}"
        );
        assert!(e.to_string().starts_with("line 28: motion value"), "{e}");
        let offset = SMALL.replacen("OFFSET 10 0 0", &format!("OFFSET {bad} 0 0"), 1);
        assert!(
            matches!(
                Bvh::parse(&offset),
                Err(BvhError::OutOfRange { line: 8, .. })
            ),
            "offset {bad}"
        );
        let end = SMALL.replacen("OFFSET 0 -40 0", &format!("OFFSET 0 {bad} 0"), 1);
        assert!(
            matches!(Bvh::parse(&end), Err(BvhError::OutOfRange { line: 12, .. })),
            "end site {bad}"
        );
    }
    // The bound itself is accepted.
    assert!(Bvh::parse(&with_motion("1", &LINE.replacen("90", "-1e6", 1))).is_ok());
    let junk = LINE.replacen("90", "ninety", 1);
    assert!(matches!(
        Bvh::parse(&with_motion("1", &junk)),
        Err(BvhError::NotANumber { line: 28, .. })
    ));
}

#[test]
fn frame_time_must_be_within_a_microsecond_and_a_second() {
    for bad in ["inf", "NaN", "0", "-0.033", "1e-300", "1.5", "1e308"] {
        let text = SMALL.replace("Frame Time: 0.033333", &format!("Frame Time: {bad}"));
        assert!(
            matches!(Bvh::parse(&text), Err(BvhError::FrameTime { line: 27, .. })),
            "{bad}"
        );
    }
    for good in ["1", "0.000001", "0.001"] {
        let text = SMALL.replace("Frame Time: 0.033333", &format!("Frame Time: {good}"));
        assert!(Bvh::parse(&text).is_ok(), "{good}");
    }
    let text = SMALL.replace("Frame Time: 0.033333", "Frame Time: 0.033333 7");
    assert!(matches!(
        Bvh::parse(&text),
        Err(BvhError::Unexpected { line: 27, .. })
    ));
}

#[test]
fn every_motion_line_has_exactly_the_declared_channels() {
    // One value missing, then one extra: the same number of values, every frame misaligned.
    let short = LINE.rsplit_once(' ').expect("values").0;
    let text = with_motion("2", &format!("{short}\n{LINE} 7\n"));
    let e = Bvh::parse(&text).expect_err("misaligned");
    assert_eq!(
        e,
        BvhError::LineLength {
            line: 28,
            expected: 12,
            found: 11
        }
    );
    assert_eq!(
        e.to_string(),
        "line 28: 11 values in a motion line, expected 12 (one per declared channel)"
    );
    let text = with_motion("2", &format!("{LINE} 7\n{short}\n"));
    assert_eq!(
        Bvh::parse(&text),
        Err(BvhError::LineLength {
            line: 28,
            expected: 12,
            found: 13
        })
    );
    // Blank lines between frames and a last line without a newline are fine.
    let text = with_motion("2", &format!("\n{LINE}\n   \n{LINE}"));
    assert_eq!(Bvh::parse(&text).expect("parse").frames.len(), 2);
    // Windows line ends.
    let crlf = SMALL.replace('\n', "\r\n");
    assert_eq!(Bvh::parse(&crlf).expect("crlf").frames.len(), 2);
}

#[test]
fn declared_frame_counts_are_checked_before_allocating() {
    let text = with_motion("1000000000000", &format!("{LINE}\n"));
    let e = Bvh::parse(&text).expect_err("too many frames");
    assert!(
        matches!(
            e,
            BvhError::FramesBeyondFile {
                line: 26,
                declared: 1_000_000_000_000,
                max: 1,
                ..
            }
        ),
        "{e}"
    );
    for bad in ["1e20", "-1", "2.5", "99999999999999999999999999", "two"] {
        assert!(
            matches!(
                Bvh::parse(&with_motion(bad, LINE)),
                Err(BvhError::BadFrameCount { line: 26, .. })
            ),
            "{bad}"
        );
    }
    let text = with_motion(&usize::MAX.to_string(), LINE);
    assert!(matches!(
        Bvh::parse(&text),
        Err(BvhError::FramesBeyondFile { .. })
    ));
    // No channels: no frames can be told apart.
    let none =
        "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\n}\nMOTION\nFrames: 1000000000000\nFrame Time: 0.1\n";
    assert_eq!(
        Bvh::parse(none),
        Err(BvhError::NoChannels {
            declared: 1_000_000_000_000
        })
    );
    let empty = none.replace("1000000000000", "0");
    assert_eq!(Bvh::parse(&empty).expect("no frames").frames.len(), 0);
}

fn nested(depth: usize) -> String {
    let mut s = String::from(
        "HIERARCHY\nROOT j0\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n",
    );
    for i in 1..depth {
        s.push_str(&format!(
            "JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\n"
        ));
    }
    for _ in 0..depth {
        s.push_str("}\n");
    }
    s.push_str("MOTION\nFrames: 0\nFrame Time: 0.01\n");
    s
}

#[test]
fn nesting_and_joint_count_are_limited() {
    let ok = Bvh::parse(&nested(MAX_DEPTH)).expect("256 deep");
    assert_eq!(ok.joints.len(), MAX_DEPTH);
    assert_eq!(ok.joints[MAX_DEPTH - 1].parent, Some(MAX_DEPTH - 2));
    assert_eq!(ok.joints[MAX_DEPTH - 1].first_channel, 3 + MAX_DEPTH - 2);
    // The 257th level (j256) is named on line 6 + 4 * 255.
    assert_eq!(
        Bvh::parse(&nested(MAX_DEPTH + 1)),
        Err(BvhError::TooDeep { line: 1026 })
    );
    // 100,000 nested joints: a clean error, no stack overflow.
    let e = Bvh::parse(&nested(100_000)).expect_err("deep");
    assert!(matches!(e, BvhError::TooDeep { .. }), "{e}");
    // Many siblings, shallow.
    let mut s = String::from("HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\n");
    for i in 0..MAX_JOINTS {
        s.push_str(&format!("JOINT s{i} {{ OFFSET 0 1 0 }}\n"));
    }
    s.push_str("}\nMOTION\nFrames: 0\nFrame Time: 0.01\n");
    let e = Bvh::parse(&s).expect_err("too many");
    assert_eq!(
        e,
        BvhError::TooManyJoints {
            line: 4 + MAX_JOINTS
        }
    );
    // Channel counts.
    for bad in ["7", "-1", "1e9", "x"] {
        let t = SMALL.replacen("CHANNELS 3", &format!("CHANNELS {bad}"), 1);
        assert!(
            matches!(Bvh::parse(&t), Err(BvhError::ChannelCount { line: 9, .. })),
            "{bad}"
        );
    }
}

#[test]
fn huge_tokens_are_cut_in_messages() {
    let name = "x".repeat(100_000);
    let text = SMALL.replacen("OFFSET 10 0 0", &format!("OFFSET {name} 0 0"), 1);
    let e = Bvh::parse(&text).expect_err("not a number").to_string();
    assert!(e.len() < 120, "{e}");
    assert!(Bvh::parse("HIERARCHY ROOT").is_err());
    assert!(Bvh::parse("HIERARCHY\nROOT a {").is_err());
}

#[test]
fn names_map_across_conventions() {
    assert_eq!(
        normalized_joint_name("mixamorig:LeftForeArm"),
        "leftforearm"
    );
    let b = Bvh::parse(SMALL).expect("parse");
    let map = map_segments_by_name(&b);
    assert_eq!(map[Segment::Pelvis.index()], Some(0));
    assert_eq!(map[Segment::LeftUpperLeg.index()], Some(1));
    assert_eq!(map[Segment::RightUpperLeg.index()], Some(2));
    // Left hip at +X, right at -X: right is -X, so the character faces +Z.
    let axes = BvhAxes::detect(&b, &map);
    let fwd = axes.body_from_file.inverse() * Vector3::y();
    assert!((fwd - Vector3::z()).norm() < 1e-9, "{fwd}");
}

#[test]
fn euler_round_trips_in_every_order() {
    use Channel::*;
    let orders = [
        [Xrotation, Yrotation, Zrotation],
        [Xrotation, Zrotation, Yrotation],
        [Yrotation, Xrotation, Zrotation],
        [Yrotation, Zrotation, Xrotation],
        [Zrotation, Xrotation, Yrotation],
        [Zrotation, Yrotation, Xrotation],
    ];
    for order in orders {
        for angles in [
            [0.3, -0.7, 2.9],
            [-2.0, 1.2, 0.1],
            [0.0, 0.0, 0.0],
            [3.0, -1.5, -3.0],
        ] {
            let r = rotation_from_euler(order, angles);
            let back = euler_from_rotation(order, &r).expect("distinct axes");
            let r2 = rotation_from_euler(order, back);
            assert!(r.angle_to(&r2) < 1e-9, "{order:?} {angles:?} -> {back:?}");
        }
    }
    assert!(
        euler_from_rotation([Xrotation, Xrotation, Zrotation], &Rotation::identity()).is_none()
    );
}

#[test]
fn unwrapping_keeps_angles_continuous() {
    let u = unwrap_euler_deg([-179.0, 10.0, 5.0], [179.0, 10.0, 5.0]);
    assert!((u[0] - 181.0).abs() < 1e-9, "{u:?}");
    let order = SKELETON_ROTATION_ORDER;
    let a = [170.0f64, 80.0, -30.0];
    let alt = [a[0] + 180.0, 180.0 - a[1], a[2] + 180.0];
    let r1 = rotation_from_euler(order, a.map(f64::to_radians));
    let r2 = rotation_from_euler(order, alt.map(f64::to_radians));
    assert!(
        r1.angle_to(&r2) < 1e-9,
        "the alternative triple is the same rotation"
    );
}

#[test]
fn skeleton_bvh_reads_back_the_pose() {
    use flextrack_shared::body::{BodyModel, tpose_orientations};
    use nalgebra::Point3;
    let body = BodyModel::from_height(1.8);
    let mut w = SkeletonBvh::new(&body, Units::Centimetres, 1.0 / 60.0);
    let mut pose = tpose_orientations(0.7);
    pose[Segment::LeftForearm.index()] = Rotation::from_euler_angles(0.3, -1.1, 2.0);
    pose[Segment::Head.index()] = Rotation::from_euler_angles(-0.4, 0.2, 0.9);
    let pelvis = Point3::new(0.5, -1.0, 0.95);
    let line = w.frame_values(&pelvis, &pose);
    let mut file = w.hierarchy.clone();
    file.frames.push(line);
    let text = file.to_text();
    let parsed = Bvh::parse(&text).expect("parse");
    assert_eq!(parsed.joints.len(), 17);
    assert_eq!(parsed.frames.len(), 1);
    let (p, back) = w.pose_of(&parsed, &parsed.frames[0]);
    assert!((p - pelvis).norm() < 1e-5, "{p}");
    for s in Segment::ALL {
        assert!(back[s.index()].angle_to(&pose[s.index()]) < 1e-6, "{s}");
    }
    // Y up: the head is above the pelvis in file coordinates.
    let rest = parsed.rest_positions();
    let head = parsed.joint_index("Head").expect("head");
    assert!(rest[head].y > 50.0);
}

/// A hierarchy from `(name, parent)` pairs (parents listed first), with rotation channels
/// and made-up offsets: the names and the tree are what the mapping reads.
fn tree(joints: &[(&str, &str)]) -> Bvh {
    fn write(out: &mut String, joints: &[(&str, &str)], i: usize, depth: usize) {
        let (name, parent) = joints[i];
        let ind = "  ".repeat(depth);
        let (kind, ch) = if parent.is_empty() {
            (
                "ROOT",
                "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
            )
        } else {
            ("JOINT", "3 Zrotation Xrotation Yrotation")
        };
        let _ = write!(
            out,
            "{ind}{kind} {name}\n{ind}{{\n{ind}  OFFSET 0 10 0\n{ind}  CHANNELS {ch}\n"
        );
        let children: Vec<usize> = (0..joints.len()).filter(|k| joints[*k].1 == name).collect();
        for c in &children {
            write(out, joints, *c, depth + 1);
        }
        if children.is_empty() {
            let _ = write!(
                out,
                "{ind}  End Site\n{ind}  {{\n{ind}    OFFSET 0 5 0\n{ind}  }}\n"
            );
        }
        let _ = writeln!(out, "{ind}}}");
    }
    let mut s = String::from("HIERARCHY\n");
    write(&mut s, joints, 0, 0);
    s.push_str("MOTION\nFrames: 0\nFrame Time: 0.0333333\n");
    Bvh::parse(&s).expect("test hierarchy")
}

/// The joint name bound to each segment, `-` where none.
fn bound(bvh: &Bvh, m: &SegmentMapping) -> Vec<(Segment, String)> {
    Segment::ALL
        .into_iter()
        .map(|s| {
            let name = m.joint_of[s.index()].map_or("-".to_owned(), |j| bvh.joints[j].name.clone());
            (s, name)
        })
        .collect()
}

fn expect_binding(bvh: &Bvh, m: &SegmentMapping, want: &[(Segment, &str)]) {
    let got = bound(bvh, m);
    for (s, name) in want {
        assert_eq!(got[s.index()].1, *name, "{s}: {got:?}");
    }
}

/// The "collar" family: `LeftCollar` is the clavicle, `LeftShoulder` the upper arm.
fn biovision() -> Bvh {
    tree(&[
        ("Hips", ""),
        ("LeftHip", "Hips"),
        ("LeftKnee", "LeftHip"),
        ("LeftAnkle", "LeftKnee"),
        ("RightHip", "Hips"),
        ("RightKnee", "RightHip"),
        ("RightAnkle", "RightKnee"),
        ("Chest", "Hips"),
        ("LeftCollar", "Chest"),
        ("LeftShoulder", "LeftCollar"),
        ("LeftElbow", "LeftShoulder"),
        ("LeftWrist", "LeftElbow"),
        ("RightCollar", "Chest"),
        ("RightShoulder", "RightCollar"),
        ("RightElbow", "RightShoulder"),
        ("RightWrist", "RightElbow"),
        ("Neck", "Chest"),
        ("Head", "Neck"),
    ])
}

#[test]
fn the_collar_family_maps_every_segment() {
    use Segment::*;
    let b = biovision();
    let m = SegmentMapping::by_name(&b);
    assert_eq!(m.mapped_count(), 17, "{:?}", bound(&b, &m));
    assert_eq!(m.naming, JointNaming::Biovision);
    assert!(m.problems.is_empty(), "{:?}", m.problems);
    expect_binding(
        &b,
        &m,
        &[
            (Pelvis, "Hips"),
            (Sternum, "Chest"),
            (Head, "Head"),
            (LeftShoulder, "LeftCollar"),
            (LeftUpperArm, "LeftShoulder"),
            (LeftForearm, "LeftElbow"),
            (LeftHand, "LeftWrist"),
            (RightShoulder, "RightCollar"),
            (RightUpperArm, "RightShoulder"),
            (RightForearm, "RightElbow"),
            (RightHand, "RightWrist"),
            (LeftUpperLeg, "LeftHip"),
            (LeftLowerLeg, "LeftKnee"),
            (LeftFoot, "LeftAnkle"),
            (RightUpperLeg, "RightHip"),
            (RightLowerLeg, "RightKnee"),
            (RightFoot, "RightAnkle"),
        ],
    );
    // The same family without collars: LeftShoulder is still the upper arm.
    let no_collar = tree(&[
        ("Hips", ""),
        ("Chest", "Hips"),
        ("LeftShoulder", "Chest"),
        ("LeftElbow", "LeftShoulder"),
        ("LeftWrist", "LeftElbow"),
        ("RightShoulder", "Chest"),
        ("RightElbow", "RightShoulder"),
        ("RightWrist", "RightElbow"),
        ("LeftHip", "Hips"),
        ("LeftKnee", "LeftHip"),
        ("RightHip", "Hips"),
        ("RightKnee", "RightHip"),
    ]);
    let m = SegmentMapping::by_name(&no_collar);
    expect_binding(
        &no_collar,
        &m,
        &[
            (LeftShoulder, "-"),
            (LeftUpperArm, "LeftShoulder"),
            (RightUpperArm, "RightShoulder"),
            (LeftForearm, "LeftElbow"),
            (LeftFoot, "-"),
        ],
    );
    assert_eq!(
        m.unmapped(),
        vec![Head, LeftShoulder, RightShoulder, LeftFoot, RightFoot]
    );
}

#[test]
fn mixamo_cmu_and_unity_shoulders_are_clavicles() {
    use Segment::*;
    let p = |n: &str| format!("mixamorig:{n}");
    let names = [
        ("Hips", ""),
        ("Spine", "Hips"),
        ("Spine1", "Spine"),
        ("Spine2", "Spine1"),
        ("Neck", "Spine2"),
        ("Head", "Neck"),
        ("LeftShoulder", "Spine2"),
        ("LeftArm", "LeftShoulder"),
        ("LeftForeArm", "LeftArm"),
        ("LeftHand", "LeftForeArm"),
        ("LeftHandIndex1", "LeftHand"),
        ("RightShoulder", "Spine2"),
        ("RightArm", "RightShoulder"),
        ("RightForeArm", "RightArm"),
        ("RightHand", "RightForeArm"),
        ("LeftUpLeg", "Hips"),
        ("LeftLeg", "LeftUpLeg"),
        ("LeftFoot", "LeftLeg"),
        ("LeftToeBase", "LeftFoot"),
        ("RightUpLeg", "Hips"),
        ("RightLeg", "RightUpLeg"),
        ("RightFoot", "RightLeg"),
    ];
    let owned: Vec<(String, String)> = names
        .iter()
        .map(|(n, par)| {
            (
                p(n),
                if par.is_empty() {
                    String::new()
                } else {
                    p(par)
                },
            )
        })
        .collect();
    let refs: Vec<(&str, &str)> = owned
        .iter()
        .map(|(a, b)| (a.as_str(), b.as_str()))
        .collect();
    let b = tree(&refs);
    let m = SegmentMapping::by_name(&b);
    assert_eq!(m.naming, JointNaming::Mixamo);
    assert_eq!(m.mapped_count(), 17);
    assert!(m.problems.is_empty(), "{:?}", m.problems);
    expect_binding(
        &b,
        &m,
        &[
            (Pelvis, "mixamorig:Hips"),
            (Sternum, "mixamorig:Spine2"),
            (LeftShoulder, "mixamorig:LeftShoulder"),
            (LeftUpperArm, "mixamorig:LeftArm"),
            (LeftForearm, "mixamorig:LeftForeArm"),
            (LeftHand, "mixamorig:LeftHand"),
            (LeftUpperLeg, "mixamorig:LeftUpLeg"),
            (LeftLowerLeg, "mixamorig:LeftLeg"),
            (RightFoot, "mixamorig:RightFoot"),
        ],
    );

    // CMU: LHipJoint and LowerBack are extra bones, Spine1 carries the arms.
    let cmu = tree(&[
        ("Hips", ""),
        ("LHipJoint", "Hips"),
        ("LeftUpLeg", "LHipJoint"),
        ("LeftLeg", "LeftUpLeg"),
        ("LeftFoot", "LeftLeg"),
        ("LeftToeBase", "LeftFoot"),
        ("RHipJoint", "Hips"),
        ("RightUpLeg", "RHipJoint"),
        ("RightLeg", "RightUpLeg"),
        ("RightFoot", "RightLeg"),
        ("LowerBack", "Hips"),
        ("Spine", "LowerBack"),
        ("Spine1", "Spine"),
        ("Neck", "Spine1"),
        ("Neck1", "Neck"),
        ("Head", "Neck1"),
        ("LeftShoulder", "Spine1"),
        ("LeftArm", "LeftShoulder"),
        ("LeftForeArm", "LeftArm"),
        ("LeftHand", "LeftForeArm"),
        ("LThumb", "LeftHand"),
        ("RightShoulder", "Spine1"),
        ("RightArm", "RightShoulder"),
        ("RightForeArm", "RightArm"),
        ("RightHand", "RightForeArm"),
    ]);
    let m = SegmentMapping::by_name(&cmu);
    assert_eq!(m.naming, JointNaming::Cmu);
    assert_eq!(m.mapped_count(), 17);
    assert!(m.problems.is_empty(), "{:?}", m.problems);
    expect_binding(
        &cmu,
        &m,
        &[
            (Sternum, "Spine1"),
            (LeftShoulder, "LeftShoulder"),
            (LeftUpperArm, "LeftArm"),
            (LeftUpperLeg, "LeftUpLeg"),
            (RightUpperLeg, "RightUpLeg"),
            (LeftLowerLeg, "LeftLeg"),
        ],
    );

    let unity = tree(&[
        ("Hips", ""),
        ("Spine", "Hips"),
        ("Chest", "Spine"),
        ("UpperChest", "Chest"),
        ("Neck", "UpperChest"),
        ("Head", "Neck"),
        ("LeftShoulder", "UpperChest"),
        ("LeftUpperArm", "LeftShoulder"),
        ("LeftLowerArm", "LeftUpperArm"),
        ("LeftHand", "LeftLowerArm"),
        ("RightShoulder", "UpperChest"),
        ("RightUpperArm", "RightShoulder"),
        ("RightLowerArm", "RightUpperArm"),
        ("RightHand", "RightLowerArm"),
        ("LeftUpperLeg", "Hips"),
        ("LeftLowerLeg", "LeftUpperLeg"),
        ("LeftFoot", "LeftLowerLeg"),
        ("RightUpperLeg", "Hips"),
        ("RightLowerLeg", "RightUpperLeg"),
        ("RightFoot", "RightLowerLeg"),
    ]);
    let m = SegmentMapping::by_name(&unity);
    assert_eq!(m.naming, JointNaming::Unity);
    assert_eq!(m.mapped_count(), 17);
    expect_binding(
        &unity,
        &m,
        &[
            (Sternum, "UpperChest"),
            (LeftShoulder, "LeftShoulder"),
            (LeftUpperArm, "LeftUpperArm"),
            (LeftForearm, "LeftLowerArm"),
            (RightLowerLeg, "RightLowerLeg"),
        ],
    );
}

#[test]
fn biped_poser_and_our_own_names_map() {
    use Segment::*;
    let biped = tree(&[
        ("Bip01", ""),
        ("Bip01 Pelvis", "Bip01"),
        ("Bip01 Spine", "Bip01 Pelvis"),
        ("Bip01 Spine1", "Bip01 Spine"),
        ("Bip01 Spine2", "Bip01 Spine1"),
        ("Bip01 Neck", "Bip01 Spine2"),
        ("Bip01 Head", "Bip01 Neck"),
        ("Bip01 L Clavicle", "Bip01 Neck"),
        ("Bip01 L UpperArm", "Bip01 L Clavicle"),
        ("Bip01 L Forearm", "Bip01 L UpperArm"),
        ("Bip01 L Hand", "Bip01 L Forearm"),
        ("Bip01 R Clavicle", "Bip01 Neck"),
        ("Bip01 R UpperArm", "Bip01 R Clavicle"),
        ("Bip01 R Forearm", "Bip01 R UpperArm"),
        ("Bip01 R Hand", "Bip01 R Forearm"),
        ("Bip01 L Thigh", "Bip01 Pelvis"),
        ("Bip01 L Calf", "Bip01 L Thigh"),
        ("Bip01 L Foot", "Bip01 L Calf"),
        ("Bip01 L Toe0", "Bip01 L Foot"),
        ("Bip01 R Thigh", "Bip01 Pelvis"),
        ("Bip01 R Calf", "Bip01 R Thigh"),
        ("Bip01 R Foot", "Bip01 R Calf"),
    ]);
    // Names with spaces are read whole and written back as they were.
    assert_eq!(biped.joints[7].name, "Bip01 L Clavicle");
    let again = Bvh::parse(&biped.to_text()).expect("reparse");
    assert_eq!(again.joints, biped.joints);
    let m = SegmentMapping::by_name(&biped);
    assert_eq!(m.naming, JointNaming::Biped);
    assert_eq!(m.mapped_count(), 17, "{:?}", bound(&biped, &m));
    assert!(m.problems.is_empty(), "{:?}", m.problems);
    expect_binding(
        &biped,
        &m,
        &[
            (Pelvis, "Bip01 Pelvis"),
            (Sternum, "Bip01 Spine2"),
            (LeftShoulder, "Bip01 L Clavicle"),
            (LeftUpperArm, "Bip01 L UpperArm"),
            (RightHand, "Bip01 R Hand"),
            (LeftLowerLeg, "Bip01 L Calf"),
            (RightUpperLeg, "Bip01 R Thigh"),
        ],
    );

    let poser = tree(&[
        ("hip", ""),
        ("abdomen", "hip"),
        ("chest", "abdomen"),
        ("neck", "chest"),
        ("head", "neck"),
        ("lCollar", "chest"),
        ("lShldr", "lCollar"),
        ("lForeArm", "lShldr"),
        ("lHand", "lForeArm"),
        ("rCollar", "chest"),
        ("rShldr", "rCollar"),
        ("rForeArm", "rShldr"),
        ("rHand", "rForeArm"),
        ("lThigh", "hip"),
        ("lShin", "lThigh"),
        ("lFoot", "lShin"),
        ("rThigh", "hip"),
        ("rShin", "rThigh"),
        ("rFoot", "rShin"),
    ]);
    let m = SegmentMapping::by_name(&poser);
    assert_eq!(m.naming, JointNaming::Poser);
    assert_eq!(m.mapped_count(), 17, "{:?}", bound(&poser, &m));
    expect_binding(
        &poser,
        &m,
        &[
            (Pelvis, "hip"),
            (Sternum, "chest"),
            (LeftShoulder, "lCollar"),
            (LeftUpperArm, "lShldr"),
            (RightLowerLeg, "rShin"),
        ],
    );

    let ours = SkeletonBvh::new(
        &flextrack_shared::body::BodyModel::from_height(1.7),
        Units::Centimetres,
        0.01,
    )
    .hierarchy;
    let m = SegmentMapping::by_name(&ours);
    assert_eq!(m.naming, JointNaming::Flextrack);
    for s in Segment::ALL {
        assert_eq!(m.joint_of[s.index()], Some(s.index()), "{s}");
    }
}

#[test]
fn side_and_prefix_spellings_are_read() {
    let cases = [
        ("mixamorig:LeftForeArm", -1, "forearm"),
        ("mixamorig_RightUpLeg", 1, "upleg"),
        ("Character1_LeftArm", -1, "arm"),
        ("Bip01 R Calf", 1, "calf"),
        ("upper_arm.L", -1, "upperarm"),
        ("thigh_R", 1, "thigh"),
        ("lShldr", -1, "shldr"),
        ("LHipJoint", -1, "hipjoint"),
        ("LowerBack", 0, "lowerback"),
        ("RightHandIndex1", 1, "handindex1"),
        ("Root", 0, "root"),
    ];
    for (name, side, base) in cases {
        let p = name_parts(name);
        assert_eq!((p.side, p.base.as_str()), (side, base), "{name}");
    }
}

#[test]
fn bindings_against_the_hierarchy_are_reported() {
    // The "forearm" hangs from the spine, not from the upper arm: a name that meant
    // something else.
    let b = tree(&[
        ("Hips", ""),
        ("Spine", "Hips"),
        ("LeftArm", "Spine"),
        ("LeftForeArm", "Spine"),
        ("RightArm", "Spine"),
        ("LeftUpLeg", "Hips"),
        ("RightUpLeg", "Hips"),
    ]);
    let m = SegmentMapping::by_name(&b);
    assert_eq!(m.problems.len(), 1, "{:?}", m.problems);
    assert!(
        m.problems[0].contains("LeftForearm") && m.problems[0].contains("LeftArm"),
        "{}",
        m.problems[0]
    );
    assert!(SegmentMapping::by_name(&biovision()).problems.is_empty());
}
