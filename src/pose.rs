//! Rigid transforms and the grasp pose of SPEC §3.

use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};

use crate::camera::Camera;
use crate::error::{Error, Result};

/// The one tolerance on rigidity: the largest entry of |RᵀR − I| and of the last row's
/// difference from (0, 0, 0, 1). A rotation printed to 3 decimals (as `tf2_echo` does) is off
/// by up to ~3e-3; 5e-3 accepts it and still refuses any real scale, shear or projection.
pub const RIGID_TOL: f64 = 5e-3;

/// Below this error a transform counts as rigid as given (float64 rounding, 7+ digits), and
/// its re-orthonormalisation is not worth a warning.
pub const SILENT_TOL: f64 = 1e-6;

/// A rotation and a translation, checked to be rigid (`T_to_from` maps points of `from`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidTransform {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl RigidTransform {
    /// Checks a homogeneous 4x4 matrix; `arg` names it in the error. A matrix within
    /// [`RIGID_TOL`] of rigid is accepted with its rotation replaced by the nearest rotation
    /// (the orthogonal polar factor), so every pose built from it is exactly rigid; the
    /// second value is its error when that is above [`SILENT_TOL`], for the caller to warn.
    pub fn from_matrix(m: &Matrix4<f64>, arg: &'static str) -> Result<(Self, Option<f64>)> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(Error::invalid(arg, "has non-finite entries"));
        }
        let fix = "pass an exactly rigid matrix: rebuild the rotation from a quaternion at full \
                   precision (scipy.spatial.transform.Rotation.from_quat(q).as_matrix()) rather \
                   than from printed digits";
        let last = m.fixed_view::<1, 4>(3, 0);
        let last_err = last[0]
            .abs()
            .max(last[1].abs())
            .max(last[2].abs())
            .max((last[3] - 1.0).abs());
        if last_err > RIGID_TOL {
            return Err(Error::invalid(
                arg,
                format!(
                    "last row must be (0, 0, 0, 1) within {RIGID_TOL}, got ({}, {}, {}, {})",
                    last[0], last[1], last[2], last[3]
                ),
            ));
        }
        let rotation: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let err = (rotation.transpose() * rotation - Matrix3::identity()).amax();
        if err > RIGID_TOL {
            return Err(Error::invalid(
                arg,
                format!(
                    "is not a rigid transform: its rotation block is off orthonormal by \
                     |RᵀR − I| = {err:.3e}, more than the tolerance {RIGID_TOL} (a scale, a \
                     shear or badly rounded entries); {fix}"
                ),
            ));
        }
        let det = rotation.determinant();
        if det <= 0.0 {
            return Err(Error::invalid(
                arg,
                format!("is not a rigid transform: det R = {det:.6} (a reflection); {fix}"),
            ));
        }
        let rotation = nearest_rotation(&rotation);
        let err = err.max(last_err);
        Ok((
            RigidTransform {
                rotation,
                translation: m.fixed_view::<3, 1>(0, 3).into_owned(),
            },
            (err > SILENT_TOL).then_some(err),
        ))
    }

    /// The default `T_base_camera` of SPEC §1: the camera looks along base +x
    /// (base x = optical z, base y = −optical x, base z = −optical y), no translation.
    pub fn default_base_camera() -> Self {
        RigidTransform {
            rotation: Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0),
            translation: Vector3::zeros(),
        }
    }

    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }
}

/// The rotation nearest to `m` in the Frobenius norm, U Vᵀ of its SVD, for a matrix with a
/// positive determinant. Exact rotations come back unchanged up to rounding (~1e-16).
fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => u * v_t,
        // nalgebra always computes the requested factors; keep the input rather than panic.
        _ => *m,
    }
}

/// A grasp pose in the robot's base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspPose {
    pub point_camera: Vector3<f64>,
    pub point_base: Vector3<f64>,
    /// The unit grasp direction d, the pose's z axis.
    pub approach: Vector3<f64>,
    pub rotation: Matrix3<f64>,
}

impl GraspPose {
    /// The pose as a homogeneous 4x4 matrix (`T_base_gripper`).
    pub fn matrix(&self) -> Matrix4<f64> {
        RigidTransform {
            rotation: self.rotation,
            translation: self.point_base,
        }
        .to_matrix()
    }

    /// The rotation as a quaternion (x, y, z, w), with w ≥ 0 so that it is unique.
    pub fn quaternion(&self) -> [f64; 4] {
        let q =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(self.rotation));
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        [s * q.i, s * q.j, s * q.k, s * q.w]
    }
}

