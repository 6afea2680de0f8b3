//! Binding from natural motion: which node is on which segment, from a short walk.
//!
//! Everything here is computed from quantities that do not depend on how a node is strapped on
//! or which way the subject faces:
//! - a node's angular velocity in the world frame (ENU) is its segment's, whatever the
//!   strapping: `ω_world = R_world_from_sensor · ω_sensor` and the strap is rigid;
//! - the subject's heading turns it about the vertical only, so the vertical component (the yaw
//!   rate) and horizontal magnitudes are heading-free;
//! - the angle of one node's orientation relative to another's, measured from its mean, is the
//!   same for any strapping of either (`S_j⁻¹ X̄⁻¹ X(t) S_j` has the angle of `X̄⁻¹ X(t)`).

use flextrack_shared::math::{Rotation, rotation_vector};
use nalgebra::Vector3;

/// Orientations of every node, resampled on one clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub rate_hz: f64,
    /// `world_from_sensor` of every node (wire order w, x, y, z; world ENU), one per tick, all
    /// of the same length.
    pub world_from_sensor: Vec<Vec<Rotation>>,
    /// Specific force of every node in its own frame (g, as frame 0x51 gives it), one per
    /// tick like `world_from_sensor`; empty when the nodes send no acceleration.
    pub acc_sensor_g: Vec<Vec<Vector3<f64>>>,
}

impl Recording {
    pub fn nodes(&self) -> usize {
        self.world_from_sensor.len()
    }

    pub fn ticks(&self) -> usize {
        self.world_from_sensor
            .iter()
            .map(Vec::len)
            .min()
            .unwrap_or(0)
    }

    pub fn duration_s(&self) -> f64 {
        self.ticks() as f64 / self.rate_hz
    }
}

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
fn trapezoid_average(x: &[f64], half: usize) -> Vec<f64> {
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

use flextrack_shared::body::{SEGMENT_COUNT, Segment};
use serde::{Deserialize, Serialize};

use flextrack_shared::math::GRAVITY;

/// Per-node features (see [`Analysis`]).
pub const UNARY: usize = 7;
/// Per-pair features (see [`Analysis`]).
pub const PAIR: usize = 5;

/// What the binding reads from a walk.
///
/// Per node (`unary`):
/// 0. ln RMS sagittal rate (deg/s): rotation about the body's lateral axis;
/// 1. ln RMS roll rate (about the walking direction);
/// 2. ln RMS yaw rate (about the vertical, the shared turn removed);
/// 3. ln RMS tilt (the vertical seen from the node, degrees from its mean);
/// 4. correlation of the sagittal swing angle with the roll rate: the one feature that changes
///    sign between the left and the right limb (a mirror image keeps sagittal rotations and
///    reverses roll and yaw), and needs no sign for the lateral axis (flipping it flips both);
/// 5. ln of the power of the node's speed at twice the stride frequency over that at the stride
///    frequency (arms swing through their fastest twice per stride, legs once);
/// 6. ln of the node's sagittal RMS over the largest of all nodes.
///
/// Per pair (`pair[i][j]`, from node `i` to node `j`):
/// 0. ln RMS relative rotation (degrees, from its mean): neighbours move little against
///    each other;
/// 1. cosine of the phase difference of their sagittal swings at the stride frequency;
/// 2. correlation of their speeds;
/// 3. how far `j` sits above `i` (metres, mean), from the lever arm between them
///    ([`lever_arms`]): `pair[j][i][3] = -pair[i][j][3]`, the one feature with a direction;
/// 4. their horizontal distance (metres, mean), from the same lever arm.
///
/// Features 3 and 4 need accelerations: without them they are NaN, and the model leaves them
/// out ([`Dist::log_likelihood`] skips what is not finite).
#[derive(Debug, Clone, PartialEq)]
pub struct Analysis {
    pub stride_hz: f64,
    pub unary: Vec<[f64; UNARY]>,
    pub pair: Vec<Vec<[f64; PAIR]>>,
    /// RMS angular rate of every node (deg/s), the shared turn removed.
    pub rate_dps: Vec<f64>,
    /// The body's lateral axis (a unit horizontal vector, right or left: sign by continuity)
    /// at every rate tick, and how strongly the limbs swing about it then.
    pub lateral: Vec<Vector3<f64>>,
    /// Sagittal swing angle (high-passed, radians) of every node at every rate tick, about
    /// [`Analysis::lateral`].
    pub swing: Vec<Vec<f64>>,
    /// Sagittal rate (rad/s, about [`Analysis::lateral`]) of every node at every rate tick.
    pub sagittal: Vec<Vec<f64>>,
    /// Recording ticks per second.
    pub rate_hz: f64,
    /// Where every node sits from every other ([`lever_arms`]); all `None` without
    /// accelerations.
    pub lever: Vec<Vec<Option<LeverArm>>>,
    /// Ticks of the recording the rates span (`rate tick k` is between ticks `k` and `k + 2h`).
    pub half_baseline: usize,
}

/// Why a recording cannot be analysed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    #[error("the recording is {0:.1} s long; at least 6 s of walking are needed")]
    TooShort(f64),
    #[error(
        "no walking in the recording (the fastest node turned {0:.0} deg/s on average): walk for 10-20 s, arms swinging, with a few turns"
    )]
    NoWalking(f64),
}

