//! One data frame: the fixed-point fields, the checksum, [`Frame`] from and to its 11 bytes.

use super::*;

fn i16_at(d: &[u8; 8], i: usize) -> i16 {
    i16::from_le_bytes([d[2 * i], d[2 * i + 1]])
}

fn i32_at(d: &[u8; 8], i: usize) -> i32 {
    i32::from_le_bytes([d[4 * i], d[4 * i + 1], d[4 * i + 2], d[4 * i + 3]])
}

fn i16x4(d: &[u8; 8]) -> [i16; 4] {
    [i16_at(d, 0), i16_at(d, 1), i16_at(d, 2), i16_at(d, 3)]
}

fn triple(d: &[u8; 8]) -> Triple {
    Triple {
        raw: [i16_at(d, 0), i16_at(d, 1), i16_at(d, 2)],
        extra: i16_at(d, 3),
    }
}

fn put_i16x4(v: [i16; 4]) -> [u8; 8] {
    let mut d = [0u8; 8];
    for (i, x) in v.iter().enumerate() {
        d[2 * i..2 * i + 2].copy_from_slice(&x.to_le_bytes());
    }
    d
}

fn put_triple(t: Triple) -> [u8; 8] {
    put_i16x4([t.raw[0], t.raw[1], t.raw[2], t.extra])
}

fn put_i32x2(a: i32, b: i32) -> [u8; 8] {
    let mut d = [0u8; 8];
    d[..4].copy_from_slice(&a.to_le_bytes());
    d[4..].copy_from_slice(&b.to_le_bytes());
    d
}

/// Low byte of the sum of `bytes`.
pub fn checksum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0u8, |acc, b| acc.wrapping_add(*b))
}

/// Physical value to 16-bit fixed point: `round(v / range * 32768)`, saturating at the ends
/// (a quaternion component of exactly 1.0 becomes 32767, as the sensor sends it).
pub fn to_fixed(v: f32, range: f32) -> i16 {
    let scaled = (v / range * FULL_SCALE).round();
    scaled.clamp(i16::MIN as f32, i16::MAX as f32) as i16
}

/// 16-bit fixed point to physical value: `raw / 32768 * range`.
pub fn from_fixed(raw: i16, range: f32) -> f32 {
    raw as f32 / FULL_SCALE * range
}

impl Frame {
    /// The frame's type.
    pub fn frame_type(&self) -> FrameType {
        match self {
            Frame::Time(_) => FrameType::Time,
            Frame::Acceleration(_) => FrameType::Acceleration,
            Frame::AngularVelocity(_) => FrameType::AngularVelocity,
            Frame::Angle(_) => FrameType::Angle,
            Frame::Magnetic(_) => FrameType::Magnetic,
            Frame::PortStatus(_) => FrameType::PortStatus,
            Frame::Pressure { .. } => FrameType::Pressure,
            Frame::LonLat { .. } => FrameType::LonLat,
            Frame::Gps { .. } => FrameType::Gps,
            Frame::Quaternion(_) => FrameType::Quaternion,
            Frame::Satellite(_) => FrameType::Satellite,
            Frame::RegisterRead(_) => FrameType::RegisterRead,
        }
    }

    /// Interprets the eight data bytes of a frame of type `t`.
    pub fn from_parts(t: FrameType, d: &[u8; 8]) -> Frame {
        match t {
            FrameType::Time => Frame::Time(Time {
                year: d[0],
                month: d[1],
                day: d[2],
                hour: d[3],
                minute: d[4],
                second: d[5],
                millis: u16::from_le_bytes([d[6], d[7]]),
            }),
            FrameType::Acceleration => Frame::Acceleration(triple(d)),
            FrameType::AngularVelocity => Frame::AngularVelocity(triple(d)),
            FrameType::Angle => Frame::Angle(triple(d)),
            FrameType::Magnetic => Frame::Magnetic(triple(d)),
            FrameType::PortStatus => Frame::PortStatus(i16x4(d)),
            FrameType::Pressure => Frame::Pressure {
                pressure: i32_at(d, 0),
                height: i32_at(d, 1),
            },
            FrameType::LonLat => Frame::LonLat {
                lon: i32_at(d, 0),
                lat: i32_at(d, 1),
            },
            FrameType::Gps => Frame::Gps {
                height: i16_at(d, 0),
                yaw: i16_at(d, 1),
                speed: i32_at(d, 1),
            },
            FrameType::Quaternion => Frame::Quaternion(i16x4(d)),
            FrameType::Satellite => Frame::Satellite(i16x4(d)),
            FrameType::RegisterRead => Frame::RegisterRead(i16x4(d)),
        }
    }

