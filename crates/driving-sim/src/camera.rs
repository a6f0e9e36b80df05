//! A front camera rendered by ray casting: pinhole optics, lit surfaces (ambient sky light,
//! sunlight with ray-cast shadows), procedural road, lane-marking, facade and foliage textures,
//! a sky gradient with the sun, distance fog, exposure and sensor noise.
//!
//! The mount is `vehicle_from_camera` with the camera frame in KITTI-camera axes (x right,
//! y down, z forward) and the vehicle frame in SSIL axes.

use dataset::CameraImage;
use nalgebra::{Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use spatial::{AxisConvention, Pose, Timestamp};

use crate::SimError;
use crate::appearance::{Palette, Rgb, Weather};
use crate::noise::{gaussian, gaussian_pair, hash3, value_noise};
use crate::objects::{CAR_BODY_TOP_M, Pattern};
use crate::polyline::V2;
use crate::scene::{Scene, Tag, vec3};
use crate::surface::{SurfaceKind, SurfaceMap};
use crate::terrain::Terrain;
use rapier3d::prelude::Ray;

/// A pinhole camera.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraConfig {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Horizontal field of view, radians (square pixels; the vertical one follows).
    pub horizontal_fov_rad: f64,
    /// The mount: `vehicle_from_camera` (vehicle SSIL axes, camera KITTI-camera axes).
    pub vehicle_from_camera: Pose,
    /// Surfaces beyond this distance show the sky (fog has hidden them), metres.
    pub max_distance_m: f64,
    /// Standard deviation of the per-pixel noise, 8-bit levels.
    pub noise_std_levels: f64,
    /// Relative standard deviation of the frame-to-frame exposure drift.
    pub exposure_jitter: f64,
}

/// The default windscreen mount: 1.6 m ahead of the rear axle, 1.5 m up, pitched 4° down.
#[must_use]
pub fn windscreen_mount() -> Pose {
    let pitch = Rotation3::from_axis_angle(&Vector3::x_axis(), -4f64.to_radians());
    let r = pitch * AxisConvention::KittiCamera.ssil_from_self();
    Pose::from_parts(
        Translation3::new(0.0, 1.6, 1.5),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

impl CameraConfig {
    /// The front camera's default horizontal field of view, degrees.
    pub const DEFAULT_HORIZONTAL_FOV_DEG: f64 = 100.0;

    /// A 4:1 crop like the paper's, `width × width/4`, with the default 100° horizontal field
    /// of view ([`Self::with_horizontal_fov_deg`] changes it).
    #[must_use]
    pub fn front_4_to_1(width_px: u32) -> Self {
        Self {
            width_px,
            height_px: (width_px / 4).max(1),
            horizontal_fov_rad: Self::DEFAULT_HORIZONTAL_FOV_DEG.to_radians(),
            vehicle_from_camera: windscreen_mount(),
            max_distance_m: 160.0,
            noise_std_levels: 1.5,
            exposure_jitter: 0.03,
        }
    }

    /// The same camera with another horizontal field of view, degrees (the vertical one
    /// follows from the square pixels; [`Self::validate`] checks the domain).
    #[must_use]
    pub fn with_horizontal_fov_deg(mut self, fov_deg: f64) -> Self {
        self.horizontal_fov_rad = fov_deg.to_radians();
        self
    }

    /// The default 256 × 64 front camera.
    #[must_use]
    pub fn front_256x64() -> Self {
        Self::front_4_to_1(256)
    }

    /// Focal length, pixels.
    #[must_use]
    pub fn focal_px(&self) -> f64 {
        f64::from(self.width_px) / 2.0 / (self.horizontal_fov_rad / 2.0).tan()
    }

    /// The unit ray of pixel `(u, v)` (column, row) in the camera frame (x right, y down,
    /// z forward), through the pixel's centre.
    #[must_use]
    pub fn pixel_ray(&self, u: u32, v: u32) -> Vector3<f64> {
        let f = self.focal_px();
        let x = (f64::from(u) + 0.5 - f64::from(self.width_px) / 2.0) / f;
        let y = (f64::from(v) + 0.5 - f64::from(self.height_px) / 2.0) / f;
        Vector3::new(x, y, 1.0).normalize()
    }

    /// Checks the domain of every value.
    ///
    /// # Errors
    /// [`SimError::Config`] naming the field.
    pub fn validate(&self) -> Result<(), SimError> {
        if !(1..=4096).contains(&self.width_px) || !(1..=4096).contains(&self.height_px) {
            return Err(SimError::config(
                "camera.width_px",
                "image sides must be in 1..=4096",
            ));
        }
        if !(self.horizontal_fov_rad > 0.0 && self.horizontal_fov_rad < 3.0) {
            return Err(SimError::config(
                "camera.horizontal_fov_rad",
                "must be in (0, 3) rad",
            ));
        }
        if !(self.max_distance_m > 1.0 && self.max_distance_m.is_finite()) {
            return Err(SimError::config("camera.max_distance_m", "must exceed 1 m"));
        }
        if !(self.noise_std_levels >= 0.0 && self.exposure_jitter >= 0.0 && self.exposure_jitter < 0.5) {
            return Err(SimError::config(
                "camera.noise_std_levels",
                "noise ≥ 0 and exposure jitter in [0, 0.5)",
            ));
        }
        Ok(())
    }
}

/// What rendering needs besides the camera.
pub(crate) struct RenderView<'a> {
    pub(crate) scene: &'a Scene,
    pub(crate) surface: &'a SurfaceMap,
    pub(crate) terrain: &'a Terrain,
    pub(crate) palette: &'a Palette,
    pub(crate) weather: &'a Weather,
    /// Seed of this frame's pixel noise.
    pub(crate) noise_seed: u64,
    /// This frame's exposure multiplier (drift around 1).
    pub(crate) exposure: f64,
}

fn rgb(c: Rgb) -> Vector3<f64> {
    Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]))
}

