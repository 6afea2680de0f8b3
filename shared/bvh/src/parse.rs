//! Parsing BVH text: a tokenizer that counts lines, the hierarchy and the motion section, every
//! limit checked before anything is allocated for it.

use super::*;
use nalgebra::Vector3;

/// A token for an error message: at most 40 characters (a hostile file can make one token
/// hundreds of megabytes long).
fn shown(t: &str) -> String {
    const MAX: usize = 40;
    match t.char_indices().nth(MAX) {
        None => t.to_owned(),
        Some((i, _)) => format!("{}...", &t[..i]),
    }
}

/// A number of the file: finite and within [`MAX_VALUE`].
fn value(line: usize, what: &'static str, t: &str) -> Result<f64, BvhError> {
    let v = t.parse::<f64>().map_err(|_| BvhError::NotANumber {
        line,
        found: shown(t),
    })?;
    if v.is_finite() && v.abs() <= MAX_VALUE {
        Ok(v)
    } else {
        Err(BvhError::OutOfRange {
            line,
            what,
            found: shown(t),
        })
    }
}

/// Whitespace-separated tokens of the hierarchy, read lazily with their line numbers (the
/// motion section is read by lines, see [`Bvh::parse`]).
#[derive(Clone, Copy)]
struct Tokens<'a> {
    text: &'a str,
    /// Byte position of the next unread character.
    pos: usize,
    /// Line of `pos`, from 1.
    line: usize,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str) -> Tokens<'a> {
        Tokens {
            text,
            pos: 0,
            line: 1,
        }
    }

    fn token(&mut self) -> Option<(usize, &'a str)> {
        let rest = &self.text[self.pos..];
        let start = rest
            .char_indices()
            .find(|&(_, c)| {
                if c == '\n' {
                    self.line += 1;
                }
                !c.is_whitespace()
            })
            .map(|(i, _)| i)?;
        let len = rest[start..]
            .find(char::is_whitespace)
            .unwrap_or(rest.len() - start);
        self.pos += start + len;
        Some((self.line, &rest[start..start + len]))
    }

    fn next(&mut self, what: &'static str) -> Result<(usize, &'a str), BvhError> {
        self.token().ok_or(BvhError::Eof(what))
    }

    fn peek(&self) -> Option<&'a str> {
        let mut copy = *self;
        copy.token().map(|t| t.1)
    }

    fn expect(&mut self, word: &'static str) -> Result<usize, BvhError> {
        let (line, t) = self.next(word)?;
        if t.eq_ignore_ascii_case(word) {
            Ok(line)
        } else {
            Err(BvhError::Unexpected {
                line,
                expected: word,
                found: shown(t),
            })
        }
    }

    fn number(&mut self, what: &'static str) -> Result<(usize, f64), BvhError> {
        let (line, t) = self.next(what)?;
        Ok((line, value(line, what, t)?))
    }

    fn vec3(&mut self) -> Result<Vector3<f64>, BvhError> {
        Ok(Vector3::new(
            self.number("offset x")?.1,
            self.number("offset y")?.1,
            self.number("offset z")?.1,
        ))
    }

    /// The rest of the text after the current line (the current line must hold nothing more),
    /// and the line number of its first line.
    fn rest_after_line(&mut self) -> Result<(&'a str, usize), BvhError> {
        let rest = &self.text[self.pos..];
        let end = rest.find('\n').map_or(rest.len(), |i| i + 1);
        if let Some(t) = rest[..end].split_whitespace().next() {
            return Err(BvhError::Unexpected {
                line: self.line,
                expected: "the end of the Frame Time line",
                found: shown(t),
            });
        }
        Ok((&rest[end..], self.line + 1))
    }
}

