//! [`Simulation`]: one ego vehicle driving one route through a [`World`], frame by frame.
//!
//! Each frame (10 Hz by default) runs `physics_steps_per_frame` physics steps: the ego's speed
//! controller, vehicle dynamics, traffic, rapier's update, collision and route criteria, and
//! the LiDAR columns that fire during that step (from the sensor pose at their own time). The
//! camera is rendered at the frame's end. The frame's label is the expert's steering-wheel
//! angle at the frame's time; whether the expert's or an outside command then drives the next
//! interval is the caller's choice ([`Simulation::step`] or [`Simulation::step_with_steering`]).

use dataset::{Frame, Instruction};
use spatial::{Pose, Timestamp};

use crate::SimError;
use crate::appearance::Weather;
use crate::camera::{CameraConfig, RenderView, render};
use crate::criteria::{CriteriaConfig, RouteMonitor};
use crate::expert::{ExpertCommand, ExpertConfig, curve_speed_mps, expert_accel, pure_pursuit_wheel_angle};
use crate::lidar::{LidarConfig, LidarView, Sweep};
use crate::noise::{gaussian, hash3};
use crate::polyline::{V2, right_of, unit_from_yaw};
use crate::road_graph::{LaneId, NodeId};
use crate::route::Route;
use crate::scene::Scene;
use crate::scoring::{Infraction, RouteScore, RouteStatus};
use crate::traffic::{Actor, Junctions, Obstacle, Traffic, lane_start_free};
use crate::vehicle::{
    VehicleConfig, VehicleState, steering_wheel_angle_rad, step_vehicle, world_from_vehicle_ssil,
};
use crate::views::{ShiftedView, ViewAugmentation};
use crate::world::{Stream, World};

/// Everything about a simulation run besides the world and the route.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// The ego vehicle.
    pub vehicle: VehicleConfig,
    /// The LiDAR, or none (faster when no one needs points).
    pub lidar: Option<LidarConfig>,
    /// The front camera, or none.
    pub camera: Option<CameraConfig>,
    /// The expert driver (steering labels, and the speed control in every mode).
    pub expert: ExpertConfig,
    /// Route criteria thresholds.
    pub criteria: CriteriaConfig,
    /// Time between frames (one LiDAR revolution), nanoseconds.
    pub frame_period_ns: i64,
    /// Physics steps per frame.
    pub physics_steps_per_frame: u32,
    /// Number of traffic vehicles; `None`: the town spec's.
    pub traffic_vehicles: Option<usize>,
    /// A weather name of [`Weather::NAMES`]; `None`: drawn from the town's list by the seed.
    pub weather: Option<String>,
    /// Extra camera views off the recorded pose (needs the camera); `None`: none.
    pub views: Option<ViewAugmentation>,
}

impl SimConfig {
    /// The Audi Q7 with an HDL-32E (1024 columns) and the 256 × 64 camera at 10 Hz, 5 physics
    /// steps per frame.
    #[must_use]
    pub fn default_q7() -> Self {
        Self {
            vehicle: VehicleConfig::q7(),
            lidar: Some(LidarConfig::hdl32e()),
            camera: Some(CameraConfig::front_256x64()),
            expert: ExpertConfig::default(),
            criteria: CriteriaConfig::default(),
            frame_period_ns: 100_000_000,
            physics_steps_per_frame: 5,
            traffic_vehicles: None,
            weather: None,
            views: None,
        }
    }

    /// The same without LiDAR and camera (closed-loop runs of policies that need neither,
    /// expert evaluations, tests).
    #[must_use]
    pub fn without_sensors(mut self) -> Self {
        self.lidar = None;
        self.camera = None;
        self.views = None;
        self
    }