/// Rate ticks per second are the recording's; the rate at tick `k` is from `k` to `k + 2h`.
fn rates_with_baseline(rec: &Recording, h: usize) -> Vec<Vec<Vector3<f64>>> {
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

fn goertzel_power(x: &[f64], rate_hz: f64, f: f64) -> f64 {
    let (mut re, mut im) = (0.0, 0.0);
    for (k, v) in x.iter().enumerate() {
        let ph = std::f64::consts::TAU * f * k as f64 / rate_hz;
        re += v * ph.cos();
        im -= v * ph.sin();
    }
    (re * re + im * im) / (x.len().max(1) as f64).powi(2)
}

fn phasor(x: &[f64], rate_hz: f64, f: f64) -> (f64, f64) {
    let (mut re, mut im) = (0.0, 0.0);
    for (k, v) in x.iter().enumerate() {
        let ph = std::f64::consts::TAU * f * k as f64 / rate_hz;
        re += v * ph.cos();
        im -= v * ph.sin();
    }
    (re, im)
}

fn high_pass(x: &[f64], half: usize) -> Vec<f64> {
    let m = moving_average(x, half);
    x.iter().zip(m).map(|(a, b)| a - b).collect()
}

/// Runs `filter` over every entry of a series of matrices, entry by entry.
fn filter_entries(m: &mut [nalgebra::Matrix3<f64>], filter: impl Fn(&[f64]) -> Vec<f64>) {
    for r in 0..3 {
        for c in 0..3 {
            let col: Vec<f64> = m.iter().map(|x| x[(r, c)]).collect();
            for (x, v) in m.iter_mut().zip(filter(&col)) {
                x[(r, c)] = v;
            }
        }
    }
}

fn skew(v: &Vector3<f64>) -> nalgebra::Matrix3<f64> {
    nalgebra::Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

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
fn world_accelerations(rec: &Recording, m: usize, h: usize) -> Vec<Vec<Vector3<f64>>> {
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

/// Reads the features of a walk.
pub fn analyse(rec: &Recording) -> Result<Analysis, MotionError> {
    let rate = rec.rate_hz;
    if rec.duration_s() < 6.0 {
        return Err(MotionError::TooShort(rec.duration_s()));
    }
    let h = ((0.02 * rate).round() as usize).max(1);
    let mut rates = rates_with_baseline(rec, h);
    let m = rates.first().map_or(0, Vec::len);
    let nodes = rates.len();
    let acc_world = world_accelerations(rec, m, h);
    // The shared turn (median yaw rate, smoothed) out.
    let turn: Vec<f64> = (0..m)
        .map(|t| {
            let mut z: Vec<f64> = rates.iter().map(|r| r[t].z).collect();
            z.sort_by(f64::total_cmp);
            z[z.len() / 2]
        })
        .collect();
    let turn = moving_average(&turn, ((0.3 * rate) as usize).max(1));
    let world_rates = rates.clone();
    for r in &mut rates {
        for (w, c) in r.iter_mut().zip(&turn) {
            w.z -= c;
        }
    }
    let rate_dps: Vec<f64> = rates
        .iter()
        .map(|r| rms(r.iter().map(|w| w.norm())).to_degrees())
        .collect();
    let fastest = rate_dps.iter().copied().fold(0.0, f64::max);
    if fastest < 25.0 {
        return Err(MotionError::NoWalking(fastest));
    }
    // The lateral axis: the main axis of all nodes' horizontal rates over a second around each
    // tick, its sign kept by continuity (held where nothing swings).
    let (mut cxx, mut cyy, mut cxy) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
    for r in &rates {
        for t in 0..m {
            cxx[t] += r[t].x * r[t].x;
            cyy[t] += r[t].y * r[t].y;
            cxy[t] += r[t].x * r[t].y;
        }
    }
    let win = ((0.5 * rate) as usize).max(1);
    let (cxx, cyy, cxy) = (
        moving_average(&cxx, win),
        moving_average(&cyy, win),
        moving_average(&cxy, win),
    );
    let mut lateral = Vec::with_capacity(m);
    let mut prev: Option<Vector3<f64>> = None;
    for t in 0..m {
        let a = 0.5 * (2.0 * cxy[t]).atan2(cxx[t] - cyy[t]);
        let mut v = Vector3::new(a.cos(), a.sin(), 0.0);
        let strength = cxx[t] + cyy[t];
        let aniso =
            ((cxx[t] - cyy[t]).powi(2) + 4.0 * cxy[t] * cxy[t]).sqrt() / strength.max(1e-12);
        match prev {
            Some(p) if aniso < 0.3 => v = p,
            Some(p) if v.dot(&p) < 0.0 => v = -v,
            _ => {}
        }
        prev = Some(v);
        lateral.push(v);
    }
    let lever = lever_arms(rec, &world_rates, &acc_world, h, &lateral);
    drop(world_rates);
    // Swing, roll and yaw of every node.
    let dt = 1.0 / rate;
    let hp = ((1.0 * rate) as usize).max(1);
    let mut swing = Vec::with_capacity(nodes);
    let mut roll = Vec::with_capacity(nodes);
    let mut sag = Vec::with_capacity(nodes);
    let mut speed = Vec::with_capacity(nodes);
    for r in &rates {
        let s: Vec<f64> = r.iter().zip(&lateral).map(|(w, l)| w.dot(l)).collect();
        let ro: Vec<f64> = r
            .iter()
            .zip(&lateral)
            .map(|(w, l)| w.dot(&Vector3::z().cross(l)))
            .collect();
        let mut acc = 0.0;
        let theta: Vec<f64> = s
            .iter()
            .map(|v| {
                acc += v * dt;
                acc
            })
            .collect();
        swing.push(high_pass(&theta, hp));
        roll.push(ro);
        sag.push(s);
        speed.push(r.iter().map(|w| w.norm()).collect::<Vec<f64>>());
    }
    // Stride frequency: where the summed swing power peaks, 0.5-1.5 Hz.
    let mut stride_hz = 0.9;
    let mut best = -1.0;
    let mut f = 0.5;
    while f <= 1.5 {
        let p: f64 = swing.iter().map(|x| goertzel_power(x, rate, f)).sum();
        if p > best {
            best = p;
            stride_hz = f;
        }
        f += 0.01;
    }
    let sag_rms: Vec<f64> = sag
        .iter()
        .map(|s| rms(s.iter().copied()).to_degrees())
        .collect();
    let max_sag = sag_rms.iter().copied().fold(1e-9, f64::max);
    let phasors: Vec<(f64, f64)> = swing.iter().map(|x| phasor(x, rate, stride_hz)).collect();
    let unary: Vec<[f64; UNARY]> = (0..nodes)
        .map(|i| {
            let q = &rec.world_from_sensor[i];
            let sp = &speed[i];
            let mean_sp = sp.iter().sum::<f64>() / sp.len().max(1) as f64;
            let sp0: Vec<f64> = sp.iter().map(|v| v - mean_sp).collect();
            let p1 = goertzel_power(&sp0, rate, stride_hz);
            let p2 = goertzel_power(&sp0, rate, 2.0 * stride_hz);
            [
                (sag_rms[i] + 1.0).ln(),
                (rms(roll[i].iter().copied()).to_degrees() + 1.0).ln(),
                (rms(rates[i].iter().map(|w| w.z)).to_degrees() + 1.0).ln(),
                (tilt_spread(q).to_degrees() + 0.5).ln(),
                correlation(&swing[i], &roll[i]),
                ((p2 + 1e-6) / (p1 + 1e-6)).ln(),
                ((sag_rms[i] + 0.5) / max_sag).ln(),
            ]
        })
        .collect();
    let mut pair = vec![vec![[0.0; PAIR]; nodes]; nodes];
    for i in 0..nodes {
        for j in i + 1..nodes {
            let rel = relative_motion(&rec.world_from_sensor[i], &rec.world_from_sensor[j]);
            let (a, b) = (phasors[i], phasors[j]);
            let na = (a.0 * a.0 + a.1 * a.1).sqrt();
            let nb = (b.0 * b.0 + b.1 * b.1).sqrt();
            let cos = if na * nb > 1e-12 {
                (a.0 * b.0 + a.1 * b.1) / (na * nb)
            } else {
                0.0
            };
            let (up, apart) = match (lever[i][j], lever[j][i]) {
                (Some(a), Some(b)) => (0.5 * (a.up - b.up), 0.5 * (a.apart + b.apart)),
                _ => (f64::NAN, f64::NAN),
            };
            let e = [
                (rel.to_degrees() + 0.2).ln(),
                cos,
                correlation(&speed[i], &speed[j]),
                up,
                apart,
            ];
            pair[i][j] = e;
            pair[j][i] = e;
            pair[j][i][3] = -up;
        }
    }
    Ok(Analysis {
        stride_hz,
        unary,
        pair,
        rate_dps,
        lateral,
        swing,
        sagittal: sag,
        rate_hz: rate,
        lever,
        half_baseline: h,
    })
}

/// A feature's distribution for one class: a Student-t (ν = 4) per feature, so that one odd
/// feature costs a bounded amount instead of overruling the rest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dist {
    pub mean: Vec<f64>,
    pub sd: Vec<f64>,
}

const NU: f64 = 4.0;

impl Dist {
    /// Mean and spread of every feature over the samples where it is finite (a feature that is
    /// never finite gets mean 0 and its floor).
    pub fn fit(samples: &[Vec<f64>], floor: &[f64]) -> Dist {
        let k = floor.len();
        let mut mean = vec![0.0; k];
        let mut sd = vec![0.0; k];
        for d in 0..k {
            let v: Vec<f64> = samples
                .iter()
                .filter_map(|s| s.get(d).copied().filter(|x| x.is_finite()))
                .collect();
            let n = v.len().max(1) as f64;
            mean[d] = v.iter().sum::<f64>() / n;
            sd[d] = (v.iter().map(|x| (x - mean[d]).powi(2)).sum::<f64>() / n)
                .sqrt()
                .max(floor[d]);
        }
        Dist { mean, sd }
    }

    /// [`Dist::log_likelihood`] of the features from `first` on.
    pub fn log_likelihood_from(&self, x: &[f64], first: usize) -> f64 {
        self.terms(x).skip(first).sum()
    }

    /// Student-t log-likelihood of the finite features of `x` (a missing one, NaN, counts
    /// nothing).
    pub fn log_likelihood(&self, x: &[f64]) -> f64 {
        self.terms(x).sum()
    }

    /// Every feature's term of the log-likelihood, in feature order (0 for a missing one).
    fn terms<'a>(&'a self, x: &'a [f64]) -> impl Iterator<Item = f64> + 'a {
        x.iter().zip(&self.mean).zip(&self.sd).map(|((v, m), s)| {
            if !v.is_finite() {
                return 0.0;
            }
            let z = (v - m) / s;
            -0.5 * (NU + 1.0) * (1.0 + z * z / NU).ln() - s.ln()
        })
    }
}

/// The motion model: what each segment's node and each pair of segments' nodes look like in a
/// walk, learned from virtual subjects (`flextrack-calib-lab train-motion`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionModel {
    pub format: String,
    pub id: String,
    pub seed: u64,
    pub sessions: usize,
    /// A node is bound only when every other binding of it (a swap with any node, or the
    /// mirror image of its side) scores at least this much (log-likelihood) worse.
    pub sure_margin: f64,
    /// The lowest score per node of a training walk's true binding: a walk whose best binding
    /// scores below this (less [`OOD_SLACK`]) does not look like the walks the model knows,
    /// and nothing of it is trusted.
    pub lowest_training_score: f64,
    /// Per segment, in id order.
    pub unary: Vec<Dist>,
    /// Per pair of segments `a < b`, at `a * 17 + b`.
    pub pair: Vec<Option<Dist>>,
    /// The margin a binding must have over exchanging segments `a` and `b` (at `a * 17 + b`):
    /// `sure_margin`, or more where cross-validation on the training walks found the model
    /// preferring that exchange (or its mirror image) to the truth, or coming close: 1.5 times
    /// the worst case plus 2, and what its tail puts at [`TAIL_P`] per walk ([`tail_margin`]).
    /// The model is surer than it should be of some look-alikes (the trunk's nodes).
    pub required: Vec<f64>,
}

/// How far below [`MotionModel::lowest_training_score`] (per node) a walk may score.
pub const OOD_SLACK: f64 = 20.0;

pub const MOTION_MODEL_FORMAT: &str = "flextrack-calib-motion-model/1";

/// The motion model shipped with the tool.
pub const DEFAULT_MOTION_MODEL_JSON: &str = include_str!("../models/motion.json");

const UNARY_FLOOR: [f64; UNARY] = [0.08, 0.08, 0.08, 0.08, 0.08, 0.25, 0.08];
const PAIR_FLOOR: [f64; PAIR] = [0.08, 0.1, 0.06, 0.02, 0.02];

impl MotionModel {
    pub fn default_model() -> Result<MotionModel, serde_json::Error> {
        serde_json::from_str(DEFAULT_MOTION_MODEL_JSON)
    }

    /// Fits the model to analysed walks with their true segments (node order), and calibrates
    /// [`MotionModel::required`] by cross-validation.
    pub fn fit(walks: &[(Analysis, Vec<Segment>)], seed: u64, sure_margin: f64) -> MotionModel {
        let mut m = MotionModel::fit_distributions(walks, seed, sure_margin);
        m.lowest_training_score = walks
            .iter()
            .map(|(a, segs)| m.score(a, segs) / segs.len().max(1) as f64)
            .fold(f64::INFINITY, f64::min);
        let cv = MotionModel::cross_validation(walks, seed, sure_margin);
        // The body is its own mirror image: what the model got wrong on one side it may get
        // wrong on the other (held-out walks of seed 17 took a head for a left shoulder, sure
        // by 5.2, where cross-validation had found 9.5 needed against the right one only).
        // So a pair and its mirror image are judged together.
        m.required = (0..cv.len())
            .map(|k| {
                let (a, b) = (
                    Segment::ALL[k / SEGMENT_COUNT],
                    Segment::ALL[k % SEGMENT_COUNT],
                );
                let mirror = a.mirror().index() * SEGMENT_COUNT + b.mirror().index();
                let mut pooled = cv[k].clone();
                if mirror != k {
                    pooled.extend(&cv[mirror]);
                }
                let worst = pooled.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                sure_margin
                    .max(1.5 * worst + 2.0)
                    .max(tail_margin(&mut pooled, TAIL_P))
            })
            .collect();
        m
    }

    /// How far the model preferred exchanging two nodes to the truth, on walks it was not
    /// fitted to (fit on each half, judge the other; in-sample it never does): for every
    /// ordered pair of segments (`a * SEGMENT_COUNT + b`), the score of the exchange less the
    /// truth's, one per judged walk that wore both. Only exchanges: calibrated on every
    /// alternative [`bind`] weighs (rearrangements of look-alikes, mirror images), the margins
    /// left 96.4-97.2 % of held-out walks bound by the walk alone (seeds 13 and 31), against
    /// 99.2-99.6 %.
    pub fn cross_validation(
        walks: &[(Analysis, Vec<Segment>)],
        seed: u64,
        sure_margin: f64,
    ) -> Vec<Vec<f64>> {
        let mut deltas = vec![Vec::new(); SEGMENT_COUNT * SEGMENT_COUNT];
        if walks.len() < 4 {
            return deltas;
        }
        let half = walks.len() / 2;
        for (fit_on, judge) in [
            (&walks[..half], &walks[half..]),
            (&walks[half..], &walks[..half]),
        ] {
            let fold = MotionModel::fit_distributions(fit_on, seed, sure_margin);
            for (a, segs) in judge {
                let truth = fold.score(a, segs);
                for alt in swaps(segs) {
                    let d = fold.score(a, &alt) - truth;
                    for (s, t) in segs.iter().zip(&alt).filter(|(s, t)| s != t) {
                        deltas[s.index() * SEGMENT_COUNT + t.index()].push(d);
                    }
                }
            }
        }
        deltas
    }

    /// The distributions alone (no calibration).
    fn fit_distributions(
        walks: &[(Analysis, Vec<Segment>)],
        seed: u64,
        sure_margin: f64,
    ) -> MotionModel {
        let mut u: Vec<Vec<Vec<f64>>> = vec![Vec::new(); SEGMENT_COUNT];
        let mut p: Vec<Vec<Vec<f64>>> = vec![Vec::new(); SEGMENT_COUNT * SEGMENT_COUNT];
        for (a, segs) in walks {
            for (i, s) in segs.iter().enumerate() {
                u[s.index()].push(a.unary[i].to_vec());
                for (j, t) in segs.iter().enumerate() {
                    // Oriented from the lower segment id to the higher.
                    if s.index() < t.index() {
                        p[s.index() * SEGMENT_COUNT + t.index()].push(a.pair[i][j].to_vec());
                    }
                }
            }
        }
        MotionModel {
            format: MOTION_MODEL_FORMAT.to_owned(),
            id: format!("motion-seed{seed}-n{}", walks.len()),
            seed,
            sessions: walks.len(),
            sure_margin,
            lowest_training_score: f64::NEG_INFINITY,
            required: Vec::new(),
            unary: u.iter().map(|x| Dist::fit(x, &UNARY_FLOOR)).collect(),
            pair: p
                .iter()
                .map(|x| (x.len() >= 3).then(|| Dist::fit(x, &PAIR_FLOOR)))
                .collect(),
        }
    }

    /// The margin needed against exchanging segments `a` and `b`.
    pub fn required(&self, a: Segment, b: Segment) -> f64 {
        self.required
            .get(a.index() * SEGMENT_COUNT + b.index())
            .copied()
            .unwrap_or(self.sure_margin)
            .max(self.sure_margin)
    }

    /// The distribution of the features of a pair of segments (either order), if trained.
    pub fn pair_dist(&self, a: Segment, b: Segment) -> Option<&Dist> {
        let (a, b) = if a.index() < b.index() {
            (a, b)
        } else {
            (b, a)
        };
        self.pair
            .get(a.index() * SEGMENT_COUNT + b.index())
            .and_then(Option::as_ref)
    }

    /// Whether a walk whose best binding scores `per_node` (log-likelihood per node) looks like
    /// the training walks.
    pub fn familiar(&self, per_node: f64) -> bool {
        per_node >= self.lowest_training_score - OOD_SLACK
    }

    /// Log-likelihood of binding node `i` to `segs[i]` for every node.
    pub fn score(&self, a: &Analysis, segs: &[Segment]) -> f64 {
        let mut s = 0.0;
        for (i, seg) in segs.iter().enumerate() {
            s += self.unary[seg.index()].log_likelihood(&a.unary[i]);
            for (j, t) in segs.iter().enumerate().skip(i + 1) {
                if let Some(d) = self.pair_dist(*seg, *t) {
                    // The pair's features from the lower segment id to the higher.
                    let e = if seg.index() < t.index() {
                        &a.pair[i][j]
                    } else {
                        &a.pair[j][i]
                    };
                    s += pair_weight(*seg, *t) * d.log_likelihood(e);
                }
            }
        }
        s
    }
}

/// The exceedance probability per walk [`MotionModel::required`] is set for, by
/// [`tail_margin`]. The worst case of 800 cross-validated walks alone was too little: where it
/// left the sternum against a shoulder at the base margin (its worst -6.8), a held-out walk
/// with doubled noise (seed 31) took one for the other, sure by 3.9. The exponential tail is
/// conservative: fitted to the same walks, it puts that walk's 3.9 at about 7e-4 per walk,
/// where 15,000 held-out walks saw it once.
pub const TAIL_P: f64 = 2e-4;

/// The value that "score of an exchange less the truth's" exceeds with probability `p`, from an
/// exponential tail fitted to the highest 5 % of `deltas` (at least ten): the k-th highest
/// `u`, the mean excess over it `beta`, `u + beta ln(k / (n p))`. Minus infinity for fewer than
/// twenty. Sorts `deltas`.
pub fn tail_margin(deltas: &mut [f64], p: f64) -> f64 {
    let n = deltas.len();
    let k = (n / 20).max(10);
    if n < 2 * k || p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    deltas.sort_by(|x, y| y.total_cmp(x));
    let u = deltas[k];
    let beta = deltas[..k].iter().sum::<f64>() / k as f64 - u;
    u + beta * (k as f64 / (n as f64 * p)).ln()
}

/// What all features of a pair that is not a [`full_pair`] weigh. A fact about one node shows
/// in its pairs with every other node: counted in full over all sixteen, noise in it weighs
/// sixteen times. So it went wrong twice on held-out walks: with the lever arms of all pairs
/// in full, a forearm node strapped near the wrist and a hand node above it were exchanged
/// (seed 7); with only the lever arms of far pairs at a half, a left shoulder node whose small
/// swing the doubled noise had blurred out of phase with the gait was taken for the sternum,
/// sure by 15 (seed 37, session 479: +1.3 from each of its ten pairs with a limb). With every
/// feature of far pairs at a half, the cross-validated margins of the trunk fell from
/// 8.3-15.7 to the base 3, and that seed's doubled-noise walks went from 98.2 % bound by the
/// walk alone, one wrong, to 99.9 %, none.
const FAR_PAIR_WEIGHT: f64 = 0.5;

/// What a pair of segments' features weigh in [`MotionModel::score`]: 1 for a [`full_pair`],
/// [`FAR_PAIR_WEIGHT`] otherwise.
pub fn pair_weight(a: Segment, b: Segment) -> f64 {
    if full_pair(a, b) {
        1.0
    } else {
        FAR_PAIR_WEIGHT
    }
}

/// Whether a pair of segments counts in full ([`FAR_PAIR_WEIGHT`] otherwise): neighbours on the
/// body tree, and any two of the trunk group (pelvis, sternum, head, shoulders), whose
/// rotations alone look alike.
fn full_pair(a: Segment, b: Segment) -> bool {
    a.parent() == Some(b) || b.parent() == Some(a) || (TRUNK.contains(&a) && TRUNK.contains(&b))
}

/// The trunk group: segments whose nodes turn nearly as one in a walk.
const TRUNK: [Segment; 5] = [
    Segment::Pelvis,
    Segment::Sternum,
    Segment::Head,
    Segment::LeftShoulder,
    Segment::RightShoulder,
];

/// One node's binding from motion.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionBinding {
    pub node: usize,
    pub segment: Segment,
    /// How much worse (log-likelihood) the best other binding of this node scores.
    pub margin: f64,
    /// The segment that other binding would give it.
    pub rival: Option<Segment>,
    /// What the closest call leaves over the margin it needs ([`MotionModel::required`]):
    /// negative, the walk alone cannot bind this node.
    pub spare: f64,
    pub sure: bool,
    /// When its side came from the accelerations ([`lateral_offset`]): the distance between
    /// the pair found (metres) and its standard error.
    pub side_test: Option<(f64, f64)>,
}