impl Bvh {
    /// Parses a BVH text. Every number must be finite and within [`MAX_VALUE`], every motion
    /// line must hold exactly one value per declared channel, `Frame Time` must be within
    /// [`MIN_FRAME_TIME`]..=[`MAX_FRAME_TIME`] s, and the hierarchy at most [`MAX_DEPTH`] deep and
    /// [`MAX_JOINTS`] joints; the declared frame count is checked against the size of the text
    /// before anything is allocated for it.
    pub fn parse(text: &str) -> Result<Bvh, BvhError> {
        Bvh::parse_with(text, false).map(|(b, _)| b)
    }

    /// [`Bvh::parse`] for playing a clip: a `Frames:` count that disagrees with the motion
    /// lines the file holds (an exporter off by one, a file cut short) is not an error; every
    /// complete motion line is read (as the Python `bvh` package reads them), and the second
    /// value says so (`None` when the count was right). Everything else is checked as
    /// strictly; a file without a single motion line is still refused.
    pub fn parse_lenient(text: &str) -> Result<(Bvh, Option<String>), BvhError> {
        Bvh::parse_with(text, true)
    }

    fn parse_with(text: &str, lenient: bool) -> Result<(Bvh, Option<String>), BvhError> {
        let mut tk = Tokens::new(text);
        tk.expect("HIERARCHY")?;
        tk.expect("ROOT")?;
        let joints = parse_hierarchy(&mut tk)?;
        let channel_count: usize = joints.iter().map(|j| j.channels.len()).sum();
        if tk.peek().is_some_and(|t| t.eq_ignore_ascii_case("ROOT")) {
            // A second root: not supported by the importers we target; reject clearly.
            let (line, t) = tk.next("MOTION")?;
            return Err(BvhError::Unexpected {
                line,
                expected: "MOTION (only one ROOT is supported)",
                found: shown(t),
            });
        }
        tk.expect("MOTION")?;
        tk.expect("Frames:")?;
        let (count_line, count) = tk.next("frame count")?;
        let declared: usize = count.parse().map_err(|_| BvhError::BadFrameCount {
            line: count_line,
            found: shown(count),
        })?;
        tk.expect("Frame")?;
        tk.expect("Time:")?;
        let (time_line, t) = tk.next("frame time")?;
        let frame_time = t.parse::<f64>().map_err(|_| BvhError::NotANumber {
            line: time_line,
            found: shown(t),
        })?;
        if !(MIN_FRAME_TIME..=MAX_FRAME_TIME).contains(&frame_time) {
            return Err(BvhError::FrameTime {
                line: time_line,
                value: frame_time,
            });
        }
        let (motion, first_line) = tk.rest_after_line()?;
        if channel_count == 0 {
            if declared > 0 {
                return Err(BvhError::NoChannels { declared });
            }
            if let Some((k, l)) = motion
                .lines()
                .enumerate()
                .find(|(_, l)| !l.trim().is_empty())
            {
                return Err(BvhError::LineLength {
                    line: first_line + k,
                    expected: 0,
                    found: l.split_whitespace().count(),
                });
            }
        }
        // A motion line of n values takes at least 2n bytes with its separator or newline (the
        // last one 2n - 1): a count the text cannot hold is refused before any allocation.
        if channel_count > 0 {
            let max = (motion.len() + 1) / (2 * channel_count);
            if declared > max && !lenient {
                return Err(BvhError::FramesBeyondFile {
                    line: count_line,
                    declared,
                    bytes: motion.len(),
                    max,
                    channels: channel_count,
                });
            }
        }
        let mut frames: Vec<Vec<f64>> = Vec::with_capacity(declared.min(1 << 16));
        let mut found = 0usize;
        for (k, l) in motion.lines().enumerate() {
            let line = first_line + k;
            if l.trim().is_empty() {
                continue;
            }
            found += 1;
            if found > declared && !lenient {
                continue; // counted for the error below, not parsed
            }
            let mut values = Vec::with_capacity(channel_count);
            for t in l.split_whitespace() {
                if values.len() == channel_count {
                    return Err(BvhError::LineLength {
                        line,
                        expected: channel_count,
                        found: l.split_whitespace().count(),
                    });
                }
                values.push(value(line, "motion value", t)?);
            }
            if values.len() != channel_count {
                return Err(BvhError::LineLength {
                    line,
                    expected: channel_count,
                    found: values.len(),
                });
            }
            frames.push(values);
        }
        let mut note = None;
        if found != declared {
            if !lenient || found == 0 {
                return Err(BvhError::FrameCount { declared, found });
            }
            note = Some(format!(
                "the file declares {declared} frames but holds {found}: reading {found}"
            ));
        }
        Ok((
            Bvh {
                joints,
                frame_time,
                frames,
            },
            note,
        ))
    }
}

