//! The calibration file: which node sits on which segment and how it is strapped on.
//!
//! Written by `flextrack-calib`, read by the service (`--calibration FILE`) and sent to a running
//! service as a [`crate::frame::CalibrationRequest`]. JSON:
//!
//! ```json
//! { "format": "flextrack-calibration/1", "created_unix_ms": 1765627200000,
//!   "body_height_m": 1.78, "heading_deg": 12.5, "model_id": "linear-svm-v1/seed-1",
//!   "bindings": [ { "node": "127.0.1.3:9250", "segment": "LeftForearm",
//!                   "segment_from_sensor": [0.70710678, 0.0, 0.70710678, 0.0] } ] }
//! ```
//!
//! `segment_from_sensor` is **w, x, y, z**: `world_from_segment = world_from_sensor *
//! segment_from_sensor⁻¹`. `heading_deg` is the direction the subject faced in the T-pose
//! (counter-clockwise from north); viewers may turn the skeleton by it so that it faces forward.

use crate::body::Segment;
use crate::frame::{Binding, CalibrationRequest, MAX_NODES, NodeAddr};
use crate::math::{Rotation, quat_from_wxyz, quat_to_wxyz_f32};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::net::SocketAddrV4;

/// The `format` field this version writes and reads.
pub const FORMAT: &str = "flextrack-calibration/1";

/// One node's binding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeBinding {
    /// Node address as the service sees it, `"127.0.1.3:9250"`.
    pub node: String,
    pub segment: Segment,
    /// **w, x, y, z**.
    pub segment_from_sensor: [f64; 4],
}

/// A whole calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub format: String,
    pub created_unix_ms: u64,
    pub body_height_m: f64,
    #[serde(default)]
    pub heading_deg: f64,
    pub model_id: String,
    pub bindings: Vec<NodeBinding>,
}

/// Why a calibration is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("not a calibration file: {0}")]
    Json(String),
    #[error("format {found:?} is not {FORMAT:?}")]
    Format { found: String },
    #[error("body height {0} m is outside 0.5..2.5 m")]
    Height(f64),
    #[error("no bindings")]
    Empty,
    #[error("{0} bindings; at most {MAX_NODES} are supported")]
    TooMany(usize),
    #[error("node address {0:?} is not IPv4 address:port")]
    Address(String),
    #[error("node {0} is bound twice")]
    DuplicateNode(String),
    #[error("segment {0} is bound to two nodes")]
    DuplicateSegment(Segment),
    #[error("the quaternion of node {node} is not a rotation (|q| = {norm:.3})")]
    Quaternion { node: String, norm: f64 },
    #[error("heading {0} is not a finite number of degrees")]
    Heading(f64),
}

/// A checked binding, ready for the service.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckedBinding {
    pub node: SocketAddrV4,
    pub segment: Segment,
    pub segment_from_sensor: Rotation,
}

