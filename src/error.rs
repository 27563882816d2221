//! The one error type of the core; the bindings map it to a Python `ValueError` subclass.

use std::fmt;

/// Something the caller passed is wrong. `arg` is the caller-facing argument name, so that the
/// message a user sees points at the argument to fix.
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// An argument has a value outside what the method accepts.
    InvalidArgument { arg: &'static str, reason: String },
    /// Two arrays that must be aligned pixel for pixel have different shapes.
    ShapeMismatch {
        arg: &'static str,
        expected: (usize, usize),
        got: (usize, usize),
    },
}

impl Error {
    pub fn invalid(arg: &'static str, reason: impl Into<String>) -> Self {
        Error::InvalidArgument {
            arg,
            reason: reason.into(),
        }
    }

    /// The argument the error is about.
    pub fn arg(&self) -> &'static str {
        match self {
            Error::InvalidArgument { arg, .. } | Error::ShapeMismatch { arg, .. } => arg,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::InvalidArgument { arg, reason } => write!(f, "{arg}: {reason}"),
            Error::ShapeMismatch { arg, expected, got } => write!(
                f,
                "{arg}: shape ({}, {}) does not match the mask's shape ({}, {})",
                got.0, got.1, expected.0, expected.1
            ),
        }
    }
}

impl std::error::Error for Error {}

pub type Result<T> = std::result::Result<T, Error>;
