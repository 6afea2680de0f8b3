//! The calibration request-response server: a client (the calibration tool) sends a
//! calibration; it is checked, handed to the query loop, and answered with accepted (and the id
//! it got) or rejected with the reason.

use crate::calibration::LoopCalibration;
use crate::stats::SlotSegments;
use crate::table::Table;
use flextrack_ipc::{Ipc, IpcError};
use flextrack_shared::calibration::Calibration;
use flextrack_shared::payload::{CalibrationRequest, CalibrationResponse, Ticketed, Validate};

/// The answer to a request taken up after its deadline (its client has given up).
pub(crate) const EXPIRED: &str =
    "the request's deadline had passed when the service took it up: nothing was done";
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
use std::time::Duration;

/// The calibration in force, for the threads that say which actor a node is bound to (the
/// table events); the query loop has its own. Set by the control thread.
#[derive(Clone, Default)]
pub struct InForce(Arc<std::sync::RwLock<Option<Arc<LoopCalibration>>>>);

impl InForce {
    pub fn set(&self, c: Arc<LoopCalibration>) {
        if let Ok(mut g) = self.0.write() {
            *g = Some(c);
        }
    }

    /// The actor `addr` is bound to, 255 when it is not bound.
    pub fn actor_of(&self, addr: flextrack_shared::payload::NodeAddr) -> u8 {
        self.0
            .read()
            .ok()
            .and_then(|g| g.as_ref().and_then(|c| c.binding_of(addr)).map(|b| b.0))
            .unwrap_or(u8::MAX)
    }
}

/// Records which actor and segment each slot's node is bound to, for the statistics.
pub fn update_segments(table: &Table, cal: &LoopCalibration, segments: &SlotSegments) {
    for (i, slot) in table.slots() {
        let seg = if slot.is_active() {
            cal.binding_of(slot.node_addr())
                .map_or(crate::stats::UNBOUND, |b| {
                    u16::from(b.0) << 8 | u16::from(b.1.id())
                })
        } else {
            crate::stats::UNBOUND
        };
        segments[i].store(seg, Ordering::Relaxed);
    }
}

/// What the control thread works with.
pub struct Control<'a> {
    pub ipc: &'a Ipc,
    pub table: &'a Table,
    /// To the query loop, and back from it once it no longer uses a calibration.
    pub to_loop: SyncSender<Box<LoopCalibration>>,
    pub retired: Receiver<Box<LoopCalibration>>,
    /// The last calibration id given out.
    pub last_id: &'a AtomicU64,
    pub segments: &'a SlotSegments,
    pub in_force: InForce,
    /// The calibration given at start-up (`--calibration`), already sent to the loop.
    pub initial: Option<Calibration>,
}

impl Control<'_> {
    /// Checks a request and hands it to the loop; the answer to send back.
    fn apply(
        &self,
        req: &CalibrationRequest,
    ) -> (
        CalibrationResponse,
        Option<(Arc<LoopCalibration>, Calibration)>,
    ) {
        if let Err(why) = req.validate() {
            tracing::warn!("calibration request refused: {why}");
            return (
                CalibrationResponse::new(false, 0, &format!("the request was refused: {why}")),
                None,
            );
        }
        let cal = match Calibration::from_request(req) {
            Ok(c) => c,
            Err(e) => {
                tracing::warn!("calibration rejected: {e}");
                return (CalibrationResponse::new(false, 0, &e.to_string()), None);
            }
        };
        let lc = LoopCalibration::new(&cal, self.last_id);
        let id = lc.id;
        let unknown: Vec<String> = lc
            .bindings
            .iter()
            .filter(|b| self.table.find_node(b.0).is_none())
            .map(|b| b.0.to_string())
            .collect();
        let shared = Arc::new(lc.clone());
        if self.to_loop.try_send(Box::new(lc)).is_err() {
            return (
                CalibrationResponse::new(
                    false,
                    0,
                    "the service is busy applying another calibration; send again",
                ),
                None,
            );
        }
        tracing::info!(
            "calibration {id} accepted: {} bindings, model {}",
            cal.bindings().len(),
            cal.model_id()
        );
        let note = if unknown.is_empty() {
            "accepted".to_owned()
        } else {
            format!("accepted; not in the table now: {}", unknown.join(", "))
        };
        (
            CalibrationResponse::new(true, id, &note),
            Some((shared, cal.with_created_unix_ms(id))),
        )
    }

    /// Serves calibration requests until `stop` is set; republishes the calibration in force.
    pub fn run(
        self,
        current: Option<Arc<LoopCalibration>>,
        stop: &AtomicBool,
    ) -> Result<(), IpcError> {
        let server = self.ipc.calibration_server()?;
        let announce = self.ipc.calibration_current_publisher()?;
        let mut current = current;
        if let Some(c) = &current {
            self.in_force.set(c.clone());
        }
        if let Some(c) = &self.initial {
            let _ = announce.send_copy(c.to_request());
        }
        while !stop.load(Ordering::Relaxed) {
            while let Ok(Some(active)) = server.receive() {
                let req = *active.payload();
                // A client that gave up must not find its calibration applied later.
                let (mut response, applied) = if req.expired(flextrack_app::unix_ns()) {
                    tracing::info!("a calibration request came after its deadline: dropped");
                    (CalibrationResponse::new(false, 0, EXPIRED), None)
                } else {
                    self.apply(&req)
                };
                response.request_id = req.request_id;
                if let Some((lc, cal)) = applied {
                    let _ = announce.send_copy(cal.to_request());
                    self.in_force.set(lc.clone());
                    current = Some(lc);
                }
                if let Ok(r) = active.loan_uninit() {
                    let _ = r.write_payload(response).send();
                }
            }
            announce.update_connections();
            // Free calibrations the loop no longer uses.
            while self.retired.try_recv().is_ok() {}
            if let Some(c) = &current {
                update_segments(self.table, c, self.segments);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use flextrack_shared::body::Segment;
    use flextrack_shared::calibration::{Actor, NodeBinding};
    use flextrack_shared::math::Rotation;
    use flextrack_shared::payload::NodeAddr;

    #[test]
    fn the_table_events_name_each_nodes_actor_under_the_calibration_in_force() {
        let node = |k: u8| {
            NodeAddr::from(std::net::SocketAddrV4::new(
                std::net::Ipv4Addr::new(127, 0, 9, k),
                9250,
            ))
        };
        let actor = Actor {
            body_height_m: 1.75,
            heading_deg: 0.0,
        };
        let cal = Calibration::of_actors(
            1,
            vec![actor, actor],
            "test",
            vec![
                NodeBinding {
                    node: node(1),
                    actor: 0,
                    segment: Segment::Pelvis,
                    segment_from_sensor: Rotation::identity(),
                },
                NodeBinding {
                    node: node(2),
                    actor: 1,
                    segment: Segment::Pelvis,
                    segment_from_sensor: Rotation::identity(),
                },
            ],
        )
        .unwrap();
        let in_force = InForce::default();
        assert_eq!(in_force.actor_of(node(2)), u8::MAX, "no calibration yet");
        in_force.set(Arc::new(LoopCalibration::new(&cal, &AtomicU64::new(0))));
        assert_eq!(in_force.actor_of(node(1)), 0);
        assert_eq!(in_force.actor_of(node(2)), 1);
        assert_eq!(in_force.actor_of(node(3)), u8::MAX, "not bound");
    }
}
