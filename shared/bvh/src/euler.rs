//! Euler angles in a joint's own channel order: decomposition, composition, unwrapping.

use super::*;
use flextrack_shared::math::Rotation;

/// Decomposes `r` into the three rotation angles (radians) of `order`, such that
/// `r = R_order[0](a) * R_order[1](b) * R_order[2](c)`. The axes must be distinct.
pub fn euler_from_rotation(order: [Channel; 3], r: &Rotation) -> Option<[f64; 3]> {
    let idx = |c: Channel| match c {
        Channel::Xrotation => Some(0usize),
        Channel::Yrotation => Some(1),
        Channel::Zrotation => Some(2),
        _ => None,
    };
    let (i, j, k) = (idx(order[0])?, idx(order[1])?, idx(order[2])?);
    if i == j || j == k || i == k {
        return None;
    }
    // Parity of the permutation (i, j, k) of (0, 1, 2).
    let s = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
    let m = r.to_rotation_matrix().into_inner();
    let b = (s * m[(i, k)]).clamp(-1.0, 1.0).asin();
    let (a, c) = if m[(i, k)].abs() < 1.0 - 1e-10 {
        (
            (-s * m[(j, k)]).atan2(m[(k, k)]),
            (-s * m[(i, j)]).atan2(m[(i, i)]),
        )
    } else {
        // Gimbal lock: only a + c (or a - c) is defined; put it all in a.
        ((s * m[(k, j)]).atan2(m[(j, j)]), 0.0)
    };
    Some([a, b, c])
}

/// The rotation of three angles (radians) in `order`.
pub fn rotation_from_euler(order: [Channel; 3], angles: [f64; 3]) -> Rotation {
    let mut r = Rotation::identity();
    for (c, a) in order.iter().zip(angles) {
        r *= Rotation::from_axis_angle(&nalgebra::Unit::new_unchecked(c.axis()), a);
    }
    r
}

/// Of the two angle triples that give the same rotation (`(a, b, c)` and
/// `(a + π, π - b, c + π)`), each shifted by whole turns, the one closest to `previous`
/// (degrees in, degrees out): keeps Euler curves continuous between frames.
pub fn unwrap_euler_deg(angles: [f64; 3], previous: [f64; 3]) -> [f64; 3] {
    let near = |x: f64, p: f64| x - 360.0 * ((x - p) / 360.0).round();
    let candidates = [
        angles,
        [angles[0] + 180.0, 180.0 - angles[1], angles[2] + 180.0],
    ];
    let mut best = angles;
    let mut best_d = f64::INFINITY;
    for c in candidates {
        let v = [
            near(c[0], previous[0]),
            near(c[1], previous[1]),
            near(c[2], previous[2]),
        ];
        let d: f64 = (0..3).map(|k| (v[k] - previous[k]).abs()).sum();
        if d < best_d {
            best_d = d;
            best = v;
        }
    }
    best
}
