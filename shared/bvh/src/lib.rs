//! BVH (Biovision Hierarchy): parse from text, write to text, forward kinematics, and the
//! mapping of a file's joints onto the 17 body segments.
//!
//! Rotation channels are applied in the order the file writes them (`Zrotation Xrotation
//! Yrotation` means `R = Rz * Rx * Ry`, `v_parent = R * v_joint`), degrees, per joint: a reader
//! must honour each joint's own order. Root translation channels give the root position
//! directly. BVH files are conventionally Y-up; [`BvhAxes`] works out where the character faces
//! from its rest pose.

use nalgebra::Vector3;
use std::fmt::Write as _;

mod euler;
mod kinematics;
mod naming;
mod parse;
mod skeleton;
mod write;
pub use euler::*;
pub use kinematics::*;
pub use naming::*;
pub use skeleton::*;
pub use write::*;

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

#[cfg(test)]
mod tests;
