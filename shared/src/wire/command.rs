//! Host-to-sensor commands (`FF AA REG DATAL DATAH`), the registers they write and the settings
//! they carry (output rate, baud, calibration mode), and what the UART can carry.

use super::*;

/// Calibration modes of the CALSW register (0x01).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum CalibrationMode {
    Normal = 0,
    Accelerometer = 1,
    HeightReset = 3,
    YawZero = 4,
    Magnetometer = 7,
    AngleReference = 8,
    MagnetometerDualPlane = 9,
}

impl CalibrationMode {
    pub fn from_value(v: u16) -> Option<CalibrationMode> {
        Some(match v {
            0 => CalibrationMode::Normal,
            1 => CalibrationMode::Accelerometer,
            3 => CalibrationMode::HeightReset,
            4 => CalibrationMode::YawZero,
            7 => CalibrationMode::Magnetometer,
            8 => CalibrationMode::AngleReference,
            9 => CalibrationMode::MagnetometerDualPlane,
            _ => return None,
        })
    }
}

/// Output rates of the RRATE register (0x03).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum OutputRate {
    Hz0_2 = 0x01,
    Hz0_5 = 0x02,
    Hz1 = 0x03,
    Hz2 = 0x04,
    Hz5 = 0x05,
    Hz10 = 0x06,
    Hz20 = 0x07,
    Hz50 = 0x08,
    Hz100 = 0x09,
    Hz200 = 0x0B,
    Single = 0x0C,
    Off = 0x0D,
}

impl OutputRate {
    pub fn from_value(v: u16) -> Option<OutputRate> {
        Some(match v {
            0x01 => OutputRate::Hz0_2,
            0x02 => OutputRate::Hz0_5,
            0x03 => OutputRate::Hz1,
            0x04 => OutputRate::Hz2,
            0x05 => OutputRate::Hz5,
            0x06 => OutputRate::Hz10,
            0x07 => OutputRate::Hz20,
            0x08 => OutputRate::Hz50,
            0x09 => OutputRate::Hz100,
            0x0B => OutputRate::Hz200,
            0x0C => OutputRate::Single,
            0x0D => OutputRate::Off,
            _ => return None,
        })
    }

    /// The periodic rate of exactly `hz` (0.2 .. 200), if the JY901 has one.
    pub fn from_hz(hz: f64) -> Option<OutputRate> {
        (1..=0x0B)
            .filter_map(OutputRate::from_value)
            .find(|r| r.hz().is_some_and(|h| (h - hz).abs() < 1e-9))
    }

    /// Frames per second, `None` for single-shot and off.
    pub fn hz(self) -> Option<f64> {
        Some(match self {
            OutputRate::Hz0_2 => 0.2,
            OutputRate::Hz0_5 => 0.5,
            OutputRate::Hz1 => 1.0,
            OutputRate::Hz2 => 2.0,
            OutputRate::Hz5 => 5.0,
            OutputRate::Hz10 => 10.0,
            OutputRate::Hz20 => 20.0,
            OutputRate::Hz50 => 50.0,
            OutputRate::Hz100 => 100.0,
            OutputRate::Hz200 => 200.0,
            OutputRate::Single | OutputRate::Off => return None,
        })
    }
}

/// UART baud rates of the BAUD register (0x04).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Baud {
    B4800 = 1,
    B9600 = 2,
    B19200 = 3,
    B38400 = 4,
    B57600 = 5,
    B115200 = 6,
    B230400 = 7,
    B460800 = 8,
    B921600 = 9,
}

impl Baud {
    pub fn from_value(v: u16) -> Option<Baud> {
        Some(match v {
            1 => Baud::B4800,
            2 => Baud::B9600,
            3 => Baud::B19200,
            4 => Baud::B38400,
            5 => Baud::B57600,
            6 => Baud::B115200,
            7 => Baud::B230400,
            8 => Baud::B460800,
            9 => Baud::B921600,
            _ => return None,
        })
    }

    /// The BAUD setting of exactly `bps`, if the JY901 has one.
    pub fn from_bits_per_second(bps: u32) -> Option<Baud> {
        (1..=9)
            .filter_map(Baud::from_value)
            .find(|b| b.bits_per_second() == bps)
    }

