//! Signal helpers of the walk analysis: body rates, moving averages, correlation, spectral
//! power at the gait's frequency, high-pass filters.

use super::*;
use flextrack_shared::math::{Rotation, rotation_vector};
use nalgebra::Vector3;

/// World-frame angular velocity of every node at every tick (rad/s), with the rotation that all
/// nodes share about the vertical (the subject turning) taken out.
pub fn body_rates(rec: &Recording) -> Vec<Vec<Vector3<f64>>> {
    let n = rec.ticks();
    let mut rates: Vec<Vec<Vector3<f64>>> = rec
        .world_from_sensor
        .iter()
        .map(|q| {
            (0..n.saturating_sub(1))
                .map(|t| rotation_vector(&(q[t + 1] * q[t].inverse())) * rec.rate_hz)
                .collect()
        })
        .collect();
    let m = n.saturating_sub(1);
    if rates.is_empty() || m == 0 {
        return rates;
    }
    // The shared turn: median yaw rate over nodes, smoothed over 0.6 s.
    let mut turn: Vec<f64> = (0..m)
        .map(|t| {
            let mut z: Vec<f64> = rates.iter().map(|r| r[t].z).collect();
            z.sort_by(f64::total_cmp);
            z[z.len() / 2]
        })
        .collect();
    let half = ((0.3 * rec.rate_hz) as usize).max(1);
    turn = moving_average(&turn, half);
    for r in &mut rates {
        for (w, c) in r.iter_mut().zip(&turn) {
            w.z -= c;
        }
    }
    rates
}

/// `0, x0, x0 + x1, ...`: the sum of any run is a difference of two.
fn prefix_sums(x: &[f64]) -> Vec<f64> {
    let mut prefix = Vec::with_capacity(x.len() + 1);
    prefix.push(0.0);
    for v in x {
        prefix.push(prefix.last().copied().unwrap_or(0.0) + v);
    }
    prefix
}

/// Centred moving average over `2 half + 1` samples (shorter at the ends).
pub fn moving_average(x: &[f64], half: usize) -> Vec<f64> {
    let prefix = prefix_sums(x);
    (0..x.len())
        .map(|i| {
            let a = i.saturating_sub(half);
            let b = (i + half + 1).min(x.len());
            (prefix[b] - prefix[a]) / (b - a) as f64
        })
        .collect()
}

/// Mean over `i - half ..= i + half` by the trapezoid rule (the ends weigh half): what a
/// difference over that span gives of a rate's derivative. Shorter at the ends.
pub(crate) fn trapezoid_average(x: &[f64], half: usize) -> Vec<f64> {
    let prefix = prefix_sums(x);
    (0..x.len())
        .map(|i| {
            let (a, b) = (i.saturating_sub(half), (i + half).min(x.len() - 1));
            if a == b {
                return x[i];
            }
            (prefix[b + 1] - prefix[a] - 0.5 * (x[a] + x[b])) / (b - a) as f64
        })
        .collect()
}

/// Root mean square.
pub fn rms(x: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for v in x {
        s += v * v;
        n += 1;
    }
    if n == 0 { 0.0 } else { (s / n as f64).sqrt() }
}

/// Pearson correlation of two equally long series (0 when either is constant).
pub fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    if n < 2 {
        return 0.0;
    }
    let ma = a[..n].iter().sum::<f64>() / n as f64;
    let mb = b[..n].iter().sum::<f64>() / n as f64;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for k in 0..n {
        let (x, y) = (a[k] - ma, b[k] - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    if saa < 1e-18 || sbb < 1e-18 {
        0.0
    } else {
        sab / (saa * sbb).sqrt()
    }
}

/// RMS angle (radians) of node `j`'s orientation relative to node `i`'s, from its mean: how
/// much the two move against each other, whatever their strapping.
pub fn relative_motion(a: &[Rotation], b: &[Rotation]) -> f64 {
    let rel: Vec<Rotation> = a.iter().zip(b).map(|(x, y)| x.inverse() * y).collect();
    let mean = crate::features::mean_rotation(&rel);
    rms(rel.iter().map(|r| r.angle_to(&mean)))
}

/// RMS angle (radians) of a node's vertical, seen from the node, from its mean direction: how
/// far the segment tilts about.
pub fn tilt_spread(q: &[Rotation]) -> f64 {
    let ups: Vec<Vector3<f64>> = q.iter().map(|r| r.inverse() * Vector3::z()).collect();
    let mean = ups.iter().sum::<Vector3<f64>>();
    if mean.norm() < 1e-9 {
        return std::f64::consts::FRAC_PI_2;
    }
    let mean = mean.normalize();
    rms(ups.iter().map(|u| u.dot(&mean).clamp(-1.0, 1.0).acos()))
}

/// Rate ticks per second are the recording's; the rate at tick `k` is from `k` to `k + 2h`.
pub(crate) fn rates_with_baseline(rec: &Recording, h: usize) -> Vec<Vec<Vector3<f64>>> {
    let n = rec.ticks();
    let dt = 2.0 * h as f64 / rec.rate_hz;
    rec.world_from_sensor
        .iter()
        .map(|q| {
            (0..n.saturating_sub(2 * h))
                .map(|t| rotation_vector(&(q[t + 2 * h] * q[t].inverse())) / dt)
                .collect()
        })
        .collect()
}

pub(crate) fn goertzel_power(x: &[f64], rate_hz: f64, f: f64) -> f64 {
    let (mut re, mut im) = (0.0, 0.0);
    for (k, v) in x.iter().enumerate() {
        let ph = std::f64::consts::TAU * f * k as f64 / rate_hz;
        re += v * ph.cos();
        im -= v * ph.sin();
    }
    (re * re + im * im) / (x.len().max(1) as f64).powi(2)
}

pub(crate) fn phasor(x: &[f64], rate_hz: f64, f: f64) -> (f64, f64) {
    let (mut re, mut im) = (0.0, 0.0);
    for (k, v) in x.iter().enumerate() {
        let ph = std::f64::consts::TAU * f * k as f64 / rate_hz;
        re += v * ph.cos();
        im -= v * ph.sin();
    }
    (re, im)
}

pub(crate) fn high_pass(x: &[f64], half: usize) -> Vec<f64> {
    let m = moving_average(x, half);
    x.iter().zip(m).map(|(a, b)| a - b).collect()
}

/// Runs `filter` over every entry of a series of matrices, entry by entry.
pub(crate) fn filter_entries(
    m: &mut [nalgebra::Matrix3<f64>],
    filter: impl Fn(&[f64]) -> Vec<f64>,
) {
    for r in 0..3 {
        for c in 0..3 {
            let col: Vec<f64> = m.iter().map(|x| x[(r, c)]).collect();
            for (x, v) in m.iter_mut().zip(filter(&col)) {
                x[(r, c)] = v;
            }
        }
    }
}

pub(crate) fn skew(v: &Vector3<f64>) -> nalgebra::Matrix3<f64> {
    nalgebra::Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}
