//! From captured poses to calibration features (paper, section 3.1), with the subject's turn
//! between the T-pose and a gesture compensated.
//!
//! A capture is the mean `world_from_sensor` of every node over a still hold. For each gesture,
//! `Q_T = Q_C ⊗ Q_P*` per node. If the subject turned by ψ about the vertical between the two
//! captures, every node's `Q_T` is multiplied on the left by `Rz(ψ)`; the nodes that did not
//! move in the gesture then show a pure yaw of ψ. The turn is the consensus of the pure-yaw
//! nodes (most of them agree; the few limbs whose gesture is a pure yaw, such as the upper arms
//! in the upper-limb gesture, come in left/right pairs far from it), and `Rz(-ψ)` undoes it.

use flextrack_shared::math::{
    Feature, Rotation, rotation_vector, transform_quaternion, wrap_pi, yaw_rotation,
};
use flextrack_shared::pose::Gesture;

/// The orientations of all nodes in one held pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Capture {
    pub pose: Gesture,
    /// Mean `world_from_sensor` per node, in node order.
    pub world_from_sensor: Vec<Rotation>,
    /// Largest angle (degrees) any node strayed from its mean during the hold.
    pub max_deviation_deg: f64,
}

/// The mean of rotations (sign-aligned quaternion average, fine for a still hold).
pub fn mean_rotation(qs: &[Rotation]) -> Rotation {
    let Some(first) = qs.first() else {
        return Rotation::identity();
    };
    let r = first.quaternion().coords;
    let mut sum = nalgebra::Vector4::zeros();
    for q in qs {
        let c = q.quaternion().coords;
        sum += if c.dot(&r) < 0.0 { -c } else { c };
    }
    Rotation::from_quaternion(nalgebra::Quaternion::from(sum))
}

/// Largest angle (degrees) between the mean and any rotation of a hold.
pub fn max_deviation_deg(qs: &[Rotation], mean: &Rotation) -> f64 {
    qs.iter()
        .map(|q| q.angle_to(mean).to_degrees())
        .fold(0.0, f64::max)
}

/// Radial feature below which a node's `Q_T` counts as a pure yaw (about 14 degrees of tilt:
/// a still limb of a subject is rarely held exactly as in the T-pose).
const PURE_YAW_RADIAL: f64 = 0.06;
/// Width of the window (radians) in which pure-yaw nodes agree on the turn.
const TURN_WINDOW: f64 = 0.30;

/// Tilts (radial feature) up to which nodes are taken as pure yaws when too few agree at
/// [`PURE_YAW_RADIAL`]: a subject's still trunk and standing leg may lean 15-25 degrees between
/// the T-pose and a gesture (joint errors add up from the pelvis), and then the only pure yaws
/// left can be limbs whose gesture is a yaw (the upper arms), which would give a false turn.
const WIDER_PURE_YAW_RADIAL: [f64; 3] = [0.12, 0.25, 0.5];
/// A turn from fewer agreeing nodes than this is only taken when no wider tilt gives more.
const TURN_QUORUM: usize = 3;

/// The subject's turn ψ (radians) between the T-pose and a gesture, from the nodes' transform
/// quaternions: the densest window of pure-yaw nodes, its median. When fewer than
/// [`TURN_QUORUM`] nodes agree, nodes of a little more tilt count too, step by step, until
/// enough agree. Zero when no node is a pure yaw.
pub fn estimate_turn(q_t: &[Rotation]) -> f64 {
    let features: Vec<Feature> = q_t.iter().map(Feature::of_transform).collect();
    let first = densest_yaw_window(&features, PURE_YAW_RADIAL);
    if first.is_some_and(|(n, _)| n >= TURN_QUORUM) {
        return first.map_or(0.0, |b| b.1);
    }
    for radial in WIDER_PURE_YAW_RADIAL {
        if let Some((n, turn)) = densest_yaw_window(&features, radial)
            && n >= TURN_QUORUM
        {
            return turn;
        }
    }
    first.map_or(0.0, |b| b.1)
}

