//! A spinning LiDAR by ray casting: 16/32/64 beams, configurable columns, one revolution per
//! frame, range noise, dropouts, per-point ring and time, and the motion distortion of a real
//! sweep (each column is cast from the sensor pose at its own time).
//!
//! Points are in the **sensor frame** with ISO 8855 axes (x forward, y left, z up), like a
//! Velodyne's driver output. The head turns clockwise seen from above and starts behind the
//! vehicle; the frame's timestamp is the end of the sweep, so per-point time offsets lie in
//! `(−period, 0]`.

use std::ops::Range;

use dataset::LidarScan;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use spatial::{AxisConvention, Pose, Timestamp};

use crate::SimError;
use crate::noise::{gaussian_pair, hash3, unit};
use crate::polyline::V2;
use crate::scene::{Scene, Tag};
use crate::surface::{SurfaceKind, SurfaceMap};

/// A spinning LiDAR.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarConfig {
    /// Elevation of each beam, radians, ascending: the ring index is the position here.
    pub beam_elevations_rad: Vec<f64>,
    /// Firings per revolution.
    pub columns: usize,
    /// Returns closer than this are discarded, metres.
    pub min_range_m: f64,
    /// Largest range, metres.
    pub max_range_m: f64,
    /// Standard deviation of the Gaussian range noise, metres.
    pub range_noise_std_m: f64,
    /// Probability that a return is lost.
    pub dropout_probability: f64,
    /// The mount: `vehicle_from_lidar`, vehicle frame in SSIL axes, sensor frame in ISO axes.
    pub vehicle_from_lidar: Pose,
}

fn uniform_beams(n: usize, lo_deg: f64, hi_deg: f64) -> Vec<f64> {
    (0..n)
        .map(|i| (lo_deg + (hi_deg - lo_deg) * i as f64 / (n - 1) as f64).to_radians())
        .collect()
}

/// The default roof mount: 1.3 m ahead of the rear axle, 1.95 m above the ground, level.
#[must_use]
pub fn roof_mount() -> Pose {
    let ssil_from_iso = UnitQuaternion::from_rotation_matrix(&AxisConvention::Iso8855.ssil_from_self());
    Pose::from_parts(Translation3::new(0.0, 1.3, 1.95), ssil_from_iso)
}

impl LidarConfig {
    /// Velodyne VLP-16: 16 beams from −15° to +15°, 1024 columns, 100 m.
    #[must_use]
    pub fn vlp16() -> Self {
        Self {
            beam_elevations_rad: uniform_beams(16, -15.0, 15.0),
            columns: 1024,
            min_range_m: 0.9,
            max_range_m: 100.0,
            range_noise_std_m: 0.02,
            dropout_probability: 0.01,
            vehicle_from_lidar: roof_mount(),
        }
    }

    /// Velodyne HDL-32E: 32 beams from −30.67° to +10.67°, 1024 columns, 100 m.
    #[must_use]
    pub fn hdl32e() -> Self {
        Self {
            beam_elevations_rad: uniform_beams(32, -30.67, 10.67),
            ..Self::vlp16()
        }
    }

    /// Velodyne HDL-64E (KITTI): 64 beams from −24.9° to +2°, finer in the upper block,
    /// 2048 columns, 120 m.
    #[must_use]
    pub fn hdl64e() -> Self {
        let mut beams = uniform_beams(32, -24.9, -8.87);
        beams.extend(uniform_beams(32, -8.33, 2.0));
        Self {
            beam_elevations_rad: beams,
            columns: 2048,
            max_range_m: 120.0,
            ..Self::vlp16()
        }
    }

    /// The same sensor with `columns` firings per revolution.
    #[must_use]
    pub fn with_columns(mut self, columns: usize) -> Self {
        self.columns = columns;
        self
    }

    /// Checks the domain of every value.
    ///
    /// # Errors
    /// [`SimError::Config`] naming the field.
    pub fn validate(&self) -> Result<(), SimError> {
        if self.beam_elevations_rad.is_empty() || self.beam_elevations_rad.len() > usize::from(u16::MAX) {
            return Err(SimError::config(
                "lidar.beam_elevations_rad",
                "needs 1 to 65535 beams",
            ));
        }
        if self.beam_elevations_rad.windows(2).any(|w| w[1] <= w[0])
            || self
                .beam_elevations_rad
                .iter()
                .any(|e| e.abs() >= std::f64::consts::FRAC_PI_2)
        {
            return Err(SimError::config(
                "lidar.beam_elevations_rad",
                "must ascend strictly within ±90°",
            ));
        }
        if !(8..=16384).contains(&self.columns) {
            return Err(SimError::config(
                "lidar.columns",
                format!("must be in 8..=16384, got {}", self.columns),
            ));
        }
        if !(self.min_range_m >= 0.0 && self.max_range_m > self.min_range_m && self.max_range_m < 1000.0) {
            return Err(SimError::config(
                "lidar.max_range_m",
                "need 0 ≤ min < max < 1000 m",
            ));
        }
        if !(self.range_noise_std_m.is_finite() && self.range_noise_std_m >= 0.0) {
            return Err(SimError::config("lidar.range_noise_std_m", "must be ≥ 0"));
        }
        if !(0.0..1.0).contains(&self.dropout_probability) {
            return Err(SimError::config("lidar.dropout_probability", "must be in [0, 1)"));
        }
        Ok(())
    }

