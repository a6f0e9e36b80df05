//! The crate's error type: a setting outside its domain, named by its field, with the rule it
//! breaks and the offending value.

use std::fmt;

/// Bad settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OdometryError {
    /// A configuration value is out of its domain.
    #[error("invalid odometry setting: {field} {reason}")]
    InvalidConfig {
        /// The setting, as its [`crate::OdometryConfig`] field is named (`voxel_size_m`).
        field: &'static str,
        /// The rule it breaks, with the value it has.
        reason: ConfigReason,
    },
}

/// Why a setting is rejected: the rule it breaks, with the value it has.
#[derive(Debug, Clone, PartialEq)]
pub enum ConfigReason {
    /// A count below its minimum.
    TooSmall {
        /// The value.
        value: usize,
        /// The smallest accepted value.
        min: usize,
    },
    /// A number that is not finite and positive.
    NotPositive {
        /// The value.
        value: f64,
    },
    /// A number outside an interval.
    OutOfRange {
        /// The value.
        value: f64,
        /// The accepted interval in interval notation, e.g. `[0, 50]`, `(0, ∞]`.
        range: &'static str,
    },
    /// A number on the wrong side of another setting.
    Relation {
        /// The value.
        value: f64,
        /// How it must compare, e.g. `below`.
        rule: &'static str,
        /// The other setting's field.
        other: &'static str,
        /// The other setting's value.
        other_value: f64,
    },
    /// A value that is not one of a fixed set.
    NotOneOf {
        /// The value.
        value: u16,
        /// The accepted values.
        allowed: &'static [u16],
    },
}

impl fmt::Display for ConfigReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooSmall { value, min } => write!(f, "must be at least {min}, got {value}"),
            Self::NotPositive { value } => write!(f, "must be positive, got {value}"),
            Self::OutOfRange { value, range } => write!(f, "must be in {range}, got {value}"),
            Self::Relation {
                value,
                rule,
                other,
                other_value,
            } => write!(f, "must be {rule} {other} ({other_value}), got {value}"),
            Self::NotOneOf { value, allowed } => write!(f, "must be one of {allowed:?}, got {value}"),
        }
    }
}

impl OdometryError {
    /// An [`OdometryError::InvalidConfig`] for `field`.
    pub(crate) fn config(field: &'static str, reason: ConfigReason) -> Self {
        Self::InvalidConfig { field, reason }
    }
}