    pub fn bits_per_second(self) -> u32 {
        match self {
            Baud::B4800 => 4800,
            Baud::B9600 => 9600,
            Baud::B19200 => 19200,
            Baud::B38400 => 38400,
            Baud::B57600 => 57600,
            Baud::B115200 => 115200,
            Baud::B230400 => 230400,
            Baud::B460800 => 460800,
            Baud::B921600 => 921600,
        }
    }
}

/// Register addresses used by the commands below.
/// Seconds `frames` JY901 frames take on a UART at `baud` (10 bits a byte: start, 8 data,
/// stop): how long before the node has a cycle the sensor had already sampled.
pub fn line_seconds(frames: usize, baud: u32) -> f64 {
    frames as f64 * FRAME_LEN as f64 * 10.0 / f64::from(baud.max(1))
}

/// What the sensor's UART can carry: one output cycle is one 11-byte frame per RSW bit, each
/// byte 10 bits on the wire (start, 8 data, stop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UartBudget {
    /// Frames in one output cycle (RSW bits set).
    pub frames_per_cycle: u32,
    pub baud: u32,
    /// Output rate (RRATE), Hz.
    pub rate_hz: f64,
}

impl UartBudget {
    /// The budget of registers RSW, RRATE and BAUD; `None` when RRATE is not a periodic rate
    /// (single, off) or BAUD is not a baud code.
    pub fn from_registers(rsw: u16, rrate: u16, baud: u16) -> Option<UartBudget> {
        Some(UartBudget {
            frames_per_cycle: (rsw & 0x07FF).count_ones(),
            baud: Baud::from_value(baud)?.bits_per_second(),
            rate_hz: OutputRate::from_value(rrate)?.hz()?,
        })
    }

    /// Seconds the UART needs for one cycle.
    pub fn cycle_seconds(&self) -> f64 {
        line_seconds(self.frames_per_cycle as usize, self.baud)
    }

    /// Share of the link one cycle per output period takes (above 1: frames are dropped).
    pub fn load(&self) -> f64 {
        self.cycle_seconds() * self.rate_hz
    }

    /// Cycles per second that reach the ESP: the output rate, or when the link cannot carry a
    /// cycle per period, every `n`-th sample (the sensor starts a cycle at the first sample
    /// instant after the previous one was sent).
    pub fn delivered_hz(&self) -> f64 {
        let period = 1.0 / self.rate_hz;
        let n = (self.cycle_seconds() / period).ceil().max(1.0);
        self.rate_hz / n
    }

    /// Refuses a setting whose cycles do not fit the link, with the reason.
    pub fn check(&self) -> Result<(), String> {
        if self.frames_per_cycle == 0 {
            return Err("no frame type selected (RSW is 0)".into());
        }
        if self.load() > 0.9 {
            return Err(format!(
                "{} frame(s) at {} Hz need {:.0} bit/s, more than 90% of {} baud (about {:.0} frames/s fit); \
                 select fewer frames, a lower rate or a higher baud",
                self.frames_per_cycle,
                self.rate_hz,
                f64::from(self.frames_per_cycle) * FRAME_LEN as f64 * 10.0 * self.rate_hz,
                self.baud,
                0.9 * f64::from(self.baud) / (FRAME_LEN as f64 * 10.0)
            ));
        }
        Ok(())
    }
}

pub mod reg {
    pub const SAVE: u8 = 0x00;
    pub const CALSW: u8 = 0x01;
    pub const RSW: u8 = 0x02;
    pub const RRATE: u8 = 0x03;
    pub const BAUD: u8 = 0x04;
    pub const ORIENT: u8 = 0x23;
    pub const AXIS6: u8 = 0x24;
    pub const READADDR: u8 = 0x27;
    pub const YYMM: u8 = 0x30;
    pub const AX: u8 = 0x34;
    pub const GX: u8 = 0x37;
    pub const HX: u8 = 0x3A;
    pub const ROLL: u8 = 0x3D;
    pub const TEMP: u8 = 0x40;
    pub const Q0: u8 = 0x51;
    pub const KEY: u8 = 0x69;
    /// Value of the KEY register that unlocks writes.
    pub const UNLOCK_KEY: u16 = 0xB588;
}