/// The moves tried against a binding: the mirror image of every lateral node, of the arms
/// (with their shoulders) only, of the legs only.
fn mirror_groups(declared: &[Segment]) -> Vec<Vec<Segment>> {
    use Segment::*;
    let arms = [
        LeftShoulder,
        LeftUpperArm,
        LeftForearm,
        LeftHand,
        RightShoulder,
        RightUpperArm,
        RightForearm,
        RightHand,
    ];
    let legs = [
        LeftUpperLeg,
        LeftLowerLeg,
        LeftFoot,
        RightUpperLeg,
        RightLowerLeg,
        RightFoot,
    ];
    let all: Vec<Segment> = arms.iter().chain(&legs).copied().collect();
    let mut groups = vec![all, arms.to_vec(), legs.to_vec()];
    for g in &mut groups {
        g.retain(|s| declared.contains(s) && declared.contains(&s.mirror()));
    }
    groups.retain(|g| !g.is_empty());
    groups
}

/// Segments whose nodes look alike in a walk: the trunk with the shoulders, the arms, the legs.
fn look_alike_groups(declared: &[Segment]) -> Vec<Vec<Segment>> {
    use Segment::*;
    let groups = [
        TRUNK.to_vec(),
        vec![
            LeftUpperArm,
            LeftForearm,
            LeftHand,
            RightUpperArm,
            RightForearm,
            RightHand,
        ],
        vec![
            LeftUpperLeg,
            LeftLowerLeg,
            LeftFoot,
            RightUpperLeg,
            RightLowerLeg,
            RightFoot,
        ],
    ];
    groups
        .into_iter()
        .map(|g| g.into_iter().filter(|s| declared.contains(s)).collect())
        .collect()
}

