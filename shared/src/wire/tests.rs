use super::*;

fn sample_frames() -> Vec<Frame> {
    vec![
        Frame::Time(Time {
            year: 26,
            month: 12,
            day: 13,
            hour: 12,
            minute: 30,
            second: 59,
            millis: 999,
        }),
        Frame::acceleration_g([0.01, -0.02, 0.98], 25.31),
        Frame::angular_velocity_dps([12.5, -300.0, 1999.0], 330),
        Frame::angle_deg([10.0, -45.0, 179.9], 0x2106),
        Frame::Magnetic(Triple {
            raw: [-1200, 300, 4500],
            extra: 2531,
        }),
        Frame::PortStatus([1, 0, -1, 32767]),
        Frame::Pressure {
            pressure: 101_325,
            height: -1234,
        },
        Frame::LonLat {
            lon: 1_162_345_678,
            lat: 395_812_345,
        },
        Frame::Gps {
            height: 435,
            yaw: -9000,
            speed: 123_456,
        },
        Frame::quaternion_wxyz([0.70710677, 0.0, 0.0, 0.70710677]),
        Frame::Satellite([9, 120, 90, 150]),
        Frame::RegisterRead([0x020E, 0x0006, 0x0006, 0]),
    ]
}

#[test]
fn known_bytes_of_identity_quaternion() {
    // w = 1.0 saturates to 32767 = 0x7FFF, as the sensor sends it.
    let bytes = Frame::quaternion_wxyz([1.0, 0.0, 0.0, 0.0]).encode();
    let sum = (0x55u32 + 0x59 + 0xFF + 0x7F) as u8;
    assert_eq!(bytes, [0x55, 0x59, 0xFF, 0x7F, 0, 0, 0, 0, 0, 0, sum]);
}

#[test]
fn every_frame_type_round_trips() {
    let frames = sample_frames();
    let types: Vec<_> = frames.iter().map(Frame::frame_type).collect();
    assert_eq!(types, FrameType::ALL.to_vec(), "one sample per type");
    for f in frames {
        let bytes = f.encode();
        let mut d = Decoder::new();
        let got: Vec<_> = d.feed(&bytes).collect();
        assert_eq!(got, vec![f]);
        assert_eq!(d.stats().frames, 1);
        assert_eq!(d.stats().rejected(), 0);
    }
}

#[test]
fn quaternion_order_is_w_x_y_z() {
    let f = Frame::quaternion_wxyz([0.5, -0.5, 0.25, 0.125]);
    let Frame::Quaternion(raw) = f else {
        panic!("not a quaternion frame")
    };
    assert_eq!(raw, [16384, -16384, 8192, 4096]);
    assert_eq!(f.as_quaternion_wxyz(), Some([0.5, -0.5, 0.25, 0.125]));
}

#[test]
fn decodes_bytes_assembled_by_hand_from_the_datasheet_layout() {
    // Angle frame: roll 0x000C, pitch 0xFFF9, yaw 0xFDEE, version 0x4A26, SUM 0x07
    // (0x55+0x53+0x0C+0x00+0xF9+0xFF+0xEE+0xFD+0x26+0x4A = 0x507).
    let bytes = [
        0x55, 0x53, 0x0C, 0x00, 0xF9, 0xFF, 0xEE, 0xFD, 0x26, 0x4A, 0x07,
    ];
    let mut d = Decoder::new();
    let f = d.feed(&bytes).next().expect("frame");
    let rpy = f.as_angle_deg().expect("angle");
    assert!((rpy[0] - 12.0 / 32768.0 * 180.0).abs() < 1e-6);
    assert!((rpy[1] + 7.0 / 32768.0 * 180.0).abs() < 1e-6);
    assert!((rpy[2] + 530.0 / 32768.0 * 180.0).abs() < 1e-6, "{rpy:?}");
    assert_eq!(
        f,
        Frame::Angle(Triple {
            raw: [12, -7, -530],
            extra: 0x4A26
        })
    );
}

/// Garbage for the stream tests: anything but the header byte, so that it cannot start a
/// false frame (a random 0x55 + type + matching checksum is a real, if rare, false frame).
fn garbage(seed: u64, n: usize) -> Vec<u8> {
    let mut x = seed | 1;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let b = (x >> 24) as u8;
            if b == HEADER { 0x54 } else { b }
        })
        .collect()
}

#[test]
fn a_stream_chopped_at_every_byte_boundary_decodes_the_same() {
    let frames = sample_frames();
    let mut stream = garbage(7, 5);
    for (i, f) in frames.iter().enumerate() {
        stream.extend_from_slice(&f.encode());
        stream.extend(garbage(i as u64 + 11, i % 4));
    }
    for cut in 0..=stream.len() {
        let mut d = Decoder::new();
        let mut got: Vec<Frame> = d.feed(&stream[..cut]).collect();
        got.extend(d.feed(&stream[cut..]));
        assert_eq!(got, frames, "cut at {cut}");
        assert_eq!(d.stats().frames, frames.len() as u64);
    }
}

