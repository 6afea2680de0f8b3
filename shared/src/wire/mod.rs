//! The WitMotion JY901 / WT901 serial protocol, as forwarded over UDP by the ESP-12S.
//!
//! Facts follow WitMotion's own SDK (`REG.h`, `wit_c_sdk.c`): data frames are 11 bytes,
//! `0x55 TYPE D0..D7 SUM`, with `SUM` the low byte of the sum of the first ten bytes and
//! `D0..D7` four little-endian `i16` (or two `i32`). Commands (host to sensor) are the five bytes
//! `0xFF 0xAA REG DATAL DATAH`, without checksum; only a register read answers.
//!
//! Conventions at this boundary: the quaternion frame 0x59 carries **w, x, y, z** in that order,
//! scaled by 1/32768, and gives `world_from_sensor` with the world frame East-North-Up and the
//! sensor frame the board's axes (X right, Y forward, Z up as printed on the JY901). Euler angles
//! are Z-Y-X (yaw, pitch, roll).
//!
//! The [`Decoder`] is streaming and allocation-free: a UDP payload may hold several frames, half a
//! frame, or garbage; the decoder resynchronises on `0x55` + known type + valid checksum and counts
//! what it threw away in [`DecodeStats`].

mod command;
mod decoder;
mod frame;
pub mod ring;
pub use command::*;
pub use decoder::*;
pub use frame::*;

/// First byte of every data frame.
pub const HEADER: u8 = 0x55;
/// Length of every data frame.
pub const FRAME_LEN: usize = 11;
/// Length of every command frame.
pub const COMMAND_LEN: usize = 5;
/// First two bytes of every command frame.
pub const COMMAND_PREFIX: [u8; 2] = [0xFF, 0xAA];

/// Full-scale factor of the 16-bit fixed-point channels.
const FULL_SCALE: f32 = 32768.0;
/// Acceleration range of the JY901 (g).
pub const ACC_RANGE_G: f32 = 16.0;
/// Angular-rate range of the JY901 (deg/s).
pub const GYRO_RANGE_DPS: f32 = 2000.0;
/// Angle range of the JY901 (deg).
pub const ANGLE_RANGE_DEG: f32 = 180.0;

/// The frame types the JY901 emits; the value is the TYPE byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum FrameType {
    Time = 0x50,
    Acceleration = 0x51,
    AngularVelocity = 0x52,
    Angle = 0x53,
    Magnetic = 0x54,
    PortStatus = 0x55,
    Pressure = 0x56,
    LonLat = 0x57,
    Gps = 0x58,
    Quaternion = 0x59,
    Satellite = 0x5A,
    RegisterRead = 0x5F,
}

impl FrameType {
    /// Every frame type, in TYPE order.
    pub const ALL: [FrameType; 12] = [
        FrameType::Time,
        FrameType::Acceleration,
        FrameType::AngularVelocity,
        FrameType::Angle,
        FrameType::Magnetic,
        FrameType::PortStatus,
        FrameType::Pressure,
        FrameType::LonLat,
        FrameType::Gps,
        FrameType::Quaternion,
        FrameType::Satellite,
        FrameType::RegisterRead,
    ];

    /// The type for a TYPE byte, or `None` for a byte the protocol does not define.
    pub const fn from_byte(b: u8) -> Option<FrameType> {
        Some(match b {
            0x50 => FrameType::Time,
            0x51 => FrameType::Acceleration,
            0x52 => FrameType::AngularVelocity,
            0x53 => FrameType::Angle,
            0x54 => FrameType::Magnetic,
            0x55 => FrameType::PortStatus,
            0x56 => FrameType::Pressure,
            0x57 => FrameType::LonLat,
            0x58 => FrameType::Gps,
            0x59 => FrameType::Quaternion,
            0x5A => FrameType::Satellite,
            0x5F => FrameType::RegisterRead,
            _ => return None,
        })
    }

    /// The bit of this type in the RSW (output content) register: bit n selects frame 0x50 + n.
    /// `None` for the register-read reply, which is not a streamed output.
    pub const fn rsw_bit(self) -> Option<u16> {
        match self {
            FrameType::RegisterRead => None,
            t => Some(1 << (t as u8 - 0x50)),
        }
    }

    /// Short lowercase name, used on command lines (`--frames acc,gyro,angle,quat`).
    pub const fn short_name(self) -> &'static str {
        match self {
            FrameType::Time => "time",
            FrameType::Acceleration => "acc",
            FrameType::AngularVelocity => "gyro",
            FrameType::Angle => "angle",
            FrameType::Magnetic => "mag",
            FrameType::PortStatus => "port",
            FrameType::Pressure => "pressure",
            FrameType::LonLat => "lonlat",
            FrameType::Gps => "gps",
            FrameType::Quaternion => "quat",
            FrameType::Satellite => "satellite",
            FrameType::RegisterRead => "register",
        }
    }

    /// Inverse of [`FrameType::short_name`].
    pub fn from_short_name(name: &str) -> Option<FrameType> {
        FrameType::ALL
            .into_iter()
            .find(|t| t.short_name().eq_ignore_ascii_case(name))
    }
}

/// Date and time (frame 0x50).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Time {
    /// Years since 2000.
    pub year: u8,
    pub month: u8,
    pub day: u8,
    pub hour: u8,
    pub minute: u8,
    pub second: u8,
    pub millis: u16,
}

/// Three raw `i16` axes followed by a fourth channel (temperature, voltage or version).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Triple {
    pub raw: [i16; 3],
    pub extra: i16,
}

/// A decoded JY901 data frame. Values are kept raw so that encoding is exact; the accessor
/// methods give physical units.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame {
    Time(Time),
    /// Ax, Ay, Az (raw / 32768 * 16 g) and temperature (raw / 100 degC).
    Acceleration(Triple),
    /// wx, wy, wz (raw / 32768 * 2000 deg/s) and temperature or voltage.
    AngularVelocity(Triple),
    /// Roll, pitch, yaw (raw / 32768 * 180 deg) and firmware version.
    Angle(Triple),
    /// Hx, Hy, Hz (raw counts) and temperature.
    Magnetic(Triple),
    /// Port status D0..D3.
    PortStatus([i16; 4]),
    /// Pressure (Pa) and height (cm).
    Pressure {
        pressure: i32,
        height: i32,
    },
    /// Longitude and latitude, WitMotion's `ddmm.mmmmm * 1e5` encoding.
    LonLat {
        lon: i32,
        lat: i32,
    },
    /// GPS height (0.1 m), GPS yaw (0.01 deg), ground speed (0.001 km/h).
    Gps {
        height: i16,
        yaw: i16,
        speed: i32,
    },
    /// Quaternion Q0..Q3 = **w, x, y, z**, raw / 32768.
    Quaternion([i16; 4]),
    /// Satellites in view, PDOP, HDOP, VDOP (0.01).
    Satellite([i16; 4]),
    /// Four registers starting at the address that was asked for.
    RegisterRead([i16; 4]),
}

#[cfg(test)]
mod tests;