/// Among the nodes tilted less than `max_radial`: the densest window of their yaws, as (nodes
/// in it, its median).
fn densest_yaw_window(features: &[Feature], max_radial: f64) -> Option<(usize, f64)> {
    let yaws: Vec<f64> = features
        .iter()
        .filter(|f| f.radial_sq < max_radial)
        .map(|f| f.rz)
        .collect();
    let mut best: Option<(usize, f64, f64)> = None;
    for &y in &yaws {
        let mut group: Vec<f64> = yaws
            .iter()
            .map(|&o| wrap_pi(o - y))
            .filter(|d| d.abs() <= TURN_WINDOW / 2.0)
            .collect();
        group.sort_by(f64::total_cmp);
        let median = wrap_pi(y + group[group.len() / 2]);
        let spread = group.last().copied().unwrap_or(0.0) - group.first().copied().unwrap_or(0.0);
        // Most nodes wins; among equals the tighter group, then the smaller turn.
        let better = match best {
            None => true,
            Some((n, sp, m)) => {
                group.len() > n
                    || (group.len() == n
                        && (spread < sp - 1e-9
                            || ((spread - sp).abs() <= 1e-9 && median.abs() < m.abs())))
            }
        };
        if better {
            best = Some((group.len(), spread, median));
        }
    }
    best.map(|(n, _, median)| (n, median))
}

/// The transform quaternions of one gesture with the turn taken out, and the turn.
pub fn compensated_transforms(tpose: &Capture, gesture: &Capture) -> (Vec<Rotation>, f64) {
    let q_t: Vec<Rotation> = tpose
        .world_from_sensor
        .iter()
        .zip(&gesture.world_from_sensor)
        .map(|(p, c)| transform_quaternion(p, c))
        .collect();
    let turn = estimate_turn(&q_t);
    let undo = yaw_rotation(-turn);
    (q_t.iter().map(|q| undo * q).collect(), turn)
}

/// The transform quaternions of one gesture with a known turn taken out.
pub fn compensated_with(tpose: &Capture, gesture: &Capture, turn: f64) -> Vec<Rotation> {
    let undo = yaw_rotation(-turn);
    tpose
        .world_from_sensor
        .iter()
        .zip(&gesture.world_from_sensor)
        .map(|(p, c)| undo * transform_quaternion(p, c))
        .collect()
}

/// Every node's feature in one gesture (turn compensated).
pub fn features(tpose: &Capture, gesture: &Capture) -> (Vec<Feature>, f64) {
    let (q_t, turn) = compensated_transforms(tpose, gesture);
    (q_t.iter().map(Feature::of_transform).collect(), turn)
}

/// Horizontal part of a rotation vector.
pub fn horizontal(r: &Rotation) -> [f64; 2] {
    let v = rotation_vector(r);
    [v.x, v.y]
}

#[cfg(test)]
mod tests {
    use super::*;
    use flextrack_shared::pose::rot_x;

    #[test]
    fn a_turn_is_found_and_undone() {
        let still = vec![Rotation::identity(); 8];
        let mut q_t: Vec<Rotation> = still.iter().map(|q| yaw_rotation(0.4) * q).collect();
        // A limb pair with pure yaw, far from the turn, and a tilted head.
        q_t.push(yaw_rotation(0.4 + 1.5));
        q_t.push(yaw_rotation(0.4 - 1.5));
        q_t.push(yaw_rotation(0.4) * rot_x(-40.0));
        assert!((estimate_turn(&q_t) - 0.4).abs() < 1e-9);
        assert_eq!(
            estimate_turn(&[rot_x(30.0)]),
            0.0,
            "nothing pure-yaw: no turn"
        );
    }

    #[test]
    fn a_leaning_trunk_outvotes_a_lone_upper_arm() {
        // The merged gesture under large joint errors: the five still nodes (trunk and standing
        // leg) lean 16-22 deg, so none is a pure yaw at the first threshold; the one upper arm
        // that is would give a turn of 1.65 rad.
        let turn = -0.2;
        let mut q_t: Vec<Rotation> = [16.0, 18.0, 19.0, 20.0, 22.0]
            .iter()
            .enumerate()
            .map(|(k, deg)| yaw_rotation(turn + 0.02 * k as f64) * rot_x(*deg))
            .collect();
        q_t.push(yaw_rotation(turn + 1.65));
        q_t.push(yaw_rotation(turn - 1.6) * rot_x(20.0));
        q_t.push(yaw_rotation(turn) * rot_x(-60.0));
        // (A tilted node's yaw feature is only close to its yaw.)
        let found = estimate_turn(&q_t);
        assert!((found - turn).abs() < 0.1, "{found}");
        // Two pure yaws that agree are not a quorum, but nothing tilted agrees more: kept.
        let pair = [yaw_rotation(0.3), yaw_rotation(0.31), rot_x(70.0)];
        assert!((estimate_turn(&pair) - 0.31).abs() < 1e-9);
    }

    #[test]
    fn mean_of_a_hold() {
        let qs = [rot_x(1.0), rot_x(-1.0), rot_x(0.0)];
        let m = mean_rotation(&qs);
        assert!(m.angle_to(&Rotation::identity()) < 1e-9);
        assert!((max_deviation_deg(&qs, &m) - 1.0).abs() < 1e-9);
    }
}
