//! Binding from natural motion: which node is on which segment, from a short walk.
//!
//! Everything here is computed from quantities that do not depend on how a node is strapped on
//! or which way the subject faces:
//! - a node's angular velocity in the world frame (ENU) is its segment's, whatever the
//!   strapping: `ω_world = R_world_from_sensor · ω_sensor` and the strap is rigid;
//! - the subject's heading turns it about the vertical only, so the vertical component (the yaw
//!   rate) and horizontal magnitudes are heading-free;
//! - the angle of one node's orientation relative to another's, measured from its mean, is the
//!   same for any strapping of either (`S_j⁻¹ X̄⁻¹ X(t) S_j` has the angle of `X̄⁻¹ X(t)`).

use flextrack_shared::math::Rotation;
use nalgebra::Vector3;

/// Orientations of every node, resampled on one clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub rate_hz: f64,
    /// `world_from_sensor` of every node (wire order w, x, y, z; world ENU), one per tick, all
    /// of the same length.
    pub world_from_sensor: Vec<Vec<Rotation>>,
    /// Specific force of every node in its own frame (g, as frame 0x51 gives it), one per
    /// tick like `world_from_sensor`; empty when the nodes send no acceleration.
    pub acc_sensor_g: Vec<Vec<Vector3<f64>>>,
}

impl Recording {
    pub fn nodes(&self) -> usize {
        self.world_from_sensor.len()
    }

    pub fn ticks(&self) -> usize {
        self.world_from_sensor
            .iter()
            .map(Vec::len)
            .min()
            .unwrap_or(0)
    }

    pub fn duration_s(&self) -> f64 {
        self.ticks() as f64 / self.rate_hz
    }

    /// The recording of only the nodes `which`, in that order (one actor's of several).
    pub fn subset(&self, which: &[usize]) -> Recording {
        Recording {
            rate_hz: self.rate_hz,
            world_from_sensor: which
                .iter()
                .map(|&i| self.world_from_sensor[i].clone())
                .collect(),
            acc_sensor_g: if self.acc_sensor_g.is_empty() {
                Vec::new()
            } else {
                which
                    .iter()
                    .map(|&i| self.acc_sensor_g[i].clone())
                    .collect()
            },
        }
    }
}

mod actors;
mod analyse;
mod bind;
mod heading;
mod lever;
mod model;
mod settle;
mod signal;
mod turns;
pub use actors::*;
pub use analyse::*;
pub use bind::*;
pub use heading::*;
pub use lever::*;
pub use model::*;
pub use settle::*;
pub use signal::*;
pub use turns::*;

/// Per-node features (see [`Analysis`]).
pub const UNARY: usize = 7;
/// Per-pair features (see [`Analysis`]).
pub const PAIR: usize = 5;

