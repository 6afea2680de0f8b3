//! Which way the subject walked and which side is left: the lateral sign and the heading from
//! the walk.

use super::*;
use flextrack_shared::body::Segment;
use flextrack_shared::math::Rotation;
use nalgebra::Vector3;

/// +1 when [`Analysis::lateral`] points to the subject's right, -1 when to the left, from the
/// knees: a knee bends one way only, so its angle (thigh swing minus shank swing, about the
/// right-pointing axis) rests near straight and peaks in flexion: its skew is positive. `None`
/// without a bound thigh and shank on one side.
pub fn lateral_sign(a: &Analysis, segs: &[Segment]) -> Option<f64> {
    use Segment::*;
    let node = |s: Segment| segs.iter().position(|x| *x == s);
    let dt = 1.0 / a.rate_hz;
    let mut total = 0.0;
    let mut any = false;
    for (thigh, shank) in [(LeftUpperLeg, LeftLowerLeg), (RightUpperLeg, RightLowerLeg)] {
        if let (Some(t), Some(s)) = (node(thigh), node(shank)) {
            // The knee angle: the integral of the relative sagittal rate, its trend removed
            // (not high-passed: that would bend the shape the skew reads).
            let mut acc = 0.0;
            let k: Vec<f64> = a.sagittal[t]
                .iter()
                .zip(&a.sagittal[s])
                .map(|(x, y)| {
                    acc += (x - y) * dt;
                    acc
                })
                .collect();
            // The knee's slow wander (the integrated difference of two rates drifts, and the
            // window may catch the start or end of the walk) taken off over one stride, so
            // that each stride's shape is what the skew reads.
            let half = ((a.rate_hz / a.stride_hz.max(0.3)) / 2.0).round() as usize;
            let k = detrend(&k);
            let slow = super::moving_average(&k, half.max(1));
            let k: Vec<f64> = k.iter().zip(&slow).map(|(x, m)| x - m).collect();
            total += quantile_skew(&k);
            any = true;
        }
    }
    (any && total.abs() > 0.02).then(|| total.signum())
}

/// The pelvis' word on which leg is which, for a binding with a pelvis and both thighs: the
/// pelvis turns forward on the side of the leg that swings (Inman; the lab's performer does
/// the same): while the right thigh swings forward the pelvis turns to the left. Returns the
/// correlation of the pelvis' yaw rate with the right thigh's forward swing rate less the left
/// thigh's, as bound: clearly positive, the sides as bound; clearly negative, mirrored. Forward
/// comes from the knees ([`lateral_sign`]), which bend the same way on either leg, and the yaw
/// from the shared heading, so nothing here reads the gait's chirality. `None` without a bound
/// pelvis and both thighs, or knees that do not tell forward.
pub fn pelvis_rotation_cue(a: &Analysis, segs: &[Segment]) -> Option<f64> {
    use Segment::*;
    let node = |s: Segment| segs.iter().position(|x| *x == s);
    let (p, l, r) = (node(Pelvis)?, node(LeftUpperLeg)?, node(RightUpperLeg)?);
    let sign = lateral_sign(a, segs)?;
    // About an axis pointing right, a forward swing (the knee going forward and up) is
    // positive.
    let swing: Vec<f64> = a.sagittal[r]
        .iter()
        .zip(&a.sagittal[l])
        .map(|(x, y)| sign * (x - y))
        .collect();
    Some(correlation(&a.yaw[p], &swing))
}

/// Removes the least-squares line.
fn detrend(y: &[f64]) -> Vec<f64> {
    let n = y.len() as f64;
    if y.len() < 2 {
        return y.to_vec();
    }
    let mx = (n - 1.0) / 2.0;
    let my = y.iter().sum::<f64>() / n;
    let sxy: f64 = y
        .iter()
        .enumerate()
        .map(|(i, v)| (i as f64 - mx) * (v - my))
        .sum();
    let sxx: f64 = (0..y.len()).map(|i| (i as f64 - mx).powi(2)).sum();
    let b = sxy / sxx;
    y.iter()
        .enumerate()
        .map(|(i, v)| v - my - b * (i as f64 - mx))
        .collect()
}

/// Quantile skewness ((p90 - p50) - (p50 - p10)) / (p90 - p10): positive when the long tail is
/// on the high side, whatever the outliers.
fn quantile_skew(x: &[f64]) -> f64 {
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    if v.len() < 10 {
        return 0.0;
    }
    let q = |p: f64| v[((v.len() - 1) as f64 * p) as usize];
    let (lo, mid, hi) = (q(0.1), q(0.5), q(0.9));
    if hi - lo < 1e-12 {
        return 0.0;
    }
    ((hi - mid) - (mid - lo)) / (hi - lo)
}

/// The subject's heading in a still T-pose (radians, counter-clockwise from north) from the walk
/// and the T-pose: each bound leg node's lateral (knee or ankle) axis, as the node saw it while
/// walking, is the segment's x axis, which in the T-pose points to the subject's right.
/// Returns the heading and the spread (radians, RMS) of the nodes' estimates.
pub fn heading_from_walk(
    rec: &Recording,
    a: &Analysis,
    segs: &[Segment],
    tpose_world_from_sensor: &[Rotation],
) -> Option<(f64, f64)> {
    use Segment::*;
    let sign = lateral_sign(a, segs)?;
    let h = a.half_baseline;
    let mut est = Vec::new();
    for (i, s) in segs.iter().enumerate() {
        if !matches!(
            s,
            LeftUpperLeg | LeftLowerLeg | LeftFoot | RightUpperLeg | RightLowerLeg | RightFoot
        ) {
            continue;
        }
        let mut v = Vector3::zeros();
        for (k, lat) in a.lateral.iter().enumerate() {
            let q = rec.world_from_sensor[i].get(k + h)?;
            // Weighted by how much the node swings about the axis then.
            let w = if k + 1 < a.swing[i].len() {
                (a.swing[i][k + 1] - a.swing[i][k]).abs()
            } else {
                0.0
            };
            v += q.inverse() * (lat * sign) * w;
        }
        if v.norm() < 1e-9 {
            continue;
        }
        let right = tpose_world_from_sensor.get(i)? * v.normalize();
        est.push(right.y.atan2(right.x));
    }
    if est.is_empty() {
        return None;
    }
    let (sx, sy) = est
        .iter()
        .fold((0.0, 0.0), |(x, y), e| (x + e.cos(), y + e.sin()));
    let mean = sy.atan2(sx);

    let spread = rms(est.iter().map(|e| {
        let d = e - mean;
        (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
    }));
    Some((mean, spread))
}