    /// Azimuth of column `j` in the sensor frame, radians counter-clockwise from +x: the head
    /// starts behind the vehicle and turns clockwise.
    #[must_use]
    pub fn azimuth_rad(&self, column: usize) -> f64 {
        std::f64::consts::PI - std::f64::consts::TAU * (column as f64 + 0.5) / self.columns as f64
    }
}

/// A sweep being filled column by column.
#[derive(Debug, Default)]
pub(crate) struct Sweep {
    points: Vec<[f32; 3]>,
    intensity: Vec<f32>,
    ring: Vec<u16>,
    time_offset_s: Vec<f32>,
}

/// Columns cast by one rayon task: small, because a physics step casts only its share of the
/// sweep (≈ 200 columns at 5 steps per frame) and the tasks must balance over the threads.
const COLUMNS_PER_TASK: usize = 4;

/// One column's returns.
type ColumnReturns = Vec<([f32; 3], f32, u16)>;

/// Interpolates between two poses (translation linearly, rotation by slerp).
#[must_use]
pub(crate) fn interpolate(a: &Pose, b: &Pose, t: f64) -> Pose {
    let tr = a.translation.vector.lerp(&b.translation.vector, t);
    let rot = a.rotation.slerp(&b.rotation, t);
    Pose::from_parts(Translation3::from(tr), rot)
}

/// What the sweep needs to know about the world.
pub(crate) struct LidarView<'a> {
    pub(crate) scene: &'a Scene,
    pub(crate) surface: &'a SurfaceMap,
    /// Seed of the noise of this sweep (episode seed and frame index mixed in).
    pub(crate) noise_seed: u64,
}

fn surface_reflectivity(kind: SurfaceKind) -> f32 {
    match kind {
        SurfaceKind::Road => 0.12,
        SurfaceKind::CentreLine | SurfaceKind::EdgeLine => 0.75,
        SurfaceKind::Sidewalk => 0.35,
        SurfaceKind::Ground => 0.25,
    }
}

impl Sweep {
    /// Casts `columns` from sensor poses interpolated between `world_from_vehicle_start` and
    /// `_end` (SSIL axes): column `j` at fraction `fraction(j)` of that interval, with time
    /// offset `time_offset_s(j)` from the frame's timestamp.
    pub(crate) fn cast(
        &mut self,
        view: &LidarView<'_>,
        config: &LidarConfig,
        columns: Range<usize>,
        vehicle_poses: (&Pose, &Pose),
        timing: &(dyn Fn(usize) -> (f64, f64) + Sync),
    ) {
        let scene = view.scene;
        let materials = &view.scene.materials;
        // (sin, cos) of each beam's elevation, once per call instead of once per ray.
        let beams: Vec<(f64, f64)> = config.beam_elevations_rad.iter().map(|e| e.sin_cos()).collect();
        // One query pipeline per chunk: the filter is not `Sync`, the physics world is.
        let chunks: Vec<Range<usize>> = columns
            .clone()
            .step_by(COLUMNS_PER_TASK)
            .map(|a| a..(a + COLUMNS_PER_TASK).min(columns.end))
            .collect();
        let results: Vec<Vec<(ColumnReturns, f32)>> = chunks
            .into_par_iter()
            .map(|chunk| {
                let qp = scene.sensor_queries();
                chunk
                    .map(|j| {
                        let (fraction, offset_s) = timing(j);
                        let world_from_lidar = interpolate(vehicle_poses.0, vehicle_poses.1, fraction)
                            * config.vehicle_from_lidar;
                        let origin = world_from_lidar.translation.vector;
                        let (sa, ca) = config.azimuth_rad(j).sin_cos();
                        let mut out = Vec::with_capacity(beams.len());
                        for (b, &(se, ce)) in beams.iter().enumerate() {
                            let dir_sensor = Vector3::new(ce * ca, ce * sa, se);
                            let dir = world_from_lidar.rotation * dir_sensor;
                            let Some(hit) = scene.cast(&qp, &origin, &dir, config.max_range_m) else {
                                continue;
                            };
                            let h = hash3(view.noise_seed, j as u64, b as u64);
                            if unit(h) < config.dropout_probability {
                                continue;
                            }
                            let range = hit.t;
                            let (range_noise, intensity_noise) = gaussian_pair(h ^ 0x00DD_BA11);
                            let noisy = range + config.range_noise_std_m * range_noise;
                            if noisy < config.min_range_m || noisy > config.max_range_m {
                                continue;
                            }
                            let cos_inc = hit.normal.dot(&dir).abs().min(1.0);
                            if cos_inc < 0.02 {
                                continue; // grazing: no return
                            }
                            let reflectivity = match hit.tag {
                                Tag::Ground | Tag::Sidewalk => {
                                    let p = origin + dir * range;
                                    surface_reflectivity(view.surface.classify(V2::new(p.x, p.y)))
                                }
                                _ => materials
                                    .get(hit.material as usize)
                                    .map_or(0.3, |m| m.reflectivity),
                            };
                            #[expect(clippy::cast_possible_truncation, reason = "clamped to 0..=1, stored as the scan's f32")]
                            let intensity = (f64::from(reflectivity) * cos_inc + 0.01 * intensity_noise)
                                .clamp(0.0, 1.0) as f32;
                            let p = dir_sensor * noisy;
                            #[expect(clippy::cast_possible_truncation, reason = "fewer than 65536 beams (validated)")]
                            out.push(([p.x as f32, p.y as f32, p.z as f32], intensity, b as u16));
                        }
                        #[expect(clippy::cast_possible_truncation, reason = "f64 → f32 on purpose: a time offset within one sweep, stored as the scan's f32")]
                        (out, offset_s as f32)
                    })
                    .collect()
            })
            .collect();
        for (col, t) in results.into_iter().flatten() {
            for (p, i, r) in col {
                self.points.push(p);
                self.intensity.push(i);
                self.ring.push(r);
                self.time_offset_s.push(t);
            }
        }
    }

