//! The crate's one error type.

/// Everything that can go wrong when building or running a simulation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The town spec is not valid TOML or does not match the schema.
    #[error("town spec: {message}")]
    SpecSyntax {
        /// The TOML parser's message (it names the line and column).
        message: String,
    },
    /// A field of the town spec has a value outside its domain.
    #[error("town spec `{town}`, field `{field}`: {reason}")]
    SpecValue {
        /// The town's name (or `?` before it is known).
        town: String,
        /// The dotted field name, e.g. `layout.block_size_m`.
        field: String,
        /// Why the value is rejected.
        reason: String,
    },
    /// No built-in town has this name.
    #[error("no built-in town named `{name}` (known: {known})")]
    UnknownTown {
        /// The requested name.
        name: String,
        /// The built-in names, comma-separated.
        known: String,
    },
    /// The layout generator did not find a valid road network.
    #[error("town `{town}`: no valid road network after {attempts} attempts ({reason})")]
    Layout {
        /// The town's name.
        town: String,
        /// How many layouts were drawn.
        attempts: usize,
        /// Why the last one was rejected.
        reason: String,
    },
    /// No route with the requested length exists between sampled lanes.
    #[error("town `{town}`: no route between {min_length_m} m and {max_length_m} m found")]
    NoRoute {
        /// The town's name.
        town: String,
        /// The shortest accepted route, metres.
        min_length_m: f64,
        /// The longest accepted route, metres.
        max_length_m: f64,
    },
    /// A simulation or sensor setting is outside its domain.
    #[error("configuration `{field}`: {reason}")]
    Config {
        /// The setting's name, e.g. `lidar.columns`.
        field: String,
        /// Why the value is rejected.
        reason: String,
    },
    /// A produced LiDAR scan broke an invariant of [`dataset::LidarScan`] (a bug).
    #[error("LiDAR scan: {0}")]
    Scan(#[from] dataset::ScanError),
}

impl SimError {
    /// A [`SimError::Config`] for `field`.
    pub(crate) fn config(field: &str, reason: impl Into<String>) -> Self {
        Self::Config {
            field: field.to_owned(),
            reason: reason.into(),
        }
    }
}
