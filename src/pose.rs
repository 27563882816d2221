//! Rigid transforms and the grasp pose of SPEC §3.

use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};

use crate::camera::Camera;
use crate::error::{Error, Result};

/// Tolerance on RᵀR = I, det R = 1 and the last row (0, 0, 0, 1): loose enough for matrices
/// read from text at 6-7 digits, tight enough to refuse scaled or sheared transforms.
const RIGID_TOL: f64 = 1e-5;

/// A rotation and a translation, checked to be rigid (`T_to_from` maps points of `from`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidTransform {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl RigidTransform {
    /// Checks a homogeneous 4x4 matrix; `arg` names it in the error.
    pub fn from_matrix(m: &Matrix4<f64>, arg: &'static str) -> Result<Self> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(Error::invalid(arg, "has non-finite entries"));
        }
        let last = m.fixed_view::<1, 4>(3, 0);
        if (last[0].abs().max(last[1].abs()).max(last[2].abs())) > RIGID_TOL
            || (last[3] - 1.0).abs() > RIGID_TOL
        {
            return Err(Error::invalid(
                arg,
                format!(
                    "last row must be (0, 0, 0, 1), got ({}, {}, {}, {})",
                    last[0], last[1], last[2], last[3]
                ),
            ));
        }
        let rotation: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let err = (rotation.transpose() * rotation - Matrix3::identity()).amax();
        if err > RIGID_TOL {
            return Err(Error::invalid(
                arg,
                format!("is not a rigid transform: its rotation block is not orthonormal (|RᵀR − I| = {err:.3e})"),
            ));
        }
        let det = rotation.determinant();
        if (det - 1.0).abs() > RIGID_TOL {
            return Err(Error::invalid(
                arg,
                format!("is not a rigid transform: det R = {det:.6} (a reflection or a scale)"),
            ));
        }
        Ok(RigidTransform {
            rotation,
            translation: m.fixed_view::<3, 1>(0, 3).into_owned(),
        })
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
        assert!(RigidTransform::from_matrix(&t.to_matrix(), "T").is_ok());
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