/// A host-to-sensor command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// `FF AA 69 88 B5`: unlock register writes.
    Unlock,
    /// `FF AA 00 00 00`: save settings to flash.
    Save,
    /// `FF AA 00 FF 00`: restart.
    Restart,
    /// `FF AA 00 01 00`: factory default.
    FactoryDefault,
    /// CALSW (0x01).
    Calibrate(CalibrationMode),
    /// RSW (0x02): bit n outputs frame 0x50 + n.
    SetOutputs(u16),
    /// RRATE (0x03).
    SetRate(OutputRate),
    /// BAUD (0x04).
    SetBaud(Baud),
    /// `FF AA 27 ADDR 00`: read four registers from ADDR; answered with a 0x5F frame.
    ReadRegister(u8),
    /// Any other register write.
    Write { reg: u8, value: u16 },
}

impl Command {
    /// The five wire bytes.
    pub fn encode(&self) -> [u8; COMMAND_LEN] {
        let (reg, value): (u8, u16) = match *self {
            Command::Unlock => (reg::KEY, reg::UNLOCK_KEY),
            Command::Save => (reg::SAVE, 0x0000),
            Command::Restart => (reg::SAVE, 0x00FF),
            Command::FactoryDefault => (reg::SAVE, 0x0001),
            Command::Calibrate(m) => (reg::CALSW, m as u16),
            Command::SetOutputs(mask) => (reg::RSW, mask),
            Command::SetRate(r) => (reg::RRATE, r as u16),
            Command::SetBaud(b) => (reg::BAUD, b as u16),
            Command::ReadRegister(addr) => (reg::READADDR, addr as u16),
            Command::Write { reg, value } => (reg, value),
        };
        let v = value.to_le_bytes();
        [COMMAND_PREFIX[0], COMMAND_PREFIX[1], reg, v[0], v[1]]
    }

    /// Parses five bytes; `None` if they do not start with `FF AA`. A known register with a
    /// value outside its table decodes as a plain [`Command::Write`].
    pub fn decode(bytes: &[u8]) -> Option<Command> {
        let [0xFF, 0xAA, reg, lo, hi] = *bytes else {
            return None;
        };
        let value = u16::from_le_bytes([lo, hi]);
        let write = Command::Write { reg, value };
        Some(match reg {
            reg::KEY if value == reg::UNLOCK_KEY => Command::Unlock,
            reg::SAVE => match value {
                0x0000 => Command::Save,
                0x00FF => Command::Restart,
                0x0001 => Command::FactoryDefault,
                _ => write,
            },
            reg::CALSW => CalibrationMode::from_value(value).map_or(write, Command::Calibrate),
            reg::RSW => Command::SetOutputs(value),
            reg::RRATE => OutputRate::from_value(value).map_or(write, Command::SetRate),
            reg::BAUD => Baud::from_value(value).map_or(write, Command::SetBaud),
            reg::READADDR => Command::ReadRegister(lo),
            _ => write,
        })
    }

    /// All complete command frames in a datagram, or `None` if the datagram is not made of
    /// command frames only (a query byte, for instance).
    pub fn decode_all(datagram: &[u8]) -> Option<impl Iterator<Item = Command> + '_> {
        if datagram.is_empty() || !datagram.len().is_multiple_of(COMMAND_LEN) {
            return None;
        }
        if !datagram
            .chunks_exact(COMMAND_LEN)
            .all(|c| c[..2] == COMMAND_PREFIX)
        {
            return None;
        }
        Some(
            datagram
                .chunks_exact(COMMAND_LEN)
                .filter_map(Command::decode),
        )
    }
}

/// RSW value for acceleration, angular velocity, angle and quaternion: `FF AA 02 0E 02`.
pub const RSW_ACC_GYRO_ANGLE_QUAT: u16 = 0x020E;
/// RSW factory default: acceleration, angular velocity, angle, magnetic field.
pub const RSW_DEFAULT: u16 = 0x001E;
