//! The embedded synthetic driving world of ssil-rs: towns with roads, junctions, buildings and
//! traffic; an Ackermann ego vehicle with actuator lag and tyre slip; a spinning LiDAR and a
//! front camera rendered by ray casting through rapier; an expert driver whose steering is the
//! ground-truth label; and closed-loop scoring after the CARLA leaderboard.
//!
//! What it does:
//! - builds a [`World`] from a [`TownSpec`] (TOML, parsed from `&str`; six towns are embedded,
//!   five for training and the held-out `town10`) and an episode seed: grid or radial road
//!   networks with T and X junctions, bends and curves of several radii, two-lane roads with
//!   lane markings, raised sidewalks with kerbs, undulating terrain, buildings, walls, street
//!   lights, trees and parked cars ([`town`], [`road_graph`], [`World`]);
//! - drives a [`Route`] (Dijkstra on the lane graph, CIL instructions issued ahead of junctions)
//!   frame by frame in a [`Simulation`], producing [`dataset::Frame`]s with the camera
//!   ([`camera`]), the LiDAR sweep in the sensor frame with ISO 8855 axes ([`lidar`]), the
//!   measured steering-wheel angle and speed, the instruction and the ground-truth
//!   `world_from_vehicle` (SSIL vehicle axes), plus the expert's command ([`Record`]);
//! - simulates the ego with [`vehicle`]'s single-track dynamics (understeer: the steering needed
//!   at 25 m/s is 1.35× the kinematic bicycle's), a rate-limited and lagging steering actuator,
//!   and collisions through rapier's shape queries;
//! - perturbs the expert's steering with CIL-style pulses for data collection, so recordings
//!   hold recoveries ([`perturbation`]), and renders extra camera views shifted and turned off
//!   the recorded pose with the expert's command from there, PilotNet-style ([`views`]);
//! - builds procedural variants of the built-in towns (`town01-v3`: a new layout seed and
//!   another palette of the same split, [`TownSpec::builtin_or_variant`]);
//! - moves traffic along lanes with car following and junction arbitration;
//! - scores closed-loop drives of a [`Policy`] with the leaderboard's criteria and formulas
//!   ([`criteria`], [`scoring`], [`closed_loop`]).
//!
//! What it does not do: no file or network IO (callers read town files and write datasets), no
//! printing or logging, no clocks (results depend only on the inputs and the seed), no neural
//! networks, no MCAP. Traffic does not change lanes, there are no pedestrians or traffic
//! lights, the ego does not reverse, and a crash stops the ego where it was instead of
//! simulating the impact.
//!
//! Frames and units: the world frame is x east, y north, z up, metres; poses are
//! `target_from_source` ([`spatial::Pose`]); the vehicle frame's origin is on the ground under
//! the rear-axle centre; steering angles are positive to the right (SSIL); time is
//! [`spatial::Timestamp`] nanoseconds from the start of the drive.
//!
//! Determinism: the layout comes from ChaCha8 streams seeded by the spec's `layout_seed`;
//! traffic, weather and routes from streams seeded by the episode seed; sensor noise from a
//! counter-based hash of (seed, frame, ray), so rayon's scheduling never changes a result. The
//! same spec, seed and configuration give identical frames.

mod appearance;
pub mod camera;
pub mod closed_loop;
pub mod criteria;
mod error;
pub mod expert;
pub mod lidar;
mod noise;
mod objects;
pub mod perturbation;
mod polyline;
pub mod road_graph;
pub mod route;
mod scene;
pub mod scoring;
pub mod simulation;
mod surface;
mod terrain;
pub mod town;
mod traffic;
pub mod vehicle;
pub mod views;
mod world;

pub use ackermann_geometry::ViewOffset;
pub use appearance::{Palette, Rgb, Weather};
pub use camera::CameraConfig;
pub use closed_loop::{Policy, drive, drive_expert, evaluate};
pub use criteria::CriteriaConfig;
pub use error::{LayoutDefect, SimError};
pub use expert::{ExpertCommand, ExpertConfig};
pub use lidar::LidarConfig;
pub use objects::ObjectKind;
pub use perturbation::{PerturbationConfig, Perturbations, Pulse};
pub use route::{Route, RoutePoint};
pub use scoring::{Infraction, InfractionKind, Leaderboard, RouteScore, RouteStatus};
pub use simulation::{Record, SimConfig, Simulation};
pub use surface::SurfaceKind;
pub use town::{Split, TownSpec};
pub use vehicle::{VehicleBody, VehicleConfig, VehicleState};
pub use views::{ShiftedView, ViewAugmentation};
pub use world::World;
