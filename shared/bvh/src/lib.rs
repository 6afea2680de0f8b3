//! BVH (Biovision Hierarchy): parse from text, write to text, forward kinematics, and the
//! mapping of a file's joints onto the 17 body segments.
//!
//! Rotation channels are applied in the order the file writes them (`Zrotation Xrotation
//! Yrotation` means `R = Rz * Rx * Ry`, `v_parent = R * v_joint`), degrees, per joint: a reader
//! must honour each joint's own order. Root translation channels give the root position
//! directly. BVH files are conventionally Y-up; [`BvhAxes`] works out where the character faces
//! from its rest pose.

use flextrack_shared::body::{SEGMENT_COUNT, Segment};
use flextrack_shared::math::Rotation;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;

/// One channel of a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Channel> {
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Channel::Xposition,
            "yposition" => Channel::Yposition,
            "zposition" => Channel::Zposition,
            "xrotation" => Channel::Xrotation,
            "yrotation" => Channel::Yrotation,
            "zrotation" => Channel::Zrotation,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Channel::Xposition => "Xposition",
            Channel::Yposition => "Yposition",
            Channel::Zposition => "Zposition",
            Channel::Xrotation => "Xrotation",
            Channel::Yrotation => "Yrotation",
            Channel::Zrotation => "Zrotation",
        }
    }

    pub fn is_rotation(self) -> bool {
        matches!(
            self,
            Channel::Xrotation | Channel::Yrotation | Channel::Zrotation
        )
    }

    fn axis(self) -> Vector3<f64> {
        match self {
            Channel::Xposition | Channel::Xrotation => Vector3::x(),
            Channel::Yposition | Channel::Yrotation => Vector3::y(),
            Channel::Zposition | Channel::Zrotation => Vector3::z(),
        }
    }
}

/// A joint of the hierarchy.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    pub parent: Option<usize>,
    /// Offset from the parent joint, in the parent's frame, file units.
    pub offset: Vector3<f64>,
    pub channels: Vec<Channel>,
    /// Index of this joint's first channel in a motion line.
    pub first_channel: usize,
    /// Offset of the `End Site`, if the joint has one.
    pub end_site: Option<Vector3<f64>>,
}

/// A parsed BVH file.
#[derive(Debug, Clone, PartialEq)]
pub struct Bvh {
    /// Joints in file order; parents come before their children.
    pub joints: Vec<Joint>,
    pub frame_time: f64,
    /// One line of channel values per frame.
    pub frames: Vec<Vec<f64>>,
}

/// Largest magnitude of any number in a BVH file (offsets in file units, positions, angles in
/// degrees): far beyond any real motion (10 km in centimetres, 2,800 turns), small enough that
/// scaling and trigonometry stay finite.
pub const MAX_VALUE: f64 = 1e6;
/// Deepest joint nesting accepted (real skeletons are under 30 deep).
pub const MAX_DEPTH: usize = 256;
/// Most joints accepted in one hierarchy (real rigs have a few hundred at most).
pub const MAX_JOINTS: usize = 4096;
/// Longest `Frame Time` accepted, seconds (one frame per second).
pub const MAX_FRAME_TIME: f64 = 1.0;
/// Shortest `Frame Time` accepted, seconds (a million frames per second; also the smallest
/// value the writer's six decimals can say).
pub const MIN_FRAME_TIME: f64 = 1e-6;

/// What is wrong with a BVH text, and where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BvhError {
    #[error("line {line}: expected {expected}, found {found:?}")]
    Unexpected {
        line: usize,
        expected: &'static str,
        found: String,
    },
    #[error("unexpected end of file: expected {0}")]
    Eof(&'static str),
    #[error("line {line}: unknown channel {name:?}")]
    UnknownChannel { line: usize, name: String },
    #[error("line {line}: {found:?} is not a number")]
    NotANumber { line: usize, found: String },
    #[error("line {line}: {what} {found} is not a finite number within ±{MAX_VALUE:e}")]
    OutOfRange {
        line: usize,
        what: &'static str,
        found: String,
    },
    #[error("line {line}: a joint has {found:?} channels; 0 to 6 are possible")]
    ChannelCount { line: usize, found: String },
    #[error("line {line}: joints nested deeper than {MAX_DEPTH}")]
    TooDeep { line: usize },
    #[error("line {line}: more than {MAX_JOINTS} joints")]
    TooManyJoints { line: usize },
    #[error("line {line}: frame count {found:?} is not a whole number")]
    BadFrameCount { line: usize, found: String },
    #[error(
        "line {line}: the file declares {declared} frames but the {bytes} bytes after the header hold at most {max} frames of {channels} channels"
    )]
    FramesBeyondFile {
        line: usize,
        declared: usize,
        bytes: usize,
        max: usize,
        channels: usize,
    },
    #[error("the file declares {declared} frames but the hierarchy has no channels")]
    NoChannels { declared: usize },
    #[error(
        "line {line}: {found} values in a motion line, expected {expected} (one per declared channel)"
    )]
    LineLength {
        line: usize,
        expected: usize,
        found: usize,
    },
    #[error("the file declares {declared} frames but has {found} motion lines")]
    FrameCount { declared: usize, found: usize },
    #[error(
        "line {line}: Frame Time {value:?} s is outside {MIN_FRAME_TIME:e}..={MAX_FRAME_TIME} s"
    )]
    FrameTime { line: usize, value: f64 },
    #[error("the hierarchy has no joints")]
    Empty,
}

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
    /// Channels per motion line.
    pub fn channel_count(&self) -> usize {
        self.joints.iter().map(|j| j.channels.len()).sum()
    }

    /// Index of the joint called `name` (exact match).
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Children of joint `i`.
    pub fn children(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        self.joints
            .iter()
            .enumerate()
            .filter(move |(_, j)| j.parent == Some(i))
            .map(|(k, _)| k)
    }

    /// Local rotation (`parent_from_joint`) and root translation of joint `i` in `frame`.
    pub fn local(&self, frame: &[f64], i: usize) -> (Rotation, Option<Vector3<f64>>) {
        let j = &self.joints[i];
        let mut r = Rotation::identity();
        let mut t = Vector3::zeros();
        let mut has_t = false;
        for (k, c) in j.channels.iter().enumerate() {
            let v = frame.get(j.first_channel + k).copied().unwrap_or(0.0);
            if c.is_rotation() {
                r *= Rotation::from_axis_angle(
                    &nalgebra::Unit::new_unchecked(c.axis()),
                    v.to_radians(),
                );
            } else {
                t += c.axis() * v;
                has_t = true;
            }
        }
        (r, has_t.then_some(t))
    }

    /// World rotations and positions of every joint in `frame` (file axes and units).
    pub fn forward_kinematics(&self, frame: &[f64]) -> (Vec<Rotation>, Vec<Vector3<f64>>) {
        let n = self.joints.len();
        let mut rot = vec![Rotation::identity(); n];
        let mut pos = vec![Vector3::zeros(); n];
        for i in 0..n {
            let (r, t) = self.local(frame, i);
            match self.joints[i].parent {
                None => {
                    rot[i] = r;
                    pos[i] = t.unwrap_or(self.joints[i].offset);
                }
                Some(p) => {
                    rot[i] = rot[p] * r;
                    pos[i] = pos[p] + rot[p] * self.joints[i].offset;
                }
            }
        }
        (rot, pos)
    }

    /// Rest-pose (all channels zero) positions of every joint, the root at its offset.
    pub fn rest_positions(&self) -> Vec<Vector3<f64>> {
        let mut out = vec![Vector3::zeros(); self.joints.len()];
        for (i, j) in self.joints.iter().enumerate() {
            out[i] = match j.parent {
                None => j.offset,
                Some(p) => out[p] + j.offset,
            };
        }
        out
    }

    /// The text of this file, numbers with six decimals.
    pub fn to_text(&self) -> String {
        let mut s = self.header_text(self.frames.len());
        for f in &self.frames {
            write_motion_line(&mut s, f);
        }
        s
    }

    /// Everything before the motion lines, for a file of `frames` frames (for writers that
    /// stream the motion lines separately).
    pub fn header_text(&self, frames: usize) -> String {
        let mut s = String::from("HIERARCHY\n");
        for (i, j) in self.joints.iter().enumerate() {
            if j.parent.is_none() {
                self.write_joint(&mut s, i, 0);
            }
        }
        let _ = writeln!(s, "MOTION\nFrames: {frames}");
        let _ = writeln!(s, "Frame Time: {:.6}", self.frame_time);
        s
    }

    fn write_joint(&self, s: &mut String, i: usize, depth: usize) {
        let j = &self.joints[i];
        let ind = "\t".repeat(depth);
        let kind = if j.parent.is_none() { "ROOT" } else { "JOINT" };
        let _ = writeln!(s, "{ind}{kind} {}\n{ind}{{", j.name);
        let _ = writeln!(
            s,
            "{ind}\tOFFSET {:.6} {:.6} {:.6}",
            j.offset.x, j.offset.y, j.offset.z
        );
        let names: Vec<_> = j.channels.iter().map(|c| c.name()).collect();
        let _ = writeln!(s, "{ind}\tCHANNELS {} {}", names.len(), names.join(" "));
        for c in self.children(i).collect::<Vec<_>>() {
            self.write_joint(s, c, depth + 1);
        }
        if let Some(e) = j.end_site {
            let _ = writeln!(
                s,
                "{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {:.6} {:.6} {:.6}\n{ind}\t}}",
                e.x, e.y, e.z
            );
        }
        let _ = writeln!(s, "{ind}}}");
    }
}

