//! The calibration request-response server: a client (the calibration tool) sends a
//! calibration; it is checked, handed to the query loop, and answered with accepted (and the id
//! it got) or rejected with the reason.

use crate::query::LoopCalibration;
use crate::stats::SlotSegments;
use crate::table::{Table, pack};
use flextrack_ipc::{Ipc, IpcError};
use flextrack_shared::body::BodyModel;
use flextrack_shared::calibration::{Calibration, CalibrationError};
use flextrack_shared::frame::{CalibrationResponse, MAX_NODES};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
use std::time::Duration;

/// Turns a checked calibration into what the loop uses. The id is the creation time, made
/// unique against the previous id.
pub fn prepare(
    cal: &Calibration,
    last_id: &AtomicU64,
) -> Result<LoopCalibration, CalibrationError> {
    let checked = cal.check()?;
    let mut id = cal.created_unix_ms.max(1);
    let prev = last_id.load(Ordering::Relaxed);
    if id <= prev {
        id = prev + 1;
    }
    last_id.store(id, Ordering::Relaxed);
    Ok(LoopCalibration {
        id,
        body: BodyModel::from_height(cal.body_height_m),
        heading_deg: cal.heading_deg as f32,
        bindings: checked
            .iter()
            .map(|b| (pack(b.node), b.segment, b.segment_from_sensor.inverse()))
            .collect(),
    })
}

/// Records which segment each slot's node is bound to, for the statistics.
pub fn update_segments(table: &Table, cal: &LoopCalibration, segments: &SlotSegments) {
    for i in 0..MAX_NODES {
        let addr = table.slots[i].addr.load(Ordering::Relaxed);
        let seg = cal
            .bindings
            .iter()
            .find(|b| b.0 == addr && table.slots[i].is_active())
            .map_or(255, |b| b.1.id());
        segments[i].store(seg, Ordering::Relaxed);
    }
}

#[allow(clippy::too_many_arguments)]
pub fn run(
    ipc: &Ipc,
    table: &Table,
    to_loop: &SyncSender<Box<LoopCalibration>>,
    retired: &Receiver<Box<LoopCalibration>>,
    last_id: &AtomicU64,
    segments: &SlotSegments,
    current: Option<Arc<LoopCalibration>>,
    initial_request: Option<flextrack_shared::frame::CalibrationRequest>,
    stop: &AtomicBool,
) -> Result<(), IpcError> {
    let server = ipc.calibration_server()?;
    let announce = ipc.calibration_current_publisher()?;
    let mut current = current;
    if let Some(c) = initial_request {
        let _ = announce.send_copy(c);
    }
    while !stop.load(Ordering::Relaxed) {
        while let Ok(Some(active)) = server.receive() {
            let response = match Calibration::from_request(active.payload()) {
                Err(e) => {
                    tracing::warn!("calibration rejected: {e}");
                    CalibrationResponse::new(false, 0, &e.to_string())
                }
                Ok(cal) => match prepare(&cal, last_id) {
                    Err(e) => CalibrationResponse::new(false, 0, &e.to_string()),
                    Ok(lc) => {
                        let id = lc.id;
                        let unknown: Vec<String> = lc
                            .bindings
                            .iter()
                            .filter(|b| table.find(crate::table::unpack(b.0)).is_none())
                            .map(|b| crate::table::unpack(b.0).to_string())
                            .collect();
                        let shared = Arc::new(lc.clone());
                        match to_loop.try_send(Box::new(lc)) {
                            Ok(()) => {
                                if let Ok(mut req) = cal.to_request() {
                                    req.created_unix_ms = id;
                                    let _ = announce.send_copy(req);
                                }
                                tracing::info!(
                                    "calibration {id} accepted: {} bindings, model {}",
                                    cal.bindings.len(),
                                    cal.model_id
                                );
                                current = Some(shared);
                                let note = if unknown.is_empty() {
                                    "accepted".to_owned()
                                } else {
                                    format!(
                                        "accepted; not in the table now: {}",
                                        unknown.join(", ")
                                    )
                                };
                                CalibrationResponse::new(true, id, &note)
                            }
                            Err(_) => CalibrationResponse::new(
                                false,
                                0,
                                "the service is busy applying another calibration; send again",
                            ),
                        }
                    }
                },
            };
            if let Ok(r) = active.loan_uninit() {
                let _ = r.write_payload(response).send();
            }
        }
        announce.update_connections();
        // Free calibrations the loop no longer uses.
        while retired.try_recv().is_ok() {}
        if let Some(c) = &current {
            update_segments(table, c, segments);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}