/// The sky's radiance in direction `d` (unit, world).
fn sky(weather: &Weather, sun: &Vector3<f64>, d: &Vector3<f64>) -> Vector3<f64> {
    let t = d.z.clamp(0.0, 1.0).sqrt();
    let base = rgb(weather.sky_horizon) * (1.0 - t) + rgb(weather.sky_zenith) * t;
    let c = d.dot(sun).max(0.0);
    let glow = rgb(weather.sun) * (0.25 * c.powi(16) + if c > 0.9995 { 2.0 } else { 0.0 });
    let below = if d.z < 0.0 { 0.8 } else { 1.0 };
    (base + glow) * below
}

/// The albedo of the ground at `p` (world, on the terrain or a sidewalk).
fn ground_albedo(view: &RenderView<'_>, p: &Vector3<f64>, vertical: bool) -> Vector3<f64> {
    let pal = view.palette;
    let q = V2::new(p.x, p.y);
    let coarse = value_noise(p.x * 0.35, p.y * 0.35, 11);
    let fine = value_noise(p.x * 3.0, p.y * 3.0, 12);
    let kind = view.surface.classify(q);
    let wet = 1.0 - f64::from(view.weather.wetness);
    match kind {
        SurfaceKind::Road => rgb(pal.asphalt) * ((0.8 + 0.35 * coarse + 0.15 * fine) * wet),
        SurfaceKind::CentreLine => rgb(pal.centre_line) * ((0.9 + 0.1 * fine) * (0.5 + 0.5 * wet)),
        SurfaceKind::EdgeLine => rgb(pal.edge_line) * ((0.9 + 0.1 * fine) * (0.5 + 0.5 * wet)),
        SurfaceKind::Sidewalk => {
            let tile = if (p.x * 2.0).rem_euclid(1.0) < 0.05 || (p.y * 2.0).rem_euclid(1.0) < 0.05 {
                0.8
            } else {
                1.0
            };
            let kerb = if vertical { 0.75 } else { 1.0 };
            rgb(pal.sidewalk) * ((0.9 + 0.2 * fine) * tile * kerb)
        }
        SurfaceKind::Ground => rgb(pal.ground) * (0.6 + 0.6 * coarse + 0.3 * fine),
    }
}

/// Samples of the display gamma `x^(1/2.2)` over `sqrt(x)` in [0, 1] (the curve is nearly
/// linear in `sqrt(x)`, so linear interpolation is within 1e-4 of `powf`, 0.03 levels).
const GAMMA_SAMPLES: usize = 1024;

static GAMMA_LUT: std::sync::LazyLock<Vec<f64>> = std::sync::LazyLock::new(|| {
    (0..=GAMMA_SAMPLES)
        .map(|i| (i as f64 / GAMMA_SAMPLES as f64).powf(2.0 / 2.2))
        .collect()
});

/// `x^(1/2.2)` for `x ≥ 0`: from the table up to 1, `powf` above (the sun, the sky near it).
fn gamma(x: f64) -> f64 {
    if x >= 1.0 {
        return x.powf(1.0 / 2.2);
    }
    let f = x.sqrt() * GAMMA_SAMPLES as f64;
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "in 0..GAMMA_SAMPLES"
    )]
    let i = (f as usize).min(GAMMA_SAMPLES - 1);
    let lut = &*GAMMA_LUT;
    lut[i] + (lut[i + 1] - lut[i]) * (f - i as f64)
}