/// The nodes bound to `group` (when 3 to 6 are), and every rearrangement of their segments
/// among them (the binding itself included).
fn rearrangements(group: &[Segment], segs: &[Segment]) -> Option<(Vec<usize>, Vec<Vec<Segment>>)> {
    let members: Vec<usize> = (0..segs.len())
        .filter(|&i| group.contains(&segs[i]))
        .collect();
    if members.len() < 3 || members.len() > 6 {
        return None;
    }
    let pool: Vec<Segment> = members.iter().map(|&i| segs[i]).collect();
    let alts = permutations(pool.len())
        .into_iter()
        .map(|perm| {
            let mut alt = segs.to_vec();
            for (slot, &p) in members.iter().zip(&perm) {
                alt[*slot] = pool[p];
            }
            alt
        })
        .collect();
    Some((members, alts))
}

/// Every permutation of `0..n` (Heap's algorithm), the identity first.
fn permutations(n: usize) -> Vec<Vec<usize>> {
    let mut a: Vec<usize> = (0..n).collect();
    let mut out = vec![a.clone()];
    let mut c = vec![0usize; n];
    let mut i = 0;
    while i < n {
        if c[i] < i {
            if i % 2 == 0 {
                a.swap(0, i);
            } else {
                a.swap(c[i], i);
            }
            out.push(a.clone());
            c[i] += 1;
            i = 0;
        } else {
            c[i] = 0;
            i += 1;
        }
    }
    out
}