    /// The eight data bytes of this frame.
    pub fn data_bytes(&self) -> [u8; 8] {
        match *self {
            Frame::Time(t) => {
                let ms = t.millis.to_le_bytes();
                [
                    t.year, t.month, t.day, t.hour, t.minute, t.second, ms[0], ms[1],
                ]
            }
            Frame::Acceleration(t)
            | Frame::AngularVelocity(t)
            | Frame::Angle(t)
            | Frame::Magnetic(t) => put_triple(t),
            Frame::PortStatus(v)
            | Frame::Quaternion(v)
            | Frame::Satellite(v)
            | Frame::RegisterRead(v) => put_i16x4(v),
            Frame::Pressure { pressure, height } => put_i32x2(pressure, height),
            Frame::LonLat { lon, lat } => put_i32x2(lon, lat),
            Frame::Gps { height, yaw, speed } => {
                let mut d = put_i32x2(0, speed);
                d[..2].copy_from_slice(&height.to_le_bytes());
                d[2..4].copy_from_slice(&yaw.to_le_bytes());
                d
            }
        }
    }

    /// The 11 wire bytes of this frame, checksum included.
    pub fn encode(&self) -> [u8; FRAME_LEN] {
        let mut out = [0u8; FRAME_LEN];
        out[0] = HEADER;
        out[1] = self.frame_type() as u8;
        out[2..10].copy_from_slice(&self.data_bytes());
        out[10] = checksum(&out[..10]);
        out
    }

    /// Quaternion frame from a unit quaternion given as **w, x, y, z**.
    pub fn quaternion_wxyz(q: [f32; 4]) -> Frame {
        Frame::Quaternion(q.map(|c| to_fixed(c, 1.0)))
    }

    /// Acceleration frame from g and degC.
    pub fn acceleration_g(a: [f32; 3], temperature_c: f32) -> Frame {
        Frame::Acceleration(Triple {
            raw: a.map(|v| to_fixed(v, ACC_RANGE_G)),
            extra: (temperature_c * 100.0).round() as i16,
        })
    }

    /// Angular-velocity frame from deg/s; `extra` is the voltage or temperature channel (raw).
    pub fn angular_velocity_dps(w: [f32; 3], extra: i16) -> Frame {
        Frame::AngularVelocity(Triple {
            raw: w.map(|v| to_fixed(v, GYRO_RANGE_DPS)),
            extra,
        })
    }

    /// Angle frame from roll, pitch, yaw in degrees; `version` is the firmware version channel.
    pub fn angle_deg(rpy: [f32; 3], version: i16) -> Frame {
        Frame::Angle(Triple {
            raw: rpy.map(|v| to_fixed(v, ANGLE_RANGE_DEG)),
            extra: version,
        })
    }

    /// The quaternion **w, x, y, z** of a 0x59 frame.
    pub fn as_quaternion_wxyz(&self) -> Option<[f32; 4]> {
        match self {
            Frame::Quaternion(raw) => Some(raw.map(|r| from_fixed(r, 1.0))),
            _ => None,
        }
    }

    /// Acceleration (g) of a 0x51 frame.
    pub fn as_acceleration_g(&self) -> Option<[f32; 3]> {
        match self {
            Frame::Acceleration(t) => Some(t.raw.map(|r| from_fixed(r, ACC_RANGE_G))),
            _ => None,
        }
    }

    /// Angular velocity (deg/s) of a 0x52 frame.
    pub fn as_angular_velocity_dps(&self) -> Option<[f32; 3]> {
        match self {
            Frame::AngularVelocity(t) => Some(t.raw.map(|r| from_fixed(r, GYRO_RANGE_DPS))),
            _ => None,
        }
    }

    /// Roll, pitch, yaw (deg) of a 0x53 frame.
    pub fn as_angle_deg(&self) -> Option<[f32; 3]> {
        match self {
            Frame::Angle(t) => Some(t.raw.map(|r| from_fixed(r, ANGLE_RANGE_DEG))),
            _ => None,
        }
    }

    /// Temperature (degC) of a 0x51 frame.
    pub fn temperature_c(&self) -> Option<f32> {
        match self {
            Frame::Acceleration(t) => Some(t.extra as f32 / 100.0),
            _ => None,
        }
    }
}