/// One motion line, values separated by spaces, six decimals.
/// A value that is not finite (it cannot come from a checked calibration and frame, but a
/// file must never carry one) is written as 0.
pub fn write_motion_line(s: &mut String, values: &[f64]) {
    for (k, v) in values.iter().enumerate() {
        if k > 0 {
            s.push(' ');
        }
        let v = if v.is_finite() { *v } else { 0.0 };
        let _ = write!(s, "{v:.6}");
    }
    s.push('\n');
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
/// Joint names a file may use for each segment, most specific first (as written in the common
/// families; the mapping compares them without case, separators, namespace or rig prefix, and
/// reads the side from `Left`/`Right`, `L`/`R`, `l`/`r` or a `.L`/`_R` suffix). Covers this
/// project's own names, Mixamo / MotionBuilder / CMU (`LeftArm`, `LeftForeArm`, `LeftUpLeg`,
/// `LeftLeg`), Unity HumanBodyBones (`LeftUpperArm`, `LeftLowerArm`, `LeftLowerLeg`), the
/// Biovision family (`LeftCollar`, `LeftShoulder` = upper arm, `LeftElbow`, `LeftWrist`,
/// `LeftHip`, `LeftKnee`, `LeftAnkle`), Poser/DAZ (`lCollar`, `lShldr`, `lThigh`, `lShin`) and
/// 3ds Max Biped (`Bip01 L Clavicle`, `Bip01 L UpperArm`, `Bip01 L Thigh`, `Bip01 L Calf`).
/// `LeftShoulder` is listed twice: it is the clavicle when the file also names an upper arm,
/// else the upper arm (see [`SegmentMapping::by_name`]).
pub fn segment_name_candidates(s: Segment) -> &'static [&'static str] {
    use Segment::*;
    match s {
        Pelvis => &["Pelvis", "Hips", "Hip", "Root"],
        Sternum => &[
            "Sternum",
            "UpperChest",
            "Chest",
            "Spine2",
            "Thorax",
            "Spine1",
            "Spine",
        ],
        Head => &["Head"],
        LeftShoulder => &["LeftClavicle", "LeftCollar", "LeftShoulder"],
        LeftUpperArm => &[
            "LeftUpperArm",
            "LeftArm",
            "LeftUpArm",
            "lShldr",
            "LeftShoulder",
        ],
        LeftForearm => &["LeftForearm", "LeftLowerArm", "LeftLowArm", "LeftElbow"],
        LeftHand => &["LeftHand", "LeftWrist"],
        RightShoulder => &["RightClavicle", "RightCollar", "RightShoulder"],
        RightUpperArm => &[
            "RightUpperArm",
            "RightArm",
            "RightUpArm",
            "rShldr",
            "RightShoulder",
        ],
        RightForearm => &["RightForearm", "RightLowerArm", "RightLowArm", "RightElbow"],
        RightHand => &["RightHand", "RightWrist"],
        LeftUpperLeg => &["LeftUpperLeg", "LeftUpLeg", "LeftThigh", "LeftHip"],
        LeftLowerLeg => &[
            "LeftLowerLeg",
            "LeftLeg",
            "LeftLowLeg",
            "LeftShin",
            "LeftCalf",
            "LeftKnee",
        ],
        LeftFoot => &["LeftFoot", "LeftAnkle"],
        RightUpperLeg => &["RightUpperLeg", "RightUpLeg", "RightThigh", "RightHip"],
        RightLowerLeg => &[
            "RightLowerLeg",
            "RightLeg",
            "RightLowLeg",
            "RightShin",
            "RightCalf",
            "RightKnee",
        ],
        RightFoot => &["RightFoot", "RightAnkle"],
    }
}

/// A joint name without namespace and case: `mixamorig:LeftArm` -> `leftarm`.
pub fn normalized_joint_name(name: &str) -> String {
    let base = name.rsplit([':', '|']).next().unwrap_or(name);
    base.chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .collect::<String>()
        .to_ascii_lowercase()
}

/// Which joint of a file drives each segment, found by name ([`SegmentMapping::by_name`]).
pub fn map_segments_by_name(bvh: &Bvh) -> [Option<usize>; SEGMENT_COUNT] {
    SegmentMapping::by_name(bvh).joint_of
}

/// The naming convention a file's joint names follow, as far as the mapping could tell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointNaming {
    /// This project's segment names (`Pelvis`, `Sternum`, `LeftUpperArm`, `LeftUpperLeg`).
    Flextrack,
    /// Mixamo (`mixamorig:` prefix): `LeftShoulder` is the clavicle, `LeftArm` the upper arm.
    Mixamo,
    /// CMU / MotionBuilder: `LeftShoulder` clavicle, `LeftArm`, `LeftUpLeg`, `LeftLeg`.
    Cmu,
    /// Unity HumanBodyBones: `LeftShoulder` clavicle, `LeftUpperArm`, `LeftLowerArm`.
    Unity,
    /// Joints named after the joint, not the bone: `LeftCollar` the clavicle, `LeftShoulder`
    /// the upper arm, `LeftElbow`, `LeftWrist`, `LeftHip`, `LeftKnee`, `LeftAnkle` (Biovision).
    Biovision,
    /// Poser / DAZ: `hip`, `abdomen`, `chest`, `lCollar`, `lShldr`, `lForeArm`, `lThigh`, `lShin`.
    Poser,
    /// 3ds Max Biped: `Bip01 Pelvis`, `Bip01 L Clavicle`, `Bip01 L UpperArm`, `Bip01 L Calf`.
    Biped,
    /// None of the above (names matched one by one).
    Other,
}

impl std::fmt::Display for JointNaming {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            JointNaming::Flextrack => "flextrack names",
            JointNaming::Mixamo => "Mixamo names (LeftShoulder = clavicle, LeftArm = upper arm)",
            JointNaming::Cmu => "CMU/MotionBuilder names (LeftShoulder = clavicle, LeftArm = upper arm)",
            JointNaming::Unity => "Unity names (LeftShoulder = clavicle, LeftUpperArm)",
            JointNaming::Biovision => {
                "Biovision names (LeftCollar = clavicle, LeftShoulder = upper arm, LeftElbow, LeftHip, LeftKnee)"
            }
            JointNaming::Poser => "Poser/DAZ names (lCollar, lShldr, lThigh, lShin)",
            JointNaming::Biped => "3ds Max Biped names (Bip01 L Clavicle, Bip01 L UpperArm, Bip01 L Calf)",
            JointNaming::Other => "mixed or unknown names",
        })
    }
}

/// The joints of a file bound to the 17 segments by name, with what the mapping found out on the
/// way. The one mapping both the emulator's BVH playback and the retargeter use.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentMapping {
    /// Joint index (into [`Bvh::joints`]) driving each segment; `None` where the file has no
    /// joint for it (that segment follows its parent).
    pub joint_of: [Option<usize>; SEGMENT_COUNT],
    pub naming: JointNaming,
    /// Bindings that contradict the file's hierarchy, one sentence each (e.g. a forearm joint
    /// that is not below the upper-arm joint): a sign that a name meant something else.
    pub problems: Vec<String>,
}

/// Which side of the body a joint name says, and the rest of the name.
#[derive(Debug, Clone, PartialEq, Eq)]
struct NameParts {
    /// `-1` left, `+1` right, `0` none.
    side: i8,
    /// Lower-case, without side, separators, namespace or rig prefix: `upperarm`, `spine1`.
    base: String,
    /// The name had a 3ds Max Biped prefix (`Bip01`).
    biped: bool,
    /// The name had a Mixamo prefix.
    mixamo: bool,
}

/// Limb words a glued one-letter side prefix may precede (`lShldr`, `rThigh`, `LHipJoint`).
const LIMB_WORDS: &[&str] = &[
    "collar", "clavicle", "shoulder", "shldr", "uparm", "upperarm", "arm", "forearm", "lowerarm",
    "lowarm", "elbow", "hand", "wrist", "thigh", "upleg", "upperleg", "hip", "hipjoint", "leg",
    "lowerleg", "lowleg", "shin", "calf", "knee", "foot", "ankle", "toe", "toes", "toebase",
];

fn is_rig_prefix(token: &str) -> bool {
    let digits_after = |p: &str| {
        token
            .strip_prefix(p)
            .is_some_and(|r| r.chars().all(|c| c.is_ascii_digit()))
    };
    digits_after("bip") || digits_after("mixamorig") || digits_after("character")
}

