//! The pinhole camera of SPEC §1 and deprojection of SPEC §3.1.

use nalgebra::Vector3;

use crate::error::{Error, Result};

/// Pinhole intrinsics in pixels; optical frame x right, y down, z forward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// Focal lengths outside this range, in pixels, are refused: below 1 px a camera sees more
/// than a half-space per pixel, above 1e6 px it is a telescope, and either end makes poses
/// overflow or lose all precision (fx = 5e-324 turns every point into infinity).
pub const FOCAL_RANGE: (f64, f64) = (1.0, 1e6);

/// Principal points farther than this from the image origin, in pixels, are refused.
pub const MAX_PRINCIPAL_POINT: f64 = 1e6;

impl Camera {
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self> {
        for (name, v) in [("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)] {
            if !v.is_finite() {
                return Err(Error::invalid(name, format!("must be finite, got {v}")));
            }
        }
        let (lo, hi) = FOCAL_RANGE;
        for (name, v) in [("fx", fx), ("fy", fy)] {
            if !(lo..=hi).contains(&v) {
                return Err(Error::invalid(
                    name,
                    format!("focal length must be between {lo} and {hi:e} pixels, got {v:e}"),
                ));
            }
        }
        for (name, v) in [("cx", cx), ("cy", cy)] {
            if v.abs() > MAX_PRINCIPAL_POINT {
                return Err(Error::invalid(
                    name,
                    format!(
                        "principal point must be within {MAX_PRINCIPAL_POINT:e} pixels of the \
                         image origin, got {v:e}"
                    ),
                ));
            }
        }
        Ok(Camera { fx, fy, cx, cy })
    }

    /// The point at pixel (u, v) and depth `z` metres, in the optical frame.
    pub fn deproject(&self, u: f64, v: f64, z: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }

    /// The pixel (u, v) a point in the optical frame projects to; `None` behind the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<(f64, f64)> {
        (p.z > 0.0).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_intrinsics_naming_the_argument() {
        assert_eq!(Camera::new(0.0, 1.0, 0.0, 0.0).unwrap_err().arg(), "fx");
        assert_eq!(Camera::new(1.0, -2.0, 0.0, 0.0).unwrap_err().arg(), "fy");
        assert_eq!(
            Camera::new(1.0, 1.0, f64::NAN, 0.0).unwrap_err().arg(),
            "cx"
        );
        assert_eq!(
            Camera::new(1.0, 1.0, 0.0, f64::INFINITY).unwrap_err().arg(),
            "cy"
        );
        // Subnormal, tiny and huge focal lengths, and far principal points.
        assert_eq!(Camera::new(5e-324, 1.0, 0.0, 0.0).unwrap_err().arg(), "fx");
        assert_eq!(Camera::new(500.0, 0.5, 0.0, 0.0).unwrap_err().arg(), "fy");
        assert_eq!(Camera::new(2e6, 500.0, 0.0, 0.0).unwrap_err().arg(), "fx");
        assert_eq!(
            Camera::new(500.0, 500.0, -2e6, 0.0).unwrap_err().arg(),
            "cx"
        );
        assert!(Camera::new(1.0, 1e6, -1e6, 1e6).is_ok());
    }

    #[test]
    fn deprojection_round_trips() {
        let cam = Camera::new(525.0, 520.0, 319.5, 239.5).unwrap();
        for &(u, v, z) in &[(0.0, 0.0, 0.5), (639.0, 479.0, 3.0), (100.25, 300.75, 1.2)] {
            let p = cam.deproject(u, v, z);
            let (u2, v2) = cam.project(&p).unwrap();
            assert!((u - u2).abs() < 1e-9 && (v - v2).abs() < 1e-9);
            assert!((p.z - z).abs() < 1e-15);
        }
    }
}