/// `segs` with two nodes swapped, for every pair of nodes.
fn swaps(segs: &[Segment]) -> impl Iterator<Item = Vec<Segment>> + '_ {
    let n = segs.len();
    (0..n).flat_map(move |i| {
        (i + 1..n).map(move |j| {
            let mut alt = segs.to_vec();
            alt.swap(i, j);
            alt
        })
    })
}

/// Every binding [`bind`] weighs against `segs` (of `declared`): each swap of two nodes, each
/// rearrangement within a group of look-alikes, each mirror image of [`mirror_groups`].
/// `segs` itself is not among them.
fn alternatives(declared: &[Segment], segs: &[Segment]) -> Vec<Vec<Segment>> {
    let mut out: Vec<Vec<Segment>> = swaps(segs).collect();
    for group in look_alike_groups(declared) {
        if let Some((_, alts)) = rearrangements(&group, segs) {
            out.extend(alts.into_iter().filter(|alt| alt != segs));
        }
    }
    for g in mirror_groups(declared) {
        out.push(mirrored(segs, &g));
    }
    out
}

fn mirrored(segs: &[Segment], group: &[Segment]) -> Vec<Segment> {
    segs.iter()
        .map(|s| if group.contains(s) { s.mirror() } else { *s })
        .collect()
}

