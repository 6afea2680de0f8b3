//! The raw log: a lossless, append-only record of every node sample with its receive time, and
//! of the calibration in force. Written by `flextrack-record --raw`, replayed by
//! `flextrack-service --replay`.
//!
//! Layout (all integers little-endian):
//!
//! ```text
//! file    = magic record*
//! magic   = "FLXRAW02"                      8 bytes
//! record  = sync:[u8;4] kind:u8 flags:u8 reserved:u16 len:u32 crc:u32 payload[len]
//! sync    = A7 5E C3 F1                     (SYNC)
//! crc     = CRC-32 (IEEE) of kind, flags, reserved, len and the payload
//! kind 1  = header, JSON: {"format":"flextrack-raw/2","started_unix_ns":..,"source":..}
//! kind 2  = calibration, JSON as in the calibration file; in force for the samples after it
//! kind 3  = node sample, the bytes of `payload::NodeSample` (repr(C), Pod)
//! ```
//!
//! A record is only ever appended whole; a file cut short (a recorder killed mid-write) reads
//! back completely up to its last whole record, and the reader says how many bytes it ignored.
//! A damaged record (a flipped bit, garbage written over part of the file) fails its checksum:
//! the reader skips forward to the next sync marker whose record checks out, and counts the
//! damaged records and skipped bytes; everything intact is read.
//!
//! Version 1 (`"FLXRAW01"`, `record = kind:u8 0:u8 0:u16 len:u32 payload[len]`, samples of
//! 88 bytes, `NodeSample.v1`) still reads; having no sync marker or checksum, it is read up
//! to its first damaged record, and the rest is counted as skipped.
//!
//! [`decode`] reads a whole file in memory; [`Decoder`] reads one piece at a time (a replay
//! streams files of gigabytes).

use crate::payload::NodeSample;

/// The magic this version writes.
pub const MAGIC: &[u8; 8] = b"FLXRAW02";
/// The magic of version 1 files (still read).
pub const MAGIC_V1: &[u8; 8] = b"FLXRAW01";
/// The header record's `format`.
pub const FORMAT: &str = "flextrack-raw/2";
/// The first four bytes of every version 2 record (as a little-endian `f32` it would be about
/// -1.6e30, as text it is not ASCII: rare in samples, and a false match fails the checksum).
pub const SYNC: [u8; 4] = [0xA7, 0x5E, 0xC3, 0xF1];
pub const KIND_HEADER: u8 = 1;
pub const KIND_CALIBRATION: u8 = 2;
pub const KIND_SAMPLE: u8 = 3;
const RECORD_HEADER_V1: usize = 8;
/// Bytes of a version 2 record before its payload.
pub const RECORD_HEADER: usize = 16;
/// Larger records are not written, and a length above it means a damaged record.
pub const MAX_RECORD: usize = 1 << 20;
/// The payload of a version 1 sample record (`NodeSample.v1`: today's layout up to
/// `sensor_time_ms`, which such samples do not have and read as 0).
pub const SAMPLE_V1_BYTES: usize = 88;
/// The payload of a sample record written before `NodeSample.v3` (no `sample_time_ns`).
pub const SAMPLE_V2_BYTES: usize = 96;
const SAMPLE_BYTES: usize = std::mem::size_of::<NodeSample>();

/// The CRC-32 (IEEE 802.3, the zlib one) of the concatenation of `parts`.
pub fn crc32(parts: &[&[u8]]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    for part in parts {
        h.update(part);
    }
    h.finalize()
}

/// One record of a raw log.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    Header(String),
    Calibration(String),
    Sample(NodeSample),
    /// A kind this version does not know (skipped, counted).
    Unknown(u8),
}