    /// The finished scan.
    ///
    /// # Errors
    /// Only if a produced value broke a [`LidarScan`] invariant (a bug).
    pub(crate) fn finish(self, timestamp: Timestamp) -> Result<LidarScan, SimError> {
        Ok(
            LidarScan::new(Some(timestamp), self.points, AxisConvention::Iso8855)?
                .with_intensity(self.intensity)?
                .with_ring(self.ring)?
                .with_time_offset_s(self.time_offset_s)?,
        )
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::appearance::Palette;
    use crate::objects::{Material, ObjectKind, Pattern, Shape, StaticObject};
    use crate::polyline::Polyline;
    use crate::scene::Parts;
    use crate::surface::Strip;
    use crate::terrain::Terrain;
    use crate::town::CentreLine;
    use crate::vehicle::VehicleConfig;

    /// Flat ground, a road along +x through the origin and, optionally, a wall across it at
    /// `wall_x_m` (its near face there).
    pub(crate) fn wall_scene(wall_x_m: Option<f64>, albedo: [f32; 3]) -> (Scene, SurfaceMap) {
        let objects: Vec<StaticObject> = wall_x_m
            .map(|x| StaticObject {
                kind: ObjectKind::Wall,
                id: 1,
                shape: Shape::Box([0.5, 30.0, 10.0]),
                centre_m: Vector3::new(x + 0.5, 0.0, 10.0),
                yaw_rad: 0.0,
                material: Material {
                    albedo,
                    pattern: Pattern::Flat,
                    reflectivity: 0.5,
                },
            })
            .into_iter()
            .collect();
        let terrain = Terrain::flat();
        let palette = Palette::by_name("temperate").expect("palette");
        let scene = Scene::assemble(
            &Parts {
                terrain: &terrain,
                sidewalks: &[],
                objects: &objects,
                palette: &palette,
            },
            &VehicleConfig::q7(),
            &[],
        );
        let road = Polyline::new(vec![V2::new(-150.0, 0.0), V2::new(150.0, 0.0)]).expect("line");
        let surface = SurfaceMap::from_strips(
            vec![Strip {
                line: road,
                half_width_m: 5.7,
                markings: true,
            }],
            3.5,
            3.0,
            CentreLine::Dashed,
        );
        (scene, surface)
    }

    /// `world_from_vehicle` (SSIL axes) of a vehicle at `(x, 0)` heading east (+x).
    pub(crate) fn heading_east(x: f64) -> Pose {
        crate::vehicle::world_from_vehicle_ssil(&Terrain::flat(), x, 0.0, 0.0, 3.0)
    }

    fn sweep(scene: &Scene, surface: &SurfaceMap, config: &LidarConfig, poses: (&Pose, &Pose)) -> LidarScan {
        let view = LidarView {
            scene,
            surface,
            noise_seed: 7,
        };
        let mut s = Sweep::default();
        let cols = config.columns;
        s.cast(&view, config, 0..cols, poses, &|j| {
            let f = (j + 1) as f64 / cols as f64;
            (f, 0.1 * (f - 1.0))
        });
        s.finish(Timestamp(0)).expect("scan")
    }

    #[test]
    fn ranges_to_a_wall_at_a_known_distance() {
        let (mut scene, surface) = wall_scene(Some(20.0), [0.5; 3]);
        scene.step();
        let config = LidarConfig {
            range_noise_std_m: 0.0,
            dropout_probability: 0.0,
            ..LidarConfig::hdl32e()
        };
        let at_origin = heading_east(0.0);
        let scan = sweep(&scene, &surface, &config, (&at_origin, &at_origin));
        // The LiDAR sits 1.3 m ahead of the vehicle origin, so the wall is 18.7 m ahead of it.
        let d = 20.0 - 1.3;
        let mut forward = 0;
        for (p, ring) in scan.points_m().iter().zip(scan.ring().expect("ring")) {
            let elev = config.beam_elevations_rad[usize::from(*ring)];
            let az = f64::from(p[1]).atan2(f64::from(p[0]));
            // Beams that reach the wall above the ground hit its face: x = d exactly.
            if 1.95 + elev.tan() * d / az.cos() > 0.05 && az.abs() < 0.5 {
                forward += 1;
                assert!(
                    (f64::from(p[0]) - d).abs() < 1e-3,
                    "x = {} for elevation {elev}",
                    p[0]
                );
                let expected_range = d / (elev.cos() * az.cos());
                let r = f64::from(p[0]).hypot(f64::from(p[1])).hypot(f64::from(p[2]));
                assert!((r - expected_range).abs() < 2e-3);
            }
            // Beams down at the flat ground return z = −1.95 m.
            if elev < -0.2 && az.abs() > 1.0 {
                assert!((f64::from(p[2]) + 1.95).abs() < 1e-3);
            }
        }
        assert!(forward > 100);
        assert_eq!(scan.axes(), AxisConvention::Iso8855);
        let t = scan.time_offset_s().expect("time");
        assert!(t.iter().all(|&x| (-0.1..=0.0).contains(&x)));
    }

    #[test]
    fn noise_and_dropouts_have_the_configured_size() {
        let (mut scene, surface) = wall_scene(Some(20.0), [0.5; 3]);
        scene.step();
        let exact = LidarConfig {
            range_noise_std_m: 0.0,
            dropout_probability: 0.0,
            ..LidarConfig::hdl32e()
        };
        let noisy = LidarConfig {
            range_noise_std_m: 0.05,
            dropout_probability: 0.1,
            ..LidarConfig::hdl32e()
        };
        let id = heading_east(0.0);
        let a = sweep(&scene, &surface, &exact, (&id, &id));
        let b = sweep(&scene, &surface, &noisy, (&id, &id));
        let ratio = b.len() as f64 / a.len() as f64;
        assert!((0.87..0.93).contains(&ratio), "kept {ratio}");
        let xs: Vec<f64> = b
            .points_m()
            .iter()
            .filter(|p| p[0] > 18.0 && p[1].abs() < 3.0 && p[2] > 0.0)
            .map(|p| f64::from(p[0]) - 18.7)
            .collect();
        let sd = (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt();
        assert!((0.035..0.065).contains(&sd), "noise sd {sd}");
        // Same seed, same scan.
        assert_eq!(b, sweep(&scene, &surface, &noisy, (&id, &id)));
    }

    #[test]
    fn motion_distortion_follows_the_sensor_pose_of_each_column() {
        // The vehicle moves 1 m forward during the sweep: the first columns (behind) see the
        // wall from the start pose, the forward column, fired half-way, from 0.5 m closer.
        let (mut scene, surface) = wall_scene(Some(20.0), [0.5; 3]);
        scene.step();
        let config = LidarConfig {
            range_noise_std_m: 0.0,
            dropout_probability: 0.0,
            ..LidarConfig::vlp16()
        };
        let start = heading_east(0.0);
        let end = heading_east(1.0);
        let scan = sweep(&scene, &surface, &config, (&start, &end));
        let ahead: Vec<f64> = scan
            .points_m()
            .iter()
            .filter(|p| p[2] > 0.0 && f64::from(p[1]).atan2(f64::from(p[0])).abs() < 0.01)
            .map(|p| f64::from(p[0]))
            .collect();
        assert!(!ahead.is_empty());
        for x in ahead {
            assert!((x - (18.7 - 0.5)).abs() < 0.01, "x = {x}");
        }
    }

    #[test]
    fn presets_validate() {
        for c in [LidarConfig::vlp16(), LidarConfig::hdl32e(), LidarConfig::hdl64e()] {
            c.validate().expect("valid");
        }
        assert_eq!(LidarConfig::hdl64e().beam_elevations_rad.len(), 64);
        assert!(LidarConfig::vlp16().with_columns(2).validate().is_err());
    }
}
