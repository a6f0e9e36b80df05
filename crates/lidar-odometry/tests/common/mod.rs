//! Analytic scenes and a ray-cast spinning LiDAR for closed-form odometry tests.
#![allow(dead_code, missing_docs)]

use dataset::LidarScan;
use nalgebra::{Point3, Vector3};
use spatial::{AxisConvention, Pose};

/// A primitive of the analytic world (ISO axes: x forward, y left, z up).
#[derive(Debug, Clone, Copy)]
pub enum Shape {
    /// Points p with n·p = d.
    Plane { n: Vector3<f64>, d: f64 },
    /// Axis-aligned box.
    Box { min: Vector3<f64>, max: Vector3<f64> },
    /// Vertical cylinder.
    Pole { x: f64, y: f64, r: f64, z_max: f64 },
    /// Infinite tube of radius r around the x axis (seen from inside).
    Tube { r: f64 },
}

fn hit(shape: &Shape, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<f64> {
    let eps = 1e-9;
    match *shape {
        Shape::Plane { n, d: off } => {
            let den = n.dot(d);
            (den.abs() > eps)
                .then(|| (off - n.dot(o)) / den)
                .filter(|t| *t > eps)
        }
        Shape::Box { min, max } => {
            let (mut t0, mut t1) = (eps, f64::INFINITY);
            for a in 0..3 {
                if d[a].abs() < eps {
                    if o[a] < min[a] || o[a] > max[a] {
                        return None;
                    }
                } else {
                    let (ta, tb) = ((min[a] - o[a]) / d[a], (max[a] - o[a]) / d[a]);
                    t0 = t0.max(ta.min(tb));
                    t1 = t1.min(ta.max(tb));
                }
            }
            (t0 <= t1).then_some(t0)
        }
        Shape::Pole { x, y, r, z_max } => {
            let (ox, oy) = (o.x - x, o.y - y);
            let a = d.x * d.x + d.y * d.y;
            let b = 2.0 * (ox * d.x + oy * d.y);
            let c = ox * ox + oy * oy - r * r;
            let disc = b * b - 4.0 * a * c;
            if a < eps || disc < 0.0 {
                return None;
            }
            let t = (-b - disc.sqrt()) / (2.0 * a);
            (t > eps && o.z + t * d.z <= z_max).then_some(t)
        }
        Shape::Tube { r } => {
            let a = d.y * d.y + d.z * d.z;
            let b = 2.0 * (o.y * d.y + o.z * d.z);
            let c = o.y * o.y + o.z * o.z - r * r;
            let disc = b * b - 4.0 * a * c;
            if a < eps || disc < 0.0 {
                return None;
            }
            Some((-b + disc.sqrt()) / (2.0 * a)).filter(|t| *t > eps)
        }
    }
}

/// A street: ground, two rows of buildings of irregular length with gaps, pillars, poles and
/// parked cars. Spacings follow a golden-ratio sequence, so the street repeats at no scale (a
/// periodic street aliases any registration, as real arcades do).
pub fn street() -> Vec<Shape> {
    let mut s = vec![Shape::Plane {
        n: Vector3::z(),
        d: -1.8,
    }];
    let golden = |i: i32| (f64::from(i) * 0.618_033_988_75).fract();
    for side in [-1.0_f64, 1.0] {
        let near = side * 9.0;
        let mut x0 = -120.0 + if side > 0.0 { 0.0 } else { 5.0 };
        let mut k = if side > 0.0 { 0 } else { 50 };
        while x0 < 120.0 {
            let length = 8.0 + 14.0 * golden(k);
            let depth = 8.0 + 6.0 * golden(k + 7);
            let (y0, y1) = if side > 0.0 {
                (near, near + depth)
            } else {
                (near - depth, near)
            };
            s.push(Shape::Box {
                min: Vector3::new(x0, y0, -1.8),
                max: Vector3::new(x0 + length, y1, 10.0),
            });
            // Pillars along the front at irregular spacing.
            let mut x = x0 + 0.5;
            let mut j = k * 3;
            while x < x0 + length - 1.0 {
                let y = near - side * 0.5;
                s.push(Shape::Box {
                    min: Vector3::new(x, y.min(near), -1.8),
                    max: Vector3::new(x + 0.6, y.max(near), 4.0),
                });
                x += 2.0 + 3.0 * golden(j);
                j += 1;
            }
            s.push(Shape::Pole {
                x: x0 + length * golden(k + 3),
                y: side * 7.0,
                r: 0.15,
                z_max: 3.5,
            });
            if golden(k + 11) > 0.4 {
                let xc = x0 + length * golden(k + 5);
                s.push(Shape::Box {
                    min: Vector3::new(xc, side * 5.2 - 0.9, -1.8),
                    max: Vector3::new(xc + 4.2, side * 5.2 + 0.9, -0.3),
                });
            }
            x0 += length + 2.0 + 5.0 * golden(k + 13);
            k += 1;
        }
    }
    s
}

/// A single wall (a plane) and the ground: translation along the wall is unconstrained.
pub fn single_wall() -> Vec<Shape> {
    vec![
        Shape::Plane {
            n: Vector3::z(),
            d: -1.8,
        },
        Shape::Plane {
            n: Vector3::y(),
            d: 5.0,
        },
    ]
}

/// A smooth circular tunnel along x.
pub fn tunnel() -> Vec<Shape> {
    vec![Shape::Tube { r: 4.0 }]
}

/// Casts a `beams × columns` spinning LiDAR (elevations −24.8°..+2°) from `world_from_sensor`;
/// returns the hits in the sensor frame (ISO axes), ring by ring.
pub fn scan(world: &[Shape], world_from_sensor: &Pose, beams: usize, columns: usize) -> LidarScan {
    let mut pts = Vec::with_capacity(beams * columns);
    let mut rings = Vec::with_capacity(beams * columns);
    let o = world_from_sensor.translation.vector;
    for b in 0..beams {
        let elev = (-24.8 + 26.8 * b as f64 / (beams - 1) as f64).to_radians();
        for c in 0..columns {
            let az = std::f64::consts::TAU * c as f64 / columns as f64;
            let d_sensor = Vector3::new(elev.cos() * az.cos(), elev.cos() * az.sin(), elev.sin());
            let d = world_from_sensor.rotation * d_sensor;
            let t = world
                .iter()
                .filter_map(|s| hit(s, &o, &d))
                .fold(f64::INFINITY, f64::min);
            if t.is_finite() && t < 80.0 {
                let p = Point3::from(o + d * t);
                let local = world_from_sensor.inverse_transform_point(&p);
                #[expect(
                    clippy::cast_possible_truncation,
                    reason = "f64 → f32 on purpose: the scan's points are f32"
                )]
                pts.push([local.x as f32, local.y as f32, local.z as f32]);
                #[expect(
                    clippy::cast_possible_truncation,
                    reason = "a beam index below `beams`, a small count"
                )]
                rings.push((beams - 1 - b) as u16);
            }
        }
    }
    LidarScan::new(None, pts, AxisConvention::Iso8855)
        .and_then(|s| s.with_ring(rings))
        .expect("finite")
}