fn name_parts(name: &str) -> NameParts {
    let base = name.rsplit([':', '|']).next().unwrap_or(name);
    let mixamo = name.to_ascii_lowercase().contains("mixamorig");
    let mut tokens: Vec<String> = base
        .split(|c: char| !c.is_ascii_alphanumeric())
        .filter(|t| !t.is_empty())
        .map(str::to_ascii_lowercase)
        .collect();
    let biped = tokens
        .iter()
        .any(|t| t.starts_with("bip") && is_rig_prefix(t));
    tokens.retain(|t| !is_rig_prefix(t));
    let mut side = 0;
    if let Some(k) = tokens
        .iter()
        .position(|t| matches!(t.as_str(), "l" | "left" | "r" | "right"))
        && tokens.len() > 1
    {
        side = if tokens[k].starts_with('l') { -1 } else { 1 };
        tokens.remove(k);
    }
    let mut joined: String = tokens.concat();
    if side == 0 {
        if let Some(rest) = joined.strip_prefix("left") {
            side = -1;
            joined = rest.to_owned();
        } else if let Some(rest) = joined.strip_prefix("right") {
            side = 1;
            joined = rest.to_owned();
        } else if let Some(rest) = joined.strip_prefix('l').filter(|r| LIMB_WORDS.contains(r)) {
            side = -1;
            joined = rest.to_owned();
        } else if let Some(rest) = joined.strip_prefix('r').filter(|r| LIMB_WORDS.contains(r)) {
            side = 1;
            joined = rest.to_owned();
        }
    }
    NameParts {
        side,
        base: joined,
        biped,
        mixamo,
    }
}

/// A trunk joint between the pelvis and the neck.
fn is_trunk_word(base: &str) -> bool {
    let stem = base.trim_end_matches(|c: char| c.is_ascii_digit());
    matches!(
        stem,
        "sternum" | "chest" | "upperchest" | "spine" | "thorax" | "torso" | "abdomen" | "upperback"
    )
}

impl SegmentMapping {
    /// Binds joints to segments by name, detecting the naming family from the names present:
    /// where a side names an upper arm (`LeftArm`, `LeftUpperArm`, `lShldr`, ...), its
    /// `LeftShoulder` is the clavicle (Mixamo, CMU, Unity, this project); where it does not but
    /// names a collar or an elbow (`LeftCollar`, `LeftShoulder`, `LeftElbow`, `LeftWrist`),
    /// `LeftShoulder` is the upper arm.
    /// The sternum is the trunk joint the arms branch from (the highest spine joint), else the
    /// best trunk name. Each joint drives at most one segment. Every binding is then checked
    /// against the hierarchy ([`SegmentMapping::problems`]).
    pub fn by_name(bvh: &Bvh) -> SegmentMapping {
        use Segment::*;
        let parts: Vec<NameParts> = bvh.joints.iter().map(|j| name_parts(&j.name)).collect();
        let mut joint_of: [Option<usize>; SEGMENT_COUNT] = [None; SEGMENT_COUNT];
        let mut taken = vec![false; bvh.joints.len()];
        // The first joint (in file order) of `side` whose base is one of `words`, tried in order.
        let find = |side: i8, words: &[&str], taken: &[bool]| -> Option<usize> {
            words.iter().find_map(|w| {
                (0..parts.len())
                    .find(|&i| !taken[i] && parts[i].side == side && parts[i].base == *w)
            })
        };
        fn bind(
            joint_of: &mut [Option<usize>; SEGMENT_COUNT],
            taken: &mut [bool],
            s: Segment,
            j: Option<usize>,
        ) {
            if let Some(j) = j {
                joint_of[s.index()] = Some(j);
                taken[j] = true;
            }
        }
        // Pelvis first (a Biped's root `Bip01` has no name left; its child `Bip01 Pelvis` does).
        let pelvis = find(0, &["pelvis", "hips", "hip"], &taken)
            .or_else(|| find(0, &["root"], &taken))
            .or_else(|| (!bvh.joints.is_empty() && parts[0].base.is_empty()).then_some(0));
        bind(&mut joint_of, &mut taken, Pelvis, pelvis);

        const UPPER_ARM: &[&str] = &["upperarm", "arm", "uparm", "shldr", "humerus"];
        let mut shoulder_is_upper_arm = false;
        for (side, segs) in [
            (
                -1i8,
                [
                    LeftShoulder,
                    LeftUpperArm,
                    LeftForearm,
                    LeftHand,
                    LeftUpperLeg,
                    LeftLowerLeg,
                    LeftFoot,
                ],
            ),
            (
                1,
                [
                    RightShoulder,
                    RightUpperArm,
                    RightForearm,
                    RightHand,
                    RightUpperLeg,
                    RightLowerLeg,
                    RightFoot,
                ],
            ),
        ] {
            // `Shoulder` is the upper arm where nothing else is, and the side has a collar or
            // an elbow to go with it (a file with only clavicles keeps them clavicles).
            let names_upper_arm = find(side, UPPER_ARM, &taken).is_some();
            let joint_named = find(
                side,
                &[
                    "collar", "clavicle", "elbow", "forearm", "lowerarm", "lowarm",
                ],
                &taken,
            )
            .is_some();
            if names_upper_arm || !joint_named {
                let u = find(side, UPPER_ARM, &taken);
                bind(&mut joint_of, &mut taken, segs[1], u);
                let c = find(side, &["clavicle", "collar", "shoulder"], &taken);
                bind(&mut joint_of, &mut taken, segs[0], c);
            } else {
                let u = find(side, &["shoulder"], &taken);
                shoulder_is_upper_arm |= u.is_some();
                bind(&mut joint_of, &mut taken, segs[1], u);
                let c = find(side, &["clavicle", "collar"], &taken);
                bind(&mut joint_of, &mut taken, segs[0], c);
            }
            let f = find(side, &["forearm", "lowerarm", "lowarm", "elbow"], &taken);
            bind(&mut joint_of, &mut taken, segs[2], f);
            let h = find(side, &["hand", "wrist"], &taken);
            bind(&mut joint_of, &mut taken, segs[3], h);
            let ul = find(
                side,
                &["upperleg", "upleg", "thigh", "femur", "hip"],
                &taken,
            );
            bind(&mut joint_of, &mut taken, segs[4], ul);
            let ll = find(
                side,
                &["lowerleg", "leg", "lowleg", "shin", "calf", "knee", "tibia"],
                &taken,
            );
            bind(&mut joint_of, &mut taken, segs[5], ll);
            let ft = find(side, &["foot", "ankle"], &taken);
            bind(&mut joint_of, &mut taken, segs[6], ft);
        }

        // Sternum: the trunk joint the arms hang from, else the best trunk name.
        let arm_root = |l: Segment, r: Segment| match (joint_of[l.index()], joint_of[r.index()]) {
            (Some(a), Some(b)) => common_ancestor(bvh, a, b),
            (Some(a), None) | (None, Some(a)) => bvh.joints[a].parent,
            (None, None) => None,
        };
        let branch =
            arm_root(LeftShoulder, RightShoulder).or_else(|| arm_root(LeftUpperArm, RightUpperArm));
        let below_pelvis = |j: usize| pelvis.is_some_and(|p| j != p && is_ancestor(bvh, p, j));
        let mut sternum = None;
        let mut at = branch;
        while let Some(j) = at {
            if taken[j] {
                break;
            }
            if is_trunk_word(&parts[j].base) && parts[j].side == 0 && below_pelvis(j) {
                sternum = Some(j);
                break;
            }
            at = bvh.joints[j].parent;
        }
        let sternum = sternum.or_else(|| {
            find(
                0,
                &[
                    "sternum",
                    "upperchest",
                    "chest",
                    "spine2",
                    "thorax",
                    "spine1",
                    "spine",
                ],
                &taken,
            )
        });
        bind(&mut joint_of, &mut taken, Sternum, sternum);
        let head = find(0, &["head"], &taken);
        bind(&mut joint_of, &mut taken, Head, head);

        let has = |w: &str| parts.iter().any(|p| p.base == w);
        let naming = if parts.iter().any(|p| p.biped) {
            JointNaming::Biped
        } else if parts.iter().any(|p| p.mixamo) {
            JointNaming::Mixamo
        } else if shoulder_is_upper_arm {
            JointNaming::Biovision
        } else if has("shldr") {
            JointNaming::Poser
        } else if has("sternum") || (has("pelvis") && has("upperleg")) {
            JointNaming::Flextrack
        } else if has("upperarm") || has("lowerarm") || has("lowerleg") {
            JointNaming::Unity
        } else if has("upleg") || has("arm") {
            JointNaming::Cmu
        } else {
            JointNaming::Other
        };
        let problems = hierarchy_problems(bvh, &joint_of);
        SegmentMapping {
            joint_of,
            naming,
            problems,
        }
    }

    /// Segments the file has no joint for, in id order.
    pub fn unmapped(&self) -> Vec<Segment> {
        Segment::ALL
            .into_iter()
            .filter(|s| self.joint_of[s.index()].is_none())
            .collect()
    }

    /// How many segments have a joint.
    pub fn mapped_count(&self) -> usize {
        self.joint_of.iter().filter(|j| j.is_some()).count()
    }
}