/// Builds the grasp pose of SPEC §3 for a pixel (u, v) at `depth` metres whose outward image
/// direction is (k_cos, k_sin).
///
/// When the outward direction maps onto base x (the camera's image plane contains base x, so
/// the projection onto the base y-z plane vanishes) ĝ falls back to base +z: the gripper then
/// comes in from below at 45°, which lifts the collar off the hanger.
pub fn grasp_pose(
    camera: &Camera,
    base_camera: &RigidTransform,
    u: f64,
    v: f64,
    depth: f64,
    k_cos: f64,
    k_sin: f64,
) -> GraspPose {
    let point_camera = camera.deproject(u, v, depth);
    let point_base = base_camera.apply(&point_camera);
    let g = base_camera.rotation * Vector3::new(k_cos, k_sin, 0.0);
    let g_yz = Vector3::new(0.0, g.y, g.z);
    let g_hat = if g_yz.norm() > 1e-9 {
        g_yz.normalize()
    } else {
        Vector3::z()
    };
    let c = std::f64::consts::FRAC_1_SQRT_2;
    let approach = Vector3::x() * c + g_hat * c;
    // x̂ − (x̂·d)d with x̂·d = cos 45°; never zero since d is 45° off x̂.
    let x_axis = (Vector3::x() - approach * c).normalize();
    let y_axis = approach.cross(&x_axis);
    let rotation = Matrix3::from_columns(&[x_axis, y_axis, approach]);
    GraspPose {
        point_camera,
        point_base,
        approach,
        rotation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_transform_is_rigid_and_maps_optical_axis_to_base_x() {
        let t = RigidTransform::default_base_camera();
        let (back, warn) = RigidTransform::from_matrix(&t.to_matrix(), "T").unwrap();
        assert_eq!(warn, None);
        assert!((back.rotation - t.rotation).amax() < 1e-15);
        assert_eq!(t.apply(&Vector3::z()), Vector3::x());
        assert_eq!(t.apply(&Vector3::x()), -Vector3::y());
        assert_eq!(t.apply(&Vector3::y()), -Vector3::z());
    }

    #[test]
    fn rejects_scaled_sheared_reflected_and_projective_matrices() {
        let mut scaled = Matrix4::identity();
        scaled[(0, 0)] = 2.0;
        let mut sheared = Matrix4::identity();
        sheared[(0, 1)] = 0.1;
        let mut reflected = Matrix4::identity();
        reflected[(2, 2)] = -1.0;
        let mut projective = Matrix4::identity();
        projective[(3, 0)] = 0.5;
        let mut nan = Matrix4::identity();
        nan[(1, 3)] = f64::NAN;
        for m in [scaled, sheared, reflected, projective, nan] {
            assert_eq!(
                RigidTransform::from_matrix(&m, "T_base_camera")
                    .unwrap_err()
                    .arg(),
                "T_base_camera"
            );
        }
    }

    #[test]
    fn rounded_rotations_are_made_orthonormal_and_reported() {
        let r = Rotation3::from_euler_angles(0.3, -0.7, 1.1).into_inner();
        for (decimals, tol) in [(5, 1e-4), (3, 5e-3)] {
            let scale = 10f64.powi(decimals);
            let mut m = RigidTransform {
                rotation: r,
                translation: Vector3::new(0.1, 0.2, 0.3),
            }
            .to_matrix();
            m.iter_mut().for_each(|v| *v = (*v * scale).round() / scale);
            let (t, err) = RigidTransform::from_matrix(&m, "T").unwrap();
            assert!(err.is_some_and(|e| e > SILENT_TOL && e <= RIGID_TOL));
            assert!((t.rotation.transpose() * t.rotation - Matrix3::identity()).amax() < 1e-14);
            assert!((t.rotation.determinant() - 1.0).abs() < 1e-14);
            assert!((t.rotation - r).amax() < tol, "{decimals} decimals");
        }
    }

    #[test]
    fn collar_edge_pointing_up_in_the_image_gives_a_grasp_from_below_upwards() {
        // Outward direction "up" in the image (−v) is +z in the base frame by default.
        let cam = Camera::new(500.0, 500.0, 320.0, 240.0).unwrap();
        let p = grasp_pose(
            &cam,
            &RigidTransform::default_base_camera(),
            320.0,
            240.0,
            0.8,
            0.0,
            -1.0,
        );
        let c = std::f64::consts::FRAC_1_SQRT_2;
        assert!((p.approach - Vector3::new(c, 0.0, c)).norm() < 1e-12);
        assert!((p.point_base - Vector3::new(0.8, 0.0, 0.0)).norm() < 1e-12);
    }
}