/// How far node `j` sits to the right of node `i` (metres) and the standard error, from their
/// lever arms ([`lever_arms`], both ways round). `sign` is [`lateral_sign`]. `None` without
/// accelerations.
pub fn lateral_offset(a: &Analysis, i: usize, j: usize, sign: f64) -> Option<(f64, f64)> {
    let ij = (*a.lever.get(i)?.get(j)?)?;
    let ji = (*a.lever.get(j)?.get(i)?)?;
    Some((sign * 0.5 * (ij.across - ji.across), ij.se.max(ji.se)))
}

/// The two shoulder nodes, which the walk leaves as either-way-round mirror images (the
/// girdle turns as one), are settled by [`lateral_offset`] when the accelerations tell the
/// sides apart clearly: at least 3 cm, and 4 standard errors (over 2,000 held-out walks, seeds
/// 17 and 19, the true offset came out negative twice, at -0.5 and -1.5 standard errors, and
/// below 4 in 9); and only when the pair is sure of everything but the side (every rival of
/// each but its mirror image falls short by what it needs).
fn settle_sides(a: &Analysis, out: &mut [MotionBinding], sure_but_side: &[bool]) {
    let segs: Vec<Segment> = out.iter().map(|b| b.segment).collect();
    let Some(sign) = lateral_sign(a, &segs) else {
        return;
    };
    // The knees' word on which way is right, against the upper arms' (when both are sure):
    // should the right arm sit clearly to the left, the sides are left to the gestures.
    let node = |s: Segment| out.iter().position(|b| b.segment == s && b.sure);
    if let (Some(l), Some(r)) = (node(Segment::LeftUpperArm), node(Segment::RightUpperArm))
        && let Some((dx, se)) = lateral_offset(a, l, r, sign)
        && dx < -3.0 * se
    {
        return;
    }
    for i in 0..out.len() {
        for j in 0..out.len() {
            let (si, sj) = (out[i].segment, out[j].segment);
            // Only the shoulders: they turn with the trunk, as one rigid body, which the lever
            // arm takes them for; a limb's own swing blurs that.
            if i == j
                || si != Segment::LeftShoulder
                || sj != Segment::RightShoulder
                || !sure_but_side[i]
                || !sure_but_side[j]
                || out[i].sure
                || out[j].sure
            {
                continue;
            }
            // i is bound left of j: is it?
            let Some((dx, se)) = lateral_offset(a, i, j, sign) else {
                continue;
            };
            if dx.abs() < 0.03 || dx.abs() < 4.0 * se {
                continue;
            }
            if dx < 0.0 {
                out[i].segment = sj;
                out[j].segment = si;
                out[i].rival = Some(si);
                out[j].rival = Some(sj);
            }
            out[i].sure = true;
            out[j].sure = true;
            out[i].side_test = Some((dx.abs(), se));
            out[j].side_test = Some((dx.abs(), se));
        }
    }
}