/// Renders one image from `world_from_camera` (camera frame in KITTI-camera axes).
pub(crate) fn render(
    view: &RenderView<'_>,
    config: &CameraConfig,
    world_from_camera: &Pose,
    timestamp: Timestamp,
) -> CameraImage {
    let (w, h) = (config.width_px, config.height_px);
    let sun = Vector3::from(view.weather.sun_direction());
    let origin = world_from_camera.translation.vector;
    let scene = view.scene;
    let rows: Vec<Vec<u8>> = (0..h)
        .into_par_iter()
        .map(|v| {
            let qp = scene.sensor_queries();
            let mut row = Vec::with_capacity(3 * w as usize);
            for u in 0..w {
                let d = world_from_camera.rotation * config.pixel_ray(u, v);
                let radiance = shade(view, &qp, &origin, &d, &sun, config.max_distance_m);
                let hsh = hash3(view.noise_seed, u64::from(u), u64::from(v));
                let (n0, n1) = gaussian_pair(hsh ^ 1);
                let noise = [n0, n1, gaussian(hsh ^ 3)];
                for (c, n) in radiance.iter().zip(noise) {
                    let exposed = (c * f64::from(view.weather.exposure) * view.exposure).max(0.0);
                    let level = 255.0 * gamma(exposed) + config.noise_std_levels * n;
                    #[expect(
                        clippy::cast_possible_truncation,
                        clippy::cast_sign_loss,
                        reason = "clamped to 0..=255"
                    )]
                    row.push(level.round().clamp(0.0, 255.0) as u8);
                }
            }
            row
        })
        .collect();
    let buf: Vec<u8> = rows.into_iter().flatten().collect();
    // The buffer has exactly width × height × 3 bytes by construction.
    let image = image::RgbImage::from_raw(w, h, buf).unwrap_or_else(|| image::RgbImage::new(w, h));
    CameraImage { timestamp, image }
}

