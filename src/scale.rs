//! Selection sizes in centimetres on the garment, turned into pixels per frame.
//!
//! The paper's neighbourhood (r = 3 px) and a separation in pixels mean different lengths on
//! the cloth at another resolution or distance, so the same collar gives other grasps. With
//! sizes in centimetres, each frame's pixels per centimetre is `fx / (100 z)`, z the median
//! valid depth of the outer-edge pixels (the band that is grasped).

use ndarray::ArrayView2;

use crate::camera::Camera;
use crate::depth::DepthSample;
use crate::error::{Error, Result};
use crate::mask::Collar;

/// Largest accepted size, centimetres: a collar is tens of centimetres across.
pub const MAX_CM: f64 = 100.0;

/// Sizes on the cloth, centimetres; `None` leaves the pixel option in force.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MetricSizes {
    /// Half-width of the flatness window.
    pub radius_cm: Option<f64>,
    /// Least distance between the two grasps.
    pub min_separation_cm: Option<f64>,
    /// Least distance of a candidate from the collar's outside.
    pub margin_cm: Option<f64>,
    /// σ of the smoothed normal of `direction="normal"` (crate::direction).
    pub normal_sigma_cm: Option<f64>,
}

impl MetricSizes {
    /// Checks each given size: finite, `radius_cm` above 0, the others at least 0, all at most
    /// [`MAX_CM`].
    pub fn new(
        radius_cm: Option<f64>,
        min_separation_cm: Option<f64>,
        margin_cm: Option<f64>,
    ) -> Result<Self> {
        for (v, arg, positive) in [
            (radius_cm, "radius_cm", true),
            (min_separation_cm, "min_separation_cm", false),
            (margin_cm, "margin_cm", false),
        ] {
            let Some(v) = v else { continue };
            let ok = v.is_finite() && v <= MAX_CM && if positive { v > 0.0 } else { v >= 0.0 };
            if !ok {
                let low = if positive { "above 0" } else { "from 0" };
                return Err(Error::invalid(
                    arg,
                    format!("must be a finite number of centimetres {low} to {MAX_CM}, got {v}"),
                ));
            }
        }
        Ok(MetricSizes {
            radius_cm,
            min_separation_cm,
            margin_cm,
            normal_sigma_cm: None,
        })
    }

    /// With the normal's σ in centimetres: finite, above 0, at most [`MAX_CM`].
    pub fn with_normal_sigma_cm(mut self, sigma_cm: Option<f64>) -> Result<Self> {
        if let Some(v) = sigma_cm {
            if !(v.is_finite() && v > 0.0 && v <= MAX_CM) {
                return Err(Error::invalid(
                    "normal_sigma_cm",
                    format!("must be a finite number of centimetres above 0 to {MAX_CM}, got {v}"),
                ));
            }
        }
        self.normal_sigma_cm = sigma_cm;
        Ok(self)
    }

    pub fn any(&self) -> bool {
        self.radius_cm.is_some()
            || self.min_separation_cm.is_some()
            || self.margin_cm.is_some()
            || self.normal_sigma_cm.is_some()
    }
}

/// Median of the valid depths at the collar's outer pixels, metres; `None` without any.
pub fn collar_depth<D: DepthSample>(
    collar: &Collar,
    depth: &ArrayView2<'_, D>,
    scale: f64,
) -> Option<f64> {
    let mut z: Vec<f64> = collar
        .outer
        .iter()
        .filter_map(|&(r, c)| depth[(r as usize, c as usize)].metres(scale))
        .collect();
    if z.is_empty() {
        return None;
    }
    let m = z.len() / 2;
    let (_, &mut hi, _) = z.select_nth_unstable_by(m, f64::total_cmp);
    if z.len() % 2 == 1 {
        return Some(hi);
    }
    let lo = z[..m].iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some(0.5 * (lo + hi))
}

/// Pixels per centimetre on a surface at depth `z` metres seen with `camera`.
pub fn px_per_cm(camera: &Camera, z: f64) -> f64 {
    camera.fx / (100.0 * z)
}

/// `cm` centimetres as whole pixels at `ppc` pixels per centimetre (rounded, at least `min`).
pub fn whole_px(cm: f64, ppc: f64, min: usize) -> usize {
    ((cm * ppc).round() as usize).max(min)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    #[test]
    fn collar_depth_is_the_median_over_valid_outer_pixels() {
        let mut m = Array2::<u8>::zeros((3, 4));
        let mut d = Array2::<u16>::zeros((3, 4));
        for (c, z) in [(0, 900u16), (1, 0), (2, 1100), (3, 1000)] {
            m[(1, c)] = 1;
            d[(1, c)] = z;
        }
        m[(2, 0)] = 2;
        d[(2, 0)] = 5000; // inner pixels do not count
        let collar = Collar::from_labels(m.view(), 1, 2).unwrap();
        let near = |z: Option<f64>, want: f64| z.is_some_and(|z| (z - want).abs() < 1e-12);
        assert!(near(collar_depth(&collar, &d.view(), 0.001), 1.0));
        d[(1, 3)] = 0;
        assert!(near(collar_depth(&collar, &d.view(), 0.001), 1.0));
        d.fill(0);
        assert_eq!(collar_depth(&collar, &d.view(), 0.001), None);
    }

    #[test]
    fn sizes_are_checked_and_converted() {
        assert!(MetricSizes::new(Some(0.0), None, None).is_err());
        assert!(MetricSizes::new(None, Some(-1.0), None).is_err());
        assert!(MetricSizes::new(None, None, Some(f64::NAN)).is_err());
        assert!(MetricSizes::new(Some(1.0), Some(0.0), Some(0.0)).is_ok());
        let cam = Camera::new(600.0, 600.0, 320.0, 240.0).unwrap();
        assert!((px_per_cm(&cam, 1.2) - 5.0).abs() < 1e-12);
        assert_eq!(whole_px(0.5, 5.0, 1), 3);
        assert_eq!(whole_px(0.01, 5.0, 1), 1);
    }
}