/// Appends the bytes of a (version 2) record to `out`.
pub fn encode(record: &Record, out: &mut Vec<u8>) {
    let (kind, payload): (u8, &[u8]) = match record {
        Record::Header(j) => (KIND_HEADER, j.as_bytes()),
        Record::Calibration(j) => (KIND_CALIBRATION, j.as_bytes()),
        Record::Sample(s) => (KIND_SAMPLE, bytemuck::bytes_of(s)),
        Record::Unknown(k) => (*k, &[]),
    };
    let mut head = [0u8; 8];
    head[0] = kind;
    head[4..8].copy_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&SYNC);
    out.extend_from_slice(&head);
    out.extend_from_slice(&crc32(&[&head, payload]).to_le_bytes());
    out.extend_from_slice(payload);
}

/// What is wrong with a raw log.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RawLogError {
    #[error("not a flextrack raw log (no FLXRAW02 or FLXRAW01 magic)")]
    Magic,
    #[error("damaged record at byte {offset}: {what}")]
    Damaged { offset: usize, what: String },
}

/// The format version of a raw log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Version {
    V1,
    #[default]
    V2,
}

/// What a reader skipped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    /// Bytes at the end that did not make a whole record (a recorder killed mid-write).
    pub truncated_bytes: usize,
    pub unknown_records: usize,
    /// Damaged stretches skipped (each lost at least one record), and records that checked
    /// out but could not be read (a sample of the wrong size, text that is not UTF-8).
    pub damaged_records: usize,
    /// Bytes skipped in damaged stretches and damaged records.
    pub skipped_bytes: usize,
}

/// Everything a raw log holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RawLog {
    pub version: Version,
    pub records: Vec<Record>,
    /// Bytes at the end that did not make a whole record (a recorder killed mid-write).
    pub truncated_bytes: usize,
    pub unknown_records: usize,
    /// See [`Counts::damaged_records`].
    pub damaged_records: usize,
    /// See [`Counts::skipped_bytes`].
    pub skipped_bytes: usize,
}

impl RawLog {
    pub fn samples(&self) -> impl Iterator<Item = &NodeSample> {
        self.records.iter().filter_map(|r| match r {
            Record::Sample(s) => Some(s),
            _ => None,
        })
    }
}

/// What one [`Decoder::step`] found at the front of the bytes it was given.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// A whole record.
    Record(Record),
    /// Damaged bytes or an unreadable record, skipped (and counted).
    Skipped,
    /// The front may be a record not all there yet: call again with more bytes (or with
    /// `eof` set when there are no more).
    NeedMore,
    /// The end of the log (with `eof` set): nothing more to read.
    End,
}

/// Whether the front of some bytes is a version 2 record.
enum Check {
    Valid {
        len: usize,
    },
    /// Consistent so far, but not all there.
    Incomplete,
    Invalid,
}

fn check_v2(buf: &[u8]) -> Check {
    let n = buf.len().min(SYNC.len());
    if buf[..n] != SYNC[..n] {
        return Check::Invalid;
    }
    if buf.len() < RECORD_HEADER {
        return Check::Incomplete;
    }
    let len = u32::from_le_bytes([buf[8], buf[9], buf[10], buf[11]]) as usize;
    if len > MAX_RECORD {
        return Check::Invalid;
    }
    if buf.len() - RECORD_HEADER < len {
        return Check::Incomplete;
    }
    let crc = u32::from_le_bytes([buf[12], buf[13], buf[14], buf[15]]);
    if crc32(&[&buf[4..12], &buf[RECORD_HEADER..RECORD_HEADER + len]]) != crc {
        return Check::Invalid;
    }
    Check::Valid { len }
}

