//! The per-sweep pipeline (KISS-ICP's `RegisterFrame`, methods.md §B.2).

use dataset::LidarScan;
use spatial::{Pose, Timestamp};

use crate::adaptive_threshold::AdaptiveThreshold;
use crate::config::{DeskewMode, OdometryConfig, Residual};
use crate::deskew::{azimuth_times, deskew, sweep_motion};
use crate::error::OdometryError;
use crate::loam;
use crate::preprocess::{crop, voxel_downsample};
use crate::registration::{Degeneracy, Registration, RegistrationParams, register};
use crate::{Point, VoxelMap};

/// Something the caller must know about one frame; the pose is still returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameWarning {
    /// No point survived the range crop: the pose is the constant-velocity prediction.
    EmptyScan,
    /// Too few correspondences to register: the pose is the prediction.
    TooFewCorrespondences,
}

/// The outcome of one sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameResult {
    /// The sensor pose in the frame of the first sweep (sensor axes).
    pub first_from_sensor: Pose,
    /// Gauss–Newton iterations.
    pub iterations: usize,
    /// Whether registration converged (always `true` for the first frame, which defines the map).
    pub converged: bool,
    /// How well the scene constrains the motion.
    pub degeneracy: Degeneracy,
    /// Points used for registration after downsampling.
    pub source_points: usize,
    /// Correspondences of the final iteration.
    pub correspondences: usize,
    /// The adaptive threshold σ used, metres.
    pub sigma_m: f64,
    /// A warning, if any.
    pub warning: Option<FrameWarning>,
}

/// LiDAR odometry over a sequence of sweeps.
#[derive(Debug, Clone)]
pub struct Odometry {
    config: OdometryConfig,
    map: VoxelMap,
    coarse_map: VoxelMap,
    edge_map: VoxelMap,
    plane_map: VoxelMap,
    threshold: AdaptiveThreshold,
    last_pose: Pose,
    last_delta: Pose,
    last_timestamp: Option<Timestamp>,
    /// Seconds between the last two sweeps, where both had a timestamp.
    last_interval_s: Option<f64>,
    frames: usize,
}

/// Iteration cap of a re-deskew pass's registration.
const REFINE_MAX_ITERATIONS: usize = 30;

/// The time a sweep spans, from its points' times (seconds).
fn sweep_span_s(times: &[f64]) -> f64 {
    let (lo, hi) = times
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &t| {
            (lo.min(t), hi.max(t))
        });
    if hi >= lo { hi - lo } else { 0.0 }
}

impl Odometry {
    /// A new odometry.
    ///
    /// # Errors
    /// If the configuration is invalid.
    pub fn new(config: OdometryConfig) -> Result<Self, OdometryError> {
        config.validate()?;
        Ok(Self {
            map: VoxelMap::new(config.voxel_size_m, config.max_points_per_voxel),
            coarse_map: VoxelMap::new(4.0 * config.voxel_size_m, config.max_points_per_voxel),
            // A-LOAM's HDL-64 map resolutions: edges 0.4 m, planes 0.8 m (one point per cell).
            edge_map: VoxelMap::points_only(0.4, 1),
            plane_map: VoxelMap::points_only(0.8, 1),
            threshold: AdaptiveThreshold::new(
                config.initial_threshold_m,
                config.min_motion_m,
                config.max_range_m,
            ),
            config,
            last_pose: Pose::identity(),
            last_delta: Pose::identity(),
            last_timestamp: None,
            last_interval_s: None,
            frames: 0,
        })
    }

    /// The local map.
    #[must_use]
    pub fn map(&self) -> &VoxelMap {
        &self.map
    }