/// `a` is `b` or one of its ancestors.
fn is_ancestor(bvh: &Bvh, a: usize, b: usize) -> bool {
    let mut at = Some(b);
    // Parents come before children, so the walk ends; the bound guards a malformed tree.
    for _ in 0..=bvh.joints.len() {
        match at {
            Some(j) if j == a => return true,
            Some(j) => at = bvh.joints.get(j).and_then(|x| x.parent),
            None => return false,
        }
    }
    false
}

fn common_ancestor(bvh: &Bvh, a: usize, b: usize) -> Option<usize> {
    let mut at = bvh.joints.get(a)?.parent;
    while let Some(j) = at {
        if is_ancestor(bvh, j, b) {
            return Some(j);
        }
        at = bvh.joints[j].parent;
    }
    None
}

/// Bindings of `joint_of` that contradict the hierarchy of `bvh`: every mapped segment's joint
/// must lie below the joint of its nearest mapped ancestor segment (a forearm below its upper
/// arm, a foot below its lower leg, everything below the pelvis). One sentence per problem.
pub fn hierarchy_problems(bvh: &Bvh, joint_of: &[Option<usize>; SEGMENT_COUNT]) -> Vec<String> {
    let name = |j: usize| bvh.joints.get(j).map_or("?", |x| x.name.as_str());
    let mut out = Vec::new();
    for s in Segment::ALL {
        let Some(j) = joint_of[s.index()] else {
            continue;
        };
        let mut up = s.parent();
        while let Some(p) = up {
            if joint_of[p.index()].is_some() {
                break;
            }
            up = p.parent();
        }
        let Some(p) = up else { continue };
        let Some(pj) = joint_of[p.index()] else {
            continue;
        };
        if pj == j || !is_ancestor(bvh, pj, j) {
            out.push(format!(
                "{s} is bound to joint {:?}, which is not below {p}'s joint {:?}",
                name(j),
                name(pj)
            ));
        }
    }
    out
}

/// The axes of a BVH file: `body_from_file` turns file vectors into this project's body frame
/// (`x` right, `y` forward, `z` up). Up is the file's `+Y`; right is found from the rest pose
/// (right hip minus left hip, or shoulders), so a file whose character faces `+Z` or `-Z` both
/// play the right way round.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BvhAxes {
    pub body_from_file: Rotation,
}

impl BvhAxes {
    /// The usual convention: Y up, character facing `+Z`, so its right is `-X`.
    pub fn y_up_facing_z() -> BvhAxes {
        BvhAxes::from_right_up(-Vector3::x(), Vector3::y())
    }

    /// From the file's right and up directions.
    pub fn from_right_up(right: Vector3<f64>, up: Vector3<f64>) -> BvhAxes {
        let up = up.normalize();
        let right = (right - up * up.dot(&right)).normalize();
        let forward = up.cross(&right);
        // Rows: the body axes expressed in file coordinates.
        let m = Matrix3::from_rows(&[right.transpose(), forward.transpose(), up.transpose()]);
        BvhAxes {
            body_from_file: UnitQuaternion::from_rotation_matrix(
                &Rotation3::from_matrix_unchecked(m),
            ),
        }
    }

    /// Detects the axes from the rest pose of a file mapped with `map`.
    pub fn detect(bvh: &Bvh, map: &[Option<usize>; SEGMENT_COUNT]) -> BvhAxes {
        let rest = bvh.rest_positions();
        let pair = |l: Segment, r: Segment| match (map[l.index()], map[r.index()]) {
            (Some(a), Some(b)) => Some(rest[b] - rest[a]),
            _ => None,
        };
        let right = pair(Segment::LeftUpperLeg, Segment::RightUpperLeg)
            .or_else(|| pair(Segment::LeftUpperArm, Segment::RightUpperArm))
            .filter(|v| {
                let h = Vector3::new(v.x, 0.0, v.z);
                h.norm() > 1e-9
            });
        match right {
            Some(r) => BvhAxes::from_right_up(r, Vector3::y()),
            None => BvhAxes::y_up_facing_z(),
        }
    }

    pub fn to_body(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.body_from_file * v
    }

    pub fn rotation_to_body(&self, r: &Rotation) -> Rotation {
        self.body_from_file * r * self.body_from_file.inverse()
    }
}

/// Decomposes `r` into the three rotation angles (radians) of `order`, such that
/// `r = R_order[0](a) * R_order[1](b) * R_order[2](c)`. The axes must be distinct.
pub fn euler_from_rotation(order: [Channel; 3], r: &Rotation) -> Option<[f64; 3]> {
    let idx = |c: Channel| match c {
        Channel::Xrotation => Some(0usize),
        Channel::Yrotation => Some(1),
        Channel::Zrotation => Some(2),
        _ => None,
    };
    let (i, j, k) = (idx(order[0])?, idx(order[1])?, idx(order[2])?);
    if i == j || j == k || i == k {
        return None;
    }
    // Parity of the permutation (i, j, k) of (0, 1, 2).
    let s = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
    let m = r.to_rotation_matrix().into_inner();
    let b = (s * m[(i, k)]).clamp(-1.0, 1.0).asin();
    let (a, c) = if m[(i, k)].abs() < 1.0 - 1e-10 {
        (
            (-s * m[(j, k)]).atan2(m[(k, k)]),
            (-s * m[(i, j)]).atan2(m[(i, i)]),
        )
    } else {
        // Gimbal lock: only a + c (or a - c) is defined; put it all in a.
        ((s * m[(k, j)]).atan2(m[(j, j)]), 0.0)
    };
    Some([a, b, c])
}

/// The rotation of three angles (radians) in `order`.
pub fn rotation_from_euler(order: [Channel; 3], angles: [f64; 3]) -> Rotation {
    let mut r = Rotation::identity();
    for (c, a) in order.iter().zip(angles) {
        r *= Rotation::from_axis_angle(&nalgebra::Unit::new_unchecked(c.axis()), a);
    }
    r
}

/// Of the two angle triples that give the same rotation (`(a, b, c)` and
/// `(a + π, π - b, c + π)`), each shifted by whole turns, the one closest to `previous`
/// (degrees in, degrees out): keeps Euler curves continuous between frames.
pub fn unwrap_euler_deg(angles: [f64; 3], previous: [f64; 3]) -> [f64; 3] {
    let near = |x: f64, p: f64| x - 360.0 * ((x - p) / 360.0).round();
    let candidates = [
        angles,
        [angles[0] + 180.0, 180.0 - angles[1], angles[2] + 180.0],
    ];
    let mut best = angles;
    let mut best_d = f64::INFINITY;
    for c in candidates {
        let v = [
            near(c[0], previous[0]),
            near(c[1], previous[1]),
            near(c[2], previous[2]),
        ];
        let d: f64 = (0..3).map(|k| (v[k] - previous[k]).abs()).sum();
        if d < best_d {
            best_d = d;
            best = v;
        }
    }
    best
}

/// Length unit of a BVH this project writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Units {
    #[default]
    Centimetres,
    Metres,
}

impl Units {
    pub fn per_metre(self) -> f64 {
        match self {
            Units::Centimetres => 100.0,
            Units::Metres => 1.0,
        }
    }
}

/// Writes this project's 17-segment skeleton as BVH: joints named as the segments, Y up, the
/// character facing `+Z` (so its right is `-X`), T-pose rest from the body model, root channels
/// `Xposition Yposition Zposition Zrotation Xrotation Yrotation`, joints `Zrotation Xrotation
/// Yrotation`. Angles are unwrapped from frame to frame.
#[derive(Debug, Clone)]
pub struct SkeletonBvh {
    pub hierarchy: Bvh,
    axes: BvhAxes,
    units: Units,
    previous: Option<Vec<f64>>,
}

/// Rotation channel order of every joint the skeleton writer emits.
pub const SKELETON_ROTATION_ORDER: [Channel; 3] =
    [Channel::Zrotation, Channel::Xrotation, Channel::Yrotation];

impl SkeletonBvh {
    /// The hierarchy for `body`, with no frames yet.
    pub fn new(
        body: &flextrack_shared::body::BodyModel,
        units: Units,
        frame_time: f64,
    ) -> SkeletonBvh {
        let axes = BvhAxes::y_up_facing_z();
        let to_file = |v: Vector3<f64>| axes.body_from_file.inverse() * v * units.per_metre();
        let mut joints = Vec::with_capacity(SEGMENT_COUNT);
        let mut first = 0;
        for s in Segment::ALL {
            let channels = if s.parent().is_none() {
                vec![
                    Channel::Xposition,
                    Channel::Yposition,
                    Channel::Zposition,
                    Channel::Zrotation,
                    Channel::Xrotation,
                    Channel::Yrotation,
                ]
            } else {
                SKELETON_ROTATION_ORDER.to_vec()
            };
            let n = channels.len();
            joints.push(Joint {
                name: s.name().to_owned(),
                parent: s.parent().map(|p| p.index()),
                offset: if s.parent().is_none() {
                    Vector3::zeros()
                } else {
                    to_file(body.offset(s))
                },
                channels,
                first_channel: first,
                end_site: s.bone_child().is_none().then(|| to_file(body.tip(s))),
            });
            first += n;
        }
        SkeletonBvh {
            hierarchy: Bvh {
                joints,
                frame_time,
                frames: Vec::new(),
            },
            axes,
            units,
            previous: None,
        }
    }

