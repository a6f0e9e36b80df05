//! The crate's error type: a setting (of a labeller or a vehicle) outside its domain, named by
//! its field, with the rule it breaks and the offending value.

use std::fmt;

/// Bad input to a labeller: a labeller setting or a vehicle parameter out of its domain.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LabelError {
    /// A labeller setting ([`crate::AckermannConfig`], [`crate::PidConfig`], the `k` of
    /// [`crate::kinematics`]) is out of its domain.
    #[error("invalid labeller setting: {field} {reason}")]
    InvalidConfig {
        /// The setting, as its field is named (`min_step_m`, `aim.far_s`).
        field: &'static str,
        /// The rule it breaks, with the value it has.
        reason: ConfigReason,
    },
    /// A [`crate::VehicleParams`] value is out of its domain.
    #[error("invalid vehicle parameter: {field} {reason}")]
    InvalidVehicle {
        /// The parameter, as its field is named (`wheelbase_m`).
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
    /// A number that is not positive (zero, negative or NaN; for most fields also infinity).
    NotPositive {
        /// The value.
        value: f64,
    },
    /// A number that is not finite.
    NotFinite {
        /// The value.
        value: f64,
    },
    /// A number outside an interval.
    OutOfRange {
        /// The value.
        value: f64,
        /// The accepted interval in interval notation, e.g. `(0, π/2]`, `[0, ∞)`.
        range: &'static str,
    },
    /// A number on the wrong side of another setting.
    Relation {
        /// The value.
        value: f64,
        /// How it must compare, e.g. `at least`.
        rule: &'static str,
        /// The other setting's field.
        other: &'static str,
        /// The other setting's value.
        other_value: f64,
    },
    /// A setting that only works on a trajectory with timestamps, given one without.
    NeedsTimes {
        /// The value.
        value: f64,
    },
}

impl fmt::Display for ConfigReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooSmall { value, min } => write!(f, "must be at least {min}, got {value}"),
            Self::NotPositive { value } => write!(f, "must be positive, got {value}"),
            Self::NotFinite { value } => write!(f, "must be finite, got {value}"),
            Self::OutOfRange { value, range } => write!(f, "must be in {range}, got {value}"),
            Self::Relation {
                value,
                rule,
                other,
                other_value,
            } => write!(f, "must be {rule} {other} ({other_value}), got {value}"),
            Self::NeedsTimes { value } => write!(f, "= {value} needs a trajectory with times"),
        }
    }
}

impl LabelError {
    /// A [`LabelError::InvalidConfig`] for `field`.
    pub(crate) fn config(field: &'static str, reason: ConfigReason) -> Self {
        Self::InvalidConfig { field, reason }
    }

    /// A [`LabelError::InvalidVehicle`] for `field`.
    pub(crate) fn vehicle(field: &'static str, reason: ConfigReason) -> Self {
        Self::InvalidVehicle { field, reason }
    }
}
