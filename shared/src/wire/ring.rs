//! The ring query of flextrack's node firmware (protocol 2): the node keeps its last
//! [`RING_CYCLES`] complete sensor cycles, numbered by a cycle counter, and returns every cycle
//! after the one the service acknowledges, oldest first, in one datagram. The authority is the
//! comment at the top of `firmware/flextrack-node/node_core.h`; numbers are little-endian.
//!
//! ```text
//! query  (10 bytes)  FE 52 VER FLAGS BOOT(u16) ACK(u32)          FLAGS bit 0: ACK valid
//! reply  (22 + ...)  FE 72 VER N BOOT(u16) FIRST(u32) NEWEST(u32) LOST(u32) NOW(u32)
//!                    then N cycles: K AGE(u16) and K frames of 11 bytes
//! ```
//!
//! [`parse_reply`] checks the whole structure before anything in it is used: a reply is taken
//! whole or refused whole (and then asked for again), so a truncated or inflated reply cannot
//! make the service skip a cycle.

use super::FRAME_LEN;

/// First bytes of a ring query and of its reply.
pub const QUERY_PREFIX: [u8; 2] = [0xFE, b'R'];
pub const REPLY_PREFIX: [u8; 2] = [0xFE, b'r'];
/// Version of the query and reply format.
pub const VERSION: u8 = 1;
/// Cycles the firmware's ring keeps (160 ms at 200 Hz).
pub const RING_CYCLES: u32 = 32;
/// A reply is at most this long (one datagram well inside a 1500-byte MTU).
pub const MAX_REPLY: usize = 1200;
pub const QUERY_LEN: usize = 10;
pub const HEADER_LEN: usize = 22;
pub const CYCLE_HEADER_LEN: usize = 3;
/// Frames in one cycle: one of every streamed type at most.
pub const MAX_FRAMES_PER_CYCLE: usize = 11;
/// Cycles in one reply at most: the ring.
pub const MAX_CYCLES: usize = RING_CYCLES as usize;

/// What the service holds of a node: the newest cycle (its counter) of one boot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack {
    pub boot: u16,
    pub counter: u32,
}

/// The query bytes: every cycle after `ack` (without one: the whole ring).
pub fn encode_query(ack: Option<Ack>) -> [u8; QUERY_LEN] {
    let (flags, a) = match ack {
        Some(a) => (1u8, a),
        None => (
            0u8,
            Ack {
                boot: 0,
                counter: 0,
            },
        ),
    };
    let b = a.boot.to_le_bytes();
    let c = a.counter.to_le_bytes();
    [
        QUERY_PREFIX[0],
        QUERY_PREFIX[1],
        VERSION,
        flags,
        b[0],
        b[1],
        c[0],
        c[1],
        c[2],
        c[3],
    ]
}

/// A ring query's acknowledgement, as a node reads it: `None` when `bytes` is not a ring query;
/// `Some(None)` for a ring query without a usable ACK (none given, wrong length or version:
/// the firmware answers those with the whole ring).
pub fn decode_query(bytes: &[u8]) -> Option<Option<Ack>> {
    if !bytes.starts_with(&QUERY_PREFIX) {
        return None;
    }
    if bytes.len() != QUERY_LEN || bytes[2] != VERSION || bytes[3] & 1 == 0 {
        return Some(None);
    }
    Some(Some(Ack {
        boot: u16::from_le_bytes([bytes[4], bytes[5]]),
        counter: u32::from_le_bytes([bytes[6], bytes[7], bytes[8], bytes[9]]),
    }))
}

/// The fixed part of a reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReplyHeader {
    /// Cycles in this reply.
    pub count: u8,
    /// The node's boot id (never 0).
    pub boot: u16,
    /// Counter of the first cycle in the reply (the next ones follow by one).
    pub first: u32,
    /// Counter of the newest complete cycle the node holds (0: none yet).
    pub newest: u32,
    /// Cycles after the ACK that the ring overwrote before they were asked for.
    pub lost: u32,
    /// The node's clock, ms.
    pub now_ms: u32,
}

impl ReplyHeader {
    /// The counter of the last cycle in this reply, if it holds any.
    pub fn last(&self) -> Option<u32> {
        (self.count > 0).then(|| self.first + u32::from(self.count) - 1)
    }

    /// The node holds cycles this reply could not carry: ask again at once.
    pub fn more(&self) -> bool {
        match self.last() {
            Some(l) => self.newest > l,
            None => false,
        }
    }
}

/// One cycle of a reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RingCycle<'a> {
    pub counter: u32,
    /// The cycle's age at the reply's `now_ms`, ms (65535: that or older).
    pub age_ms: u16,
    /// Its frames, 11 bytes each, as the sensor sent them.
    pub frames: &'a [u8],
}

/// A checked reply.
#[derive(Debug, Clone, Copy)]
pub struct Reply<'a> {
    pub header: ReplyHeader,
    body: &'a [u8],
}