/// The radiance along one ray.
fn shade(
    view: &RenderView<'_>,
    qp: &rapier3d::prelude::QueryPipeline<'_>,
    origin: &Vector3<f64>,
    d: &Vector3<f64>,
    sun: &Vector3<f64>,
    max_distance_m: f64,
) -> Vector3<f64> {
    let weather = view.weather;
    let Some(hit) = view.scene.cast(qp, origin, d, max_distance_m) else {
        return sky(weather, sun, d);
    };
    let t = hit.t;
    let p = origin + d * t;
    let n = hit.normal;
    let vertical = n.z.abs() < 0.5;
    let (tag, material) = (hit.tag, hit.material);
    let albedo = match tag {
        Tag::Ground | Tag::Sidewalk => ground_albedo(view, &p, vertical),
        _ => {
            let m = view.scene.materials.get(material as usize).copied();
            let base = m.map_or(Vector3::new(0.5, 0.5, 0.5), |m| rgb(m.albedo));
            let ground = view.terrain.height_m(p.x, p.y);
            match (tag, m.map(|m| m.pattern)) {
                (_, Some(Pattern::Facade { window })) => {
                    if n.z > 0.7 {
                        base * 0.55 // roof
                    } else {
                        let along = V2::new(-n.y, n.x);
                        let a = (p.x * along.x + p.y * along.y).rem_euclid(3.0);
                        let f = (p.z - ground).rem_euclid(3.2);
                        if (0.7..2.3).contains(&a) && (1.0..2.4).contains(&f) && p.z - ground > 0.9 {
                            rgb(window) + rgb(weather.sky_horizon) * 0.08
                        } else {
                            base
                        }
                    }
                }
                (_, Some(Pattern::Foliage)) => {
                    base * (0.55 + 0.8 * value_noise(p.x * 2.5 + p.z, p.y * 2.5 - p.z, 21))
                }
                (Tag::Traffic(_) | Tag::Object(crate::objects::ObjectKind::ParkedCar, _), _) => {
                    if vertical && p.z - ground > CAR_BODY_TOP_M + 0.04 {
                        Vector3::new(0.04, 0.05, 0.07) + rgb(weather.sky_horizon) * 0.1
                    } else if p.z - ground < 0.45 && vertical {
                        base * 0.35
                    } else {
                        base
                    }
                }
                _ => base,
            }
        }
    };
    // Sky light from above, sunlight where not shadowed.
    let ambient = rgb(weather.ambient) * (0.55 + 0.45 * n.z.max(-1.0));
    let lambert = n.dot(sun).max(0.0);
    let lit = if lambert > 0.0 && weather.shadows {
        // Objects cast shadows; the gentle terrain does not (the sun is above its slopes).
        // (`cast_ray`, like `Scene::cast`: parry's SIMD node test. For these short-lived shadow
        // rays it measured the same as `cast_ray_and_get_normal`, within this machine's noise.)
        let shadow_ray = Ray::new(vec3(p + n * 0.05), vec3(*sun));
        if qp.cast_ray(&shadow_ray, 80.0, true).is_some() {
            0.0
        } else {
            lambert
        }
    } else {
        lambert
    };
    let direct = rgb(weather.sun) * lit;
    let surface = albedo.component_mul(&(ambient + direct));
    let fog = (-t / weather.visibility_m).exp();
    surface * fog + rgb(weather.sky_horizon) * (1.0 - fog)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lidar::tests::{heading_east, wall_scene};

    #[test]
    fn gamma_table_matches_powf() {
        for i in 0..=20_000 {
            let x = f64::from(i) / 10_000.0; // 0 ..= 2
            let want = x.powf(1.0 / 2.2);
            assert!((gamma(x) - want).abs() < 1e-4, "{x}: {} vs {want}", gamma(x));
        }
    }

    fn test_weather() -> Weather {
        Weather {
            shadows: false,
            ..Weather::by_name("clear_noon").expect("weather")
        }
    }

    #[test]
    fn a_wall_ahead_has_its_lit_colour_at_the_centre_pixel() {
        let albedo = [0.6, 0.2, 0.1];
        let (mut scene, surface) = wall_scene(Some(20.0), albedo);
        scene.step();
        let weather = test_weather();
        let palette = Palette::by_name("temperate").expect("palette");
        let terrain = Terrain::flat();
        let view = RenderView {
            scene: &scene,
            surface: &surface,
            terrain: &terrain,
            palette: &palette,
            weather: &weather,
            noise_seed: 1,
            exposure: 1.0,
        };
        let config = CameraConfig {
            noise_std_levels: 0.0,
            ..CameraConfig::front_256x64()
        };
        let world_from_camera = heading_east(0.0) * config.vehicle_from_camera;
        let img = render(&view, &config, &world_from_camera, Timestamp(5));
        assert_eq!(img.timestamp, Timestamp(5));
        assert_eq!(img.image.dimensions(), (256, 64));
        // The centre pixel looks (nearly) straight ahead at the wall's face, normal −x.
        let (u, v) = (128, 32);
        let d = world_from_camera.rotation * config.pixel_ray(u, v);
        let dist = (20.0 - world_from_camera.translation.vector.x) / d.x;
        let n = Vector3::new(-1.0, 0.0, 0.0);
        let sun = Vector3::from(weather.sun_direction());
        let light = rgb(weather.ambient) * 0.55 + rgb(weather.sun) * n.dot(&sun).max(0.0);
        let fog = (-dist / weather.visibility_m).exp();
        let expected: Vec<u8> = (0..3)
            .map(|k| {
                let c =
                    f64::from(albedo[k]) * light[k] * fog + f64::from(weather.sky_horizon[k]) * (1.0 - fog);
                #[expect(
                    clippy::cast_possible_truncation,
                    clippy::cast_sign_loss,
                    reason = "saturates to 0..=255 like the renderer's clamp"
                )]
                let level = (255.0 * (c * f64::from(weather.exposure)).powf(1.0 / 2.2)).round() as u8;
                level
            })
            .collect();
        let got = img.image.get_pixel(u, v).0;
        for k in 0..3 {
            assert!(
                got[k].abs_diff(expected[k]) <= 1,
                "channel {k}: got {got:?}, expected {expected:?}"
            );
        }
        // The top row sees the wall too (it is 20 m high); with no wall, the sky.
        let (mut open, surface) = wall_scene(None, albedo);
        open.step();
        let view = RenderView {
            scene: &open,
            surface: &surface,
            ..view
        };
        let sky_img = render(&view, &config, &world_from_camera, Timestamp(5));
        let top = sky_img.image.get_pixel(128, 0).0;
        assert!(top[2] > top[0], "sky is bluish: {top:?}");
        // The bottom row sees the dark asphalt (left of the centre line), darker than the sky.
        let bottom = sky_img.image.get_pixel(90, 63).0;
        assert!(
            u32::from(bottom[0]) + u32::from(bottom[1]) + u32::from(bottom[2])
                < u32::from(top[0]) + u32::from(top[1]) + u32::from(top[2])
        );
    }

    #[test]
    fn preset_is_four_to_one_and_valid() {
        let c = CameraConfig::front_256x64();
        c.validate().expect("valid");
        assert_eq!((c.width_px, c.height_px), (256, 64));
        // The optical axis points forward and slightly down in the vehicle frame.
        let axis = c.vehicle_from_camera.rotation * Vector3::z();
        assert!(axis.y > 0.99 && axis.z < 0.0);
    }
}
