//! One datagram of a node in the table -> the samples it carries. Pure: no socket, no clock,
//! no table; the loop passes in what it knows of the exchange (a template sample with the
//! address, receive time, round trip and flags) and the node's own streaming decoder, which
//! keeps a frame split across two datagrams.

use flextrack_shared::payload::{NodeSample, sample_flags};
use flextrack_shared::wire::{Decoder, Frame};

/// At most this many samples come out of one datagram (a reply holds one frame set; more
/// quaternion frames than this in one datagram are counted but not published).
pub const MAX_SAMPLES: usize = 8;

/// What one datagram yielded.
#[derive(Debug, Clone, Copy)]
pub struct Decoded {
    pub samples: [NodeSample; MAX_SAMPLES],
    pub count: usize,
    /// Valid frames in the datagram: 0 means it carried nothing usable (malformed).
    pub frames: usize,
    /// Frames the decoder rejected (bad checksums, unknown types) while reading it.
    pub rejected: u64,
    /// The four registers of a register-read reply (frame 0x5F), if the datagram held one.
    pub registers: Option<[i16; 4]>,
    /// Quaternion frames whose quaternion is not a rotation (|q| off 1 by more than
    /// `NORM_TOLERANCE`): dropped, not published.
    pub bad_quaternions: u32,
}

/// How far from 1 a quaternion's norm may be: the payload validators' tolerance (the JY901's
/// 16-bit components are within 1e-4; a frame of all 0x7FFF has norm 2, all zero has 0).
pub const NORM_TOLERANCE: f32 = flextrack_shared::payload::QUATERNION_NORM_TOLERANCE;

impl Decoded {
    pub fn samples(&self) -> &[NodeSample] {
        &self.samples[..self.count]
    }
}

const CHANNELS: u32 = sample_flags::HAS_ACCELERATION
    | sample_flags::HAS_ANGULAR_VELOCITY
    | sample_flags::HAS_EULER
    | sample_flags::HAS_TIME;

/// Decodes `bytes` with `decoder`: one sample per quaternion frame, carrying the channels
/// (acceleration, angular velocity, Euler angles) of the frames before it; frames without a
/// quaternion still make one sample. Every sample starts as `template` (its flags kept).
pub fn decode(decoder: &mut Decoder, bytes: &[u8], template: NodeSample) -> Decoded {
    let before = decoder.stats().rejected();
    let mut out = Decoded {
        samples: [NodeSample::default(); MAX_SAMPLES],
        count: 0,
        frames: 0,
        rejected: 0,
        registers: None,
        bad_quaternions: 0,
    };
    let keep = template.flags;
    let mut pending = template;
    for f in decoder.feed(bytes) {
        out.frames += 1;
        match f {
            Frame::Quaternion(_) => {
                if let Some(q) = f.as_quaternion_wxyz() {
                    let norm = q.iter().map(|c| c * c).sum::<f32>().sqrt();
                    if !(norm - 1.0).abs().le(&NORM_TOLERANCE) {
                        out.bad_quaternions += 1;
                        pending = template;
                        pending.flags = keep;
                        continue;
                    }
                    pending.quat_wxyz = q;
                    pending.flags |= sample_flags::HAS_QUATERNION;
                }
                if out.count < MAX_SAMPLES {
                    out.samples[out.count] = pending;
                    out.count += 1;
                }
                pending = template;
                pending.flags = keep;
            }
            Frame::Acceleration(_) => {
                if let Some(a) = f.as_acceleration_g() {
                    pending.acc_g = a;
                    pending.flags |= sample_flags::HAS_ACCELERATION;
                }
            }
            Frame::AngularVelocity(_) => {
                if let Some(w) = f.as_angular_velocity_dps() {
                    pending.gyro_dps = w;
                    pending.flags |= sample_flags::HAS_ANGULAR_VELOCITY;
                }
            }
            Frame::Time(t) => {
                let secs =
                    (u32::from(t.hour) * 60 + u32::from(t.minute)) * 60 + u32::from(t.second);
                pending.sensor_time_ms = secs * 1000 + u32::from(t.millis);
                pending.flags |= sample_flags::HAS_TIME;
            }
            Frame::RegisterRead(r) => out.registers = Some(r),
            Frame::Angle(_) => {
                if let Some(e) = f.as_angle_deg() {
                    pending.euler_deg = e;
                    pending.flags |= sample_flags::HAS_EULER;
                }
            }
            _ => {}
        }
    }
    if out.count == 0 && pending.flags & CHANNELS != 0 {
        out.samples[0] = pending;
        out.count = 1;
    }
    out.rejected = decoder.stats().rejected() - before;
    out
}

