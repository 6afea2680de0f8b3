//! Nodes the walk could not tell apart, settled by only the gestures that separate them.

use super::*;
use flextrack_shared::body::Segment;

/// After the walk: the follow-up that settles unsure nodes, then strapping and heading from the
/// T-pose.
#[derive(Debug, Clone, PartialEq)]
pub enum Settled {
    /// Every node bound. `from_motion[i]`: node i was sure from the walk alone.
    Bound {
        nodes: Vec<crate::classify::NodeResult>,
        heading: f64,
        from_motion: Vec<bool>,
    },
    /// A gesture must be done (again) to settle the unsure nodes.
    Repeat {
        gesture: flextrack_shared::pose::Gesture,
        reason: String,
    },
    /// No heading from the walk (the legs' swing axes disagree in the T-pose): the strapping
    /// cannot be trusted.
    NoHeading(String),
}

/// The gestures that settle the unsure nodes of `bindings` (empty when all are sure).
pub fn gestures_to_settle(bindings: &[MotionBinding]) -> Vec<flextrack_shared::pose::Gesture> {
    let unsure: Vec<Segment> = bindings
        .iter()
        .filter(|b| !b.sure)
        .map(|b| b.segment)
        .collect();
    if unsure.is_empty() {
        return Vec::new();
    }
    if sides_only(bindings) {
        return vec![flextrack_shared::pose::Gesture::LeftLeg];
    }
    crate::model::gestures_for(&unsure)
}

/// Every node the walk is unsure of is a leg node sure of all but its side: one gesture, the
/// left leg lifted, tells the legs apart.
fn sides_only(bindings: &[MotionBinding]) -> bool {
    bindings
        .iter()
        .all(|b| b.sure || (b.side_only && b.segment.is_leg()))
        && bindings.iter().any(|b| b.side_only)
}

/// Which leg lifted in the left-leg gesture, from how far each leg node turned between the
/// T-pose and the gesture (the lifted thigh about 90 deg, the standing leg's nodes a few): the
/// legs as bound left and right are the left and the right when every bound-left node turned
/// at least [`LIFTED_DEG`] and every bound-right one at most [`STANDING_DEG`]; the other way
/// round, mirrored. Anything else decides nothing, also a leg grouping the walk got wrong (a
/// lifted node bound with the standing leg's).
pub fn lifted_leg(
    bindings: &[MotionBinding],
    tpose: &crate::features::Capture,
    left_leg: &crate::features::Capture,
) -> Option<bool> {
    let turned = |side: i8| -> Option<(f64, f64)> {
        let v: Vec<f64> = bindings
            .iter()
            .filter(|b| b.segment.is_leg() && b.segment.side() == side)
            .filter_map(|b| {
                let a = tpose.world_from_sensor.get(b.node)?;
                let c = left_leg.world_from_sensor.get(b.node)?;
                Some(flextrack_shared::math::angle_between(a, c).to_degrees())
            })
            .collect();
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (!v.is_empty()).then_some((lo, hi))
    };
    let (l, r) = (turned(-1)?, turned(1)?);
    if l.0 >= LIFTED_DEG && r.1 <= STANDING_DEG {
        Some(true)
    } else if r.0 >= LIFTED_DEG && l.1 <= STANDING_DEG {
        Some(false)
    } else {
        None
    }
}

/// [`lifted_leg`]: every node of the lifted leg turns at least this far (degrees)...
pub const LIFTED_DEG: f64 = 25.0;
/// ... and every node of the standing leg at most this far.
pub const STANDING_DEG: f64 = 15.0;