impl Calibration {
    /// Parses and checks a calibration file's text.
    pub fn from_json(text: &str) -> Result<Calibration, CalibrationError> {
        let c: Calibration =
            serde_json::from_str(text).map_err(|e| CalibrationError::Json(e.to_string()))?;
        c.check()?;
        Ok(c)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks every rule; returns the bindings with parsed addresses and normalised rotations.
    pub fn check(&self) -> Result<Vec<CheckedBinding>, CalibrationError> {
        if self.format != FORMAT {
            return Err(CalibrationError::Format {
                found: self.format.clone(),
            });
        }
        if !(0.5..=2.5).contains(&self.body_height_m) {
            return Err(CalibrationError::Height(self.body_height_m));
        }
        if !self.heading_deg.is_finite() {
            return Err(CalibrationError::Heading(self.heading_deg));
        }
        if self.bindings.is_empty() {
            return Err(CalibrationError::Empty);
        }
        if self.bindings.len() > MAX_NODES {
            return Err(CalibrationError::TooMany(self.bindings.len()));
        }
        let mut nodes = HashSet::new();
        let mut segments = HashSet::new();
        let mut out = Vec::with_capacity(self.bindings.len());
        for b in &self.bindings {
            let addr: SocketAddrV4 = b
                .node
                .parse()
                .map_err(|_| CalibrationError::Address(b.node.clone()))?;
            if !nodes.insert(addr) {
                return Err(CalibrationError::DuplicateNode(b.node.clone()));
            }
            if !segments.insert(b.segment) {
                return Err(CalibrationError::DuplicateSegment(b.segment));
            }
            let norm = b
                .segment_from_sensor
                .iter()
                .map(|c| c * c)
                .sum::<f64>()
                .sqrt();
            if !(0.99..=1.01).contains(&norm) {
                return Err(CalibrationError::Quaternion {
                    node: b.node.clone(),
                    norm,
                });
            }
            out.push(CheckedBinding {
                node: addr,
                segment: b.segment,
                segment_from_sensor: quat_from_wxyz(b.segment_from_sensor),
            });
        }
        Ok(out)
    }

    /// The shared-memory request carrying this calibration.
    pub fn to_request(&self) -> Result<CalibrationRequest, CalibrationError> {
        let checked = self.check()?;
        let mut req = CalibrationRequest {
            created_unix_ms: self.created_unix_ms,
            body_height_m: self.body_height_m as f32,
            heading_deg: self.heading_deg as f32,
            count: checked.len() as u32,
            ..CalibrationRequest::default()
        };
        let id = self.model_id.as_bytes();
        let n = id.len().min(req.model_id.len());
        req.model_id[..n].copy_from_slice(&id[..n]);
        for (slot, b) in req.bindings.iter_mut().zip(&checked) {
            *slot = Binding {
                addr: NodeAddr::from(b.node),
                segment_from_sensor_wxyz: quat_to_wxyz_f32(&b.segment_from_sensor),
                segment: b.segment.id(),
                _pad: [0; 3],
            };
        }
        Ok(req)
    }

    /// The calibration a request carries (checked).
    pub fn from_request(req: &CalibrationRequest) -> Result<Calibration, CalibrationError> {
        let count = req.count as usize;
        if count > MAX_NODES {
            return Err(CalibrationError::TooMany(count));
        }
        let mut bindings = Vec::with_capacity(count);
        for b in &req.bindings[..count] {
            let segment = Segment::from_id(b.segment)
                .ok_or_else(|| CalibrationError::Json(format!("segment id {}", b.segment)))?;
            bindings.push(NodeBinding {
                node: b.addr.to_string(),
                segment,
                segment_from_sensor: b.segment_from_sensor_wxyz.map(f64::from),
            });
        }
        let end = req
            .model_id
            .iter()
            .position(|&c| c == 0)
            .unwrap_or(req.model_id.len());
        let c = Calibration {
            format: FORMAT.to_owned(),
            created_unix_ms: req.created_unix_ms,
            body_height_m: f64::from(req.body_height_m),
            heading_deg: f64::from(req.heading_deg),
            model_id: String::from_utf8_lossy(&req.model_id[..end]).into_owned(),
            bindings,
        };
        c.check()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_1_SQRT_2;

    fn sample() -> Calibration {
        Calibration {
            format: FORMAT.into(),
            created_unix_ms: 1_765_627_200_000,
            body_height_m: 1.78,
            heading_deg: 12.5,
            model_id: "test".into(),
            bindings: vec![
                NodeBinding {
                    node: "127.0.1.3:9250".into(),
                    segment: Segment::LeftForearm,
                    segment_from_sensor: [FRAC_1_SQRT_2, 0.0, FRAC_1_SQRT_2, 0.0],
                },
                NodeBinding {
                    node: "127.0.1.4:9250".into(),
                    segment: Segment::Pelvis,
                    segment_from_sensor: [1.0, 0.0, 0.0, 0.0],
                },
            ],
        }
    }

    #[test]
    fn json_and_request_round_trip() {
        let c = sample();
        let back = Calibration::from_json(&c.to_json()).expect("valid");
        assert_eq!(back, c);
        let req = c.to_request().expect("request");
        let from = Calibration::from_request(&req).expect("valid request");
        assert_eq!(from.bindings.len(), 2);
        assert_eq!(from.bindings[0].segment, Segment::LeftForearm);
        assert_eq!(from.model_id, "test");
    }

    #[test]
    fn bad_calibrations_are_refused_with_a_reason() {
        let mut c = sample();
        c.bindings[1].segment = Segment::LeftForearm;
        assert_eq!(
            c.check(),
            Err(CalibrationError::DuplicateSegment(Segment::LeftForearm))
        );
        let mut c = sample();
        c.bindings[0].segment_from_sensor = [0.0; 4];
        assert!(matches!(
            c.check(),
            Err(CalibrationError::Quaternion { .. })
        ));
        let mut c = sample();
        c.bindings[0].node = "nonsense".into();
        assert!(matches!(c.check(), Err(CalibrationError::Address(_))));
        let mut c = sample();
        c.body_height_m = 7.0;
        assert!(matches!(c.check(), Err(CalibrationError::Height(_))));
        assert!(matches!(
            Calibration::from_json("{"),
            Err(CalibrationError::Json(_))
        ));
    }
}
