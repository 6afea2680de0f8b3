//! Node samples: one node's sample as the service received it, and the batch of them.

use super::*;
use bytemuck::{Pod, Zeroable};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Bits of [`NodeSample::flags`].
pub mod sample_flags {
    /// `quat_wxyz` holds a quaternion from frame 0x59.
    pub const HAS_QUATERNION: u32 = 1 << 0;
    /// `acc_g` holds frame 0x51.
    pub const HAS_ACCELERATION: u32 = 1 << 1;
    /// `gyro_dps` holds frame 0x52.
    pub const HAS_ANGULAR_VELOCITY: u32 = 1 << 2;
    /// `euler_deg` holds frame 0x53.
    pub const HAS_EULER: u32 = 1 << 3;
    /// The sample came from a node in auto-send mode (not an answer to a query).
    pub const UNSOLICITED: u32 = 1 << 4;
    /// Replayed from a log, not received live.
    pub const REPLAYED: u32 = 1 << 5;
    /// The node returned the same sample as last time: the sensor had no new output yet. The
    /// values are valid but are not new motion (a rate of fresh samples leaves these out).
    pub const REPEAT: u32 = 1 << 6;
    /// `sensor_time_ms` holds the sensor's clock from frame 0x50.
    pub const HAS_TIME: u32 = 1 << 7;
}

/// One reply of one node, as the service received it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeSample.v3")]
pub struct NodeSample {
    /// The node (its address as the service sees it).
    pub addr: NodeAddr,
    /// Per-node sample counter, starting at 0 when the node joins the table; a gap means lost
    /// samples downstream of the service.
    pub sequence: u64,
    /// When the reply was received (ns since the Unix epoch).
    pub receive_time_ns: u64,
    /// `world_from_sensor`, **w, x, y, z**, ENU (frame 0x59).
    pub quat_wxyz: [f32; 4],
    /// Acceleration in the sensor frame, g (frame 0x51).
    pub acc_g: [f32; 3],
    /// Angular velocity in the sensor frame, deg/s (frame 0x52).
    pub gyro_dps: [f32; 3],
    /// Roll, pitch, yaw, deg, Z-Y-X (frame 0x53).
    pub euler_deg: [f32; 3],
    /// [`sample_flags`].
    pub flags: u32,
    /// Query-to-reply time, µs; 0 when unknown (auto-send).
    pub rtt_us: u32,
    /// Slot of the node in the service's inquiry table.
    pub slot: u16,
    pub _pad: u16,
    /// The sensor's clock when it took the sample (frame 0x50): milliseconds since midnight.
    pub sensor_time_ms: u32,
    /// The node's cycle counter (protocol-2 firmware: 1 for the first cycle after the node
    /// booted, +1 per sensor cycle); 0 from protocol-1 nodes.
    pub cycle: u32,
    /// When the sensor took the sample, on the service's clock (ns since the Unix epoch): the
    /// receive time less the cycle's age at the node and the reply's trip (protocol 2), else
    /// the receive time less half the round trip. Frames of one node are spaced by the
    /// sensor, not by the network.
    pub sample_time_ns: u64,
}

impl NodeSample {
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }

    /// The gyro's angular rate magnitude, rad/s, when the sample carries one.
    pub fn gyro_rate_rad_s(&self) -> Option<f64> {
        self.has(sample_flags::HAS_ANGULAR_VELOCITY).then(|| {
            let g = self.gyro_dps.map(f64::from);
            (g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
                .sqrt()
                .to_radians()
        })
    }
}

/// The node samples of one loop iteration, at most one batch per query tick. Several samples of
/// the same node appear in receive order.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeSamples.v3")]
pub struct NodeSamples {
    /// Batch counter of the publishing service.
    pub batch: u64,
    /// When the batch was published (ns since the Unix epoch).
    pub publish_time_ns: u64,
    /// Samples in use at the front of `samples` (at most `MAX_NODES`, 64).
    pub count: u32,
    pub _pad: u32,
    /// The samples, `count` of them, in receive order.
    pub samples: [NodeSample; MAX_NODES],
}

impl Default for NodeSamples {
    fn default() -> NodeSamples {
        NodeSamples::zeroed()
    }
}

impl NodeSamples {
    /// The filled part of the batch.
    pub fn as_slice(&self) -> &[NodeSample] {
        &self.samples[..(self.count as usize).min(MAX_NODES)]
    }

    /// Appends a sample; returns it back if the batch is full.
    pub fn push(&mut self, s: NodeSample) -> Result<(), NodeSample> {
        let n = self.count as usize;
        if n >= MAX_NODES {
            return Err(s);
        }
        self.samples[n] = s;
        self.count += 1;
        Ok(())
    }

    pub fn is_full(&self) -> bool {
        self.count as usize >= MAX_NODES
    }

    pub fn clear(&mut self) {
        self.count = 0;
    }
}