    /// The motion line of one skeleton pose: pelvis position (world ENU, metres) and every
    /// segment's `world_from_segment`.
    pub fn frame_values(
        &mut self,
        pelvis_position: &nalgebra::Point3<f64>,
        world_from_segment: &[Rotation; SEGMENT_COUNT],
    ) -> Vec<f64> {
        let to_file = self.axes.body_from_file.inverse();
        let p = to_file * pelvis_position.coords * self.units.per_metre();
        let mut values = Vec::with_capacity(6 + 3 * (SEGMENT_COUNT - 1));
        values.extend_from_slice(&[p.x, p.y, p.z]);
        for s in Segment::ALL {
            let local = match s.parent() {
                None => world_from_segment[s.index()],
                Some(par) => {
                    world_from_segment[par.index()].inverse() * world_from_segment[s.index()]
                }
            };
            let file = to_file * local * self.axes.body_from_file;
            let e = euler_from_rotation(SKELETON_ROTATION_ORDER, &file).unwrap_or([0.0; 3]);
            values.extend(e.iter().map(|a| a.to_degrees()));
        }
        if let Some(prev) = &self.previous {
            for k in (3..values.len()).step_by(3) {
                let u = unwrap_euler_deg(
                    [values[k], values[k + 1], values[k + 2]],
                    [prev[k], prev[k + 1], prev[k + 2]],
                );
                values[k..k + 3].copy_from_slice(&u);
            }
        }
        self.previous = Some(values.clone());
        values
    }

