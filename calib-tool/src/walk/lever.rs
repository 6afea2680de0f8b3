//! Where nodes sit: lever arms between two nodes on one rigid segment chain, from their
//! accelerations (frame 0x51) and rates.

use super::*;
use flextrack_shared::math::GRAVITY;
use nalgebra::Vector3;

/// Where node `j` sits from node `i` (metres, means over the walk), from [`lever_arms`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeverArm {
    /// Above (vertical, up positive).
    pub up: f64,
    /// Apart horizontally.
    pub apart: f64,
    /// Along [`Analysis::lateral`] (as that axis points: [`lateral_sign`] tells to which side).
    pub across: f64,
    /// Standard error of the lever arm, per axis (metres).
    pub se: f64,
}

/// Where every node sits relative to every other, from their accelerations: for two points of
/// one rigid body, turning at ω and ω̇, `a_j - a_i = (ω̇× + ω×ω×) r` with `r` from `i` to `j`
/// fixed in `i`'s frame. The least-squares `r` (in `i`'s frame, ω of node `i`), carried into
/// the world at every tick, gives how far `j` sits above `i`, how far apart they are
/// horizontally and along the lateral axis: `out[i][j]`. None of it depends on the strapping
/// or the heading. Segments that are not rigidly joined give a blur of their offsets, which is
/// still what that pair of segments looks like in a walk. `None` without accelerations.
/// `world_rates` are the nodes' rates (rad/s, world, turn included) at the rate ticks of
/// [`rates_with_baseline`] with half baseline `h`; `acc_world` and `lateral` as in
/// [`Analysis`].
pub fn lever_arms(
    rec: &Recording,
    world_rates: &[Vec<Vector3<f64>>],
    acc_world: &[Vec<Vector3<f64>>],
    h: usize,
    lateral: &[Vector3<f64>],
) -> Vec<Vec<Option<LeverArm>>> {
    use nalgebra::Matrix3;
    let nodes = world_rates.len();
    let mut out = vec![vec![None; nodes]; nodes];
    let m = world_rates.first().map_or(0, Vec::len);
    if acc_world.len() != nodes || acc_world.iter().any(|a| a.len() < m) || lateral.len() < m {
        return out;
    }
    let rate = rec.rate_hz;
    // ω̇ over ±0.05 s, then everything low-passed alike (0.1 s): noise in the regressor would
    // bias the fit towards zero.
    let d = ((0.05 * rate).round() as usize).max(1);
    let half = ((0.05 * rate).round() as usize).max(1);
    if m <= 2 * (d + half) + 50 || rec.ticks() < m + h {
        return out;
    }
    // The difference that gives ω̇ is the mean of ω̇ over its ±d (trapezoid rule, on the
    // ticks): everything else is averaged over the same span first, or the fit would read the
    // difference's damping of fast sway as a longer arm. Then all alike over ±half.
    let smooth = |x: &[f64]| moving_average(&trapezoid_average(x, d), half);
    let smooth3 = |v: &[Vector3<f64>]| -> Vec<Vector3<f64>> {
        let c: Vec<Vec<f64>> = (0..3)
            .map(|a| smooth(&v.iter().map(|x| x[a]).collect::<Vec<_>>()))
            .collect();
        (0..v.len())
            .map(|k| Vector3::new(c[0][k], c[1][k], c[2][k]))
            .collect()
    };
    let q = |i: usize, k: usize| rec.world_from_sensor[i][k + h];
    // The ticks every filter has covered in full.
    let span = d + half;
    // Per node: the regressor at every tick (its own frame), low-passed, and its normal matrix.
    let mut regressors: Vec<Vec<Matrix3<f64>>> = Vec::with_capacity(nodes);
    let mut normal: Vec<Option<Matrix3<f64>>> = Vec::with_capacity(nodes);
    for (i, rates) in world_rates.iter().enumerate() {
        let w: Vec<Vector3<f64>> = rates
            .iter()
            .enumerate()
            .map(|(k, r)| q(i, k).inverse() * r)
            .collect();
        let mut reg: Vec<Matrix3<f64>> = w
            .iter()
            .map(|w| {
                let sw = skew(w);
                sw * sw
            })
            .collect();
        filter_entries(&mut reg, |col| trapezoid_average(col, d));
        for (k, x) in reg.iter_mut().enumerate() {
            let (lo, hi) = (k.saturating_sub(d), (k + d).min(m - 1));
            let alpha = (w[hi] - w[lo]) * rate / (hi - lo).max(1) as f64;
            *x += skew(&alpha);
        }
        filter_entries(&mut reg, |col| moving_average(col, half));
        // Centred: an accelerometer's bias (fixed in its frame, so fixed in `i`'s for a rigid
        // pair) is what the mean of the difference holds, not the lever arm.
        let mean: Matrix3<f64> =
            reg[span..m - span].iter().sum::<Matrix3<f64>>() / (m - 2 * span) as f64;
        for x in &mut reg {
            *x -= mean;
        }
        let a: Matrix3<f64> = reg[span..m - span].iter().map(|x| x.transpose() * x).sum();
        normal.push(a.try_inverse());
        regressors.push(reg);
    }
    for i in 0..nodes {
        let Some(inv) = normal[i] else { continue };
        for j in 0..nodes {
            if i == j {
                continue;
            }
            let diff: Vec<Vector3<f64>> = (0..m)
                .map(|k| q(i, k).inverse() * (acc_world[j][k] - acc_world[i][k]))
                .collect();
            let diff = smooth3(&diff);
            let n = (m - 2 * span) as f64;
            let mean: Vector3<f64> = diff[span..m - span].iter().sum::<Vector3<f64>>() / n;
            let (mut b, mut ss) = (Vector3::zeros(), 0.0);
            for k in span..m - span {
                b += regressors[i][k].transpose() * diff[k];
                ss += (diff[k] - mean).norm_squared();
            }
            let r = inv * b;
            // What the fit leaves, per axis; residuals are correlated over a step or so: one
            // independent sample per 0.25 s.
            let var = ((ss - b.dot(&r)) / (3.0 * n)).max(0.0);
            let eff = (n / (0.25 * rate)).max(2.0);
            let se = (var * inv.trace() / 3.0 * n / eff).sqrt();
            let (mut up, mut apart, mut across) = (0.0, 0.0, 0.0);
            for (k, l) in lateral.iter().take(m).enumerate() {
                let v = q(i, k) * r;
                up += v.z;
                apart += v.xy().norm();
                across += v.dot(l);
            }
            let m = m as f64;
            out[i][j] = Some(LeverArm {
                up: up / m,
                apart: apart / m,
                across: across / m,
                se,
            });
        }
    }
    out
}

/// Every node's acceleration in the world (m/s², gravity removed) at the `m` rate ticks of
/// half baseline `h`; empty unless every node has them.
pub(crate) fn world_accelerations(rec: &Recording, m: usize, h: usize) -> Vec<Vec<Vector3<f64>>> {
    let nodes = rec.nodes();
    if rec.acc_sensor_g.len() != nodes || rec.acc_sensor_g.iter().any(|a| a.len() < m + h) {
        return Vec::new();
    }
    (0..nodes)
        .map(|i| {
            (0..m)
                .map(|k| {
                    rec.world_from_sensor[i][k + h] * rec.acc_sensor_g[i][k + h] * GRAVITY
                        - Vector3::new(0.0, 0.0, GRAVITY)
                })
                .collect()
        })
        .collect()
}