/// Why a reply was refused (all of it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ReplyError {
    #[error("not a ring reply")]
    NotRing,
    #[error("ring reply version {0} (this build reads {VERSION})")]
    Version(u8),
    #[error("ring reply shorter than its header")]
    Short,
    #[error("ring reply of {0} cycles (at most {MAX_CYCLES})")]
    TooManyCycles(u8),
    #[error("ring reply cut short inside a cycle")]
    Truncated,
    #[error("a cycle of {0} frames (1..{MAX_FRAMES_PER_CYCLE})")]
    CycleFrames(u8),
    #[error("ring reply longer than its cycles")]
    Trailing,
    #[error("ring reply over {MAX_REPLY} bytes")]
    TooLong,
    #[error("ring reply with boot id 0")]
    Boot,
    #[error("ring reply whose counters disagree (first, count and newest)")]
    Counters,
}

/// Checks a whole reply: header, every cycle's length, nothing after the last, counters that
/// agree (`first + count - 1 <= newest`; `first = newest + 1` when empty).
pub fn parse_reply(bytes: &[u8]) -> Result<Reply<'_>, ReplyError> {
    if !bytes.starts_with(&REPLY_PREFIX) {
        return Err(ReplyError::NotRing);
    }
    if bytes.len() < HEADER_LEN {
        return Err(ReplyError::Short);
    }
    if bytes[2] != VERSION {
        return Err(ReplyError::Version(bytes[2]));
    }
    if bytes.len() > MAX_REPLY {
        return Err(ReplyError::TooLong);
    }
    let u32_at =
        |at: usize| u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
    let header = ReplyHeader {
        count: bytes[3],
        boot: u16::from_le_bytes([bytes[4], bytes[5]]),
        first: u32_at(6),
        newest: u32_at(10),
        lost: u32_at(14),
        now_ms: u32_at(18),
    };
    if usize::from(header.count) > MAX_CYCLES {
        return Err(ReplyError::TooManyCycles(header.count));
    }
    if header.boot == 0 {
        return Err(ReplyError::Boot);
    }
    let body = &bytes[HEADER_LEN..];
    let mut pos = 0usize;
    for _ in 0..header.count {
        let Some(&k) = body.get(pos) else {
            return Err(ReplyError::Truncated);
        };
        if k == 0 || usize::from(k) > MAX_FRAMES_PER_CYCLE {
            return Err(ReplyError::CycleFrames(k));
        }
        let len = CYCLE_HEADER_LEN + usize::from(k) * FRAME_LEN;
        if pos + len > body.len() {
            return Err(ReplyError::Truncated);
        }
        pos += len;
    }
    if pos != body.len() {
        return Err(ReplyError::Trailing);
    }
    let consistent = match header.count {
        0 => header.newest.checked_add(1) == Some(header.first),
        n => header
            .first
            .checked_add(u32::from(n) - 1)
            .is_some_and(|last| header.first >= 1 && last <= header.newest),
    };
    if !consistent {
        return Err(ReplyError::Counters);
    }
    Ok(Reply { header, body })
}

impl<'a> Reply<'a> {
    /// The cycles, oldest first.
    pub fn cycles(&self) -> impl Iterator<Item = RingCycle<'a>> + 'a {
        let body = self.body;
        let first = self.header.first;
        let mut pos = 0usize;
        (0..u32::from(self.header.count)).map(move |i| {
            // The structure was checked by `parse_reply`.
            let k = usize::from(body[pos]);
            let age_ms = u16::from_le_bytes([body[pos + 1], body[pos + 2]]);
            let start = pos + CYCLE_HEADER_LEN;
            pos = start + k * FRAME_LEN;
            RingCycle {
                counter: first + i,
                age_ms,
                frames: &body[start..pos],
            }
        })
    }
}