    /// Reads back the pose of a motion line written by [`SkeletonBvh::frame_values`] (or any
    /// file with this hierarchy): pelvis position in metres and `world_from_segment`.
    pub fn pose_of(
        &self,
        bvh: &Bvh,
        frame: &[f64],
    ) -> (nalgebra::Point3<f64>, [Rotation; SEGMENT_COUNT]) {
        let (rot, pos) = bvh.forward_kinematics(frame);
        let mut out = [Rotation::identity(); SEGMENT_COUNT];
        for s in Segment::ALL {
            if let Some(i) = bvh.joint_index(s.name()) {
                out[s.index()] = self.axes.rotation_to_body(&rot[i]);
            }
        }
        let root = pos.first().copied().unwrap_or_default();
        let p = self.axes.to_body(&root) / self.units.per_metre();
        (nalgebra::Point3::from(p), out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT LeftUpLeg
\t{
\t\tOFFSET 10 0 0
\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -40 0
\t\t}
\t}
\tJOINT RightUpLeg
\t{
\t\tOFFSET -10 0 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -40 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.033333
0 90 0 0 0 0 0 0 0 0 0 0
1 90 2 0 0 90 90 0 0 0 90 0
";

    #[test]
    fn parses_and_writes_back() {
        let b = Bvh::parse(SMALL).expect("parse");
        assert_eq!(b.joints.len(), 3);
        assert_eq!(b.channel_count(), 12);
        assert_eq!(b.frames.len(), 2);
        assert_eq!(b.joints[2].channels[0], Channel::Zrotation);
        let again = Bvh::parse(&b.to_text()).expect("reparse");
        assert_eq!(again.joints, b.joints);
        assert_eq!(again.frames.len(), 2);
        assert!((again.frame_time - 0.033333).abs() < 1e-9);
    }

    #[test]
    fn channel_order_is_honoured() {
        let b = Bvh::parse(SMALL).expect("parse");
        let (rot, pos) = b.forward_kinematics(&b.frames[1]);
        assert!((pos[0] - Vector3::new(1.0, 90.0, 2.0)).norm() < 1e-9);
        // Root: Yrotation 90 after Z0 X0. LeftUpLeg: X90 then Y0 Z0, so the leg (-Y) turns
        // about X to -Z in the hips frame, then the hips' Y90 turns -Z into -X.
        let left_end = rot[1] * Vector3::new(0.0, -40.0, 0.0);
        let expected = rot[0] * Vector3::new(0.0, 0.0, -40.0);
        assert!(
            (left_end - expected).norm() < 1e-9,
            "{left_end} vs {expected}"
        );
        // RightUpLeg writes Z X Y: Z0, X90, Y0: the same leg rotation.
        let right_end = rot[2] * Vector3::new(0.0, -40.0, 0.0);
        assert!((right_end - expected).norm() < 1e-9);
    }

    #[test]
    fn errors_say_what_and_where() {
        let bad = SMALL.replace(
            "Xrotation Yrotation Zrotation",
            "Xrotation Yrotation Wrotation",
        );
        assert!(matches!(
            Bvh::parse(&bad),
            Err(BvhError::UnknownChannel { line: 9, .. })
        ));
        let short = SMALL.replace("Frames: 2", "Frames: 3");
        assert!(matches!(
            Bvh::parse(&short),
            Err(BvhError::FramesBeyondFile { line: 26, .. })
        ));
        let long = SMALL.replace("Frames: 2", "Frames: 1");
        assert_eq!(
            Bvh::parse(&long),
            Err(BvhError::FrameCount {
                declared: 1,
                found: 2
            })
        );
        let padded = format!("{SMALL}0 0 0 0 0 0 0 0 0 0 0 0\n");
        assert!(matches!(
            Bvh::parse(&padded),
            Err(BvhError::FrameCount { found: 3, .. })
        ));
        // Played as a clip, a count off either way reads every complete line, and says so.
        let (b, note) = Bvh::parse_lenient(&padded).expect("one line more than declared");
        assert_eq!(b.frames.len(), 3);
        assert!(note.is_some_and(|n| n.contains("declares 2 frames but holds 3")));
        let (b, note) = Bvh::parse_lenient(&short).expect("one line fewer than declared");
        assert_eq!(b.frames.len(), 2);
        assert!(note.is_some());
        let (b, note) = Bvh::parse_lenient(SMALL).expect("a right count");
        assert_eq!((b.frames.len(), note), (2, None));
        // ... but a malformed line, or no motion at all, is still refused.
        let none = SMALL
            .split("Frames: 2")
            .next()
            .unwrap_or_default()
            .to_owned()
            + "Frames: 2\nFrame Time: 0.033333\n";
        assert!(matches!(
            Bvh::parse_lenient(&none),
            Err(BvhError::FrameCount { found: 0, .. })
        ));
        let ragged = format!("{SMALL}0 0 0\n");
        assert!(matches!(
            Bvh::parse_lenient(&ragged),
            Err(BvhError::LineLength { .. })
        ));
        assert!(Bvh::parse("").is_err());
    }

    /// The motion lines of SMALL replaced by `lines`, `Frames:` by `frames`.
    fn with_motion(frames: &str, lines: &str) -> String {
        let head = SMALL.split("Frames: 2").next().expect("header");
        format!("{head}Frames: {frames}\nFrame Time: 0.033333\n{lines}")
    }

    const LINE: &str = "0 90 0 0 0 0 0 0 0 0 0 0";

    #[test]
    fn values_must_be_finite_and_sane() {
        assert!(Bvh::parse(&with_motion("1", LINE)).is_ok());
        for bad in [
            "NaN", "nan", "inf", "-inf", "infinity", "1e308", "-1e308", "1e7", "2e6",
        ] {
            let line = LINE.replacen("90", bad, 1);
            let e = Bvh::parse(&with_motion("1", &line)).expect_err(bad);
            assert!(
                matches!(e, BvhError::OutOfRange { line: 28, .. }),
                "{bad}: {e}"
            );
            assert!(e.to_string().starts_with("line 28: motion value"), "{e}");
            let offset = SMALL.replacen("OFFSET 10 0 0", &format!("OFFSET {bad} 0 0"), 1);
            assert!(
                matches!(
                    Bvh::parse(&offset),
                    Err(BvhError::OutOfRange { line: 8, .. })
                ),
                "offset {bad}"
            );
            let end = SMALL.replacen("OFFSET 0 -40 0", &format!("OFFSET 0 {bad} 0"), 1);
            assert!(
                matches!(Bvh::parse(&end), Err(BvhError::OutOfRange { line: 12, .. })),
                "end site {bad}"
            );
        }
        // The bound itself is accepted.
        assert!(Bvh::parse(&with_motion("1", &LINE.replacen("90", "-1e6", 1))).is_ok());
        let junk = LINE.replacen("90", "ninety", 1);
        assert!(matches!(
            Bvh::parse(&with_motion("1", &junk)),
            Err(BvhError::NotANumber { line: 28, .. })
        ));
    }

    #[test]
    fn frame_time_must_be_within_a_microsecond_and_a_second() {
        for bad in ["inf", "NaN", "0", "-0.033", "1e-300", "1.5", "1e308"] {
            let text = SMALL.replace("Frame Time: 0.033333", &format!("Frame Time: {bad}"));
            assert!(
                matches!(Bvh::parse(&text), Err(BvhError::FrameTime { line: 27, .. })),
                "{bad}"
            );
        }
        for good in ["1", "0.000001", "0.001"] {
            let text = SMALL.replace("Frame Time: 0.033333", &format!("Frame Time: {good}"));
            assert!(Bvh::parse(&text).is_ok(), "{good}");
        }
        let text = SMALL.replace("Frame Time: 0.033333", "Frame Time: 0.033333 7");
        assert!(matches!(
            Bvh::parse(&text),
            Err(BvhError::Unexpected { line: 27, .. })
        ));
    }

    #[test]
    fn every_motion_line_has_exactly_the_declared_channels() {
        // One value missing, then one extra: the same number of values, every frame misaligned.
        let short = LINE.rsplit_once(' ').expect("values").0;
        let text = with_motion("2", &format!("{short}\n{LINE} 7\n"));
        let e = Bvh::parse(&text).expect_err("misaligned");
        assert_eq!(
            e,
            BvhError::LineLength {
                line: 28,
                expected: 12,
                found: 11
            }
        );
        assert_eq!(
            e.to_string(),
            "line 28: 11 values in a motion line, expected 12 (one per declared channel)"
        );
        let text = with_motion("2", &format!("{LINE} 7\n{short}\n"));
        assert_eq!(
            Bvh::parse(&text),
            Err(BvhError::LineLength {
                line: 28,
                expected: 12,
                found: 13
            })
        );
        // Blank lines between frames and a last line without a newline are fine.
        let text = with_motion("2", &format!("\n{LINE}\n   \n{LINE}"));
        assert_eq!(Bvh::parse(&text).expect("parse").frames.len(), 2);
        // Windows line ends.
        let crlf = SMALL.replace('\n', "\r\n");
        assert_eq!(Bvh::parse(&crlf).expect("crlf").frames.len(), 2);
    }

    #[test]
    fn declared_frame_counts_are_checked_before_allocating() {
        let text = with_motion("1000000000000", &format!("{LINE}\n"));
        let e = Bvh::parse(&text).expect_err("too many frames");
        assert!(
            matches!(
                e,
                BvhError::FramesBeyondFile {
                    line: 26,
                    declared: 1_000_000_000_000,
                    max: 1,
                    ..
                }
            ),
            "{e}"
        );
        for bad in ["1e20", "-1", "2.5", "99999999999999999999999999", "two"] {
            assert!(
                matches!(
                    Bvh::parse(&with_motion(bad, LINE)),
                    Err(BvhError::BadFrameCount { line: 26, .. })
                ),
                "{bad}"
            );
        }
        let text = with_motion(&usize::MAX.to_string(), LINE);
        assert!(matches!(
            Bvh::parse(&text),
            Err(BvhError::FramesBeyondFile { .. })
        ));
        // No channels: no frames can be told apart.
        let none = "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\n}\nMOTION\nFrames: 1000000000000\nFrame Time: 0.1\n";
        assert_eq!(
            Bvh::parse(none),
            Err(BvhError::NoChannels {
                declared: 1_000_000_000_000
            })
        );
        let empty = none.replace("1000000000000", "0");
        assert_eq!(Bvh::parse(&empty).expect("no frames").frames.len(), 0);
    }

    fn nested(depth: usize) -> String {
        let mut s = String::from(
            "HIERARCHY\nROOT j0\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n",
        );
        for i in 1..depth {
            s.push_str(&format!(
                "JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\n"
            ));
        }
        for _ in 0..depth {
            s.push_str("}\n");
        }
        s.push_str("MOTION\nFrames: 0\nFrame Time: 0.01\n");
        s
    }

    #[test]
    fn nesting_and_joint_count_are_limited() {
        let ok = Bvh::parse(&nested(MAX_DEPTH)).expect("256 deep");
        assert_eq!(ok.joints.len(), MAX_DEPTH);
        assert_eq!(ok.joints[MAX_DEPTH - 1].parent, Some(MAX_DEPTH - 2));
        assert_eq!(ok.joints[MAX_DEPTH - 1].first_channel, 3 + MAX_DEPTH - 2);
        // The 257th level (j256) is named on line 6 + 4 * 255.
        assert_eq!(
            Bvh::parse(&nested(MAX_DEPTH + 1)),
            Err(BvhError::TooDeep { line: 1026 })
        );
        // 100,000 nested joints: a clean error, no stack overflow.
        let e = Bvh::parse(&nested(100_000)).expect_err("deep");
        assert!(matches!(e, BvhError::TooDeep { .. }), "{e}");
        // Many siblings, shallow.
        let mut s = String::from("HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\n");
        for i in 0..MAX_JOINTS {
            s.push_str(&format!("JOINT s{i} {{ OFFSET 0 1 0 }}\n"));
        }
        s.push_str("}\nMOTION\nFrames: 0\nFrame Time: 0.01\n");
        let e = Bvh::parse(&s).expect_err("too many");
        assert_eq!(
            e,
            BvhError::TooManyJoints {
                line: 4 + MAX_JOINTS
            }
        );
        // Channel counts.
        for bad in ["7", "-1", "1e9", "x"] {
            let t = SMALL.replacen("CHANNELS 3", &format!("CHANNELS {bad}"), 1);
            assert!(
                matches!(Bvh::parse(&t), Err(BvhError::ChannelCount { line: 9, .. })),
                "{bad}"
            );
        }
    }

    #[test]
    fn huge_tokens_are_cut_in_messages() {
        let name = "x".repeat(100_000);
        let text = SMALL.replacen("OFFSET 10 0 0", &format!("OFFSET {name} 0 0"), 1);
        let e = Bvh::parse(&text).expect_err("not a number").to_string();
        assert!(e.len() < 120, "{e}");
        assert!(Bvh::parse("HIERARCHY ROOT").is_err());
        assert!(Bvh::parse("HIERARCHY\nROOT a {").is_err());
    }

    #[test]
    fn names_map_across_conventions() {
        assert_eq!(
            normalized_joint_name("mixamorig:LeftForeArm"),
            "leftforearm"
        );
        let b = Bvh::parse(SMALL).expect("parse");
        let map = map_segments_by_name(&b);
        assert_eq!(map[Segment::Pelvis.index()], Some(0));
        assert_eq!(map[Segment::LeftUpperLeg.index()], Some(1));
        assert_eq!(map[Segment::RightUpperLeg.index()], Some(2));
        // Left hip at +X, right at -X: right is -X, so the character faces +Z.
        let axes = BvhAxes::detect(&b, &map);
        let fwd = axes.body_from_file.inverse() * Vector3::y();
        assert!((fwd - Vector3::z()).norm() < 1e-9, "{fwd}");
    }

    #[test]
    fn euler_round_trips_in_every_order() {
        use Channel::*;
        let orders = [
            [Xrotation, Yrotation, Zrotation],
            [Xrotation, Zrotation, Yrotation],
            [Yrotation, Xrotation, Zrotation],
            [Yrotation, Zrotation, Xrotation],
            [Zrotation, Xrotation, Yrotation],
            [Zrotation, Yrotation, Xrotation],
        ];
        for order in orders {
            for angles in [
                [0.3, -0.7, 2.9],
                [-2.0, 1.2, 0.1],
                [0.0, 0.0, 0.0],
                [3.0, -1.5, -3.0],
            ] {
                let r = rotation_from_euler(order, angles);
                let back = euler_from_rotation(order, &r).expect("distinct axes");
                let r2 = rotation_from_euler(order, back);
                assert!(r.angle_to(&r2) < 1e-9, "{order:?} {angles:?} -> {back:?}");
            }
        }
        assert!(
            euler_from_rotation([Xrotation, Xrotation, Zrotation], &Rotation::identity()).is_none()
        );
    }

    #[test]
    fn unwrapping_keeps_angles_continuous() {
        let u = unwrap_euler_deg([-179.0, 10.0, 5.0], [179.0, 10.0, 5.0]);
        assert!((u[0] - 181.0).abs() < 1e-9, "{u:?}");
        let order = SKELETON_ROTATION_ORDER;
        let a = [170.0f64, 80.0, -30.0];
        let alt = [a[0] + 180.0, 180.0 - a[1], a[2] + 180.0];
        let r1 = rotation_from_euler(order, a.map(f64::to_radians));
        let r2 = rotation_from_euler(order, alt.map(f64::to_radians));
        assert!(
            r1.angle_to(&r2) < 1e-9,
            "the alternative triple is the same rotation"
        );
    }

    #[test]
    fn skeleton_bvh_reads_back_the_pose() {
        use flextrack_shared::body::{BodyModel, tpose_orientations};
        use nalgebra::Point3;
        let body = BodyModel::from_height(1.8);
        let mut w = SkeletonBvh::new(&body, Units::Centimetres, 1.0 / 60.0);
        let mut pose = tpose_orientations(0.7);
        pose[Segment::LeftForearm.index()] = Rotation::from_euler_angles(0.3, -1.1, 2.0);
        pose[Segment::Head.index()] = Rotation::from_euler_angles(-0.4, 0.2, 0.9);
        let pelvis = Point3::new(0.5, -1.0, 0.95);
        let line = w.frame_values(&pelvis, &pose);
        let mut file = w.hierarchy.clone();
        file.frames.push(line);
        let text = file.to_text();
        let parsed = Bvh::parse(&text).expect("parse");
        assert_eq!(parsed.joints.len(), 17);
        assert_eq!(parsed.frames.len(), 1);
        let (p, back) = w.pose_of(&parsed, &parsed.frames[0]);
        assert!((p - pelvis).norm() < 1e-5, "{p}");
        for s in Segment::ALL {
            assert!(back[s.index()].angle_to(&pose[s.index()]) < 1e-6, "{s}");
        }
        // Y up: the head is above the pelvis in file coordinates.
        let rest = parsed.rest_positions();
        let head = parsed.joint_index("Head").expect("head");
        assert!(rest[head].y > 50.0);
    }

    /// A hierarchy from `(name, parent)` pairs (parents listed first), with rotation channels
    /// and made-up offsets: the names and the tree are what the mapping reads.
    fn tree(joints: &[(&str, &str)]) -> Bvh {
        fn write(out: &mut String, joints: &[(&str, &str)], i: usize, depth: usize) {
            let (name, parent) = joints[i];
            let ind = "  ".repeat(depth);
            let (kind, ch) = if parent.is_empty() {
                (
                    "ROOT",
                    "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                )
            } else {
                ("JOINT", "3 Zrotation Xrotation Yrotation")
            };
            let _ = write!(
                out,
                "{ind}{kind} {name}\n{ind}{{\n{ind}  OFFSET 0 10 0\n{ind}  CHANNELS {ch}\n"
            );
            let children: Vec<usize> = (0..joints.len()).filter(|k| joints[*k].1 == name).collect();
            for c in &children {
                write(out, joints, *c, depth + 1);
            }
            if children.is_empty() {
                let _ = write!(
                    out,
                    "{ind}  End Site\n{ind}  {{\n{ind}    OFFSET 0 5 0\n{ind}  }}\n"
                );
            }
            let _ = writeln!(out, "{ind}}}");
        }
        let mut s = String::from("HIERARCHY\n");
        write(&mut s, joints, 0, 0);
        s.push_str("MOTION\nFrames: 0\nFrame Time: 0.0333333\n");
        Bvh::parse(&s).expect("test hierarchy")
    }

    /// The joint name bound to each segment, `-` where none.
    fn bound(bvh: &Bvh, m: &SegmentMapping) -> Vec<(Segment, String)> {
        Segment::ALL
            .into_iter()
            .map(|s| {
                let name =
                    m.joint_of[s.index()].map_or("-".to_owned(), |j| bvh.joints[j].name.clone());
                (s, name)
            })
            .collect()
    }

    fn expect_binding(bvh: &Bvh, m: &SegmentMapping, want: &[(Segment, &str)]) {
        let got = bound(bvh, m);
        for (s, name) in want {
            assert_eq!(got[s.index()].1, *name, "{s}: {got:?}");
        }
    }

    /// The "collar" family: `LeftCollar` is the clavicle, `LeftShoulder` the upper arm.
    fn biovision() -> Bvh {
        tree(&[
            ("Hips", ""),
            ("LeftHip", "Hips"),
            ("LeftKnee", "LeftHip"),
            ("LeftAnkle", "LeftKnee"),
            ("RightHip", "Hips"),
            ("RightKnee", "RightHip"),
            ("RightAnkle", "RightKnee"),
            ("Chest", "Hips"),
            ("LeftCollar", "Chest"),
            ("LeftShoulder", "LeftCollar"),
            ("LeftElbow", "LeftShoulder"),
            ("LeftWrist", "LeftElbow"),
            ("RightCollar", "Chest"),
            ("RightShoulder", "RightCollar"),
            ("RightElbow", "RightShoulder"),
            ("RightWrist", "RightElbow"),
            ("Neck", "Chest"),
            ("Head", "Neck"),
        ])
    }

    #[test]
    fn the_collar_family_maps_every_segment() {
        use Segment::*;
        let b = biovision();
        let m = SegmentMapping::by_name(&b);
        assert_eq!(m.mapped_count(), 17, "{:?}", bound(&b, &m));
        assert_eq!(m.naming, JointNaming::Biovision);
        assert!(m.problems.is_empty(), "{:?}", m.problems);
        expect_binding(
            &b,
            &m,
            &[
                (Pelvis, "Hips"),
                (Sternum, "Chest"),
                (Head, "Head"),
                (LeftShoulder, "LeftCollar"),
                (LeftUpperArm, "LeftShoulder"),
                (LeftForearm, "LeftElbow"),
                (LeftHand, "LeftWrist"),
                (RightShoulder, "RightCollar"),
                (RightUpperArm, "RightShoulder"),
                (RightForearm, "RightElbow"),
                (RightHand, "RightWrist"),
                (LeftUpperLeg, "LeftHip"),
                (LeftLowerLeg, "LeftKnee"),
                (LeftFoot, "LeftAnkle"),
                (RightUpperLeg, "RightHip"),
                (RightLowerLeg, "RightKnee"),
                (RightFoot, "RightAnkle"),
            ],
        );
        // The same family without collars: LeftShoulder is still the upper arm.
        let no_collar = tree(&[
            ("Hips", ""),
            ("Chest", "Hips"),
            ("LeftShoulder", "Chest"),
            ("LeftElbow", "LeftShoulder"),
            ("LeftWrist", "LeftElbow"),
            ("RightShoulder", "Chest"),
            ("RightElbow", "RightShoulder"),
            ("RightWrist", "RightElbow"),
            ("LeftHip", "Hips"),
            ("LeftKnee", "LeftHip"),
            ("RightHip", "Hips"),
            ("RightKnee", "RightHip"),
        ]);
        let m = SegmentMapping::by_name(&no_collar);
        expect_binding(
            &no_collar,
            &m,
            &[
                (LeftShoulder, "-"),
                (LeftUpperArm, "LeftShoulder"),
                (RightUpperArm, "RightShoulder"),
                (LeftForearm, "LeftElbow"),
                (LeftFoot, "-"),
            ],
        );
        assert_eq!(
            m.unmapped(),
            vec![Head, LeftShoulder, RightShoulder, LeftFoot, RightFoot]
        );
    }

    #[test]
    fn mixamo_cmu_and_unity_shoulders_are_clavicles() {
        use Segment::*;
        let p = |n: &str| format!("mixamorig:{n}");
        let names = [
            ("Hips", ""),
            ("Spine", "Hips"),
            ("Spine1", "Spine"),
            ("Spine2", "Spine1"),
            ("Neck", "Spine2"),
            ("Head", "Neck"),
            ("LeftShoulder", "Spine2"),
            ("LeftArm", "LeftShoulder"),
            ("LeftForeArm", "LeftArm"),
            ("LeftHand", "LeftForeArm"),
            ("LeftHandIndex1", "LeftHand"),
            ("RightShoulder", "Spine2"),
            ("RightArm", "RightShoulder"),
            ("RightForeArm", "RightArm"),
            ("RightHand", "RightForeArm"),
            ("LeftUpLeg", "Hips"),
            ("LeftLeg", "LeftUpLeg"),
            ("LeftFoot", "LeftLeg"),
            ("LeftToeBase", "LeftFoot"),
            ("RightUpLeg", "Hips"),
            ("RightLeg", "RightUpLeg"),
            ("RightFoot", "RightLeg"),
        ];
        let owned: Vec<(String, String)> = names
            .iter()
            .map(|(n, par)| {
                (
                    p(n),
                    if par.is_empty() {
                        String::new()
                    } else {
                        p(par)
                    },
                )
            })
            .collect();
        let refs: Vec<(&str, &str)> = owned
            .iter()
            .map(|(a, b)| (a.as_str(), b.as_str()))
            .collect();
        let b = tree(&refs);
        let m = SegmentMapping::by_name(&b);
        assert_eq!(m.naming, JointNaming::Mixamo);
        assert_eq!(m.mapped_count(), 17);
        assert!(m.problems.is_empty(), "{:?}", m.problems);
        expect_binding(
            &b,
            &m,
            &[
                (Pelvis, "mixamorig:Hips"),
                (Sternum, "mixamorig:Spine2"),
                (LeftShoulder, "mixamorig:LeftShoulder"),
                (LeftUpperArm, "mixamorig:LeftArm"),
                (LeftForearm, "mixamorig:LeftForeArm"),
                (LeftHand, "mixamorig:LeftHand"),
                (LeftUpperLeg, "mixamorig:LeftUpLeg"),
                (LeftLowerLeg, "mixamorig:LeftLeg"),
                (RightFoot, "mixamorig:RightFoot"),
            ],
        );

        // CMU: LHipJoint and LowerBack are extra bones, Spine1 carries the arms.
        let cmu = tree(&[
            ("Hips", ""),
            ("LHipJoint", "Hips"),
            ("LeftUpLeg", "LHipJoint"),
            ("LeftLeg", "LeftUpLeg"),
            ("LeftFoot", "LeftLeg"),
            ("LeftToeBase", "LeftFoot"),
            ("RHipJoint", "Hips"),
            ("RightUpLeg", "RHipJoint"),
            ("RightLeg", "RightUpLeg"),
            ("RightFoot", "RightLeg"),
            ("LowerBack", "Hips"),
            ("Spine", "LowerBack"),
            ("Spine1", "Spine"),
            ("Neck", "Spine1"),
            ("Neck1", "Neck"),
            ("Head", "Neck1"),
            ("LeftShoulder", "Spine1"),
            ("LeftArm", "LeftShoulder"),
            ("LeftForeArm", "LeftArm"),
            ("LeftHand", "LeftForeArm"),
            ("LThumb", "LeftHand"),
            ("RightShoulder", "Spine1"),
            ("RightArm", "RightShoulder"),
            ("RightForeArm", "RightArm"),
            ("RightHand", "RightForeArm"),
        ]);
        let m = SegmentMapping::by_name(&cmu);
        assert_eq!(m.naming, JointNaming::Cmu);
        assert_eq!(m.mapped_count(), 17);
        assert!(m.problems.is_empty(), "{:?}", m.problems);
        expect_binding(
            &cmu,
            &m,
            &[
                (Sternum, "Spine1"),
                (LeftShoulder, "LeftShoulder"),
                (LeftUpperArm, "LeftArm"),
                (LeftUpperLeg, "LeftUpLeg"),
                (RightUpperLeg, "RightUpLeg"),
                (LeftLowerLeg, "LeftLeg"),
            ],
        );

        let unity = tree(&[
            ("Hips", ""),
            ("Spine", "Hips"),
            ("Chest", "Spine"),
            ("UpperChest", "Chest"),
            ("Neck", "UpperChest"),
            ("Head", "Neck"),
            ("LeftShoulder", "UpperChest"),
            ("LeftUpperArm", "LeftShoulder"),
            ("LeftLowerArm", "LeftUpperArm"),
            ("LeftHand", "LeftLowerArm"),
            ("RightShoulder", "UpperChest"),
            ("RightUpperArm", "RightShoulder"),
            ("RightLowerArm", "RightUpperArm"),
            ("RightHand", "RightLowerArm"),
            ("LeftUpperLeg", "Hips"),
            ("LeftLowerLeg", "LeftUpperLeg"),
            ("LeftFoot", "LeftLowerLeg"),
            ("RightUpperLeg", "Hips"),
            ("RightLowerLeg", "RightUpperLeg"),
            ("RightFoot", "RightLowerLeg"),
        ]);
        let m = SegmentMapping::by_name(&unity);
        assert_eq!(m.naming, JointNaming::Unity);
        assert_eq!(m.mapped_count(), 17);
        expect_binding(
            &unity,
            &m,
            &[
                (Sternum, "UpperChest"),
                (LeftShoulder, "LeftShoulder"),
                (LeftUpperArm, "LeftUpperArm"),
                (LeftForearm, "LeftLowerArm"),
                (RightLowerLeg, "RightLowerLeg"),
            ],
        );
    }

    #[test]
    fn biped_poser_and_our_own_names_map() {
        use Segment::*;
        let biped = tree(&[
            ("Bip01", ""),
            ("Bip01 Pelvis", "Bip01"),
            ("Bip01 Spine", "Bip01 Pelvis"),
            ("Bip01 Spine1", "Bip01 Spine"),
            ("Bip01 Spine2", "Bip01 Spine1"),
            ("Bip01 Neck", "Bip01 Spine2"),
            ("Bip01 Head", "Bip01 Neck"),
            ("Bip01 L Clavicle", "Bip01 Neck"),
            ("Bip01 L UpperArm", "Bip01 L Clavicle"),
            ("Bip01 L Forearm", "Bip01 L UpperArm"),
            ("Bip01 L Hand", "Bip01 L Forearm"),
            ("Bip01 R Clavicle", "Bip01 Neck"),
            ("Bip01 R UpperArm", "Bip01 R Clavicle"),
            ("Bip01 R Forearm", "Bip01 R UpperArm"),
            ("Bip01 R Hand", "Bip01 R Forearm"),
            ("Bip01 L Thigh", "Bip01 Pelvis"),
            ("Bip01 L Calf", "Bip01 L Thigh"),
            ("Bip01 L Foot", "Bip01 L Calf"),
            ("Bip01 L Toe0", "Bip01 L Foot"),
            ("Bip01 R Thigh", "Bip01 Pelvis"),
            ("Bip01 R Calf", "Bip01 R Thigh"),
            ("Bip01 R Foot", "Bip01 R Calf"),
        ]);
        // Names with spaces are read whole and written back as they were.
        assert_eq!(biped.joints[7].name, "Bip01 L Clavicle");
        let again = Bvh::parse(&biped.to_text()).expect("reparse");
        assert_eq!(again.joints, biped.joints);
        let m = SegmentMapping::by_name(&biped);
        assert_eq!(m.naming, JointNaming::Biped);
        assert_eq!(m.mapped_count(), 17, "{:?}", bound(&biped, &m));
        assert!(m.problems.is_empty(), "{:?}", m.problems);
        expect_binding(
            &biped,
            &m,
            &[
                (Pelvis, "Bip01 Pelvis"),
                (Sternum, "Bip01 Spine2"),
                (LeftShoulder, "Bip01 L Clavicle"),
                (LeftUpperArm, "Bip01 L UpperArm"),
                (RightHand, "Bip01 R Hand"),
                (LeftLowerLeg, "Bip01 L Calf"),
                (RightUpperLeg, "Bip01 R Thigh"),
            ],
        );

        let poser = tree(&[
            ("hip", ""),
            ("abdomen", "hip"),
            ("chest", "abdomen"),
            ("neck", "chest"),
            ("head", "neck"),
            ("lCollar", "chest"),
            ("lShldr", "lCollar"),
            ("lForeArm", "lShldr"),
            ("lHand", "lForeArm"),
            ("rCollar", "chest"),
            ("rShldr", "rCollar"),
            ("rForeArm", "rShldr"),
            ("rHand", "rForeArm"),
            ("lThigh", "hip"),
            ("lShin", "lThigh"),
            ("lFoot", "lShin"),
            ("rThigh", "hip"),
            ("rShin", "rThigh"),
            ("rFoot", "rShin"),
        ]);
        let m = SegmentMapping::by_name(&poser);
        assert_eq!(m.naming, JointNaming::Poser);
        assert_eq!(m.mapped_count(), 17, "{:?}", bound(&poser, &m));
        expect_binding(
            &poser,
            &m,
            &[
                (Pelvis, "hip"),
                (Sternum, "chest"),
                (LeftShoulder, "lCollar"),
                (LeftUpperArm, "lShldr"),
                (RightLowerLeg, "rShin"),
            ],
        );

        let ours = SkeletonBvh::new(
            &flextrack_shared::body::BodyModel::from_height(1.7),
            Units::Centimetres,
            0.01,
        )
        .hierarchy;
        let m = SegmentMapping::by_name(&ours);
        assert_eq!(m.naming, JointNaming::Flextrack);
        for s in Segment::ALL {
            assert_eq!(m.joint_of[s.index()], Some(s.index()), "{s}");
        }
    }

    #[test]
    fn side_and_prefix_spellings_are_read() {
        let cases = [
            ("mixamorig:LeftForeArm", -1, "forearm"),
            ("mixamorig_RightUpLeg", 1, "upleg"),
            ("Character1_LeftArm", -1, "arm"),
            ("Bip01 R Calf", 1, "calf"),
            ("upper_arm.L", -1, "upperarm"),
            ("thigh_R", 1, "thigh"),
            ("lShldr", -1, "shldr"),
            ("LHipJoint", -1, "hipjoint"),
            ("LowerBack", 0, "lowerback"),
            ("RightHandIndex1", 1, "handindex1"),
            ("Root", 0, "root"),
        ];
        for (name, side, base) in cases {
            let p = name_parts(name);
            assert_eq!((p.side, p.base.as_str()), (side, base), "{name}");
        }
    }

    #[test]
    fn bindings_against_the_hierarchy_are_reported() {
        // The "forearm" hangs from the spine, not from the upper arm: a name that meant
        // something else.
        let b = tree(&[
            ("Hips", ""),
            ("Spine", "Hips"),
            ("LeftArm", "Spine"),
            ("LeftForeArm", "Spine"),
            ("RightArm", "Spine"),
            ("LeftUpLeg", "Hips"),
            ("RightUpLeg", "Hips"),
        ]);
        let m = SegmentMapping::by_name(&b);
        assert_eq!(m.problems.len(), 1, "{:?}", m.problems);
        assert!(
            m.problems[0].contains("LeftForearm") && m.problems[0].contains("LeftArm"),
            "{}",
            m.problems[0]
        );
        assert!(SegmentMapping::by_name(&biovision()).problems.is_empty());
    }
}