/// What makes a sample the same sample again: the sensor's clock when the node sends the time
/// frame, else every value it carries (a sensor's noise makes two real samples differ).
pub fn sample_key(s: &NodeSample) -> [u32; 14] {
    let mut k = [0u32; 14];
    k[0] = s.flags & !(sample_flags::UNSOLICITED | sample_flags::REPEAT);
    if s.has(sample_flags::HAS_TIME) {
        k[1] = s.sensor_time_ms;
        return k;
    }
    let values = s
        .quat_wxyz
        .iter()
        .chain(&s.acc_g)
        .chain(&s.gyro_dps)
        .chain(&s.euler_deg);
    for (slot, v) in k[1..].iter_mut().zip(values) {
        *slot = v.to_bits();
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;
    use flextrack_shared::payload::NodeAddr;

    fn template() -> NodeSample {
        NodeSample {
            addr: NodeAddr::from("127.0.1.1:9250".parse::<std::net::SocketAddrV4>().unwrap()),
            receive_time_ns: 42,
            rtt_us: 300,
            ..NodeSample::default()
        }
    }

    fn bytes(frames: &[Frame]) -> Vec<u8> {
        frames.iter().flat_map(|f| f.encode()).collect()
    }

    #[test]
    fn a_reply_makes_one_sample_with_every_channel_before_its_quaternion() {
        let d = bytes(&[
            Frame::acceleration_g([0.0, 0.0, 1.0], 25.0),
            Frame::angle_deg([1.0, 2.0, 3.0], 0),
            Frame::quaternion_wxyz([1.0, 0.0, 0.0, 0.0]),
        ]);
        let out = decode(&mut Decoder::new(), &d, template());
        assert_eq!((out.count, out.frames, out.rejected), (1, 3, 0));
        let s = out.samples()[0];
        assert!(s.has(sample_flags::HAS_QUATERNION | sample_flags::HAS_ACCELERATION));
        assert!(s.has(sample_flags::HAS_EULER));
        assert!(!s.has(sample_flags::HAS_ANGULAR_VELOCITY));
        assert!((s.acc_g[2] - 1.0).abs() < 1e-3 && (s.quat_wxyz[0] - 1.0).abs() < 1e-3);
        assert_eq!((s.receive_time_ns, s.rtt_us), (42, 300));
    }

    #[test]
    fn two_quaternions_make_two_samples_and_the_second_does_not_inherit_the_first_channels() {
        let d = bytes(&[
            Frame::acceleration_g([0.0, 0.0, 1.0], 25.0),
            Frame::quaternion_wxyz([1.0, 0.0, 0.0, 0.0]),
            Frame::quaternion_wxyz([0.0, 1.0, 0.0, 0.0]),
        ]);
        let out = decode(&mut Decoder::new(), &d, template());
        assert_eq!(out.count, 2);
        assert!(!out.samples()[1].has(sample_flags::HAS_ACCELERATION));
    }

    #[test]
    fn garbage_is_malformed_and_a_bad_checksum_is_counted() {
        let mut dec = Decoder::new();
        let out = decode(&mut dec, b"hello, this is not a frame", template());
        assert_eq!((out.count, out.frames), (0, 0));
        let mut d = bytes(&[Frame::quaternion_wxyz([1.0, 0.0, 0.0, 0.0])]);
        d[10] ^= 0xFF;
        let out = decode(&mut Decoder::new(), &d, template());
        assert_eq!((out.count, out.frames, out.rejected), (0, 0, 1));
    }

    #[test]
    fn flags_of_the_template_are_kept_and_channels_alone_still_make_a_sample() {
        let mut t = template();
        t.flags = sample_flags::UNSOLICITED;
        let d = bytes(&[Frame::angular_velocity_dps([10.0, 0.0, 0.0], 330)]);
        let out = decode(&mut Decoder::new(), &d, t);
        assert_eq!(out.count, 1);
        assert!(
            out.samples()[0].has(sample_flags::UNSOLICITED | sample_flags::HAS_ANGULAR_VELOCITY)
        );
    }

    #[test]
    fn quaternions_that_are_not_rotations_are_dropped_and_counted() {
        for bad in [[1.0f32, 1.0, 1.0, 1.0], [0.0; 4]] {
            let mut f = Frame::quaternion_wxyz([1.0, 0.0, 0.0, 0.0]);
            if let Frame::Quaternion(q) = &mut f {
                *q = bad.map(|c| if c > 0.0 { 0x7FFF } else { 0 });
            }
            let out = decode(&mut Decoder::new(), &bytes(&[f]), template());
            assert_eq!((out.count, out.bad_quaternions, out.frames), (0, 1, 1));
        }
    }

    #[test]
    fn the_time_frame_and_register_reads_are_read() {
        let d = bytes(&[
            Frame::Time(flextrack_shared::wire::Time {
                year: 26,
                month: 1,
                day: 1,
                hour: 1,
                minute: 2,
                second: 3,
                millis: 45,
            }),
            Frame::quaternion_wxyz([1.0, 0.0, 0.0, 0.0]),
            Frame::RegisterRead([0x0B, 6, 0, 0]),
        ]);
        let out = decode(&mut Decoder::new(), &d, template());
        assert_eq!(out.count, 1);
        assert!(out.samples()[0].has(sample_flags::HAS_TIME));
        assert_eq!(out.samples()[0].sensor_time_ms, 3_723_045);
        assert_eq!(out.registers, Some([0x0B, 6, 0, 0]));
    }

    #[test]
    fn the_same_sample_has_the_same_key_and_another_does_not() {
        let d = bytes(&[Frame::quaternion_wxyz([0.5, 0.5, 0.5, 0.5])]);
        let a = decode(&mut Decoder::new(), &d, template()).samples[0];
        let mut b = a;
        b.receive_time_ns += 1000;
        b.flags |= sample_flags::REPEAT;
        assert_eq!(sample_key(&a), sample_key(&b));
        b.quat_wxyz[1] += 1e-4;
        assert_ne!(sample_key(&a), sample_key(&b));
        // With the time frame, the clock decides.
        let (mut t1, mut t2) = (a, a);
        t1.flags |= sample_flags::HAS_TIME;
        t2.flags |= sample_flags::HAS_TIME;
        t1.sensor_time_ms = 5;
        t2.sensor_time_ms = 10;
        assert_ne!(sample_key(&t1), sample_key(&t2));
    }

    #[test]
    fn a_frame_split_over_two_datagrams_is_decoded_once_whole() {
        let d = bytes(&[Frame::quaternion_wxyz([1.0, 0.0, 0.0, 0.0])]);
        let mut dec = Decoder::new();
        assert_eq!(decode(&mut dec, &d[..5], template()).count, 0);
        assert_eq!(decode(&mut dec, &d[5..], template()).count, 1);
    }
}