/// A sample record's payload: today's layout (`NodeSample.v3`), or an older one, each a prefix
/// of today's: `NodeSample.v2` (96 bytes: no sample time; its reserved word is now `cycle`,
/// always 0 there) or v1 (88 bytes: no `sensor_time_ms` either). An older sample's sample time
/// is its receive time.
fn sample_of(payload: &[u8]) -> Option<NodeSample> {
    if payload.len() == SAMPLE_BYTES {
        return bytemuck::try_pod_read_unaligned(payload).ok();
    }
    if (payload.len() == SAMPLE_V1_BYTES || payload.len() == SAMPLE_V2_BYTES)
        && payload.len() < SAMPLE_BYTES
    {
        let mut b = [0u8; SAMPLE_BYTES];
        b[..payload.len()].copy_from_slice(payload);
        let mut s: NodeSample = bytemuck::try_pod_read_unaligned(&b).ok()?;
        s.sample_time_ns = s.receive_time_ns;
        return Some(s);
    }
    None
}

/// The record of `kind` with `payload`, or `None` when it cannot be read.
fn record_of(kind: u8, payload: &[u8]) -> Option<Record> {
    let text = || String::from_utf8(payload.to_vec()).ok();
    Some(match kind {
        KIND_HEADER => Record::Header(text()?),
        KIND_CALIBRATION => Record::Calibration(text()?),
        KIND_SAMPLE => Record::Sample(sample_of(payload)?),
        k => Record::Unknown(k),
    })
}

/// A raw log reader fed one piece at a time: [`Decoder::new`] on the first bytes (the magic),
/// then [`Decoder::step`] on the bytes not consumed yet, as many times as it returns a record
/// or [`Step::Skipped`]. Each step does a bounded amount of work (a damaged stretch is skipped
/// in pieces), so a caller can check a stop flag between steps.
#[derive(Debug, Clone, Default)]
pub struct Decoder {
    version: Version,
    /// Inside a damaged stretch (its bytes count towards one damaged record).
    in_damage: bool,
    /// A version 1 file after its first damage: the rest cannot be read.
    lost: bool,
    pub counts: Counts,
}

/// Candidate sync positions examined per [`Decoder::step`] while skipping damage.
const CANDIDATES_PER_STEP: usize = 64;

impl Decoder {
    /// The decoder for a log that starts with `bytes`, and the length of its magic.
    pub fn new(bytes: &[u8]) -> Result<(Decoder, usize), RawLogError> {
        let version = match bytes.get(..MAGIC.len()) {
            Some(m) if m == MAGIC => Version::V2,
            Some(m) if m == MAGIC_V1 => Version::V1,
            _ => return Err(RawLogError::Magic),
        };
        let d = Decoder {
            version,
            ..Decoder::default()
        };
        Ok((d, MAGIC.len()))
    }

    pub fn version(&self) -> Version {
        self.version
    }

    /// Reads from the front of `buf` (the bytes after those consumed so far); `eof`: there are
    /// no more. Returns how many bytes of `buf` it consumed and what it found there.
    pub fn step(&mut self, buf: &[u8], eof: bool) -> (usize, Step) {
        if buf.is_empty() {
            return (0, if eof { Step::End } else { Step::NeedMore });
        }
        if self.lost {
            self.counts.skipped_bytes += buf.len();
            return (buf.len(), if eof { Step::End } else { Step::Skipped });
        }
        match self.version {
            Version::V1 => self.step_v1(buf, eof),
            Version::V2 => self.step_v2(buf, eof),
        }
    }

    fn skip(&mut self, n: usize) -> (usize, Step) {
        if !self.in_damage {
            self.counts.damaged_records += 1;
            self.in_damage = true;
        }
        self.counts.skipped_bytes += n;
        (n, Step::Skipped)
    }

    fn truncated(&mut self, n: usize) -> (usize, Step) {
        if self.in_damage {
            self.counts.skipped_bytes += n;
        } else {
            self.counts.truncated_bytes += n;
        }
        (n, Step::End)
    }

