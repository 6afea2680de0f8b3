//! Several actors with the poses (issue 30): the actors take the poses one after another while
//! the others stand still, arms down; each actor turns on the spot to face the other way before
//! their T-pose, so that every node they wear turns (the poses alone hardly turn the pelvis:
//! 1-7 deg in the lab), and an actor's nodes are the ones that turned between the still
//! capture before and their T-pose. The rule leaves a wide gap between the two (a half turn
//! turns every node of the actor by well over 90 deg, standing still a few) and refuses anything
//! inside it rather than guess.

use crate::features::Capture;

/// A node that turned at least this much between two of an actor's captures moved with them,
/// degrees (a quarter turn passes; the lab's smallest turn of a posing actor's node is measured
/// by `flextrack-calib-lab evaluate-actors --poses`).
pub const POSING_DEG: f64 = 60.0;

/// A node that turned at most this much between any two of an actor's captures stood still,
/// degrees (a standing person's hands drift by a few).
pub const STILL_DEG: f64 = 20.0;

/// How far each node turned over a set of captures: the largest angle between its orientations
/// in any two of them, degrees (node order of the captures).
pub fn turned_deg(captures: &[&Capture]) -> Vec<f64> {
    let n = captures.first().map_or(0, |c| c.world_from_sensor.len());
    (0..n)
        .map(|i| {
            let mut most = 0.0f64;
            for (a, ca) in captures.iter().enumerate() {
                for cb in &captures[a + 1..] {
                    if let (Some(qa), Some(qb)) =
                        (ca.world_from_sensor.get(i), cb.world_from_sensor.get(i))
                    {
                        most = most.max(qa.angle_to(qb).to_degrees());
                    }
                }
            }
            most
        })
        .collect()
}

/// Why an actor's nodes could not be told from their poses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PosingError {
    #[error(
        "{moved} nodes turned with the actor, who wears {wears} (--segments): {}",
        if moved > wears { "somebody else turned too (the others stand still while one actor takes the poses), or the actor wears more nodes than declared" } else { "a node did not turn with them (is it worn by this actor? did they turn to face the other way?)" }
    )]
    Count { moved: usize, wears: usize },
    #[error(
        "node #{node} turned {turned_deg:.0} deg: neither with the actor (>= {POSING_DEG:.0}) nor still (<= {STILL_DEG:.0}); the others must stand still while one actor turns and takes the poses"
    )]
    Unclear { node: usize, turned_deg: f64 },
}

/// The nodes (of `candidates`, indices into the captures) that moved with one actor's poses:
/// exactly `wears` of them turned at least [`POSING_DEG`] and every other candidate at most
/// [`STILL_DEG`], or nothing is decided. `captures`: the actor's T-pose and gestures.
pub fn posing_nodes(
    candidates: &[usize],
    captures: &[&Capture],
    wears: usize,
) -> Result<Vec<usize>, PosingError> {
    let turned = turned_deg(captures);
    let mut moved = Vec::new();
    for &i in candidates {
        let t = turned.get(i).copied().unwrap_or(0.0);
        if t >= POSING_DEG {
            moved.push(i);
        } else if t > STILL_DEG {
            return Err(PosingError::Unclear {
                node: i,
                turned_deg: t,
            });
        }
    }
    if moved.len() != wears {
        return Err(PosingError::Count {
            moved: moved.len(),
            wears,
        });
    }
    Ok(moved)
}

#[cfg(test)]
mod tests {
    use super::*;
    use flextrack_shared::math::Rotation;
    use flextrack_shared::pose::Gesture;
    use nalgebra::Vector3;

    fn capture(pose: Gesture, turns_deg: &[f64]) -> Capture {
        Capture {
            pose,
            world_from_sensor: turns_deg
                .iter()
                .map(|d| Rotation::from_scaled_axis(Vector3::new(d.to_radians(), 0.0, 0.0)))
                .collect(),
            max_deviation_deg: 0.5,
        }
    }

    #[test]
    fn the_nodes_that_moved_with_the_poses_are_the_actors() {
        let t = capture(Gesture::TPose, &[0.0, 0.0, 0.0, 0.0]);
        let g = capture(Gesture::LeftLegReach, &[160.0, 2.0, 95.0, -3.0]);
        assert_eq!(posing_nodes(&[0, 1, 2, 3], &[&t, &g], 2), Ok(vec![0, 2]));
        // Only the candidates count: nodes of an actor already bound may move.
        assert_eq!(posing_nodes(&[1, 2, 3], &[&t, &g], 1), Ok(vec![2]));
    }

    #[test]
    fn a_node_between_still_and_posing_or_a_wrong_count_decides_nothing() {
        let t = capture(Gesture::TPose, &[0.0, 0.0, 0.0]);
        let g = capture(Gesture::LeftLegReach, &[160.0, 32.0, 95.0]);
        match posing_nodes(&[0, 1, 2], &[&t, &g], 2) {
            Err(PosingError::Unclear {
                node: 1,
                turned_deg,
            }) => {
                assert!((turned_deg - 32.0).abs() < 1e-6)
            }
            other => panic!("{other:?}"),
        }
        let g = capture(Gesture::LeftLegReach, &[160.0, 140.0, 95.0]);
        assert_eq!(
            posing_nodes(&[0, 1, 2], &[&t, &g], 2),
            Err(PosingError::Count { moved: 3, wears: 2 })
        );
        let msg = PosingError::Count { moved: 3, wears: 2 }.to_string();
        assert!(msg.contains("somebody else turned too"), "{msg}");
    }
}
