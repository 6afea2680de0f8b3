#![allow(clippy::unwrap_used, clippy::expect_used)]
use super::*;
use flextrack_shared::body::Segment;
use flextrack_shared::math::GRAVITY;

/// A rigid trunk swaying about all three axes while it travels, with node 1 `offset` from
/// node 0 (body frame: x right, y forward, z up); the nodes strapped on at odd angles, node
/// 1's accelerometer biased by `bias` (g, its own frame).
fn rigid_pair(offset: Vector3<f64>, bias: Vector3<f64>) -> (Recording, Vec<Vec<Vector3<f64>>>) {
    let rate = 100.0;
    let body = |t: f64| {
        Rotation::from_euler_angles(
            0.08 * (std::f64::consts::TAU * 1.8 * t).sin(),
            0.05 * (std::f64::consts::TAU * 0.9 * t + 0.4).sin(),
            0.6 * t + 0.2 * (std::f64::consts::TAU * 0.9 * t).sin(),
        )
    };
    let root = |t: f64| Vector3::new(0.8 * t, 0.1 * t.sin(), 0.03 * (11.3 * t).sin());
    let straps = [
        Rotation::from_euler_angles(0.3, -1.2, 2.0),
        Rotation::from_euler_angles(-2.2, 0.5, 0.9),
    ];
    let offsets = [Vector3::zeros(), offset];
    let n = 1200;
    let mut q = vec![Vec::new(), Vec::new()];
    let mut acc = vec![Vec::new(), Vec::new()];
    for k in 0..n {
        let t = k as f64 / rate;
        for i in 0..2 {
            let pos = |t: f64| root(t) + body(t) * offsets[i];
            let dt = 1e-3;
            let a = (pos(t + dt) - 2.0 * pos(t) + pos(t - dt)) / (dt * dt);
            let r = body(t) * straps[i];
            q[i].push(r);
            let b = if i == 1 { bias } else { Vector3::zeros() };
            acc[i].push(r.inverse() * (a + Vector3::new(0.0, 0.0, GRAVITY)) / GRAVITY + b);
        }
    }
    let rec = Recording {
        rate_hz: rate,
        world_from_sensor: q,
        acc_sensor_g: acc,
    };
    let h = 2;
    let m = rates_with_baseline(&rec, h)[0].len();
    let acc_world = world_accelerations(&rec, m, h);
    (rec, acc_world)
}

#[test]
fn lever_arms_find_where_a_node_sits_whatever_the_strapping_and_bias() {
    for (offset, bias) in [
        (Vector3::new(0.0, 0.05, 0.32), Vector3::zeros()),
        (
            Vector3::new(0.15, -0.04, 0.12),
            Vector3::new(0.03, -0.02, 0.04),
        ),
    ] {
        let (rec, acc_world) = rigid_pair(offset, bias);
        let h = 2;
        let rates = rates_with_baseline(&rec, h);
        let m = rates[0].len();
        // The lateral axis: the body's x, as it turns.
        let lateral: Vec<Vector3<f64>> = (0..m)
            .map(|k| {
                let mut x = rec.world_from_sensor[0][k + h]
                    * Rotation::from_euler_angles(0.3, -1.2, 2.0).inverse()
                    * Vector3::x();
                x.z = 0.0;
                x.normalize()
            })
            .collect();
        let arms = lever_arms(&rec, &rates, &acc_world, h, &lateral);
        let (ij, ji) = (arms[0][1].unwrap(), arms[1][0].unwrap());
        assert!((ij.up - offset.z).abs() < 0.01, "{ij:?} for {offset}");
        assert!((ji.up + offset.z).abs() < 0.01, "{ji:?} for {offset}");
        assert!(
            (ij.apart - offset.xy().norm()).abs() < 0.015,
            "{ij:?} for {offset}"
        );
        assert!((ij.across - offset.x).abs() < 0.015, "{ij:?} for {offset}");
        assert!(ij.se < 0.01, "{ij:?}");
    }
}

#[test]
fn without_accelerations_there_are_no_lever_arms() {
    let (rec, _) = rigid_pair(Vector3::new(0.0, 0.0, 0.3), Vector3::zeros());
    let rates = rates_with_baseline(&rec, 2);
    let lateral = vec![Vector3::x(); rates[0].len()];
    let arms = lever_arms(&rec, &rates, &[], 2, &lateral);
    assert!(arms.iter().flatten().all(Option::is_none));
}

#[test]
fn pairs_count_in_full_for_neighbours_and_the_trunk() {
    use Segment::*;
    assert!(full_pair(LeftForearm, LeftHand));
    assert!(full_pair(LeftHand, LeftForearm));
    assert!(full_pair(Head, RightShoulder));
    assert!(full_pair(Pelvis, LeftUpperLeg));
    assert!(!full_pair(LeftHand, Pelvis));
    assert!(!full_pair(LeftForearm, RightForearm));
    assert!(!full_pair(Head, LeftUpperArm));
}