    /// Checks every setting.
    ///
    /// # Errors
    /// [`SimError::Config`] naming the setting.
    pub fn validate(&self) -> Result<(), SimError> {
        self.vehicle.validate()?;
        if let Some(l) = &self.lidar {
            l.validate()?;
        }
        if let Some(c) = &self.camera {
            c.validate()?;
        }
        if let Some(v) = &self.views {
            if self.camera.is_none() {
                return Err(SimError::config("views", "extra views need the camera"));
            }
            v.validate()?;
        }
        if !(1_000_000..=1_000_000_000).contains(&self.frame_period_ns) {
            return Err(SimError::config(
                "frame_period_ns",
                "must be between 1 ms and 1 s",
            ));
        }
        if !(1..=100).contains(&self.physics_steps_per_frame) {
            return Err(SimError::config("physics_steps_per_frame", "must be in 1..=100"));
        }
        if let Some(w) = &self.weather
            && Weather::by_name(w).is_none()
        {
            return Err(SimError::config("weather", format!("unknown weather {w:?}")));
        }
        Ok(())
    }
}

/// One frame of a drive: the dataset frame plus what the simulator knows.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// Camera, LiDAR, measured steering-wheel angle and speed, the instruction in force and the
    /// ground-truth pose (SSIL vehicle axes). Its `steering_wheel_angle_rad` is the **measured**
    /// angle (after the actuator's rate limit and lag), as a CAN bus would log it.
    pub frame: Frame,
    /// The expert's command at this frame's time: SIL's ground-truth label.
    pub expert: ExpertCommand,
    /// The steering-wheel command that drove the interval ending at this frame, rad.
    pub applied_steering_wheel_angle_rad: f64,
    /// Station of the rear axle along the route, metres.
    pub route_station_m: f64,
    /// Route completion so far, percent.
    pub route_completion_pct: f64,
    /// Infractions registered during the interval ending at this frame.
    pub new_infractions: Vec<Infraction>,
    /// Extra views off the recorded pose ([`SimConfig::views`]; empty on most frames).
    pub views: Vec<ShiftedView>,
}

/// A junction grant the ego holds: node, connector and the route station where it ends.
#[derive(Debug, Clone, Copy)]
struct Grant {
    node: NodeId,
    connector: LaneId,
    end_m: f64,
}

/// One drive of one route.
pub struct Simulation<'w> {
    world: &'w World,
    route: Route,
    config: SimConfig,
    scene: Scene,
    traffic: Traffic,
    junctions: Junctions,
    state: VehicleState,
    monitor: RouteMonitor,
    weather: Weather,
    frame_index: u64,
    time: Timestamp,
    exposure_drift: f64,
    label: ExpertCommand,
    progress_m: f64,
    grants: Vec<Grant>,
    started: bool,
    finished: bool,
    infractions_seen: usize,
}

impl std::fmt::Debug for Simulation<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulation")
            .field("town", &self.world.spec.name)
            .field("frame_index", &self.frame_index)
            .field("time", &self.time)
            .field("state", &self.state)
            .field("status", &self.monitor.status())
            .finish_non_exhaustive()
    }
}

impl<'w> Simulation<'w> {
    /// The ego at rest at the start of `route`, traffic spawned, nothing stepped yet.
    ///
    /// # Errors
    /// [`SimError::Config`] for an invalid configuration.
    pub fn new(world: &'w World, route: Route, config: SimConfig) -> Result<Self, SimError> {
        config.validate()?;
        let weather = match &config.weather {
            Some(name) => Weather::by_name(name).ok_or_else(|| SimError::config("weather", "unknown"))?,
            None => world.weather(),
        };
        let start = route.points()[0];
        let state = VehicleState::at_rest(start.position_m[0], start.position_m[1], start.heading_rad);
        let count = config.traffic_vehicles.unwrap_or(world.spec.traffic.vehicles);
        let traffic = Traffic::spawn(
            &world.graph,
            count,
            world.spec.traffic.speed_mps,
            V2::new(start.position_m[0], start.position_m[1]),
            world.stream(Stream::Traffic, 0),
        );
        let paint: Vec<_> = traffic
            .cars
            .iter()
            .map(|c| {
                let cars = world.palette.cars;
                #[expect(clippy::cast_possible_truncation, reason = "an index into a short list")]
                let i =
                    (hash3(world.seed, Stream::Traffic as u64, u64::from(c.id)) % cars.len() as u64) as usize;
                cars[i]
            })
            .collect();
        let scene = Scene::build(world, &config.vehicle, &paint);
        let monitor = RouteMonitor::new(&route, world.graph.lane_width_m, config.criteria.clone());
        let mut sim = Self {
            world,
            route,
            config,
            scene,
            traffic,
            junctions: Junctions::new(&world.graph),
            state,
            monitor,
            weather,
            frame_index: 0,
            time: Timestamp(0),
            exposure_drift: 0.0,
            label: ExpertCommand::default(),
            progress_m: 0.0,
            grants: Vec::new(),
            started: false,
            finished: false,
            infractions_seen: 0,
        };
        sim.place_bodies();
        sim.scene.step();
        Ok(sim)
    }