/// [`scan`] with motion distortion: column `c` of `columns` is fired `τ = ((c + 1) / columns − 1) ·
/// sweep_s` seconds from the end of the sweep, from `world_from_sensor_at(τ)`, and its points are
/// in the sensor frame of that instant (as a spinning LiDAR measures them), with that time offset.
pub fn distorted_scan(
    world: &[Shape],
    world_from_sensor_at: &dyn Fn(f64) -> Pose,
    sweep_s: f64,
    beams: usize,
    columns: usize,
) -> LidarScan {
    let mut pts = Vec::with_capacity(beams * columns);
    let mut times = Vec::with_capacity(beams * columns);
    for c in 0..columns {
        let tau = ((c + 1) as f64 / columns as f64 - 1.0) * sweep_s;
        let pose = world_from_sensor_at(tau);
        let o = pose.translation.vector;
        for b in 0..beams {
            let elev = (-24.8 + 26.8 * b as f64 / (beams - 1) as f64).to_radians();
            let az = std::f64::consts::TAU * c as f64 / columns as f64;
            let d = pose.rotation * Vector3::new(elev.cos() * az.cos(), elev.cos() * az.sin(), elev.sin());
            let t = world
                .iter()
                .filter_map(|s| hit(s, &o, &d))
                .fold(f64::INFINITY, f64::min);
            if t.is_finite() && t < 80.0 {
                let local = pose.inverse_transform_point(&Point3::from(o + d * t));
                #[expect(
                    clippy::cast_possible_truncation,
                    reason = "f64 → f32 on purpose: the scan's points and times are f32"
                )]
                {
                    pts.push([local.x as f32, local.y as f32, local.z as f32]);
                    times.push(tau as f32);
                }
            }
        }
    }
    LidarScan::new(None, pts, AxisConvention::Iso8855)
        .and_then(|s| s.with_time_offset_s(times))
        .expect("finite")
}

/// Translation (m) and rotation (deg) of `a⁻¹ b`.
pub fn error(a: &Pose, b: &Pose) -> (f64, f64) {
    let e = a.inverse() * b;
    (e.translation.vector.norm(), e.rotation.angle().to_degrees())
}
