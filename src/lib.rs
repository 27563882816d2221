//! graspsel's grasp-geometry core: from a collar label mask and a depth image to two grasp poses.
//!
//! Pure Rust on `ndarray` views and `nalgebra` types; the Python bindings live in `python/`
//! behind the `python` cargo feature, so `cargo test` runs without a Python toolchain. The
//! library is `graspsel` for Rust users (`use graspsel::select;`); the Python extension built
//! from it is the module `graspsel._core`. It starts no threads, so it is safe in processes
//! that fork.

pub mod camera;
pub mod cloth;
pub mod depth;
pub mod direction;
pub mod error;
pub mod flatness;
pub mod grid;
pub mod margin;
pub mod mask;
pub mod nearest;
pub mod pool;
pub mod pose;
pub mod scale;
pub mod select;
pub mod work;

#[cfg(feature = "python")]
mod python;

pub use camera::Camera;
pub use error::{Error, Result};
pub use flatness::Flatness;
pub use pose::{GraspPose, RigidTransform};
pub use select::{grasp_at, select, PixelGrasp, SelectParams, Selection, Side, SideStats};
pub use work::Work;