    /// The route being driven.
    #[must_use]
    pub fn route(&self) -> &Route {
        &self.route
    }

    /// The ego's state.
    #[must_use]
    pub fn vehicle_state(&self) -> &VehicleState {
        &self.state
    }

    /// The weather of this run.
    #[must_use]
    pub fn weather(&self) -> &Weather {
        &self.weather
    }

    /// Whether the route has ended (completed or failed).
    #[must_use]
    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// The route's score so far (final once [`Simulation::is_finished`]).
    #[must_use]
    pub fn score(&self) -> RouteScore {
        self.monitor.score(&self.route)
    }

    /// The next frame, with the expert driving. The first call returns the frame at t = 0
    /// without moving; `None` once the route has ended.
    ///
    /// # Errors
    /// Only if a produced LiDAR scan broke an invariant (a bug).
    pub fn step(&mut self) -> Result<Option<Record>, SimError> {
        let cmd = self.label.steering_wheel_angle_rad;
        self.step_with_steering(cmd)
    }

    /// The next frame, holding the steering-wheel command `steering_wheel_angle_rad` (rad,
    /// positive = right) over the interval; the expert still controls the speed. The first
    /// call returns the frame at t = 0 and ignores the command.
    ///
    /// # Errors
    /// Only if a produced LiDAR scan broke an invariant (a bug).
    pub fn step_with_steering(&mut self, steering_wheel_angle_rad: f64) -> Result<Option<Record>, SimError> {
        if self.finished {
            return Ok(None);
        }
        let mut sweep = Sweep::default();
        let noise_seed = hash3(self.world.seed, Stream::Sensors as u64, self.frame_index);
        let applied = if self.started {
            steering_wheel_angle_rad
        } else {
            0.0
        };
        if self.started {
            self.advance(steering_wheel_angle_rad, &mut sweep, noise_seed);
        } else {
            self.started = true;
            let pose = self.world_from_vehicle();
            self.cast_columns(&mut sweep, noise_seed, 0..self.columns(), (&pose, &pose), 0);
        }
        let record = self.record(sweep, noise_seed, applied)?;
        if self.monitor.status() != RouteStatus::Running {
            self.finished = true;
        }
        Ok(Some(record))
    }

    fn columns(&self) -> usize {
        self.config.lidar.as_ref().map_or(0, |l| l.columns)
    }

    /// `world_from_vehicle` now, SSIL axes.
    fn world_from_vehicle(&self) -> Pose {
        world_from_vehicle_ssil(
            &self.world.terrain,
            self.state.x_m,
            self.state.y_m,
            self.state.yaw_rad,
            self.config.vehicle.params.wheelbase_m,
        )
    }

    fn ego_centre(&self) -> V2 {
        let b = &self.config.vehicle.body;
        V2::new(self.state.x_m, self.state.y_m)
            + unit_from_yaw(self.state.yaw_rad) * (b.length_m / 2.0 - b.rear_overhang_m)
    }

    fn ego_obstacle(&self) -> Obstacle {
        let b = &self.config.vehicle.body;
        Obstacle {
            actor: Actor::Ego,
            centre: self.ego_centre(),
            yaw_rad: self.state.yaw_rad,
            speed_mps: self.state.speed_mps,
            half_length_m: b.length_m / 2.0,
            half_width_m: b.width_m / 2.0,
        }
    }