/// The most likely binding of nodes to `declared` (one node each, node order as analysed), with
/// every node's margin against its best rival binding.
pub fn bind(model: &MotionModel, a: &Analysis, declared: &[Segment]) -> Vec<MotionBinding> {
    let n = a.unary.len().min(declared.len());
    // Start: the best one-to-one match on the per-node terms alone.
    let weights = pathfinding::matrix::Matrix::from_fn(n, n, |(i, j)| {
        (model.unary[declared[j].index()]
            .log_likelihood(&a.unary[i])
            .clamp(-1e6, 1e6)
            * 1e3)
            .round() as i64
    });
    let (_, start) = pathfinding::kuhn_munkres::kuhn_munkres(&weights);
    let mut segs: Vec<Segment> = start.iter().map(|&j| declared[j]).collect();
    let groups = mirror_groups(declared);
    // Climb: swaps of two nodes and mirror images, while any improves.
    let mut best = model.score(a, &segs);
    for _ in 0..200 {
        let mut improved = false;
        for i in 0..n {
            for j in i + 1..n {
                segs.swap(i, j);
                let s = model.score(a, &segs);
                if s > best + 1e-9 {
                    best = s;
                    improved = true;
                } else {
                    segs.swap(i, j);
                }
            }
        }
        for g in &groups {
            let m = mirrored(&segs, g);
            let s = model.score(a, &m);
            if s > best + 1e-9 {
                best = s;
                segs = m;
                improved = true;
            }
        }
        if !improved {
            break;
        }
    }
    // Within each group of look-alikes (the trunk; the arms; the legs) every permutation, not
    // only swaps: a three-way mix-up is a rival too (and may be the best).
    for group in look_alike_groups(declared) {
        // From the binding as it stands after the groups before.
        let Some((_, alts)) = rearrangements(&group, &segs) else {
            continue;
        };
        for alt in alts {
            let sc = model.score(a, &alt);
            if sc > best + 1e-9 {
                best = sc;
                segs = alt;
            }
        }
    }
    // Margins: the best rival of every node; what it leaves over what that rival needs
    // (`MotionModel::required`), over every rival and over those that are not its mirror image.
    let mut margin = vec![(f64::INFINITY, None); n];
    let mut spare = vec![f64::INFINITY; n];
    let mut spare_beside_mirror = vec![f64::INFINITY; n];
    let mut note = |i: usize, d: f64, rival: Segment, segs: &[Segment]| {
        if d < margin[i].0 {
            margin[i] = (d, Some(rival));
        }
        let left = d - model.required(segs[i], rival);
        spare[i] = spare[i].min(left);
        if rival != segs[i].mirror() {
            spare_beside_mirror[i] = spare_beside_mirror[i].min(left);
        }
    };
    for alt in alternatives(declared, &segs) {
        let d = best - model.score(a, &alt);
        for i in (0..n).filter(|&i| alt[i] != segs[i]) {
            note(i, d, alt[i], &segs);
        }
    }
    // A walk unlike the training walks (another activity, a strange gait): trust nothing.
    let familiar = model.familiar(best / n.max(1) as f64);
    let mut out: Vec<MotionBinding> = (0..n)
        .map(|i| MotionBinding {
            node: i,
            segment: segs[i],
            margin: margin[i].0,
            rival: margin[i].1,
            spare: spare[i],
            sure: familiar && spare[i] >= 0.0,
            side_test: None,
        })
        .collect();
    if familiar {
        let sure_but_side: Vec<bool> = spare_beside_mirror.iter().map(|m| *m >= 0.0).collect();
        settle_sides(a, &mut out, &sure_but_side);
    }
    // Look-alikes stand or fall together: when the walk is unsure of one member of a group, a
    // sure-looking member may hold that one's segment, so none of them is trusted.
    for group in look_alike_groups(declared) {
        if out.iter().any(|b| group.contains(&b.segment) && !b.sure) {
            for b in out.iter_mut().filter(|b| group.contains(&b.segment)) {
                b.sure = false;
            }
        }
    }
    out
}