    fn step_v2(&mut self, buf: &[u8], eof: bool) -> (usize, Step) {
        match check_v2(buf) {
            Check::Valid { len } => {
                let used = RECORD_HEADER + len;
                self.in_damage = false;
                let payload = &buf[RECORD_HEADER..used];
                match record_of(buf[4], payload) {
                    Some(r) => {
                        if matches!(r, Record::Unknown(_)) {
                            self.counts.unknown_records += 1;
                        }
                        (used, Step::Record(r))
                    }
                    None => {
                        // A whole record that checks out but cannot be read: its own damage.
                        let s = self.skip(used);
                        self.in_damage = false;
                        s
                    }
                }
            }
            Check::Incomplete if !eof => (0, Step::NeedMore),
            Check::Incomplete => {
                // The end of the file: a record cut short, unless a whole record follows
                // (then this one's length field is damaged).
                match self.next_candidate(buf, eof) {
                    Some(q) => self.skip(q),
                    None => self.truncated(buf.len()),
                }
            }
            Check::Invalid => match self.next_candidate(buf, eof) {
                Some(q) => self.skip(q),
                None if eof => {
                    let s = self.skip(buf.len());
                    (s.0, Step::End)
                }
                // Keep the last bytes: they may begin a sync marker.
                None if buf.len() > SYNC.len() => self.skip(buf.len() - (SYNC.len() - 1)),
                None => (0, Step::NeedMore),
            },
        }
    }

    /// The first position after the front where a record may start: a whole record that checks
    /// out, or (with more bytes to come) one consistent so far. At most
    /// [`CANDIDATES_PER_STEP`] sync markers are examined: past them, the position after the
    /// last one examined (the damage continues at least that far).
    fn next_candidate(&self, buf: &[u8], eof: bool) -> Option<usize> {
        let mut examined = 0;
        let mut q = 1;
        while q < buf.len() {
            let off = buf[q..].iter().position(|&b| b == SYNC[0])?;
            q += off;
            match check_v2(&buf[q..]) {
                Check::Valid { .. } => return Some(q),
                Check::Incomplete if !eof => return Some(q),
                _ => {}
            }
            examined += 1;
            if examined == CANDIDATES_PER_STEP {
                return Some(q + 1).filter(|&p| p < buf.len());
            }
            q += 1;
        }
        None
    }

    fn step_v1(&mut self, buf: &[u8], eof: bool) -> (usize, Step) {
        if buf.len() < RECORD_HEADER_V1 {
            return if eof {
                self.truncated(buf.len())
            } else {
                (0, Step::NeedMore)
            };
        }
        let kind = buf[0];
        let len = u32::from_le_bytes([buf[4], buf[5], buf[6], buf[7]]) as usize;
        if len > MAX_RECORD {
            return self.lose(buf.len(), eof);
        }
        let used = RECORD_HEADER_V1 + len;
        if buf.len() < used {
            return if eof {
                self.truncated(buf.len())
            } else {
                (0, Step::NeedMore)
            };
        }
        match record_of(kind, &buf[RECORD_HEADER_V1..used]) {
            Some(r) => {
                if matches!(r, Record::Unknown(_)) {
                    self.counts.unknown_records += 1;
                }
                (used, Step::Record(r))
            }
            None => self.lose(buf.len(), eof),
        }
    }

    /// Version 1 has no sync marker: after its first damage nothing more can be read.
    fn lose(&mut self, n: usize, eof: bool) -> (usize, Step) {
        self.lost = true;
        let (n, _) = self.skip(n);
        (n, if eof { Step::End } else { Step::Skipped })
    }
}