/// What the binding reads from a walk.
///
/// Per node (`unary`):
/// 0. ln RMS sagittal rate (deg/s): rotation about the body's lateral axis;
/// 1. ln RMS roll rate (about the walking direction);
/// 2. ln RMS yaw rate (about the vertical, the shared turn removed);
/// 3. ln RMS tilt (the vertical seen from the node, degrees from its mean);
/// 4. correlation of the sagittal swing angle with the roll rate: the one feature that changes
///    sign between the left and the right limb (a mirror image keeps sagittal rotations and
///    reverses roll and yaw), and needs no sign for the lateral axis (flipping it flips both);
/// 5. ln of the power of the node's speed at twice the stride frequency over that at the stride
///    frequency (arms swing through their fastest twice per stride, legs once);
/// 6. ln of the node's sagittal RMS over the largest of all nodes.
///
/// Per pair (`pair[i][j]`, from node `i` to node `j`):
/// 0. ln RMS relative rotation (degrees, from its mean): neighbours move little against
///    each other;
/// 1. cosine of the phase difference of their sagittal swings at the stride frequency;
/// 2. correlation of their speeds;
/// 3. how far `j` sits above `i` (metres, mean), from the lever arm between them
///    ([`lever_arms`]): `pair[j][i][3] = -pair[i][j][3]`, the one feature with a direction;
/// 4. their horizontal distance (metres, mean), from the same lever arm.
///
/// Features 3 and 4 need accelerations: without them they are NaN, and the model leaves them
/// out ([`Dist::log_likelihood`] skips what is not finite).
#[derive(Debug, Clone, PartialEq)]
pub struct Analysis {
    pub stride_hz: f64,
    pub unary: Vec<[f64; UNARY]>,
    pub pair: Vec<Vec<[f64; PAIR]>>,
    /// RMS angular rate of every node (deg/s), the shared turn removed.
    pub rate_dps: Vec<f64>,
    /// The body's lateral axis (a unit horizontal vector, right or left: sign by continuity)
    /// at every rate tick, and how strongly the limbs swing about it then.
    pub lateral: Vec<Vector3<f64>>,
    /// Sagittal swing angle (high-passed, radians) of every node at every rate tick, about
    /// [`Analysis::lateral`].
    pub swing: Vec<Vec<f64>>,
    /// Sagittal rate (rad/s, about [`Analysis::lateral`]) of every node at every rate tick.
    pub sagittal: Vec<Vec<f64>>,
    /// Recording ticks per second.
    pub rate_hz: f64,
    /// Where every node sits from every other ([`lever_arms`]); all `None` without
    /// accelerations.
    pub lever: Vec<Vec<Option<LeverArm>>>,
    /// Ticks of the recording the rates span (`rate tick k` is between ticks `k` and `k + 2h`).
    pub half_baseline: usize,
    /// The shared turn at every rate tick: the median yaw rate of all nodes (rad/s about the
    /// vertical, positive to the left), smoothed over 0.3 s. Heading-free.
    pub turn: Vec<f64>,
    /// Every node's horizontal angular speed at every rate tick (rad/s): how fast it swings,
    /// whichever way it faces. Heading-free.
    pub horizontal: Vec<Vec<f64>>,
    /// Every node's yaw rate at every rate tick (rad/s about the vertical, positive to the
    /// left), the shared turn removed.
    pub yaw: Vec<Vec<f64>>,
}

/// Why a recording cannot be analysed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    #[error("the recording is {0:.1} s long; at least 6 s of walking are needed")]
    TooShort(f64),
    #[error(
        "no walking in the recording (the fastest node turned {0:.0} deg/s on average): walk for 10-20 s, arms swinging, with a few turns"
    )]
    NoWalking(f64),
}

/// Something in a walk that rules binding out; each names the nodes concerned (node indices
/// in recording order).
#[derive(Debug, Clone, PartialEq)]
pub enum Problem {
    /// These nodes hardly moved while others walked: not worn, or worn on something still.
    Still(Vec<usize>),
    /// These two nodes moved as one: both on one segment.
    Together(usize, usize),
}

/// Nodes that cannot be bound from this walk.
pub fn problems(rec: &Recording, a: &Analysis) -> Vec<Problem> {
    let mut out = Vec::new();
    // Still: the orientation hardly strays from its mean (a worn node turns with the subject
    // and sways with every step).
    let still: Vec<usize> = (0..rec.nodes())
        .filter(|&i| {
            let q = &rec.world_from_sensor[i];
            let mean = crate::features::mean_rotation(q);
            rms(q.iter().map(|r| r.angle_to(&mean))).to_degrees() < 1.0
        })
        .collect();
    if !still.is_empty() {
        out.push(Problem::Still(still.clone()));
    }
    let n = rec.nodes();
    for i in 0..n {
        for j in i + 1..n {
            if still.contains(&i) || still.contains(&j) {
                continue;
            }
            // ln(deg + 0.2): below ~0.4 deg RMS the two are strapped to one rigid body.
            if a.pair[i][j][0] < (0.4f64 + 0.2).ln() {
                out.push(Problem::Together(i, j));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests;
