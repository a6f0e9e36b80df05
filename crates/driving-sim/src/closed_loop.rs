//! Closed-loop evaluation: a [`Policy`] steers from observations while the simulator controls
//! the speed, and the route criteria score the drive.

use dataset::Frame;

use crate::SimError;
use crate::route::Route;
use crate::scoring::{Leaderboard, RouteScore};
use crate::simulation::{SimConfig, Simulation};
use crate::world::World;

/// A driving policy: one frame in, one steering command out.
pub trait Policy {
    /// The steering-wheel angle (rad, positive = right) to hold until the next frame, given
    /// this frame (camera, LiDAR, speed and instruction are filled as configured; so is the
    /// ground-truth pose, which an honest policy ignores).
    fn steering_wheel_angle_rad(&mut self, frame: &Frame) -> f64;
}

impl<F: FnMut(&Frame) -> f64> Policy for F {
    fn steering_wheel_angle_rad(&mut self, frame: &Frame) -> f64 {
        self(frame)
    }
}

/// Drives `route` in `world` with `policy` until the route ends; returns its score.
///
/// # Errors
/// [`SimError::Config`] for an invalid configuration.
pub fn drive(
    world: &World,
    route: &Route,
    policy: &mut dyn Policy,
    config: &SimConfig,
) -> Result<RouteScore, SimError> {
    let mut sim = Simulation::new(world, route.clone(), config.clone())?;
    let mut cmd = 0.0;
    while let Some(record) = sim.step_with_steering(cmd)? {
        cmd = policy.steering_wheel_angle_rad(&record.frame);
    }
    Ok(sim.score())
}

/// Drives `route` with the expert (the reference every policy is compared with).
///
/// # Errors
/// [`SimError::Config`] for an invalid configuration.
pub fn drive_expert(world: &World, route: &Route, config: &SimConfig) -> Result<RouteScore, SimError> {
    let mut sim = Simulation::new(world, route.clone(), config.clone())?;
    while sim.step()?.is_some() {}
    Ok(sim.score())
}

/// Drives every evaluation route of `world` with a fresh policy from `make_policy` and returns
/// the per-route scores and the leaderboard summary.
///
/// # Errors
/// [`SimError::NoRoute`] when the spec's routes cannot be drawn, [`SimError::Config`] for an
/// invalid configuration.
pub fn evaluate<P: Policy>(
    world: &World,
    config: &SimConfig,
    mut make_policy: impl FnMut() -> P,
) -> Result<(Vec<RouteScore>, Leaderboard), SimError> {
    let mut scores = Vec::new();
    for route in world.evaluation_routes()? {
        let mut policy = make_policy();
        scores.push(drive(world, &route, &mut policy, config)?);
    }
    let board = Leaderboard::from_routes(&scores);
    Ok((scores, board))
}