    /// The second sweep has no velocity estimate: a vehicle moves forward, so try starting points
    /// every metre up to `forward_search_m` ahead, refine each briefly, and keep the one with the
    /// most correspondences within 0.3 m. Without it a zero-motion guess locks onto the ground
    /// and the walls along the road when the first step is metres long (2 Hz keyframes).
    fn forward_search(&self, source: &[Point], guess: &Pose, axes: spatial::AxisConvention) -> Pose {
        let forward = axes.to_from(spatial::AxisConvention::Ssil).inverse() * Point::y();
        let cfg = &self.config;
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "small positive count"
        )]
        let steps = cfg.forward_search_m.floor() as usize;
        let params = RegistrationParams {
            max_correspondence_m: 2.0 * cfg.voxel_size_m,
            kernel_scale: cfg.voxel_size_m,
            kernel_floor: cfg.voxel_size_m,
            point_weight: cfg.point_weight,
            residual: cfg.residual,
            max_iterations: 15,
            convergence: cfg.convergence,
        };
        let inlier_radius = 0.3 * cfg.voxel_size_m;
        (0..=steps)
            .map(|k| {
                let start = guess
                    * Pose::from_parts((forward * k as f64).into(), nalgebra::UnitQuaternion::identity());
                let refined = register(source, &self.map, &start, &params).map_from_sensor;
                let inliers = source
                    .iter()
                    .filter(|p| {
                        self.map
                            .nearest(&(refined * nalgebra::Point3::from(**p)).coords, inlier_radius)
                            .is_some()
                    })
                    .count();
                (inliers, refined)
            })
            .max_by_key(|(inliers, _)| *inliers)
            .map_or(*guess, |(_, pose)| pose)
    }

    /// The LOAM-style path: features per ring, scan-to-map against edge and plane maps.
    fn register_loam(&mut self, points: &[Point], scan: &LidarScan) -> FrameResult {
        let cfg = &self.config;
        let (lo, hi) = (
            cfg.min_range_m * cfg.min_range_m,
            cfg.max_range_m * cfg.max_range_m,
        );
        let mut kept = Vec::with_capacity(points.len());
        let mut rings = Vec::with_capacity(points.len());
        for (i, p) in points.iter().enumerate() {
            let r2 = p.norm_squared();
            if r2 <= lo || r2 >= hi {
                continue;
            }
            let ring = match scan.ring() {
                Some(r) => Some(r[i]),
                None => loam::ring_from_elevation(p, cfg.loam_beams),
            };
            if let Some(ring) = ring {
                kept.push(*p);
                rings.push(ring);
            }
        }
        let features = loam::extract_features(&kept, &rings);
        let features = loam::Features {
            edges: voxel_downsample(&features.edges, 0.4),
            planes: voxel_downsample(&features.planes, 0.8),
        };
        let guess = self.last_pose * self.last_delta;
        let mut result = FrameResult {
            first_from_sensor: guess,
            iterations: 0,
            converged: self.frames == 0,
            degeneracy: Degeneracy::default(),
            source_points: features.edges.len() + features.planes.len(),
            correspondences: 0,
            sigma_m: self.threshold.sigma_m(),
            warning: None,
        };
        if kept.is_empty() {
            result.warning = Some(FrameWarning::EmptyScan);
        } else if !self.edge_map.is_empty() {
            let reg = loam::register_features(
                &features,
                &loam::FeatureTree::new(&self.edge_map.points()),
                &loam::FeatureTree::new(&self.plane_map.points()),
                &guess,
                cfg.max_iterations,
                cfg.convergence,
            );
            if reg.correspondences < 10 {
                result.warning = Some(FrameWarning::TooFewCorrespondences);
            }
            result.first_from_sensor = reg.map_from_sensor;
            result.iterations = reg.iterations;
            result.converged = reg.converged;
            result.degeneracy = reg.degeneracy;
            result.correspondences = reg.correspondences;
            self.threshold.update(&(guess.inverse() * reg.map_from_sensor));
        }
        result.first_from_sensor.rotation =
            nalgebra::UnitQuaternion::new_normalize(result.first_from_sensor.rotation.into_inner());
        let pose = result.first_from_sensor;
        let to_world = |v: &[Point]| -> Vec<Point> {
            v.iter()
                .map(|p| (pose * nalgebra::Point3::from(*p)).coords)
                .collect()
        };
        self.edge_map.update(
            &to_world(&features.edges),
            &pose.translation.vector,
            cfg.max_range_m,
        );
        self.plane_map.update(
            &to_world(&features.planes),
            &pose.translation.vector,
            cfg.max_range_m,
        );
        self.last_delta = self.last_pose.inverse() * pose;
        self.last_pose = pose;
        self.last_timestamp = scan.timestamp().or(self.last_timestamp);
        self.frames += 1;
        result
    }

    /// Registers the next sweep.
    pub fn register(&mut self, scan: &LidarScan) -> FrameResult {
        let points: Vec<Point> = scan
            .points_m()
            .iter()
            .map(|p| Point::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
            .collect();
        let interval_s = match (self.last_timestamp, scan.timestamp()) {
            (Some(a), Some(b)) if b > a => Some((b - a) as f64 * 1e-9),
            _ => None,
        };
        // Per-point times and the interval they are scaled by, where the sweep is deskewed.
        // The first two sweeps are left as they are: the first has no motion to deskew with,
        // and the second, deskewed with its own, no longer matched the first one's distortion in
        // the map (its per-step yaw error went from 0.19° to 0.30° on 2 Hz keyframes).
        let timing: Option<(Vec<f64>, f64)> = match self.config.deskew {
            DeskewMode::Off => None,
            _ if self.frames < 2 => None,
            // Neither per-point times nor a scan time: the times within the sweep (from the
            // azimuth) and the time since the last sweep (one sweep period) would both be
            // guesses, and the second is wrong by the stride for keyframes (2 Hz nuScenes
            // keyframes exported to PCD): a whole 0.5 s step was smeared over one sweep.
            // KISS-ICP deskews only scans with times, too.
            DeskewMode::Auto { .. } if interval_s.is_none() && scan.time_offset_s().is_none() => None,
            DeskewMode::Auto { sweep_period_s } => {
                let times: Vec<f64> = match scan.time_offset_s() {
                    Some(t) => t.iter().map(|&v| f64::from(v)).collect(),
                    None => azimuth_times(&points, scan.axes(), sweep_period_s),
                };
                Some((times, interval_s.unwrap_or(sweep_period_s)))
            }
        };
        let raw = points;
        let deskewed = timing
            .as_ref()
            .map(|(times, interval)| deskew(&raw, times, &self.last_delta, *interval));
        let points: &[Point] = deskewed.as_deref().unwrap_or(&raw);
        if self.config.residual == Residual::LoamFeatures {
            return self.register_loam(points, scan);
        }
        let cfg = &self.config;
        let frame = crop(points, cfg.min_range_m, cfg.max_range_m);
        let mut map_points = voxel_downsample(&frame, cfg.map_downsample_factor * cfg.voxel_size_m);
        let source = voxel_downsample(&map_points, cfg.source_downsample_factor * cfg.voxel_size_m);
        let sigma = self.threshold.sigma_m();
        let mut guess = self.last_pose * self.last_delta;
        if self.frames == 1 && cfg.forward_search_m > 0.0 && !self.map.is_empty() && !source.is_empty() {
            guess = self.forward_search(&source, &guess, scan.axes());
        }
        let mut result = FrameResult {
            first_from_sensor: guess,
            iterations: 0,
            converged: self.frames == 0,
            degeneracy: Degeneracy::default(),
            source_points: source.len(),
            correspondences: 0,
            sigma_m: sigma,
            warning: None,
        };
        if frame.is_empty() {
            result.warning = Some(FrameWarning::EmptyScan);
        } else if !self.map.is_empty() {
            // While the motion is uncertain by more than two voxels (the first sweeps, or
            // metre-scale steps between 2 Hz keyframes), a coarse map four voxels wide finds the
            // basin first; the fine registration then starts from there with a one-voxel kernel.
            // At 10 Hz a constant-velocity prediction is off by centimetres even while the
            // adaptive σ is still near its initial value, so the stage is skipped there: it is
            // for sparse sweeps (more than 0.15 s apart, or steps over 1.5 voxels) and the
            // first sweeps.
            let step_m = self.last_delta.translation.vector.norm();
            let sparse = interval_s.is_some_and(|dt| dt > 0.15) || step_m > 1.5 * cfg.voxel_size_m;
            let coarse = cfg.coarse_stage
                && (self.frames <= 2 || sparse)
                && 3.0 * sigma > 2.0 * cfg.voxel_size_m
                && !self.coarse_map.is_empty();
            let (start, start_kernel) = if coarse {
                let coarse_reg = register(
                    &voxel_downsample(&map_points, 2.0 * cfg.voxel_size_m),
                    &self.coarse_map,
                    &guess,
                    &RegistrationParams {
                        max_correspondence_m: 3.0 * sigma,
                        kernel_scale: sigma.max(4.0 * cfg.voxel_size_m),
                        kernel_floor: cfg.voxel_size_m,
                        point_weight: cfg.point_weight,
                        residual: cfg.residual,
                        max_iterations: cfg.max_iterations,
                        convergence: cfg.convergence,
                    },
                );
                (coarse_reg.map_from_sensor, sigma.min(cfg.voxel_size_m))
            } else {
                (guess, sigma)
            };
            // Where a re-deskew pass follows, this pass only has to give the motion to deskew
            // with: a 10× looser tolerance halved the iterations at no measured cost in accuracy.
            let redeskew = timing.is_some() && cfg.deskew_passes > 1;
            let reg = register(
                &source,
                &self.map,
                &start,
                &RegistrationParams {
                    max_correspondence_m: 3.0 * sigma,
                    kernel_scale: start_kernel,
                    kernel_floor: cfg.kernel_floor_m,
                    point_weight: cfg.point_weight,
                    residual: cfg.residual,
                    max_iterations: cfg.max_iterations,
                    convergence: if redeskew {
                        10.0 * cfg.convergence
                    } else {
                        cfg.convergence
                    },
                },
            );
            // Deskewing with the previous step's velocity is off by however much the velocity
            // changed since: over a 0.5 s keyframe step that is most of the per-step yaw error
            // (a sweep sheared by a wrong yaw rate registers with a wrong yaw). Each further pass
            // deskews the raw sweep again with this step's own registered motion (at 10 Hz the
            // step is the sweep) and refines the pose from there with the narrow kernel.
            let mut reg = reg;
            if let Some((times, interval)) = &timing {
                for _ in 1..cfg.deskew_passes {
                    if reg.correspondences < 6 {
                        break;
                    }
                    let step = sweep_motion(
                        &(self.last_pose.inverse() * reg.map_from_sensor),
                        *interval,
                        &self.last_delta,
                        self.last_interval_s.unwrap_or(*interval),
                        sweep_span_s(times),
                    );
                    let again = crop(
                        &deskew(&raw, times, &step, *interval),
                        cfg.min_range_m,
                        cfg.max_range_m,
                    );
                    let again_map = voxel_downsample(&again, cfg.map_downsample_factor * cfg.voxel_size_m);
                    let again_source =
                        voxel_downsample(&again_map, cfg.source_downsample_factor * cfg.voxel_size_m);
                    let refined = register(
                        &again_source,
                        &self.map,
                        &reg.map_from_sensor,
                        &RegistrationParams {
                            max_correspondence_m: 3.0 * sigma,
                            kernel_scale: cfg.kernel_floor_m.min(sigma),
                            kernel_floor: cfg.kernel_floor_m,
                            point_weight: cfg.point_weight,
                            residual: cfg.residual,
                            // It starts in the basin (4–6 iterations on a simulated drive);
                            // the odd sweep that cycles between correspondence sets stops here.
                            max_iterations: cfg.max_iterations.min(REFINE_MAX_ITERATIONS),
                            convergence: cfg.convergence,
                        },
                    );
                    if refined.correspondences < 6 {
                        break;
                    }
                    reg = Registration {
                        iterations: reg.iterations + refined.iterations,
                        ..refined
                    };
                    map_points = again_map;
                    result.source_points = again_source.len();
                }
            }
            if reg.correspondences < 6 {
                result.warning = Some(FrameWarning::TooFewCorrespondences);
            }
            result.first_from_sensor = reg.map_from_sensor;
            result.iterations = reg.iterations;
            result.converged = reg.converged;
            result.degeneracy = reg.degeneracy;
            result.correspondences = reg.correspondences;
            self.threshold.update(&(guess.inverse() * reg.map_from_sensor));
        }
        // Re-normalise: `UnitQuaternion` products do not, and `last_pose⁻¹ · pose` (a conjugate,
        // exact only for unit norm) would square any norm error every frame.
        result.first_from_sensor.rotation =
            nalgebra::UnitQuaternion::new_normalize(result.first_from_sensor.rotation.into_inner());
        let pose = result.first_from_sensor;
        if !frame.is_empty() {
            let world: Vec<Point> = map_points
                .iter()
                .map(|p| (pose * nalgebra::Point3::from(*p)).coords)
                .collect();
            self.map.update(&world, &pose.translation.vector, cfg.max_range_m);
            if cfg.coarse_stage {
                let coarse_pts = voxel_downsample(&world, 2.0 * cfg.voxel_size_m);
                self.coarse_map
                    .update(&coarse_pts, &pose.translation.vector, cfg.max_range_m);
            }
        }
        self.last_delta = self.last_pose.inverse() * pose;
        self.last_pose = pose;
        self.last_timestamp = scan.timestamp().or(self.last_timestamp);
        self.last_interval_s = interval_s;
        self.frames += 1;
        result
    }
}