    fn place_bodies(&mut self) {
        let pose = self.world_from_vehicle();
        self.scene.set_ego(&pose);
        for (i, car) in self.traffic.cars.iter().enumerate() {
            let (c, yaw) = car.pose(&self.world.graph);
            let p = crate::scene::iso_from_ssil_body(&world_from_vehicle_ssil(
                &self.world.terrain,
                c.x,
                c.y,
                yaw,
                0.0,
            ));
            self.scene.set_traffic(i, &p);
        }
    }

    fn cast_columns(
        &self,
        sweep: &mut Sweep,
        noise_seed: u64,
        columns: std::ops::Range<usize>,
        poses: (&Pose, &Pose),
        substep: u32,
    ) {
        let Some(lidar) = &self.config.lidar else { return };
        let view = LidarView {
            scene: &self.scene,
            surface: &self.world.surface,
            noise_seed,
        };
        let cols = lidar.columns as f64;
        let n = f64::from(self.config.physics_steps_per_frame);
        let period_s = self.config.frame_period_ns as f64 * 1e-9;
        let timing = move |j: usize| {
            let tau = (j + 1) as f64 / cols; // fraction of the frame period
            let fraction = (tau * n - f64::from(substep)).clamp(0.0, 1.0);
            (fraction, (tau - 1.0) * period_s)
        };
        sweep.cast(&view, lidar, columns, poses, &timing);
    }

    /// The speed controller's acceleration now (junction grants updated).
    fn ego_accel(&mut self, obstacles: &[Obstacle]) -> (f64, f64) {
        let b = &self.config.vehicle.body;
        let front_m = self.progress_m + b.length_m - b.rear_overhang_m;
        let rear_m = self.progress_m - b.rear_overhang_m;
        // Release junctions the whole car has left.
        let mut i = 0;
        while i < self.grants.len() {
            if rear_m > self.grants[i].end_m + 0.5 {
                let g = self.grants.remove(i);
                self.junctions.release(g.node, Actor::Ego);
            } else {
                i += 1;
            }
        }
        let graph = &self.world.graph;
        let mut stop_gap: Option<f64> = None;
        let approach =
            (self.state.speed_mps.powi(2) / (2.0 * self.config.expert.comfort_decel_mps2) + 10.0).max(14.0);
        let pieces: Vec<(LaneId, f64)> = self.route.pieces().collect();
        for (k, &(lane, start_m)) in pieces.iter().enumerate() {
            let Some(node) = graph.lanes[lane].connector_node() else {
                continue;
            };
            if !graph.nodes[node].is_junction() {
                continue;
            }
            let end_m = pieces.get(k + 1).map_or(self.route.length_m(), |p| p.1);
            if end_m < rear_m || start_m - front_m > approach {
                continue;
            }
            if self.grants.iter().any(|g| g.connector == lane) {
                continue;
            }
            let exit = graph.lanes[lane].successors[0];
            let inside = front_m > start_m - 0.5;
            let free = inside || lane_start_free(graph, exit, b.length_m + 3.0, obstacles, Actor::Ego);
            if self.junctions.request(graph, node, Actor::Ego, lane, free) || inside {
                if !self.junctions.holds(node, Actor::Ego, lane) {
                    // Already inside without a grant (e.g. pushed in): take it.
                    self.junctions.release(node, Actor::Ego);
                    let _ = self.junctions.request(graph, node, Actor::Ego, lane, true);
                }
                self.grants.push(Grant {
                    node,
                    connector: lane,
                    end_m,
                });
            } else {
                stop_gap = Some(start_m - front_m - 0.5);
                break;
            }
        }
        // Traffic ahead on the route.
        let line = self.route.line();
        let mut leader: Option<(f64, f64)> = stop_gap.map(|g| (g.max(0.05), 0.0));
        for o in obstacles {
            if o.actor == Actor::Ego || (o.centre - self.ego_centre()).norm() > 70.0 {
                continue;
            }
            let p = line.project_window(o.centre, front_m - 2.0, front_m + 60.0);
            if p.distance_m > 1.0 + o.half_width_m || p.station_m < front_m - 1.0 {
                continue;
            }
            let gap = p.station_m - front_m - o.half_length_m;
            let dir = line.smooth_direction_at(p.station_m);
            let v = (o.speed_mps * unit_from_yaw(o.yaw_rad).dot(&dir)).max(0.0);
            if leader.is_none_or(|(g, _)| gap < g) {
                leader = Some((gap, v));
            }
        }
        let limit = self.world.spec.road.speed_limit_mps;
        let target = curve_speed_mps(&self.config.expert, &self.route, self.progress_m, front_m, limit);
        (
            expert_accel(&self.config.expert, self.state.speed_mps, target, leader),
            target,
        )
    }

