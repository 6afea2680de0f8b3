//! `flextrack-calib run --from-recording FILE`: a recording being played as nodes
//! (`flextrack-sim --recording FILE`) calibrated from the file itself, as one calibrates a
//! capture system's take with that system's own solution.
//!
//! A played recording cannot follow prompts, so neither the poses nor a walk can be asked of it.
//! What the file holds instead: which sensor is on which segment (its labels), and, in an
//! MVNX export, the segment orientations the capture system's own solver computed. So:
//! - **Which node is which sensor**: every node sends the recorded orientations of one sensor
//!   unchanged, so a snapshot of every node's latest orientation matches one sample of the
//!   recording, each node one sensor ([`match_nodes`]: the sample where every node is within
//!   [`MATCH_DEG`] of a sensor of its own, give or take [`MATCH_SLACK`] samples for nodes
//!   that sent a little earlier or later). Nodes that match nothing, or two nodes one sensor,
//!   decide nothing.
//! - **How each sensor is strapped on**: from the file's own segment orientation at that
//!   sample, `segment_from_sensor = world_from_segment⁻¹ · world_from_sensor` (the service then
//!   gives back the capture system's segments, less what its tracking changes).
//! - **Height and heading**: from the file's head height (head origin over 0.87 of the body
//!   height, the body model's ratio) when that gives 1.2-2.2 m (a standing subject), else the
//!   height given; the heading is the file's pelvis' at that sample.
//!
//! Files without segment orientations (flextrack's CSV layout, HuGaDB) are refused: nothing in
//! them says how a sensor sits on its segment.

use flextrack_recordings::Recording;
use flextrack_shared::body::Segment;
use flextrack_shared::calibration::{Calibration, NodeBinding};
use flextrack_shared::math::{Rotation, angle_between, heading_of};
use flextrack_shared::payload::NodeAddr;

/// How close (degrees) a node's orientation must be to a recorded sample to be that sample:
/// the wire's quaternion resolution is about 0.01 deg.
pub const MATCH_DEG: f64 = 0.5;
/// How many samples a node's latest may be from the others' (they send at their own instants).
pub const MATCH_SLACK: usize = 3;

/// Which sensor every node plays, and at which sample of the recording it was.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingMatch {
    /// Per node (in the order given): the sensor (track index) and the sample matched.
    pub nodes: Vec<(usize, usize)>,
    /// The largest angle between a node and its sample, degrees.
    pub worst_deg: f64,
}

/// Matches a snapshot of every node's latest `world_from_sensor` to the recording.
pub fn match_nodes(rec: &Recording, now: &[Rotation]) -> Result<RecordingMatch, String> {
    let tracks: Vec<usize> = (0..rec.sensors.len())
        .filter(|&k| rec.sensors[k].segment.is_some())
        .collect();
    if now.len() != tracks.len() {
        return Err(format!(
            "{} nodes stream, the recording {} has {} placed sensors",
            now.len(),
            rec.name,
            tracks.len()
        ));
    }
    let n = tracks
        .iter()
        .map(|&k| rec.sensors[k].samples.len())
        .min()
        .unwrap_or(0);
    let angle = |k: usize, i: usize, q: &Rotation| -> f64 {
        rec.sensors[k].samples[i]
            .world_from_sensor
            .map_or(f64::INFINITY, |s| angle_between(&s, q).to_degrees())
    };
    let mut best: Option<(f64, Vec<(usize, usize)>)> = None;
    for i in 0..n {
        let lo = i.saturating_sub(MATCH_SLACK);
        let hi = (i + MATCH_SLACK + 1).min(n);
        let mut worst = 0.0f64;
        let mut picks = Vec::with_capacity(now.len());
        for q in now {
            let mut pick = (f64::INFINITY, 0, 0);
            for &k in &tracks {
                for j in lo..hi {
                    let a = angle(k, j, q);
                    if a < pick.0 {
                        pick = (a, k, j);
                    }
                }
            }
            worst = worst.max(pick.0);
            if worst >= MATCH_DEG {
                break;
            }
            picks.push((pick.1, pick.2));
        }
        if worst < MATCH_DEG && best.as_ref().is_none_or(|b| worst < b.0) {
            let mut used: Vec<usize> = picks.iter().map(|p| p.0).collect();
            used.sort_unstable();
            used.dedup();
            if used.len() == picks.len() {
                best = Some((worst, picks));
            }
        }
    }
    let (worst_deg, nodes) = best.ok_or_else(|| {
        format!(
            "no moment of {} has every node within {MATCH_DEG} deg of a sensor of its own: is \
             this the recording being played (flextrack-sim --recording)?",
            rec.name
        )
    })?;
    Ok(RecordingMatch { nodes, worst_deg })
}

