//! Rig frames: the skeleton retargeted onto a user's rig (`flextrack-retarget`).

use bytemuck::{Pod, Zeroable};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Most joints a retargeted rig frame carries.
pub const MAX_RIG_JOINTS: usize = 128;

/// One frame of the retargeted rig (`flextrack-retarget --live`): every joint's local rotation
/// in the rig file's own axes, in the rig file's joint order (clients read the joint names from
/// the same rig file).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.RigFrame.v1")]
pub struct RigFrame {
    /// Frame counter.
    pub frame: u64,
    /// Time of the skeleton frame it was made from.
    pub time_ns: u64,
    /// Joints in use at the front of `local_wxyz` (the rig's joints in file order).
    pub count: u32,
    pub _pad: u32,
    /// Root position, rig units, rig axes.
    pub root_position: [f32; 3],
    pub _pad2: f32,
    /// `parent_from_joint`, **w, x, y, z**, rig axes.
    pub local_wxyz: [[f32; 4]; MAX_RIG_JOINTS],
}

impl Default for RigFrame {
    fn default() -> RigFrame {
        RigFrame::zeroed()
    }
}
