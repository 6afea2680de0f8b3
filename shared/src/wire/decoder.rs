//! The streaming decoder: frames out of any split of the byte stream, resynchronising on
//! garbage and counting what it threw away.

use super::*;

/// Why the decoder threw bytes away. Counters only grow.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Frames returned.
    pub frames: u64,
    /// Candidate frames (header and known type) whose checksum did not match.
    pub bad_checksum: u64,
    /// `0x55` followed by a TYPE byte the protocol does not define.
    pub unknown_type: u64,
    /// Bytes skipped while looking for a header (garbage, or the remains of a rejected frame).
    pub skipped_bytes: u64,
}

impl DecodeStats {
    /// Frames and fragments rejected, for a single "rejected" figure.
    pub fn rejected(&self) -> u64 {
        self.bad_checksum + self.unknown_type
    }
}

/// Streaming, allocation-free JY901 frame decoder.
///
/// Feed it bytes in any chunking; it keeps at most one partial frame between calls.
#[derive(Debug, Clone, Default)]
pub struct Decoder {
    buf: [u8; FRAME_LEN],
    len: usize,
    stats: DecodeStats,
}

impl Decoder {
    pub fn new() -> Decoder {
        Decoder::default()
    }

    /// What the decoder has returned and rejected so far.
    pub fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// Bytes held back as the start of a frame not yet complete.
    pub fn pending(&self) -> usize {
        self.len
    }

    /// Forgets a partial frame (for example at the start of a new UDP payload when frames are
    /// known not to span payloads). The forgotten bytes count as skipped.
    pub fn reset(&mut self) {
        self.stats.skipped_bytes += self.len as u64;
        self.len = 0;
    }

    /// Pushes one byte; returns a frame when this byte completes a valid one.
    pub fn push(&mut self, byte: u8) -> Option<Frame> {
        self.buf[self.len] = byte;
        self.len += 1;
        loop {
            // Invariant: buf[..len] starts with a plausible prefix of a frame, or is empty.
            if self.len == 0 {
                return None;
            }
            if self.buf[0] != HEADER {
                self.stats.skipped_bytes += 1;
                self.discard_front(1);
                continue;
            }
            if self.len >= 2 && FrameType::from_byte(self.buf[1]).is_none() {
                self.stats.unknown_type += 1;
                self.stats.skipped_bytes += 1;
                self.discard_front(1);
                continue;
            }
            if self.len < FRAME_LEN {
                return None;
            }
            if checksum(&self.buf[..10]) != self.buf[10] {
                self.stats.bad_checksum += 1;
                self.stats.skipped_bytes += 1;
                self.discard_front(1);
                continue;
            }
            let Some(t) = FrameType::from_byte(self.buf[1]) else {
                // Unreachable: the type was checked above; treat as unknown to stay total.
                self.stats.unknown_type += 1;
                self.discard_front(1);
                continue;
            };
            let mut d = [0u8; 8];
            d.copy_from_slice(&self.buf[2..10]);
            self.len = 0;
            self.stats.frames += 1;
            return Some(Frame::from_parts(t, &d));
        }
    }

    /// Drops `n` bytes from the front of the buffer, then moves up to the next `0x55`
    /// (bytes before it are skipped and counted).
    fn discard_front(&mut self, n: usize) {
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
        if let Some(pos) = self.buf[..self.len].iter().position(|&b| b == HEADER) {
            if pos > 0 {
                self.stats.skipped_bytes += pos as u64;
                self.buf.copy_within(pos..self.len, 0);
                self.len -= pos;
            }
        } else {
            self.stats.skipped_bytes += self.len as u64;
            self.len = 0;
        }
    }

    /// Decodes a chunk; the iterator yields every frame completed within it.
    pub fn feed<'a>(&'a mut self, bytes: &'a [u8]) -> Frames<'a> {
        Frames {
            decoder: self,
            bytes,
            pos: 0,
        }
    }
}

/// Iterator over the frames completed by one chunk of input. Dropping it early leaves the
/// unread bytes unconsumed.
pub struct Frames<'a> {
    decoder: &'a mut Decoder,
    bytes: &'a [u8],
    pos: usize,
}

impl Iterator for Frames<'_> {
    type Item = Frame;

    fn next(&mut self) -> Option<Frame> {
        while self.pos < self.bytes.len() {
            let b = self.bytes[self.pos];
            self.pos += 1;
            if let Some(f) = self.decoder.push(b) {
                return Some(f);
            }
        }
        None
    }
}