/// Settles the binding: unsure nodes by the pose model on the gestures captured (only those
/// nodes, only among their segments), then every node's strapping from the T-pose and the
/// heading from the walk.
///
/// `common_heading` false: 6-axis sensors (no magnetometer), each node's heading from a zero
/// of its own. No direction can be shared between them, so none is sought: the heading is 0
/// and each node's strapping is what makes its segment face that way in the T-pose (the
/// node's own heading zero goes into its strapping, which holds while its heading drifts
/// little).
#[allow(clippy::too_many_arguments)]
pub fn settle(
    pose_model: &crate::model::Model,
    rec: &Recording,
    a: &Analysis,
    bindings: &[MotionBinding],
    tpose: &crate::features::Capture,
    captures: &[crate::features::Capture],
    body: &flextrack_shared::body::BodyModel,
    common_heading: bool,
) -> Result<Settled, crate::classify::ClassifyError> {
    use crate::classify::{NodeResult, Outcome, classify_with_turns};
    use crate::features::Capture;
    let mut segs: Vec<Segment> = bindings.iter().map(|b| b.segment).collect();
    let mut unsure: Vec<usize> = bindings
        .iter()
        .filter(|b| !b.sure)
        .map(|b| b.node)
        .collect();
    let mut pose_heading = None;
    if sides_only(bindings) {
        let g = flextrack_shared::pose::Gesture::LeftLeg;
        let c = captures
            .iter()
            .find(|c| c.pose == g)
            .ok_or(crate::classify::ClassifyError::Missing(g))?;
        match lifted_leg(bindings, tpose, c) {
            Some(true) => {}
            Some(false) => {
                for (s, b) in segs.iter_mut().zip(bindings) {
                    if b.side_only {
                        *s = s.mirror();
                    }
                }
            }
            None => {
                return Ok(Settled::Repeat {
                    gesture: g,
                    reason: "neither leg was lifted clearly while the other stood: lift the left knee high, stand on the right leg".into(),
                });
            }
        }
        unsure.clear();
    }
    if !unsure.is_empty() {
        let useg: Vec<Segment> = unsure.iter().map(|&i| segs[i]).collect();
        let gestures = crate::model::gestures_for(&useg);
        let sub = |c: &Capture| Capture {
            pose: c.pose,
            world_from_sensor: unsure.iter().map(|&i| c.world_from_sensor[i]).collect(),
            max_deviation_deg: c.max_deviation_deg,
        };
        let sub_captures: Vec<Capture> = captures.iter().map(sub).collect();
        // The turn between the T-pose and each gesture from every node (the unsure ones alone
        // may all move in the gesture, leaving none to tell the turn).
        let mut turns = Vec::with_capacity(gestures.len());
        for g in &gestures {
            let c = captures
                .iter()
                .find(|c| c.pose == *g)
                .ok_or(crate::classify::ClassifyError::Missing(*g))?;
            turns.push(crate::features::compensated_transforms(tpose, c).1);
        }
        match classify_with_turns(
            pose_model,
            &useg,
            &sub(tpose),
            &sub_captures,
            &gestures,
            body,
            Some(&turns),
            common_heading,
        )? {
            Outcome::Repeat {
                gesture, reason, ..
            } => {
                // The pose classifier numbers the nodes it saw; name them as the walk did.
                return Ok(Settled::Repeat { gesture, reason });
            }
            Outcome::Bound { nodes, heading, .. } => {
                for r in nodes {
                    segs[unsure[r.node]] = r.segment;
                }
                // The gestures' heading when they judged most nodes (a walk the model found
                // unfamiliar gives no trustworthy direction either).
                if 2 * unsure.len() >= segs.len() {
                    pose_heading = Some(heading);
                }
            }
        }
    }
    let walk_heading = match pose_heading {
        _ if !common_heading => Some((0.0, 0.0)),
        Some(h) => Some((h, 0.0)),
        None => heading_from_walk(rec, a, &segs, &tpose.world_from_sensor),
    };
    let Some((heading, spread)) = walk_heading else {
        return Ok(Settled::NoHeading(
            "no thigh and shank of one leg were bound, or the knees did not bend: the walk gives no direction".into(),
        ));
    };
    if spread > 20f64.to_radians() {
        return Ok(Settled::NoHeading(format!(
            "the legs disagree by {:.0} deg about which way the subject faces in the T-pose: stand still, facing ahead, feet together",
            spread.to_degrees()
        )));
    }
    let undo = flextrack_shared::math::yaw_rotation(-heading);
    let nodes = segs
        .iter()
        .enumerate()
        .map(|(i, s)| NodeResult {
            node: i,
            segment: *s,
            margin: bindings[i].margin,
            limited_by: None,
            segment_from_sensor: undo * tpose.world_from_sensor[i],
            alpha: heading,
        })
        .collect();
    Ok(Settled::Bound {
        nodes,
        heading,
        from_motion: bindings.iter().map(|b| b.sure).collect(),
    })
}
