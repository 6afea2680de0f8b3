//! The raw log: a lossless, append-only record of every node sample with its receive time, and
//! of the calibration in force. Written by `flextrack-record --raw`, replayed by
//! `flextrack-service --replay`.
//!
//! Layout (all integers little-endian):
//!
//! ```text
//! file    = magic record*
//! magic   = "FLXRAW01"                      8 bytes
//! record  = kind:u8 0:u8 0:u16 len:u32 payload[len]
//! kind 1  = header, JSON: {"format":"flextrack-raw/1","started_unix_ns":..,"source":..}
//! kind 2  = calibration, JSON as in the calibration file; in force for the samples after it
//! kind 3  = node sample, the 88 bytes of `frame::NodeSample` (repr(C), Pod)
//! ```
//!
//! A record is only ever appended whole; a file cut short (a recorder killed mid-write) reads
//! back completely up to its last whole record, and the reader says how many bytes it ignored.

use crate::frame::NodeSample;

pub const MAGIC: &[u8; 8] = b"FLXRAW01";
pub const FORMAT: &str = "flextrack-raw/1";
pub const KIND_HEADER: u8 = 1;
pub const KIND_CALIBRATION: u8 = 2;
pub const KIND_SAMPLE: u8 = 3;
const RECORD_HEADER: usize = 8;
/// Larger records are not written, and a length above it means a damaged file.
pub const MAX_RECORD: usize = 1 << 20;

/// One record of a raw log.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    Header(String),
    Calibration(String),
    Sample(NodeSample),
    /// A kind this version does not know (skipped, counted).
    Unknown(u8),
}

/// Appends the bytes of a record to `out`.
pub fn encode(record: &Record, out: &mut Vec<u8>) {
    let (kind, payload): (u8, &[u8]) = match record {
        Record::Header(j) => (KIND_HEADER, j.as_bytes()),
        Record::Calibration(j) => (KIND_CALIBRATION, j.as_bytes()),
        Record::Sample(s) => (KIND_SAMPLE, bytemuck::bytes_of(s)),
        Record::Unknown(k) => (*k, &[]),
    };
    out.push(kind);
    out.extend_from_slice(&[0, 0, 0]);
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(payload);
}

/// What is wrong with a raw log.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RawLogError {
    #[error("not a flextrack raw log (no FLXRAW01 magic)")]
    Magic,
    #[error("damaged record at byte {offset}: {what}")]
    Damaged { offset: usize, what: String },
}

/// Everything a raw log holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RawLog {
    pub records: Vec<Record>,
    /// Bytes at the end that did not make a whole record (a recorder killed mid-write).
    pub truncated_bytes: usize,
    pub unknown_records: usize,
}

impl RawLog {
    pub fn samples(&self) -> impl Iterator<Item = &NodeSample> {
        self.records.iter().filter_map(|r| match r {
            Record::Sample(s) => Some(s),
            _ => None,
        })
    }
}

/// Parses a whole raw log.
pub fn decode(bytes: &[u8]) -> Result<RawLog, RawLogError> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(RawLogError::Magic);
    }
    let mut log = RawLog::default();
    let mut pos = MAGIC.len();
    while pos < bytes.len() {
        if bytes.len() - pos < RECORD_HEADER {
            log.truncated_bytes = bytes.len() - pos;
            break;
        }
        let kind = bytes[pos];
        let len = u32::from_le_bytes([
            bytes[pos + 4],
            bytes[pos + 5],
            bytes[pos + 6],
            bytes[pos + 7],
        ]) as usize;
        if len > MAX_RECORD {
            return Err(RawLogError::Damaged {
                offset: pos,
                what: format!("record length {len}"),
            });
        }
        let start = pos + RECORD_HEADER;
        if bytes.len() - start < len {
            log.truncated_bytes = bytes.len() - pos;
            break;
        }
        let payload = &bytes[start..start + len];
        let text = || {
            String::from_utf8(payload.to_vec()).map_err(|_| RawLogError::Damaged {
                offset: pos,
                what: "text record is not UTF-8".into(),
            })
        };
        let record = match kind {
            KIND_HEADER => Record::Header(text()?),
            KIND_CALIBRATION => Record::Calibration(text()?),
            KIND_SAMPLE => {
                let s: NodeSample = bytemuck::try_pod_read_unaligned(payload).map_err(|_| {
                    RawLogError::Damaged {
                        offset: pos,
                        what: format!("sample record of {len} bytes",),
                    }
                })?;
                Record::Sample(s)
            }
            k => {
                log.unknown_records += 1;
                Record::Unknown(k)
            }
        };
        log.records.push(record);
        pos = start + len;
    }
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(i: u64) -> NodeSample {
        NodeSample {
            sequence: i,
            receive_time_ns: 1_000 + i,
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..NodeSample::default()
        }
    }

    #[test]
    fn round_trip_and_truncation() {
        let mut bytes = MAGIC.to_vec();
        encode(
            &Record::Header("{\"format\":\"flextrack-raw/1\"}".into()),
            &mut bytes,
        );
        encode(&Record::Calibration("{}".into()), &mut bytes);
        for i in 0..10 {
            encode(&Record::Sample(sample(i)), &mut bytes);
        }
        let log = decode(&bytes).expect("log");
        assert_eq!(log.records.len(), 12);
        assert_eq!(log.samples().count(), 10);
        assert_eq!(log.truncated_bytes, 0);
        // Cut anywhere inside the last record: everything before it reads back.
        for cut in 1..(8 + 88) {
            let part = &bytes[..bytes.len() - cut];
            let log = decode(part).expect("partial log");
            assert_eq!(log.samples().count(), 9, "cut {cut}");
            assert_eq!(log.truncated_bytes, 8 + 88 - cut);
        }
        assert_eq!(decode(b"nonsense"), Err(RawLogError::Magic));
    }
}