/// Parses a whole raw log: every intact record, with what was skipped counted.
pub fn decode(bytes: &[u8]) -> Result<RawLog, RawLogError> {
    let (mut d, mut pos) = Decoder::new(bytes)?;
    let mut records = Vec::new();
    loop {
        let (used, step) = d.step(&bytes[pos..], true);
        pos += used;
        match step {
            Step::Record(r) => records.push(r),
            Step::Skipped => {}
            Step::End | Step::NeedMore => break,
        }
    }
    Ok(RawLog {
        version: d.version,
        records,
        truncated_bytes: d.counts.truncated_bytes,
        unknown_records: d.counts.unknown_records,
        damaged_records: d.counts.damaged_records,
        skipped_bytes: d.counts.skipped_bytes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(i: u64) -> NodeSample {
        NodeSample {
            sequence: i,
            receive_time_ns: 1_000 + i,
            sample_time_ns: 1_000 + i,
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..NodeSample::default()
        }
    }

    const SAMPLE_RECORD: usize = RECORD_HEADER + SAMPLE_BYTES;

    /// A header, a calibration and `n` samples.
    fn small_log(n: u64) -> Vec<u8> {
        let mut bytes = MAGIC.to_vec();
        encode(
            &Record::Header("{\"format\":\"flextrack-raw/2\"}".into()),
            &mut bytes,
        );
        encode(&Record::Calibration("{}".into()), &mut bytes);
        for i in 0..n {
            encode(&Record::Sample(sample(i)), &mut bytes);
        }
        bytes
    }

    /// Where the samples of [`small_log`] start.
    fn first_sample_at() -> usize {
        MAGIC.len() + 2 * RECORD_HEADER + "{\"format\":\"flextrack-raw/2\"}".len() + 2
    }

    fn sequences(log: &RawLog) -> Vec<u64> {
        log.samples().map(|s| s.sequence).collect()
    }

    #[test]
    fn crc32_is_the_ieee_one() {
        assert_eq!(crc32(&[b"123456789"]), 0xCBF4_3926);
        assert_eq!(crc32(&[b"1234", b"56789"]), 0xCBF4_3926);
        assert_eq!(crc32(&[]), 0);
    }

    #[test]
    fn round_trip_and_truncation() {
        let bytes = small_log(10);
        let log = decode(&bytes).expect("log");
        assert_eq!(log.version, Version::V2);
        assert_eq!(log.records.len(), 12);
        assert_eq!(log.samples().count(), 10);
        assert_eq!(log.truncated_bytes, 0);
        assert_eq!(log.samples().nth(3), Some(&sample(3)));
        // Cut anywhere inside the last record: everything before it reads back.
        for cut in 1..SAMPLE_RECORD {
            let part = &bytes[..bytes.len() - cut];
            let log = decode(part).expect("partial log");
            assert_eq!(log.samples().count(), 9, "cut {cut}");
            assert_eq!(log.truncated_bytes, SAMPLE_RECORD - cut);
            assert_eq!(log.damaged_records, 0);
        }
        assert_eq!(decode(b"nonsense"), Err(RawLogError::Magic));
        assert_eq!(decode(b"FLXRAW0"), Err(RawLogError::Magic));
        assert_eq!(decode(MAGIC).expect("empty").records.len(), 0);
    }

    #[test]
    fn every_flipped_bit_of_a_length_field_loses_only_that_record() {
        let bytes = small_log(10);
        let rec = first_sample_at() + 4 * SAMPLE_RECORD; // sample 4
        for bit in 0..32 {
            let mut b = bytes.clone();
            b[rec + 8 + bit / 8] ^= 1 << (bit % 8);
            let log = decode(&b).expect("damaged log still reads");
            assert_eq!(
                sequences(&log),
                [0, 1, 2, 3, 5, 6, 7, 8, 9],
                "bit {bit}: {log:?}"
            );
            assert_eq!(log.damaged_records, 1, "bit {bit}");
            assert_eq!(log.skipped_bytes, SAMPLE_RECORD, "bit {bit}");
            assert_eq!(log.truncated_bytes, 0, "bit {bit}");
        }
        // The last record's length damaged: nothing follows, so it reads as a cut file.
        let last = bytes.len() - SAMPLE_RECORD;
        let mut b = bytes.clone();
        b[last + 8] ^= 0x40;
        let log = decode(&b).expect("log");
        assert_eq!(log.samples().count(), 9);
        assert_eq!(
            log.damaged_records + usize::from(log.truncated_bytes > 0),
            1
        );
    }

    #[test]
    fn every_flipped_bit_anywhere_loses_at_most_the_records_it_touches() {
        let bytes = small_log(4);
        let start = first_sample_at();
        for pos in start..bytes.len() {
            for bit in 0..8 {
                let mut b = bytes.clone();
                b[pos] ^= 1 << bit;
                let log = decode(&b).expect("reads");
                let hit = (pos - start) / SAMPLE_RECORD;
                let expected: Vec<u64> = (0..4).filter(|&i| i as usize != hit).collect();
                assert_eq!(sequences(&log), expected, "byte {pos} bit {bit}");
            }
        }
    }

    #[test]
    fn garbage_between_records_is_skipped_and_counted() {
        let bytes = small_log(6);
        let at = first_sample_at() + 3 * SAMPLE_RECORD;
        let mut b = bytes[..at].to_vec();
        // Garbage with false sync markers in it.
        for i in 0..500u32 {
            b.extend_from_slice(&i.wrapping_mul(2_654_435_761).to_le_bytes());
            if i % 50 == 0 {
                b.extend_from_slice(&SYNC);
                b.extend_from_slice(&[3, 0, 0, 0, 96, 0, 0, 0, 1, 2, 3, 4]);
            }
        }
        let garbage = b.len() - at;
        b.extend_from_slice(&bytes[at..]);
        let log = decode(&b).expect("reads");
        assert_eq!(sequences(&log), [0, 1, 2, 3, 4, 5]);
        assert_eq!(log.damaged_records, 1);
        assert_eq!(log.skipped_bytes, garbage);
        // Garbage at the end: skipped, counted.
        let mut b = bytes.clone();
        b.extend_from_slice(&[0x55; 300]);
        let log = decode(&b).expect("reads");
        assert_eq!(log.samples().count(), 6);
        assert_eq!((log.damaged_records, log.skipped_bytes), (1, 300));
        // A record whose checksum is right but whose sample has the wrong size.
        let mut b = bytes[..first_sample_at()].to_vec();
        let mut odd = [0u8; 8];
        odd[0] = KIND_SAMPLE;
        odd[4] = 5;
        b.extend_from_slice(&SYNC);
        b.extend_from_slice(&odd);
        b.extend_from_slice(&crc32(&[&odd, &[1, 2, 3, 4, 5]]).to_le_bytes());
        b.extend_from_slice(&[1, 2, 3, 4, 5]);
        b.extend_from_slice(&bytes[first_sample_at()..]);
        let log = decode(&b).expect("reads");
        assert_eq!(log.samples().count(), 6);
        assert_eq!(log.damaged_records, 1);
        // Unknown kinds are skipped and counted.
        let mut b = bytes.clone();
        encode(&Record::Unknown(77), &mut b);
        let log = decode(&b).expect("reads");
        assert_eq!(log.unknown_records, 1);
    }

    /// A version 1 record.
    fn encode_v1(kind: u8, payload: &[u8], out: &mut Vec<u8>) {
        out.push(kind);
        out.extend_from_slice(&[0, 0, 0]);
        out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        out.extend_from_slice(payload);
    }

    #[test]
    fn version_1_files_still_read() {
        assert_eq!(
            std::mem::offset_of!(NodeSample, sensor_time_ms),
            SAMPLE_V1_BYTES,
            "version 1 samples are today's layout up to sensor_time_ms"
        );
        let mut bytes = MAGIC_V1.to_vec();
        encode_v1(KIND_HEADER, b"{\"format\":\"flextrack-raw/1\"}", &mut bytes);
        encode_v1(KIND_CALIBRATION, b"{}", &mut bytes);
        for i in 0..5 {
            let s = sample(i);
            encode_v1(
                KIND_SAMPLE,
                &bytemuck::bytes_of(&s)[..SAMPLE_V1_BYTES],
                &mut bytes,
            );
        }
        encode_v1(9, &[], &mut bytes);
        let log = decode(&bytes).expect("v1");
        assert_eq!(log.version, Version::V1);
        assert_eq!(log.records.len(), 8);
        assert_eq!(log.unknown_records, 1);
        assert_eq!(log.samples().nth(2), Some(&sample(2)));
        assert!(matches!(log.records[1], Record::Calibration(_)));
        // Cut: read up to the cut.
        let log = decode(&bytes[..bytes.len() - 8 - 3]).expect("cut");
        assert_eq!(log.samples().count(), 4);
        assert_eq!(log.truncated_bytes, 8 + SAMPLE_V1_BYTES - 3);
        // A damaged length: everything before it reads, the rest is counted as skipped.
        let third = MAGIC_V1.len() + 8 + 28 + 8 + 2 + 2 * (8 + SAMPLE_V1_BYTES);
        let mut b = bytes.clone();
        b[third + 7] ^= 0x80;
        let log = decode(&b).expect("damaged v1");
        assert_eq!(sequences(&log), [0, 1]);
        assert_eq!(log.damaged_records, 1);
        assert_eq!(log.skipped_bytes, bytes.len() - third);
    }

    #[test]
    fn samples_written_before_the_sample_time_still_read() {
        assert_eq!(
            std::mem::offset_of!(NodeSample, sample_time_ns),
            SAMPLE_V2_BYTES,
            "NodeSample.v2 is today's layout up to sample_time_ns"
        );
        let mut bytes = MAGIC.to_vec();
        for i in 0..3 {
            let mut s = sample(i);
            s.sample_time_ns = 0;
            let payload = &bytemuck::bytes_of(&s)[..SAMPLE_V2_BYTES];
            let mut head = [0u8; 8];
            head[0] = KIND_SAMPLE;
            head[4..8].copy_from_slice(&(payload.len() as u32).to_le_bytes());
            bytes.extend_from_slice(&SYNC);
            bytes.extend_from_slice(&head);
            bytes.extend_from_slice(&crc32(&[&head, payload]).to_le_bytes());
            bytes.extend_from_slice(payload);
        }
        let log = decode(&bytes).expect("v2 samples");
        assert_eq!(log.samples().count(), 3);
        // Their sample time is their receive time.
        assert_eq!(log.samples().nth(1), Some(&sample(1)));
    }

    #[test]
    fn the_streaming_decoder_reads_what_decode_reads() {
        let bytes = small_log(20);
        let mut damaged = bytes.clone();
        let at = first_sample_at() + 7 * SAMPLE_RECORD + 9;
        damaged[at] ^= 0x10;
        damaged.splice(first_sample_at() + 12 * SAMPLE_RECORD.., [0xEE; 1000]);
        for input in [&bytes, &damaged] {
            let whole = decode(input).expect("whole");
            for chunk in [1, 7, 64, 200, 5000] {
                let (mut d, mut pos) = Decoder::new(input).expect("magic");
                let mut buf: Vec<u8> = Vec::new();
                let mut fed = pos;
                let mut records = Vec::new();
                loop {
                    let eof = fed == input.len();
                    let (used, step) = d.step(&buf, eof);
                    buf.drain(..used);
                    pos += used;
                    match step {
                        Step::Record(r) => records.push(r),
                        Step::Skipped => {}
                        Step::NeedMore => {
                            let end = (fed + chunk).min(input.len());
                            buf.extend_from_slice(&input[fed..end]);
                            fed = end;
                        }
                        Step::End => break,
                    }
                }
                assert_eq!(pos, input.len());
                assert_eq!(records, whole.records, "chunk {chunk}");
                assert_eq!(d.counts.damaged_records, whole.damaged_records);
                assert_eq!(d.counts.skipped_bytes, whole.skipped_bytes);
                assert_eq!(d.counts.truncated_bytes, whole.truncated_bytes);
            }
        }
    }
}
