//! The crate's one error type.

use std::fmt;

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
        reason: LayoutDefect,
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

/// Why a drawn road network is rejected (the last one, in [`SimError::Layout`]).
#[derive(Debug, Clone, PartialEq)]
pub enum LayoutDefect {
    /// An edge between two nodes at the same place.
    CoincidentNodes {
        /// The edge's index.
        edge: usize,
    },
    /// A node with fewer than two roads.
    DeadEnd {
        /// The node's index.
        node: usize,
    },
    /// A junction with two roads too close in angle.
    NarrowJunction {
        /// The node's index.
        node: usize,
        /// The smallest angle between two of its roads, radians.
        gap_rad: f64,
    },
    /// A bend (a node of two roads) that turns too sharply.
    SharpBend {
        /// The node's index.
        node: usize,
        /// The angle between its two roads, radians (π for a straight road).
        gap_rad: f64,
    },
    /// An edge too short for the lanes its two junctions leave it.
    ShortEdge {
        /// The edge's index.
        edge: usize,
        /// Its length, metres.
        length_m: f64,
        /// The length its junctions and the shortest lane need, metres.
        needed_m: f64,
    },
    /// An edge with nothing left after trimming at its junctions.
    VanishedEdge {
        /// The edge's index.
        edge: usize,
    },
    /// A connector through a node that cannot be built.
    DegenerateConnector {
        /// The node's index.
        node: usize,
    },
}

impl fmt::Display for LayoutDefect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::CoincidentNodes { edge } => write!(f, "edge {edge} has coincident nodes"),
            Self::DeadEnd { node } => write!(f, "node {node} is a dead end"),
            Self::NarrowJunction { node, gap_rad } => {
                write!(f, "junction {node} has roads {:.0}° apart", gap_rad.to_degrees())
            }
            Self::SharpBend { node, gap_rad } => {
                write!(f, "bend {node} turns by {:.0}°", 180.0 - gap_rad.to_degrees())
            }
            Self::ShortEdge {
                edge,
                length_m,
                needed_m,
            } => write!(
                f,
                "edge {edge} is {length_m:.0} m long but its junctions need {needed_m:.0} m"
            ),
            Self::VanishedEdge { edge } => write!(f, "edge {edge} vanishes after trimming"),
            Self::DegenerateConnector { node } => write!(f, "degenerate connector at node {node}"),
        }
    }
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