    fn update_progress(&mut self) {
        let p = self.route.line().project_window(
            V2::new(self.state.x_m, self.state.y_m),
            (self.progress_m - 5.0).max(0.0),
            self.progress_m + 20.0,
        );
        if p.distance_m < 20.0 {
            self.progress_m = self.progress_m.max(p.station_m);
        }
    }

    /// One frame interval of physics.
    fn advance(&mut self, steering_cmd: f64, sweep: &mut Sweep, noise_seed: u64) {
        let n = self.config.physics_steps_per_frame;
        let dt_ns = self.config.frame_period_ns / i64::from(n);
        let dt = dt_ns as f64 * 1e-9;
        let cols = self.columns();
        let t_start = self.time;
        for k in 0..n {
            let pose_start = self.world_from_vehicle();
            let before = self.state;
            let mut obstacles: Vec<Obstacle> = self
                .traffic
                .cars
                .iter()
                .map(|c| c.obstacle(&self.world.graph))
                .collect();
            obstacles.push(self.ego_obstacle());
            let (accel, _) = self.ego_accel(&obstacles);
            step_vehicle(&self.config.vehicle, &mut self.state, dt, steering_cmd, accel);
            let ego = self.ego_obstacle();
            self.traffic
                .step(&self.world.graph, &mut self.junctions, &ego, dt);
            self.place_bodies();
            self.scene.step();
            let now = if k + 1 == n {
                t_start + self.config.frame_period_ns
            } else {
                t_start + dt_ns * i64::from(k + 1)
            };
            let pose_end = self.world_from_vehicle();
            let contacts = self.scene.ego_contacts(&pose_end);
            if !contacts.is_empty() {
                self.monitor.collide(&contacts, now, self.ego_centre());
                // The crash stops the car where it was.
                self.state = before;
                self.state.speed_mps = 0.0;
                self.state.lateral_velocity_mps = 0.0;
                self.state.yaw_rate_rad_s = 0.0;
            }
            self.update_progress();
            let centre = self.ego_centre();
            let drivable = self.world.surface.classify(centre).is_drivable();
            self.monitor
                .update(&self.route, now, dt, centre, self.state.speed_mps, drivable);
            let pose_end = self.world_from_vehicle();
            // The LiDAR columns fired during this step: tau in (k/n, (k+1)/n].
            if cols > 0 {
                let (n_us, k_us) = (n as usize, k as usize);
                let (first, last) = ((k_us * cols) / n_us, ((k_us + 1) * cols) / n_us);
                self.cast_columns(sweep, noise_seed, first..last, (&pose_start, &pose_end), k);
            }
            self.time = now;
            if self.monitor.status() != RouteStatus::Running {
                // Finish the frame's timing without moving further.
                self.time = t_start + self.config.frame_period_ns;
                if cols > 0 && k + 1 < n {
                    let from = (((k as usize) + 1) * cols) / n as usize;
                    self.cast_columns(sweep, noise_seed, from..cols, (&pose_end, &pose_end), k + 1);
                }
                break;
            }
        }
        self.frame_index += 1;
    }

