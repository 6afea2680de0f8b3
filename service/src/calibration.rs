//! The calibration in force, in the form the query loop and replay use it: made once from a
//! checked [`Calibration`] by the control thread (or at start-up), handed to the loop through
//! a bounded channel, freed outside the loop.

use flextrack_estimate::FrameMeta;
use flextrack_shared::body::{BodyModel, Segment};
use flextrack_shared::calibration::Calibration;
use flextrack_shared::math::Rotation;
use flextrack_shared::payload::NodeAddr;
use std::sync::atomic::{AtomicU64, Ordering};

/// A calibration as the loop uses it.
#[derive(Debug, Clone)]
pub struct LoopCalibration {
    /// Unique and increasing within one service run (the creation time, bumped past the
    /// previous id).
    pub id: u64,
    pub body: BodyModel,
    pub heading_deg: f32,
    /// Node, segment, `sensor_from_segment` (= `segment_from_sensor⁻¹`).
    pub bindings: Vec<(NodeAddr, Segment, Rotation)>,
}

impl LoopCalibration {
    /// The loop's form of `cal`, with an id made unique against `last_id` (which it updates).
    pub fn new(cal: &Calibration, last_id: &AtomicU64) -> LoopCalibration {
        let mut id = cal.created_unix_ms().max(1);
        let prev = last_id.load(Ordering::Relaxed);
        if id <= prev {
            id = prev + 1;
        }
        last_id.store(id, Ordering::Relaxed);
        LoopCalibration {
            id,
            body: BodyModel::from_height(cal.body_height_m()),
            heading_deg: cal.heading_deg() as f32,
            bindings: cal
                .bindings()
                .iter()
                .map(|b| (b.node, b.segment, b.segment_from_sensor.inverse()))
                .collect(),
        }
    }

    /// What a skeleton frame under this calibration says besides the estimate.
    pub fn frame_meta(&self, frame_no: u64, time_ns: u64) -> FrameMeta {
        FrameMeta {
            frame_no,
            time_ns,
            calibration_id: self.id,
            body_height_m: self.body.height_m as f32,
            heading_deg: self.heading_deg,
        }
    }

    /// The segment and `sensor_from_segment` of `node`, if it is bound.
    pub fn binding_of(&self, node: NodeAddr) -> Option<(Segment, Rotation)> {
        self.bindings
            .iter()
            .find(|b| b.0 == node)
            .map(|b| (b.1, b.2))
    }
}