/// Writes a reply (the emulator's side): `cycles` yields (age in ms, frames) oldest first;
/// stops before the cycle that would take the reply over `MAX_REPLY`. Returns the header as
/// written (its `count` and the `first` given).
pub fn encode_reply<'c>(
    mut header: ReplyHeader,
    cycles: impl Iterator<Item = (u32, &'c [u8])>,
    out: &mut Vec<u8>,
) -> ReplyHeader {
    out.clear();
    out.resize(HEADER_LEN, 0);
    let mut count = 0u8;
    for (age_ms, frames) in cycles {
        let k = frames.len() / FRAME_LEN;
        let len = CYCLE_HEADER_LEN + k * FRAME_LEN;
        if k == 0
            || k > MAX_FRAMES_PER_CYCLE
            || out.len() + len > MAX_REPLY
            || usize::from(count) >= MAX_CYCLES
        {
            break;
        }
        out.push(k as u8);
        out.extend_from_slice(&(age_ms.min(u32::from(u16::MAX)) as u16).to_le_bytes());
        out.extend_from_slice(&frames[..k * FRAME_LEN]);
        count += 1;
    }
    header.count = count;
    if count == 0 {
        header.first = header.newest.wrapping_add(1);
    }
    out[0] = REPLY_PREFIX[0];
    out[1] = REPLY_PREFIX[1];
    out[2] = VERSION;
    out[3] = count;
    out[4..6].copy_from_slice(&header.boot.to_le_bytes());
    out[6..10].copy_from_slice(&header.first.to_le_bytes());
    out[10..14].copy_from_slice(&header.newest.to_le_bytes());
    out[14..18].copy_from_slice(&header.lost.to_le_bytes());
    out[18..22].copy_from_slice(&header.now_ms.to_le_bytes());
    header
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::Frame;

    fn frames(n: usize) -> Vec<u8> {
        (0..n)
            .flat_map(|i| Frame::quaternion_wxyz([1.0, 0.0, 0.0, i as f32 * 0.0]).encode())
            .collect()
    }

    #[test]
    fn a_query_round_trips_and_near_misses_have_no_ack() {
        let a = Ack {
            boot: 0xBEEF,
            counter: 123_456,
        };
        assert_eq!(decode_query(&encode_query(Some(a))), Some(Some(a)));
        assert_eq!(decode_query(&encode_query(None)), Some(None));
        let mut long = encode_query(Some(a)).to_vec();
        long.push(0);
        assert_eq!(decode_query(&long), Some(None));
        assert_eq!(decode_query(&[0u8]), None);
        assert_eq!(decode_query(&[0xFE, b'F', b'T', b'V']), None);
    }

    #[test]
    fn a_reply_round_trips() {
        let f = frames(3);
        let mut out = Vec::new();
        let h = ReplyHeader {
            boot: 7,
            first: 41,
            newest: 45,
            lost: 2,
            now_ms: 1000,
            ..ReplyHeader::default()
        };
        let cycles = [(10u32, &f[..]), (5, &f[..]), (70_000, &f[..])];
        let written = encode_reply(h, cycles.into_iter(), &mut out);
        assert_eq!(written.count, 3);
        assert_eq!(out.len(), HEADER_LEN + 3 * (3 + 33));
        let r = parse_reply(&out).unwrap();
        assert_eq!(r.header, written);
        assert!(r.header.more());
        let got: Vec<_> = r
            .cycles()
            .map(|c| (c.counter, c.age_ms, c.frames.len()))
            .collect();
        assert_eq!(got, vec![(41, 10, 33), (42, 5, 33), (43, u16::MAX, 33)]);
    }

    #[test]
    fn a_reply_stays_one_datagram() {
        let f = frames(11);
        let mut out = Vec::new();
        let h = ReplyHeader {
            boot: 1,
            first: 1,
            newest: 40,
            ..ReplyHeader::default()
        };
        let written = encode_reply(h, std::iter::repeat_n((0u32, &f[..]), 40), &mut out);
        assert_eq!(written.count, 9);
        assert!(out.len() <= MAX_REPLY);
        assert!(parse_reply(&out).is_ok());
    }

    #[test]
    fn malformed_replies_are_refused_whole() {
        let f = frames(2);
        let mut out = Vec::new();
        let h = ReplyHeader {
            boot: 3,
            first: 10,
            newest: 12,
            ..ReplyHeader::default()
        };
        encode_reply(h, [(1u32, &f[..]), (1, &f[..])].into_iter(), &mut out);
        assert!(parse_reply(&out).is_ok());
        // Truncated anywhere inside the cycles.
        for cut in HEADER_LEN + 1..out.len() {
            assert!(parse_reply(&out[..cut]).is_err(), "cut at {cut}");
        }
        assert_eq!(
            parse_reply(&out[..HEADER_LEN - 1]).unwrap_err(),
            ReplyError::Short
        );
        // A count larger than the datagram holds.
        let mut more = out.clone();
        more[3] = 3;
        assert_eq!(parse_reply(&more).unwrap_err(), ReplyError::Truncated);
        more[3] = 200;
        assert_eq!(
            parse_reply(&more).unwrap_err(),
            ReplyError::TooManyCycles(200)
        );
        // Trailing bytes.
        let mut trailing = out.clone();
        trailing.push(0);
        assert_eq!(parse_reply(&trailing).unwrap_err(), ReplyError::Trailing);
        // Counters that disagree: the last cycle beyond the newest, first 0, overflow.
        for (first, newest) in [(11u32, 11u32), (0, 12), (u32::MAX, u32::MAX)] {
            let mut bad = out.clone();
            bad[6..10].copy_from_slice(&first.to_le_bytes());
            bad[10..14].copy_from_slice(&newest.to_le_bytes());
            assert_eq!(parse_reply(&bad).unwrap_err(), ReplyError::Counters);
        }
        // A cycle of 0 or 12 frames; version; boot 0.
        let mut zero = out.clone();
        zero[HEADER_LEN] = 0;
        assert_eq!(parse_reply(&zero).unwrap_err(), ReplyError::CycleFrames(0));
        let mut v = out.clone();
        v[2] = 9;
        assert_eq!(parse_reply(&v).unwrap_err(), ReplyError::Version(9));
        let mut b = out.clone();
        b[4] = 0;
        b[5] = 0;
        assert_eq!(parse_reply(&b).unwrap_err(), ReplyError::Boot);
        assert_eq!(parse_reply(&[0x55; 30]).unwrap_err(), ReplyError::NotRing);
    }
}
