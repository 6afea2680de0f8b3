//! Quaternion math of the calibration (paper, section 3.1).
//!
//! Conventions: quaternions are Hamilton, `w + xi + yj + zk`, stored and sent as **w, x, y, z**.
//! A rotation is named by the frames it maps between: `world_from_sensor * v_sensor = v_world`.
//! The world frame is East-North-Up (ENU), as the JY901 reports it.
//!
//! For one node, `Q_P` is its `world_from_sensor` in the T-pose and `Q_C` the same after a
//! calibration gesture. The transform quaternion `Q_T = Q_C ⊗ Q_P*` is the gesture's rotation of
//! the segment expressed in the world frame: the strapping (`segment_from_sensor`) cancels out,
//! and a change of the subject's heading only turns `Q_T`'s rotation vector about the vertical,
//! which leaves `Rz` and `Rx² + Ry²` unchanged. That pair is the calibration feature.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Standard gravity, m/s²: the JY901's unit of acceleration (it reports specific force in g),
/// what the emulated accelerometers add to the motion and the gravity of a flight.
pub const GRAVITY: f64 = 9.80665;

/// Unit quaternion in `f64`; the name of a value says which frames it maps between.
pub type Rotation = UnitQuaternion<f64>;

/// Below this `sin(θ/2)` the axis of a rotation is numerically undefined and taken as zero.
const AXIS_EPS: f64 = 1e-12;

/// Builds a rotation from **w, x, y, z** components (normalised; a zero quaternion gives the
/// identity rather than NaN).
pub fn quat_from_wxyz(wxyz: [f64; 4]) -> Rotation {
    let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
    if q.norm() < 1e-9 {
        return Rotation::identity();
    }
    Rotation::from_quaternion(q)
}

/// Same as [`quat_from_wxyz`] for `f32` wire values.
pub fn quat_from_wxyz_f32(wxyz: [f32; 4]) -> Rotation {
    quat_from_wxyz(wxyz.map(f64::from))
}

/// The **w, x, y, z** components of a rotation.
pub fn quat_to_wxyz(q: &Rotation) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// The **w, x, y, z** components as `f32`, for shared-memory payloads.
pub fn quat_to_wxyz_f32(q: &Rotation) -> [f32; 4] {
    quat_to_wxyz(q).map(|c| c as f32)
}

/// Equation (1): `Q_T = Q_C ⊗ Q_P*`, the rotation that takes the T-pose orientation `q_p` to the
/// gesture orientation `q_c`, in the world frame.
pub fn transform_quaternion(q_p: &Rotation, q_c: &Rotation) -> Rotation {
    q_c * q_p.inverse()
}

/// Equations (2)-(3): axis and angle of a rotation with `θ ∈ [0, π]`.
///
/// `q` and `-q` are the same rotation; the one with `w ≥ 0` is used so that `θ = 2 acos w`
/// never exceeds π. For `θ = 0` the axis is the zero vector, as the paper defines it.
pub fn axis_angle(q: &Rotation) -> (Vector3<f64>, f64) {
    let q = q.quaternion();
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let w = w.clamp(-1.0, 1.0);
    // atan2 of the vector norm and w is accurate near θ = 0 where acos is not.
    let half = v.norm().atan2(w);
    let theta = 2.0 * half;
    let s = half.sin();
    if s < AXIS_EPS {
        return (Vector3::zeros(), 0.0);
    }
    (v / s, theta)
}

/// Equations (4)-(5): the rotation vector `θe = (Rx, Ry, Rz)`, with `|θe| ∈ [0, π]`.
pub fn rotation_vector(q: &Rotation) -> Vector3<f64> {
    let (axis, theta) = axis_angle(q);
    axis * theta
}

/// The 2-D calibration feature of one node for one gesture: abscissa `Rx² + Ry²`, ordinate `Rz`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    /// `Rx² + Ry²` (rad²): invariant under the subject's heading.
    pub radial_sq: f64,
    /// `Rz` (rad): rotation about the vertical.
    pub rz: f64,
}

impl Feature {
    /// The feature of a transform quaternion `Q_T`.
    pub fn of_transform(q_t: &Rotation) -> Feature {
        let r = rotation_vector(q_t);
        Feature {
            radial_sq: r.x * r.x + r.y * r.y,
            rz: r.z,
        }
    }

    /// The feature of a node from its T-pose and gesture orientations (`world_from_sensor`).
    pub fn from_poses(q_p: &Rotation, q_c: &Rotation) -> Feature {
        Feature::of_transform(&transform_quaternion(q_p, q_c))
    }

    pub fn as_array(&self) -> [f64; 2] {
        [self.radial_sq, self.rz]
    }
}

/// Rotation about the world vertical (ENU `z`) by `yaw` radians, counter-clockwise seen from above.
pub fn yaw_rotation(yaw: f64) -> Rotation {
    Rotation::from_axis_angle(&Vector3::z_axis(), yaw)
}

