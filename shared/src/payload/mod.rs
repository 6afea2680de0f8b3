//! Shared-memory payloads and topic names.
//!
//! Every payload is `#[repr(C)]`, `Copy`, free of pointers, `ZeroCopySend` for iceoryx2 and
//! `bytemuck::Pod` (so that the recorder can log it byte for byte). Type names carry a version:
//! a client built against an older layout fails to connect instead of reading garbage. Change a
//! layout, bump its version.
//!
//! Conventions: quaternions are **w, x, y, z**, `world_from_sensor` (node samples) or
//! `world_from_segment` (skeleton), world frame ENU; positions in metres, ENU; times are
//! nanoseconds since the Unix epoch (`CLOCK_REALTIME`, comparable between processes).

use bytemuck::{Pod, Zeroable};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use std::fmt;
use std::net::{Ipv4Addr, SocketAddrV4};

mod calibration;
mod nodes;
mod rig;
mod samples;
mod skeleton;
mod validate;
pub use calibration::*;
pub use nodes::*;
pub use rig::*;
pub use samples::*;
pub use skeleton::*;
pub use validate::*;

/// Most nodes one service tracks, and so the capacity of the per-node arrays (the inquiry
/// table, the statistics, a node-sample batch, a calibration): 64, three performers of 17
/// nodes with room to spare. 32 until NodeSamples.v3, Statistics.v4, CalibrationRequest.v3 and
/// NodeCommandResponse.v3.
pub const MAX_NODES: usize = 64;

/// An IPv4 node address in shared memory.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("flextrack.NodeAddr.v1")]
pub struct NodeAddr {
    /// IPv4 address, in order: `[127, 0, 1, 3]` is 127.0.1.3.
    pub ip: [u8; 4],
    /// UDP port.
    pub port: u16,
    pub _pad: u16,
}

impl NodeAddr {
    pub const UNSET: NodeAddr = NodeAddr {
        ip: [0; 4],
        port: 0,
        _pad: 0,
    };
}

impl From<SocketAddrV4> for NodeAddr {
    fn from(a: SocketAddrV4) -> NodeAddr {
        NodeAddr {
            ip: a.ip().octets(),
            port: a.port(),
            _pad: 0,
        }
    }
}

impl From<NodeAddr> for SocketAddrV4 {
    fn from(a: NodeAddr) -> SocketAddrV4 {
        SocketAddrV4::new(Ipv4Addr::from(a.ip), a.port)
    }
}

impl fmt::Display for NodeAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        SocketAddrV4::from(*self).fmt(f)
    }
}

/// Names of every iceoryx2 service flextrack opens, under one prefix so that parallel tests and
/// several installations never cross-talk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    prefix: String,
}

impl Default for Topics {
    fn default() -> Topics {
        Topics::new(Topics::DEFAULT_PREFIX)
    }
}

impl Topics {
    pub const DEFAULT_PREFIX: &'static str = "flextrack";

    pub fn new(prefix: &str) -> Topics {
        Topics {
            prefix: prefix.trim_end_matches('/').to_owned(),
        }
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Publish-subscribe [`NodeSamples`], and the event service of the same name.
    pub fn node_samples(&self) -> String {
        format!("{}/nodes/samples", self.prefix)
    }

    /// Publish-subscribe [`SkeletonFrame`], and the event service of the same name.
    pub fn skeleton(&self) -> String {
        format!("{}/skeleton", self.prefix)
    }

    /// Publish-subscribe inquiry-table changes.
    pub fn table_events(&self) -> String {
        format!("{}/nodes/events", self.prefix)
    }

    /// Publish-subscribe service statistics, 1 Hz.
    pub fn statistics(&self) -> String {
        format!("{}/stats", self.prefix)
    }

    /// Request-response [`NodeCommand`] -> [`NodeCommandResponse`]: configure, zero or
    /// identify nodes through the service.
    pub fn node_control(&self) -> String {
        format!("{}/nodes/control", self.prefix)
    }

    /// Request-response: a new calibration for the running service.
    pub fn calibration(&self) -> String {
        format!("{}/calibration", self.prefix)
    }

    /// Publish-subscribe [`CalibrationRequest`]: the calibration in force, republished by the
    /// service whenever it changes (history 1: a late subscriber gets the current one).
    pub fn calibration_current(&self) -> String {
        format!("{}/calibration/current", self.prefix)
    }

    /// Publish-subscribe [`RigFrame`]: the retargeted rig, from `flextrack-retarget --live`.
    pub fn rig(&self) -> String {
        format!("{}/rig", self.prefix)
    }

    /// Publish-subscribe: the calibration tool's prompts (which pose it waits for).
    pub fn calibration_prompts(&self) -> String {
        format!("{}/calibration/prompts", self.prefix)
    }
}

/// A request of a request-response service: it carries its client's ticket (an id unique
/// among the requests on this host, and the time the client stops waiting).
pub trait Ticketed {
    fn ticket(&self) -> (u64, u64);
    fn set_ticket(&mut self, request_id: u64, deadline_ns: u64);
    /// Whether the client has stopped waiting at `now_ns` (no deadline: never).
    fn expired(&self, now_ns: u64) -> bool {
        let (_, deadline) = self.ticket();
        deadline != 0 && now_ns > deadline
    }
}

/// An answer of a request-response service: the id of the request it answers.
pub trait Answers {
    fn request_id(&self) -> u64;
    fn set_request_id(&mut self, request_id: u64);
}

impl Ticketed for NodeCommand {
    fn ticket(&self) -> (u64, u64) {
        (self.request_id, self.deadline_ns)
    }
    fn set_ticket(&mut self, request_id: u64, deadline_ns: u64) {
        self.request_id = request_id;
        self.deadline_ns = deadline_ns;
    }
}

impl Ticketed for CalibrationRequest {
    fn ticket(&self) -> (u64, u64) {
        (self.request_id, self.deadline_ns)
    }
    fn set_ticket(&mut self, request_id: u64, deadline_ns: u64) {
        self.request_id = request_id;
        self.deadline_ns = deadline_ns;
    }
}

impl Answers for NodeCommandResponse {
    fn request_id(&self) -> u64 {
        self.request_id
    }
    fn set_request_id(&mut self, request_id: u64) {
        self.request_id = request_id;
    }
}

impl Answers for CalibrationResponse {
    fn request_id(&self) -> u64 {
        self.request_id
    }
    fn set_request_id(&mut self, request_id: u64) {
        self.request_id = request_id;
    }
}

#[cfg(test)]
mod tests;