    fn render_view<'a>(&'a self, camera: &CameraConfig, noise_seed: u64) -> RenderView<'a> {
        RenderView {
            scene: &self.scene,
            surface: &self.world.surface,
            terrain: &self.world.terrain,
            palette: &self.world.palette,
            weather: &self.weather,
            noise_seed,
            exposure: (1.0 + camera.exposure_jitter * self.exposure_drift).max(0.2),
        }
    }

    /// This frame's extra views ([`SimConfig::views`]): each rendered from the offset pose,
    /// with the expert's command from there.
    fn shifted_views(&self, noise_seed: u64) -> Vec<ShiftedView> {
        let (Some(aug), Some(camera)) = (&self.config.views, &self.config.camera) else {
            return Vec::new();
        };
        let offsets = aug.offsets(self.world.seed, self.frame_index);
        offsets
            .into_iter()
            .enumerate()
            .map(|(j, offset)| {
                let mut state = self.state;
                let fwd = unit_from_yaw(state.yaw_rad);
                let shifted = V2::new(state.x_m, state.y_m) + right_of(fwd) * offset.right_m;
                state.x_m = shifted.x;
                state.y_m = shifted.y;
                state.yaw_rad -= offset.yaw_right_rad;
                let world_from_vehicle = world_from_vehicle_ssil(
                    &self.world.terrain,
                    state.x_m,
                    state.y_m,
                    state.yaw_rad,
                    self.config.vehicle.params.wheelbase_m,
                );
                let seed = hash3(noise_seed, 0x7669_6577, j as u64);
                let image = render(
                    &self.render_view(camera, seed),
                    camera,
                    &(world_from_vehicle * camera.vehicle_from_camera),
                    self.time,
                );
                let wheel = pure_pursuit_wheel_angle(
                    &self.config.expert,
                    &self.config.vehicle,
                    &state,
                    &self.route,
                    self.progress_m,
                );
                ShiftedView {
                    offset,
                    camera: image,
                    expert: ExpertCommand {
                        steering_wheel_angle_rad: self.config.vehicle.params.steering_from_wheel_angle(wheel),
                        wheel_angle_rad: wheel,
                        target_speed_mps: self.label.target_speed_mps,
                    },
                    world_from_vehicle,
                }
            })
            .collect()
    }

    fn record(&mut self, sweep: Sweep, noise_seed: u64, applied: f64) -> Result<Record, SimError> {
        let world_from_vehicle = self.world_from_vehicle();
        let lidar = match &self.config.lidar {
            Some(_) => Some(sweep.finish(self.time)?),
            None => None,
        };
        // Exposure drifts as an AR(1) process around 1.
        self.exposure_drift = 0.9 * self.exposure_drift + 0.44 * gaussian(hash3(noise_seed, 0xE, 0));
        let camera = self.config.camera.as_ref().map(|c| {
            render(
                &self.render_view(c, noise_seed),
                c,
                &(world_from_vehicle * c.vehicle_from_camera),
                self.time,
            )
        });
        // The expert's label at this instant.
        let wheel = pure_pursuit_wheel_angle(
            &self.config.expert,
            &self.config.vehicle,
            &self.state,
            &self.route,
            self.progress_m,
        );
        let b = &self.config.vehicle.body;
        let front_m = self.progress_m + b.length_m - b.rear_overhang_m;
        let target = curve_speed_mps(
            &self.config.expert,
            &self.route,
            self.progress_m,
            front_m,
            self.world.spec.road.speed_limit_mps,
        );
        self.label = ExpertCommand {
            steering_wheel_angle_rad: self.config.vehicle.params.steering_from_wheel_angle(wheel),
            wheel_angle_rad: wheel,
            target_speed_mps: target,
        };
        let views = self.shifted_views(noise_seed);
        let instruction: Instruction = self.route.instruction_at(front_m);
        let score = self.monitor.score(&self.route);
        let new_infractions: Vec<Infraction> = score
            .infractions
            .iter()
            .filter(|i| i.kind != crate::scoring::InfractionKind::OutsideRouteLanes)
            .skip(self.infractions_seen)
            .cloned()
            .collect();
        self.infractions_seen += new_infractions.len();
        Ok(Record {
            frame: Frame {
                timestamp: self.time,
                camera,
                lidar,
                vehicle_from_lidar: self.config.lidar.as_ref().map(|l| l.vehicle_from_lidar),
                steering_wheel_angle_rad: Some(steering_wheel_angle_rad(&self.config.vehicle, &self.state)),
                speed_mps: Some(self.state.speed_mps),
                instruction: Some(instruction),
                world_from_vehicle: Some(world_from_vehicle),
            },
            expert: self.label,
            applied_steering_wheel_angle_rad: applied,
            route_station_m: self.progress_m,
            route_completion_pct: self.monitor.completion_pct(&self.route),
            new_infractions,
            views,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::{Material, ObjectKind, Pattern, Shape, StaticObject};
    use crate::scoring::InfractionKind;
    use crate::town::TownSpec;
    use nalgebra::Vector3;

    /// The test town, no traffic, a route whose first 60 m are on one road lane, and an object
    /// of `kind` across the lane 35 m ahead of the start.
    fn scripted(kind: ObjectKind) -> (World, Route, SimConfig) {
        let spec = TownSpec::builtin("town10").expect("spec");
        let mut world = World::new(&spec, 3).expect("world");
        let route = (0..200)
            .map(|i| world.sample_route(i, 150.0, 600.0).expect("route"))
            .find(|r| world.graph.lanes[r.lanes()[0]].length_m() > 60.0)
            .expect("a route with a long first lane");
        let line = route.line();
        let c = line.point_at(35.0);
        let d = line.smooth_direction_at(35.0);
        let z = world.terrain.height_m(c.x, c.y);
        let (shape, zc) = match kind {
            ObjectKind::ParkedCar => (Shape::Box([2.25, 0.92, 0.35]), z + 0.6),
            _ => (Shape::Box([0.15, 3.0, 1.5]), z + 1.5),
        };
        world.objects.push(StaticObject {
            kind,
            id: 999_999,
            shape,
            centre_m: Vector3::new(c.x, c.y, zc),
            yaw_rad: d.y.atan2(d.x),
            material: Material {
                albedo: [0.5; 3],
                pattern: Pattern::Flat,
                reflectivity: 0.5,
            },
        });
        let mut config = SimConfig::default_q7().without_sensors();
        config.traffic_vehicles = Some(0);
        config.criteria.blocked_time_s = 4.0;
        (world, route, config)
    }

    #[test]
    fn a_scripted_crash_into_a_wall_is_one_static_collision_then_blocked() {
        let (world, route, config) = scripted(ObjectKind::Wall);
        let mut sim = Simulation::new(&world, route, config).expect("sim");
        let mut frames = 0;
        while let Some(rec) = sim.step().expect("step") {
            frames += 1;
            assert!(frames < 2000, "the route never ended");
            if !rec.new_infractions.is_empty() {
                assert!(
                    rec.frame.speed_mps.expect("speed") < 1e-9,
                    "the crash stops the car"
                );
            }
        }
        let score = sim.score();
        assert_eq!(
            score.count(InfractionKind::CollisionStatic),
            1,
            "{:?}",
            score.infractions
        );
        assert_eq!(score.count(InfractionKind::CollisionVehicle), 0);
        assert_eq!(score.status, RouteStatus::Failed(InfractionKind::AgentBlocked));
        assert!((score.infraction_penalty - 0.65).abs() < 1e-12);
        // Stopped about 35 m in: the wall is the only thing hit.
        assert!(score.route_completion_pct > 0.0 && score.route_completion_pct < 100.0);
        assert!((score.driving_score_pct - 0.65 * score.route_completion_pct).abs() < 1e-9);
        let hit = score
            .infractions
            .iter()
            .find(|i| i.kind == InfractionKind::CollisionStatic)
            .expect("hit");
        assert_eq!(hit.other.as_deref(), Some("wall 999999"));
    }

    #[test]
    fn a_scripted_crash_into_a_parked_car_is_a_vehicle_collision() {
        let (world, route, config) = scripted(ObjectKind::ParkedCar);
        let mut sim = Simulation::new(&world, route, config).expect("sim");
        while sim.step().expect("step").is_some() {}
        let score = sim.score();
        assert_eq!(
            score.count(InfractionKind::CollisionVehicle),
            1,
            "{:?}",
            score.infractions
        );
        assert!((score.infraction_penalty - 0.60).abs() < 1e-12);
    }

    #[test]
    fn steering_off_the_road_is_detected() {
        let (mut world, route, config) = scripted(ObjectKind::Wall);
        world.objects.pop();
        let mut sim = Simulation::new(&world, route, config).expect("sim");
        // Full right lock from the start: off the road within metres.
        let lock = sim.config.vehicle.params.steering_from_wheel_angle(0.3);
        let mut frames = 0;
        while sim.step_with_steering(lock).expect("step").is_some() {
            frames += 1;
            assert!(frames < 3000);
        }
        let score = sim.score();
        assert!(
            score.count(InfractionKind::LeftDrivableArea) >= 1,
            "{:?}",
            score.infractions
        );
        assert_ne!(score.status, RouteStatus::Completed);
        assert!(score.driving_score_pct <= score.route_completion_pct);
    }

    #[test]
    fn lidar_columns_are_split_over_the_physics_steps_without_gaps() {
        let (world, route, mut config) = scripted(ObjectKind::Wall);
        config.lidar = Some(LidarConfig {
            dropout_probability: 0.0,
            ..LidarConfig::vlp16().with_columns(250)
        });
        config.physics_steps_per_frame = 3;
        let mut sim = Simulation::new(&world, route, config).expect("sim");
        for _ in 0..3 {
            let rec = sim.step().expect("step").expect("frame");
            let scan = rec.frame.lidar.expect("lidar");
            let mut times: Vec<f32> = scan.time_offset_s().expect("t").to_vec();
            times.dedup();
            // Every column fired once per frame (ground below returns for the lower beams).
            assert_eq!(times.len(), 250);
            assert!((times[0] + 0.1 - 0.1 / 250.0).abs() < 1e-6 && times[249].abs() < 1e-6);
        }
    }
}

#[cfg(test)]
mod view_tests {
    use super::*;
    use crate::town::TownSpec;

    /// On a straight first lane, a view shifted right and not turned sees the lane moved left
    /// and gets a command to steer left of the recorded one; a left shift the opposite.
    #[test]
    fn shifted_views_are_rendered_off_the_pose_and_labelled_back_towards_the_path() {
        let spec = TownSpec::builtin("town10").expect("spec");
        let world = World::new(&spec, 3).expect("world");
        let route = (0..200)
            .map(|i| world.sample_route(i, 150.0, 600.0).expect("route"))
            .find(|r| world.graph.lanes[r.lanes()[0]].length_m() > 60.0)
            .expect("a route with a long first lane");
        let mut config = SimConfig::default_q7();
        config.lidar = None;
        config.camera = Some(CameraConfig::front_4_to_1(64));
        config.traffic_vehicles = Some(0);
        config.views = Some(ViewAugmentation {
            views_per_frame: 2,
            max_yaw_rad: 0.0,
            ..ViewAugmentation::default()
        });
        let mut sim = Simulation::new(&world, route, config).expect("sim");
        let mut checked = 0;
        for _ in 0..30 {
            let rec = sim.step().expect("step").expect("frame");
            let base = rec.frame.camera.as_ref().expect("camera");
            if sim.frame_index % 2 == 1 {
                assert!(rec.views.is_empty());
            }
            for v in &rec.views {
                let cmd = rec.expert.steering_wheel_angle_rad;
                let delta = v.expert.steering_wheel_angle_rad - cmd;
                assert!(
                    delta * v.offset.right_m < -0.01,
                    "{:?}: {cmd} → {}",
                    v.offset,
                    v.expert.steering_wheel_angle_rad
                );
                assert_ne!(v.camera.image, base.image);
                let moved = v.world_from_vehicle.translation.vector
                    - rec.frame.world_from_vehicle.expect("pose").translation.vector;
                assert!((moved.norm() - v.offset.right_m.abs()).abs() < 0.05, "{moved:?}");
                checked += 1;
            }
        }
        assert!(checked >= 20, "{checked}");
    }
}