#[test]
fn a_false_header_inside_garbage_does_not_hide_the_next_frame() {
    let good = Frame::quaternion_wxyz([0.6, 0.0, 0.8, 0.0]).encode();
    // A header and a known type, cut short: the real frame starts inside its 11 bytes.
    let mut stream = vec![0x55, 0x59, 0x01, 0x02];
    stream.extend_from_slice(&good);
    stream.extend_from_slice(&[0x55]);
    stream.extend_from_slice(&good);
    let mut d = Decoder::new();
    let got: Vec<_> = d.feed(&stream).collect();
    assert_eq!(got.len(), 2);
    assert!(d.stats().bad_checksum >= 1);
}

proptest::proptest! {
    #[test]
    fn random_chunking_with_garbage_between_frames(
        picks in proptest::collection::vec(0usize..12, 1..40),
        gaps in proptest::collection::vec(0usize..6, 40),
        chunks in proptest::collection::vec(1usize..30, 1..80),
        seed in 1u64..u64::MAX,
    ) {
        let all = sample_frames();
        let frames: Vec<Frame> = picks.iter().map(|&i| all[i]).collect();
        let mut stream = Vec::new();
        for (i, f) in frames.iter().enumerate() {
            stream.extend(garbage(seed.wrapping_add(i as u64), gaps[i % gaps.len()]));
            stream.extend_from_slice(&f.encode());
        }
        let mut d = Decoder::new();
        let mut got = Vec::new();
        let mut pos = 0;
        let mut k = 0;
        while pos < stream.len() {
            let n = chunks[k % chunks.len()].min(stream.len() - pos);
            got.extend(d.feed(&stream[pos..pos + n]));
            pos += n;
            k += 1;
        }
        proptest::prop_assert_eq!(got, frames);
    }
}

#[test]
fn bad_checksum_and_unknown_type_are_counted() {
    let good = Frame::quaternion_wxyz([1.0, 0.0, 0.0, 0.0]).encode();
    let mut bad = good;
    bad[10] ^= 0x01;
    let mut unknown = good;
    unknown[1] = 0x5E;
    unknown[10] = checksum(&unknown[..10]);
    let mut stream = Vec::new();
    stream.extend_from_slice(&bad);
    stream.extend_from_slice(&unknown);
    stream.extend_from_slice(&good);
    let mut d = Decoder::new();
    let got: Vec<_> = d.feed(&stream).collect();
    assert_eq!(got.len(), 1);
    let s = d.stats();
    assert_eq!(s.bad_checksum, 1);
    assert_eq!(s.unknown_type, 1);
    assert_eq!(s.frames, 1);
}

#[test]
fn commands_have_the_sdk_bytes() {
    assert_eq!(Command::Unlock.encode(), [0xFF, 0xAA, 0x69, 0x88, 0xB5]);
    assert_eq!(Command::Save.encode(), [0xFF, 0xAA, 0x00, 0x00, 0x00]);
    assert_eq!(Command::Restart.encode(), [0xFF, 0xAA, 0x00, 0xFF, 0x00]);
    assert_eq!(
        Command::FactoryDefault.encode(),
        [0xFF, 0xAA, 0x00, 0x01, 0x00]
    );
    assert_eq!(
        Command::SetOutputs(RSW_ACC_GYRO_ANGLE_QUAT).encode(),
        [0xFF, 0xAA, 0x02, 0x0E, 0x02]
    );
    assert_eq!(
        Command::SetRate(OutputRate::Hz100).encode(),
        [0xFF, 0xAA, 0x03, 0x09, 0x00]
    );
    assert_eq!(
        Command::SetBaud(Baud::B115200).encode(),
        [0xFF, 0xAA, 0x04, 0x06, 0x00]
    );
    assert_eq!(
        Command::Calibrate(CalibrationMode::Accelerometer).encode(),
        [0xFF, 0xAA, 0x01, 0x01, 0x00]
    );
    assert_eq!(
        Command::ReadRegister(reg::Q0).encode(),
        [0xFF, 0xAA, 0x27, 0x51, 0x00]
    );
}

#[test]
fn commands_round_trip() {
    let all = [
        Command::Unlock,
        Command::Save,
        Command::Restart,
        Command::FactoryDefault,
        Command::Calibrate(CalibrationMode::YawZero),
        Command::SetOutputs(RSW_DEFAULT),
        Command::SetRate(OutputRate::Off),
        Command::SetBaud(Baud::B921600),
        Command::ReadRegister(reg::RSW),
        Command::Write {
            reg: reg::AXIS6,
            value: 1,
        },
    ];
    let mut datagram = Vec::new();
    for c in all {
        assert_eq!(Command::decode(&c.encode()), Some(c));
        datagram.extend_from_slice(&c.encode());
    }
    let parsed: Vec<_> = Command::decode_all(&datagram).expect("commands").collect();
    assert_eq!(parsed, all.to_vec());
    assert!(
        Command::decode_all(&[0x00]).is_none(),
        "a query byte is no command"
    );
}

#[test]
fn rsw_bits_follow_frame_types() {
    assert_eq!(FrameType::Quaternion.rsw_bit(), Some(0x200));
    let mask = [
        FrameType::Acceleration,
        FrameType::AngularVelocity,
        FrameType::Angle,
        FrameType::Quaternion,
    ]
    .iter()
    .filter_map(|t| t.rsw_bit())
    .fold(0, |a, b| a | b);
    assert_eq!(mask, RSW_ACC_GYRO_ANGLE_QUAT);
}