/// The calibration of the nodes `nodes` (in the order matched) from the recording's own segment
/// orientations at the matched samples.
pub fn calibration_from(
    rec: &Recording,
    nodes: &[NodeAddr],
    m: &RecordingMatch,
    default_height_m: f64,
    created_unix_ms: u64,
) -> Result<(Calibration, bool), String> {
    let reference = rec.reference.as_ref().ok_or_else(|| {
        format!(
            "{} holds no segment orientations (an MVNX export does): nothing in it says how a \
             sensor sits on its segment; calibrate it with the poses (flextrack-calib run) or \
             a reset in a known pose",
            rec.name
        )
    })?;
    let mut bindings = Vec::with_capacity(nodes.len());
    for (addr, &(k, i)) in nodes.iter().zip(&m.nodes) {
        let track = &rec.sensors[k];
        let seg = track
            .segment
            .ok_or_else(|| format!("sensor {} has no segment", track.label))?;
        let x = reference.segments[seg.index()]
            .as_ref()
            .and_then(|v| v.get(i))
            .ok_or_else(|| {
                format!(
                    "{}: no segment orientation of {} at sample {i}",
                    rec.name,
                    seg.name()
                )
            })?;
        let q = track.samples[i]
            .world_from_sensor
            .ok_or_else(|| format!("sensor {} has no orientation at sample {i}", track.label))?;
        bindings.push(NodeBinding {
            node: *addr,
            actor: 0,
            segment: seg,
            segment_from_sensor: x.world_from_segment.inverse() * q,
        });
    }
    let i = m.nodes.first().map_or(0, |p| p.1);
    let pose = |s: Segment| {
        reference.segments[s.index()]
            .as_ref()
            .and_then(|v| v.get(i))
            .copied()
    };
    let from_head = pose(Segment::Head)
        .map(|h| h.origin_m.z / 0.87)
        .filter(|h| (1.2..=2.2).contains(h));
    let height = from_head.unwrap_or(default_height_m);
    let heading = pose(Segment::Pelvis)
        .and_then(|p| heading_of(&p.world_from_segment))
        .unwrap_or(0.0)
        .to_degrees();
    Calibration::new(
        created_unix_ms,
        height,
        heading,
        format!("from-recording:{}", rec.name),
        bindings,
    )
    .map(|c| (c, from_head.is_some()))
    .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use flextrack_recordings::{Format, Reference, Sample, SegmentPose, SensorTrack};
    use nalgebra::{Point3, Vector3};

    /// Three sensors turning each its own way, strapped on at odd angles, with the segment
    /// orientations a solver would have written.
    fn recording(with_reference: bool) -> (Recording, Vec<Rotation>) {
        let segs = [Segment::Pelvis, Segment::LeftUpperLeg, Segment::Head];
        let straps: Vec<Rotation> = (0..3)
            .map(|k| Rotation::from_euler_angles(0.4 * k as f64 + 0.2, -0.9, 1.7 - k as f64))
            .collect();
        let n = 120;
        let rate = 60.0;
        let segment = |k: usize, i: usize| {
            let t = i as f64 / rate;
            Rotation::from_euler_angles(
                0.3 * (2.0 * t + k as f64).sin(),
                0.2 * (3.0 * t).cos() * k as f64,
                0.5 * t + k as f64,
            )
        };
        let sensors = (0..3)
            .map(|k| SensorTrack {
                label: format!("s{k}"),
                segment: Some(segs[k]),
                samples: (0..n)
                    .map(|i| Sample {
                        t: i as f64 / rate,
                        world_from_sensor: Some(segment(k, i) * straps[k]),
                        specific_force_mps2: Some(Vector3::new(0.0, 0.0, 9.8)),
                        angular_velocity_rps: None,
                        magnetic: None,
                    })
                    .collect(),
                saturated: 0,
            })
            .collect();
        let mut segments: [Option<Vec<SegmentPose>>; flextrack_shared::body::SEGMENT_COUNT] =
            Default::default();
        for k in 0..3 {
            segments[segs[k].index()] = Some(
                (0..n)
                    .map(|i| SegmentPose {
                        world_from_segment: segment(k, i),
                        origin_m: Point3::new(0.0, 0.0, if k == 2 { 1.566 } else { 1.0 }),
                    })
                    .collect(),
            );
        }
        let rec = Recording {
            name: "fixture.mvnx".into(),
            format: Format::Mvnx(3),
            rate_hz: rate,
            sensors,
            reference: with_reference.then(|| Reference {
                times: (0..n).map(|i| i as f64 / rate).collect(),
                segments,
                foot_contacts: None,
                poses: Vec::new(),
            }),
            notes: Vec::new(),
            common_heading: true,
        };
        (rec, straps)
    }

    #[test]
    fn nodes_are_matched_to_the_sensors_they_play_and_strapped_from_the_file() {
        let (rec, straps) = recording(true);
        // Node order unrelated to the tracks; one node a sample behind the others.
        let at = |k: usize, i: usize| rec.sensors[k].samples[i].world_from_sensor.unwrap();
        let snapshot = [at(2, 70), at(0, 71), at(1, 70)];
        let m = match_nodes(&rec, &snapshot).unwrap();
        assert_eq!(
            m.nodes.iter().map(|p| p.0).collect::<Vec<_>>(),
            vec![2, 0, 1]
        );
        assert!(m.worst_deg < 1e-6);
        let addrs: Vec<NodeAddr> = (0..3u16)
            .map(|k| NodeAddr {
                ip: [127, 0, 0, 1],
                port: 9000 + k,
                ..NodeAddr::UNSET
            })
            .collect();
        let (c, from_head) = calibration_from(&rec, &addrs, &m, 1.75, 1).unwrap();
        assert!(from_head);
        for (b, k) in c.bindings().iter().zip([2usize, 0, 1]) {
            assert_eq!(b.segment, rec.sensors[k].segment.unwrap());
            assert!(angle_between(&b.segment_from_sensor, &straps[k]) < 1e-9);
        }
        assert!((c.body_height_m() - 1.8).abs() < 1e-9);
        // A snapshot the recording does not hold matches nothing.
        let off = [
            at(2, 70) * Rotation::from_euler_angles(0.1, 0.0, 0.0),
            at(0, 70),
            at(1, 70),
        ];
        assert!(match_nodes(&rec, &off).is_err());
        // Two nodes playing one sensor decide nothing.
        assert!(match_nodes(&rec, &[at(0, 70), at(0, 70), at(1, 70)]).is_err());
        // A wrong count of nodes is said.
        assert!(
            match_nodes(&rec, &snapshot[..2])
                .unwrap_err()
                .contains("2 nodes")
        );
        // Without the file's segment orientations nothing says how a sensor sits.
        let (bare, _) = recording(false);
        let m = match_nodes(&bare, &snapshot).unwrap();
        assert!(
            calibration_from(&bare, &addrs, &m, 1.75, 1)
                .unwrap_err()
                .contains("no segment orientations")
        );
    }
}