/// Something in a walk that rules binding out; each names the nodes concerned (node indices
/// in recording order).
#[derive(Debug, Clone, PartialEq)]
pub enum Problem {
    /// These nodes hardly moved while others walked: not worn, or worn on something still.
    Still(Vec<usize>),
    /// These two nodes moved as one: both on one segment.
    Together(usize, usize),
}

/// Nodes that cannot be bound from this walk.
pub fn problems(rec: &Recording, a: &Analysis) -> Vec<Problem> {
    let mut out = Vec::new();
    // Still: the orientation hardly strays from its mean (a worn node turns with the subject
    // and sways with every step).
    let still: Vec<usize> = (0..rec.nodes())
        .filter(|&i| {
            let q = &rec.world_from_sensor[i];
            let mean = crate::features::mean_rotation(q);
            rms(q.iter().map(|r| r.angle_to(&mean))).to_degrees() < 1.0
        })
        .collect();
    if !still.is_empty() {
        out.push(Problem::Still(still.clone()));
    }
    let n = rec.nodes();
    for i in 0..n {
        for j in i + 1..n {
            if still.contains(&i) || still.contains(&j) {
                continue;
            }
            // ln(deg + 0.2): below ~0.4 deg RMS the two are strapped to one rigid body.
            if a.pair[i][j][0] < (0.4f64 + 0.2).ln() {
                out.push(Problem::Together(i, j));
            }
        }
    }
    out
}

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
            total += quantile_skew(&detrend(&k));
            any = true;
        }
    }
    (any && total.abs() > 0.02).then(|| total.signum())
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
    crate::model::gestures_for(&unsure)
}

/// Settles the binding: unsure nodes by the pose model on the gestures captured (only those
/// nodes, only among their segments), then every node's strapping from the T-pose and the
/// heading from the walk.
#[allow(clippy::too_many_arguments)]
pub fn settle(
    pose_model: &crate::model::Model,
    rec: &Recording,
    a: &Analysis,
    bindings: &[MotionBinding],
    tpose: &crate::features::Capture,
    captures: &[crate::features::Capture],
    body: &flextrack_shared::body::BodyModel,
) -> Result<Settled, crate::classify::ClassifyError> {
    use crate::classify::{NodeResult, Outcome, classify_with_turns};
    use crate::features::Capture;
    let mut segs: Vec<Segment> = bindings.iter().map(|b| b.segment).collect();
    let unsure: Vec<usize> = bindings
        .iter()
        .filter(|b| !b.sure)
        .map(|b| b.node)
        .collect();
    let mut pose_heading = None;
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

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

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
    fn the_tail_margin_finds_a_rare_exceedance_of_an_exponential_tail() {
        // Quantiles of an exponential with scale 4 (any order): P(d > x) = exp(-x / 4).
        let n = 1600;
        let mut d: Vec<f64> = (0..n)
            .map(|i| -4.0 * ((i as f64 + 0.5) / n as f64).ln())
            .rev()
            .collect();
        let x = tail_margin(&mut d, 1e-4);
        let truth = 4.0 * 1e4f64.ln();
        assert!((x - truth).abs() < 0.05 * truth, "{x} against {truth}");
        // Too few to fit a tail.
        assert_eq!(tail_margin(&mut [1.0; 19], 1e-4), f64::NEG_INFINITY);
    }

    #[test]
    fn a_missing_feature_counts_nothing() {
        let d = Dist::fit(
            &[vec![1.0, f64::NAN], vec![3.0, f64::NAN], vec![2.0, 5.0]],
            &[0.1, 0.1],
        );
        assert_eq!(d.mean, vec![2.0, 5.0]);
        let with = d.log_likelihood(&[2.0, 5.0]);
        let without = d.log_likelihood(&[2.0, f64::NAN]);
        assert!(with.is_finite() && without.is_finite());
        assert!(
            (without
                - Dist {
                    mean: vec![2.0],
                    sd: vec![d.sd[0]]
                }
                .log_likelihood(&[2.0]))
            .abs()
                < 1e-12
        );
        // The head and the tail add up to the whole.
        let whole = d.log_likelihood(&[2.5, 4.0]);
        let parts = d.log_likelihood(&[2.5]) + d.log_likelihood_from(&[2.5, 4.0], 1);
        assert!((whole - parts).abs() < 1e-12);
        assert_eq!(d.log_likelihood_from(&[2.5], 3), 0.0);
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
}