/// Heading of a rotation: the yaw of its image of the forward axis (`+y`) projected on the
/// horizontal plane, in radians, 0 for north (`+y`), positive counter-clockwise (towards west).
/// `None` when the forward axis points (almost) straight up or down.
pub fn heading_of(world_from_body: &Rotation) -> Option<f64> {
    let f = world_from_body * Vector3::y();
    let h = (f.x * f.x + f.y * f.y).sqrt();
    (h > 1e-6).then(|| (-f.x).atan2(f.y))
}

/// `a` wrapped into `[-π, π)` radians (NaN stays NaN).
pub fn wrap_pi(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// The smallest angle (radians, `[0, π]`) of the rotation between two orientations.
pub fn angle_between(a: &Rotation, b: &Rotation) -> f64 {
    axis_angle(&(a.inverse() * b)).1
}

/// Euler angles Z-Y-X (yaw about z, then pitch about the new y, then roll about the newest x),
/// returned as (roll, pitch, yaw) in radians, the JY901's convention for frame 0x53.
pub fn euler_zyx(q: &Rotation) -> (f64, f64, f64) {
    q.euler_angles()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn rot(ax: f64, ay: f64, az: f64, angle: f64) -> Rotation {
        let axis = Vector3::new(ax, ay, az);
        if axis.norm() < 1e-6 {
            return Rotation::identity();
        }
        Rotation::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle)
    }

    prop_compose! {
        fn any_rotation()(ax in -1.0..1.0f64, ay in -1.0..1.0f64, az in -1.0..1.0f64,
                          angle in -PI..PI) -> Rotation {
            rot(ax, ay, az, angle)
        }
    }

    #[test]
    fn zero_rotation_has_zero_axis() {
        let (axis, theta) = axis_angle(&Rotation::identity());
        assert_eq!(theta, 0.0);
        assert_eq!(axis, Vector3::zeros());
        assert_eq!(rotation_vector(&Rotation::identity()), Vector3::zeros());
    }

    #[test]
    fn negated_quaternion_gives_the_same_rotation_vector() {
        let q = rot(0.3, -0.2, 0.9, 2.5);
        let neg = Rotation::new_unchecked(-q.into_inner());
        let a = rotation_vector(&q);
        let b = rotation_vector(&neg);
        assert!((a - b).norm() < 1e-12, "{a} vs {b}");
        assert!(a.norm() <= PI + 1e-12);
    }

    #[test]
    fn quarter_turn_about_z() {
        let q = yaw_rotation(PI / 2.0);
        let f = Feature::of_transform(&q);
        assert!(f.radial_sq.abs() < 1e-12);
        assert!((f.rz - PI / 2.0).abs() < 1e-12);
        assert!((heading_of(&q).expect("heading") - PI / 2.0).abs() < 1e-12);
    }

    #[test]
    fn wxyz_order_round_trips() {
        let q = quat_from_wxyz([0.5, 0.5, -0.5, 0.5]);
        assert_eq!(quat_to_wxyz(&q), [0.5, 0.5, -0.5, 0.5]);
        // 120 degrees about (1, -1, 1)/sqrt(3)
        let (axis, theta) = axis_angle(&q);
        assert!((theta - 2.0 * PI / 3.0).abs() < 1e-12);
        let s = 1.0 / 3f64.sqrt();
        assert!((axis - Vector3::new(s, -s, s)).norm() < 1e-12);
    }

    proptest! {
        #[test]
        fn theta_is_within_zero_and_pi(q in any_rotation()) {
            let (_, theta) = axis_angle(&q);
            prop_assert!((0.0..=PI + 1e-12).contains(&theta));
            // The rotation vector rebuilds the rotation.
            let back = Rotation::from_scaled_axis(rotation_vector(&q));
            prop_assert!(angle_between(&back, &q) < 1e-9);
        }

        /// The feature does not depend on the subject's heading nor on how the node is strapped.
        #[test]
        fn feature_is_invariant_to_heading_and_strapping(
            world_from_segment_tpose in any_rotation(),
            gesture_in_world in any_rotation(),
            segment_from_sensor in any_rotation(),
            heading in -PI..PI,
            drift in -PI..PI,
        ) {
            // Reference subject: facing north, node strapped with the identity.
            let p0 = world_from_segment_tpose;
            let c0 = gesture_in_world * world_from_segment_tpose;
            let reference = Feature::from_poses(&p0, &c0);

            // Same gesture facing `heading`, node strapped by `segment_from_sensor`, and the
            // sensor's own yaw reference off by `drift` (6-axis mode: yaw relative to power-on).
            let turn = yaw_rotation(heading);
            let sensor_world = yaw_rotation(drift);
            let p = sensor_world * turn * p0 * segment_from_sensor;
            let c = sensor_world * turn * c0 * segment_from_sensor;
            let f = Feature::from_poses(&p, &c);

            prop_assert!((f.radial_sq - reference.radial_sq).abs() < 1e-9,
                "{f:?} vs {reference:?}");
            // Rz is unchanged too, except that at θ = π the vector's sign is ambiguous.
            let (_, theta) = axis_angle(&transform_quaternion(&p0, &c0));
            if theta < PI - 1e-6 {
                prop_assert!((f.rz - reference.rz).abs() < 1e-9, "{f:?} vs {reference:?}");
            }
        }
    }
}