/// The joints from the root's name (after `ROOT`) to its closing brace, by iteration: the
/// stack of open joints is a vector, bounded by [`MAX_DEPTH`], so no file can overflow the call
/// stack.
fn parse_hierarchy(tk: &mut Tokens<'_>) -> Result<Vec<Joint>, BvhError> {
    let mut joints: Vec<Joint> = Vec::new();
    let mut channel_count = 0usize;
    // Open joints, innermost last.
    let mut open: Vec<usize> = Vec::new();
    let mut parent = None;
    loop {
        // A joint's head: name, `{`, OFFSET, optional CHANNELS.
        // A name may hold spaces (`Bip01 L Thigh`): every token up to `{` on its line.
        let (line, first) = tk.next("joint name")?;
        let mut name = first.to_owned();
        loop {
            let mut ahead = *tk;
            match ahead.token() {
                Some((l, t)) if l == line && t != "{" => {
                    name.push(' ');
                    name.push_str(t);
                    *tk = ahead;
                }
                _ => break,
            }
        }
        if joints.len() == MAX_JOINTS {
            return Err(BvhError::TooManyJoints { line });
        }
        if open.len() == MAX_DEPTH {
            return Err(BvhError::TooDeep { line });
        }
        tk.expect("{")?;
        tk.expect("OFFSET")?;
        let offset = tk.vec3()?;
        let mut channels = Vec::new();
        if tk
            .peek()
            .is_some_and(|t| t.eq_ignore_ascii_case("CHANNELS"))
        {
            tk.expect("CHANNELS")?;
            let (line, n) = tk.next("channel count")?;
            let n: usize =
                n.parse()
                    .ok()
                    .filter(|n| *n <= 6)
                    .ok_or_else(|| BvhError::ChannelCount {
                        line,
                        found: shown(n),
                    })?;
            for _ in 0..n {
                let (line, c) = tk.next("channel name")?;
                channels.push(Channel::parse(c).ok_or_else(|| BvhError::UnknownChannel {
                    line,
                    name: shown(c),
                })?);
            }
        }
        let index = joints.len();
        let n = channels.len();
        joints.push(Joint {
            name,
            parent,
            offset,
            first_channel: channel_count,
            channels,
            end_site: None,
        });
        channel_count += n;
        open.push(index);
        // The joint's body: child joints, end sites, closing braces.
        loop {
            let (line, t) = tk.next("JOINT, End Site or }")?;
            if t.eq_ignore_ascii_case("JOINT") {
                parent = open.last().copied();
                break;
            } else if t.eq_ignore_ascii_case("End") {
                tk.expect("Site")?;
                tk.expect("{")?;
                tk.expect("OFFSET")?;
                let e = tk.vec3()?;
                tk.expect("}")?;
                if let Some(&j) = open.last() {
                    joints[j].end_site = Some(e);
                }
            } else if t == "}" {
                open.pop();
                if open.is_empty() {
                    return Ok(joints);
                }
            } else {
                return Err(BvhError::Unexpected {
                    line,
                    expected: "JOINT, End Site or }",
                    found: shown(t),
                });
            }
        }
    }
}
