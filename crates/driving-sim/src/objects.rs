//! Static objects: buildings, walls, street lights, trees and parked cars along the streets,
//! and the raised sidewalks with their kerbs.
//!
//! Every object is placed along an edge's trimmed centreline and kept clear of every road strip
//! (junction stubs and connectors included) by an exact polygon-to-segment distance, and clear
//! of the objects placed before it.

use nalgebra::Vector3;
use rand::RngExt as _;
use rand_chacha::ChaCha8Rng;

use crate::appearance::{Palette, Rgb};
use crate::polyline::{V2, right_of};
use crate::road_graph::RoadGraph;
use crate::surface::SurfaceMap;
use crate::terrain::Terrain;
use crate::town::TownSpec;

/// What a static object is (for collisions, LiDAR reflectivity and the camera's texture).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ObjectKind {
    /// A building.
    Building,
    /// A wall.
    Wall,
    /// A street-light pole.
    Pole,
    /// A tree's trunk.
    Trunk,
    /// A tree's canopy.
    Canopy,
    /// A parked car (body or cabin).
    ParkedCar,
}

/// A primitive shape, centred on its object's position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Shape {
    /// A box with these half extents along the object's (yawed) x, y and z axes.
    Box([f64; 3]),
    /// A vertical cylinder.
    Cylinder {
        /// Radius, metres.
        radius_m: f64,
        /// Half height, metres.
        half_height_m: f64,
    },
    /// A sphere.
    Ball(f64),
}

/// How the camera textures a surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Pattern {
    /// One colour.
    Flat,
    /// Windows in bays and floors.
    Facade {
        /// Window colour.
        window: Rgb,
    },
    /// Leafy noise.
    Foliage,
}

/// The look of a surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Material {
    pub(crate) albedo: Rgb,
    pub(crate) pattern: Pattern,
    /// LiDAR reflectivity in `[0, 1]`.
    pub(crate) reflectivity: f32,
}

/// One static primitive.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StaticObject {
    pub(crate) kind: ObjectKind,
    /// Objects made of several primitives (a parked car, a tree) share an id.
    pub(crate) id: u32,
    pub(crate) shape: Shape,
    pub(crate) centre_m: Vector3<f64>,
    pub(crate) yaw_rad: f64,
    pub(crate) material: Material,
}

/// A triangle mesh in world coordinates.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Mesh {
    pub(crate) vertices: Vec<[f64; 3]>,
    pub(crate) triangles: Vec<[u32; 3]>,
}

/// Dimensions of a car (parked and traffic alike), metres.
pub(crate) const CAR_LENGTH_M: f64 = 4.5;
/// Width of a car, metres.
pub(crate) const CAR_WIDTH_M: f64 = 1.85;
/// Ground clearance of a car body, metres.
pub(crate) const CAR_CLEARANCE_M: f64 = 0.25;
/// Height of a car's lower body above the ground, metres.
pub(crate) const CAR_BODY_TOP_M: f64 = 0.95;
/// Height of a car's roof, metres.
pub(crate) const CAR_ROOF_M: f64 = 1.45;

/// The shapes of a car relative to its centre at ground level: (centre offset, half extents).
pub(crate) fn car_parts() -> [([f64; 3], [f64; 3]); 2] {
    let body_h = (CAR_BODY_TOP_M - CAR_CLEARANCE_M) / 2.0;
    let cab_h = (CAR_ROOF_M - CAR_BODY_TOP_M) / 2.0;
    [
        (
            [0.0, 0.0, CAR_CLEARANCE_M + body_h],
            [CAR_LENGTH_M / 2.0, CAR_WIDTH_M / 2.0, body_h],
        ),
        (
            [-0.25, 0.0, CAR_BODY_TOP_M + cab_h],
            [CAR_LENGTH_M * 0.27, CAR_WIDTH_M / 2.0 - 0.08, cab_h],
        ),
    ]
}

/// The four corners of a rectangle of half extents `(hl, hw)` centred at `c` with yaw `yaw`.
#[must_use]
pub(crate) fn rectangle(c: V2, yaw: f64, hl: f64, hw: f64) -> [V2; 4] {
    let f = V2::new(yaw.cos(), yaw.sin());
    let l = V2::new(-f.y, f.x);
    [
        c + f * hl + l * hw,
        c - f * hl + l * hw,
        c - f * hl - l * hw,
        c + f * hl - l * hw,
    ]
}

fn polygons_overlap(a: &[V2], b: &[V2]) -> bool {
    // Separating axis theorem for convex polygons.
    for poly in [a, b] {
        for i in 0..poly.len() {
            let e = poly[(i + 1) % poly.len()] - poly[i];
            let axis = V2::new(-e.y, e.x);
            let (amin, amax) = project(a, axis);
            let (bmin, bmax) = project(b, axis);
            if amax < bmin || bmax < amin {
                return false;
            }
        }
    }
    true
}

fn project(poly: &[V2], axis: V2) -> (f64, f64) {
    poly.iter()
        .map(|p| p.dot(&axis))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        })
}

/// Footprints placed so far, bucketed on a coarse hashed grid.
struct Footprints {
    polys: Vec<(Vec<V2>, V2, V2)>,
    cells: std::collections::BTreeMap<(i64, i64), Vec<usize>>,
}

const FOOTPRINT_CELL_M: f64 = 16.0;

#[expect(clippy::cast_possible_truncation, reason = "town coordinates")]
fn footprint_cells(lo: V2, hi: V2) -> impl Iterator<Item = (i64, i64)> {
    let f = |v: f64| (v / FOOTPRINT_CELL_M).floor() as i64;
    let (x0, x1, y0, y1) = (f(lo.x), f(hi.x), f(lo.y), f(hi.y));
    (y0..=y1).flat_map(move |y| (x0..=x1).map(move |x| (x, y)))
}

impl Footprints {
    fn overlaps(&self, poly: &[V2]) -> bool {
        let (lo, hi) = aabb(poly);
        footprint_cells(lo, hi).any(|c| {
            self.cells.get(&c).is_some_and(|ids| {
                ids.iter().any(|&i| {
                    let (q, qlo, qhi) = &self.polys[i];
                    qlo.x <= hi.x
                        && qhi.x >= lo.x
                        && qlo.y <= hi.y
                        && qhi.y >= lo.y
                        && polygons_overlap(poly, q)
                })
            })
        })
    }

    fn push(&mut self, poly: Vec<V2>) {
        let (lo, hi) = aabb(&poly);
        let i = self.polys.len();
        for c in footprint_cells(lo, hi) {
            self.cells.entry(c).or_default().push(i);
        }
        self.polys.push((poly, lo, hi));
    }
}

fn aabb(poly: &[V2]) -> (V2, V2) {
    let mut lo = poly[0];
    let mut hi = poly[0];
    for p in poly {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    (lo, hi)
}

fn inflate(poly: &[V2], margin: f64) -> Vec<V2> {
    let c = poly.iter().fold(V2::zeros(), |a, p| a + p) / poly.len() as f64;
    poly.iter()
        .map(|p| {
            let d = p - c;
            let n = d.norm();
            if n > 1e-9 {
                p + d / n * margin * std::f64::consts::SQRT_2
            } else {
                *p
            }
        })
        .collect()
}

fn octagon(c: V2, r: f64) -> Vec<V2> {
    (0..8)
        .map(|i| {
            let t = f64::from(i) * std::f64::consts::FRAC_PI_4;
            c + V2::new(t.cos(), t.sin()) * r
        })
        .collect()
}

fn pick(rng: &mut ChaCha8Rng, colours: &[Rgb]) -> Rgb {
    colours[rng.random_range(0..colours.len())]
}

fn uniform(rng: &mut ChaCha8Rng, r: [f64; 2]) -> f64 {
    if r[1] > r[0] {
        rng.random_range(r[0]..r[1])
    } else {
        r[0]
    }
}

struct Placer<'a> {
    spec: &'a TownSpec,
    surface: &'a SurfaceMap,
    terrain: &'a Terrain,
    palette: &'a Palette,
    footprints: Footprints,
    objects: Vec<StaticObject>,
    next_id: u32,
}

impl Placer<'_> {
    fn ground(&self, p: V2) -> f64 {
        self.terrain.height_m(p.x, p.y)
    }

    fn new_id(&mut self) -> u32 {
        self.next_id += 1;
        self.next_id
    }

    /// Adds `poly` as a footprint if it keeps `clearance_m` from every road strip and does not
    /// overlap earlier footprints.
    fn try_claim(&mut self, poly: Vec<V2>, clearance_m: f64) -> bool {
        if !self.surface.polygon_is_clear(&poly, clearance_m) || self.footprints.overlaps(&poly) {
            return false;
        }
        self.footprints.push(poly);
        true
    }

    fn building(&mut self, c: V2, yaw: f64, half: [f64; 2], height_m: f64, rng: &mut ChaCha8Rng) -> bool {
        let poly = rectangle(c, yaw, half[0], half[1]);
        let clearance = self.spec.road.sidewalk_width_m + 0.5;
        if !self.try_claim(inflate(&poly, 0.5), clearance) {
            return false;
        }
        let base = poly.iter().map(|p| self.ground(*p)).fold(f64::INFINITY, f64::min) - 0.3;
        let id = self.new_id();
        let albedo = pick(rng, self.palette.facades);
        self.objects.push(StaticObject {
            kind: ObjectKind::Building,
            id,
            shape: Shape::Box([half[0], half[1], (height_m + 0.3) / 2.0]),
            centre_m: Vector3::new(c.x, c.y, base + (height_m + 0.3) / 2.0),
            yaw_rad: yaw,
            material: Material {
                albedo,
                pattern: Pattern::Facade {
                    window: self.palette.window,
                },
                reflectivity: 0.35,
            },
        });
        true
    }

    fn wall(&mut self, c: V2, yaw: f64, half_length_m: f64, height_m: f64, rng: &mut ChaCha8Rng) -> bool {
        let poly = rectangle(c, yaw, half_length_m, 0.15);
        if !self.try_claim(poly.to_vec(), self.spec.road.sidewalk_width_m + 0.2) {
            return false;
        }
        let base = poly.iter().map(|p| self.ground(*p)).fold(f64::INFINITY, f64::min) - 0.2;
        let id = self.new_id();
        let albedo = pick(rng, self.palette.walls);
        self.objects.push(StaticObject {
            kind: ObjectKind::Wall,
            id,
            shape: Shape::Box([half_length_m, 0.15, (height_m + 0.2) / 2.0]),
            centre_m: Vector3::new(c.x, c.y, base + (height_m + 0.2) / 2.0),
            yaw_rad: yaw,
            material: Material {
                albedo,
                pattern: Pattern::Flat,
                reflectivity: 0.3,
            },
        });
        true
    }

    fn pole(&mut self, c: V2) -> bool {
        if !self.try_claim(octagon(c, 0.2), 0.3) {
            return false;
        }
        let height = 7.0;
        let z = self.ground(c);
        let id = self.new_id();
        self.objects.push(StaticObject {
            kind: ObjectKind::Pole,
            id,
            shape: Shape::Cylinder {
                radius_m: 0.12,
                half_height_m: height / 2.0,
            },
            centre_m: Vector3::new(c.x, c.y, z + height / 2.0),
            yaw_rad: 0.0,
            material: Material {
                albedo: self.palette.pole,
                pattern: Pattern::Flat,
                reflectivity: 0.5,
            },
        });
        true
    }

    fn tree(&mut self, c: V2, rng: &mut ChaCha8Rng) -> bool {
        let radius = rng.random_range(1.2..2.2);
        // The canopy must not overhang the road; the trunk claims its own footprint.
        if !self.surface.polygon_is_clear(&octagon(c, radius), 0.2) {
            return false;
        }
        if !self.try_claim(octagon(c, 0.3), 0.3) {
            return false;
        }
        let trunk_h = rng.random_range(2.8..4.0);
        let z = self.ground(c);
        let id = self.new_id();
        self.objects.push(StaticObject {
            kind: ObjectKind::Trunk,
            id,
            shape: Shape::Cylinder {
                radius_m: 0.2,
                half_height_m: trunk_h / 2.0,
            },
            centre_m: Vector3::new(c.x, c.y, z + trunk_h / 2.0),
            yaw_rad: 0.0,
            material: Material {
                albedo: self.palette.trunk,
                pattern: Pattern::Flat,
                reflectivity: 0.25,
            },
        });
        let foliage = pick(rng, self.palette.foliage);
        self.objects.push(StaticObject {
            kind: ObjectKind::Canopy,
            id,
            shape: Shape::Ball(radius),
            centre_m: Vector3::new(c.x, c.y, z + trunk_h + 0.4 * radius),
            yaw_rad: 0.0,
            material: Material {
                albedo: foliage,
                pattern: Pattern::Foliage,
                reflectivity: 0.2,
            },
        });
        true
    }

    fn parked_car(&mut self, c: V2, yaw: f64, rng: &mut ChaCha8Rng) -> bool {
        let poly = rectangle(c, yaw, CAR_LENGTH_M / 2.0 + 0.3, CAR_WIDTH_M / 2.0);
        if self.footprints.overlaps(&poly) {
            return false;
        }
        self.footprints.push(poly.to_vec());
        let z = self.ground(c);
        let id = self.new_id();
        let albedo = pick(rng, self.palette.cars);
        for (offset, half) in car_parts() {
            let f = V2::new(yaw.cos(), yaw.sin());
            let p = c + f * offset[0];
            self.objects.push(StaticObject {
                kind: ObjectKind::ParkedCar,
                id,
                shape: Shape::Box(half),
                centre_m: Vector3::new(p.x, p.y, z + offset[2]),
                yaw_rad: yaw,
                material: Material {
                    albedo,
                    pattern: Pattern::Flat,
                    reflectivity: 0.6,
                },
            });
        }
        true
    }
}

/// Places the static objects of a town.
pub(crate) fn place_objects(
    spec: &TownSpec,
    graph: &RoadGraph,
    surface: &SurfaceMap,
    terrain: &Terrain,
    palette: &Palette,
    rng: &mut ChaCha8Rng,
) -> Vec<StaticObject> {
    let mut placer = Placer {
        spec,
        surface,
        terrain,
        palette,
        footprints: Footprints {
            polys: Vec::new(),
            cells: std::collections::BTreeMap::new(),
        },
        objects: Vec::new(),
        next_id: 0,
    };
    let w = spec.road_half_width_m();
    let sw = spec.road.sidewalk_width_m;
    let o = &spec.objects;
    let lw = spec.road.lane_width_m;
    // Parked cars first (they sit on the shoulder), then poles and trees, then the frontage.
    if spec.road.shoulder_width_m >= 1.9 {
        for edge in &graph.edges {
            let line = &edge.trimmed;
            for side in [1.0, -1.0] {
                let mut s = 8.0;
                while s + 8.0 < line.length_m() {
                    if rng.random_bool(o.parked_car_probability) {
                        let d = line.smooth_direction_at(s);
                        let off = (lw + spec.road.shoulder_width_m / 2.0).min(w - CAR_WIDTH_M / 2.0 - 0.1);
                        let c = line.point_at(s) + right_of(d) * (side * off);
                        let yaw = if side > 0.0 {
                            d.y.atan2(d.x)
                        } else {
                            (-d.y).atan2(-d.x)
                        };
                        placer.parked_car(c, yaw, rng);
                    }
                    s += 6.5;
                }
            }
        }
    }
    for edge in &graph.edges {
        let line = &edge.trimmed;
        let len = line.length_m();
        for side in [1.0, -1.0] {
            let mut s = rng.random_range(0.0..o.pole_spacing_m.min(len));
            while s < len {
                let c = line.point_at(s) + right_of(line.smooth_direction_at(s)) * (side * (w + 0.5));
                placer.pole(c);
                s += o.pole_spacing_m;
            }
            let mut s = rng.random_range(0.0..o.tree_spacing_m.min(len));
            while s < len {
                if rng.random_bool(o.tree_probability) {
                    let c =
                        line.point_at(s) + right_of(line.smooth_direction_at(s)) * (side * (w + sw - 0.7));
                    placer.tree(c, rng);
                }
                s += o.tree_spacing_m;
            }
        }
    }
    for edge in &graph.edges {
        let line = &edge.trimmed;
        let len = line.length_m();
        for side in [1.0, -1.0] {
            let mut s = 1.0;
            while s < len {
                let width = uniform(rng, o.building_width_m);
                let sm = s + width / 2.0;
                if sm >= len {
                    break;
                }
                let d = line.smooth_direction_at(sm);
                let yaw = d.y.atan2(d.x);
                let normal = right_of(d) * side;
                let roll: f64 = rng.random_range(0.0..1.0);
                let placed = if roll < o.building_probability {
                    let depth = uniform(rng, o.building_depth_m);
                    let setback = uniform(rng, o.building_setback_m);
                    let c = line.point_at(sm) + normal * (w + sw + setback + depth / 2.0);
                    let height = uniform(rng, o.building_height_m);
                    placer.building(c, yaw, [width / 2.0, depth / 2.0], height, rng)
                } else if roll < o.building_probability + (1.0 - o.building_probability) * o.wall_probability
                {
                    let c = line.point_at(sm) + normal * (w + sw + 0.6);
                    let height = rng.random_range(1.2..2.8);
                    placer.wall(c, yaw, width / 2.0, height, rng)
                } else {
                    true // an empty lot
                };
                s += if placed {
                    width + rng.random_range(1.0..5.0)
                } else {
                    3.0
                };
            }
        }
    }
    placer.objects
}

/// Samples of one sidewalk mesh chunk (chunks keep the meshes' bounding boxes tight).
const SIDEWALK_CHUNK: usize = 12;

/// The raised sidewalks as meshes of at most 24 m each: for every marked strip and side, a
/// vertical kerb face at the road's edge, the sidewalk's top and its back face, following the
/// terrain, with end caps.
pub(crate) fn sidewalk_meshes(spec: &TownSpec, surface: &SurfaceMap, terrain: &Terrain) -> Vec<Mesh> {
    let w = spec.road_half_width_m();
    let sw = spec.road.sidewalk_width_m;
    let kerb = spec.road.kerb_height_m;
    let mut meshes = Vec::new();
    if kerb <= 0.0 {
        return meshes;
    }
    for strip in surface.strips().iter().filter(|s| s.markings) {
        let line = strip.line.resampled(2.0);
        for side in [1.0, -1.0] {
            let ring: Vec<[[f64; 3]; 4]> = line
                .points()
                .iter()
                .zip(line.stations())
                .map(|(&p, &s)| {
                    let r = right_of(line.smooth_direction_at(s)) * side;
                    let front = p + r * w;
                    let back = p + r * (w + sw);
                    let zf = terrain.height_m(front.x, front.y);
                    let zb = terrain.height_m(back.x, back.y);
                    [
                        [front.x, front.y, zf - 0.1],
                        [front.x, front.y, zf + kerb],
                        [back.x, back.y, zb + kerb],
                        [back.x, back.y, zb - 0.1],
                    ]
                })
                .collect();
            let mut start = 0;
            while start + 1 < ring.len() {
                let end = (start + SIDEWALK_CHUNK).min(ring.len() - 1);
                let mut mesh = Mesh::default();
                for section in &ring[start..=end] {
                    mesh.vertices.extend_from_slice(section);
                }
                #[expect(clippy::cast_possible_truncation, reason = "at most 13 sections")]
                let n = (end - start + 1) as u32;
                for i in 0..n - 1 {
                    let a = 4 * i;
                    let b = a + 4;
                    for k in 0..3 {
                        mesh.triangles.push([a + k, b + k, b + k + 1]);
                        mesh.triangles.push([a + k, b + k + 1, a + k + 1]);
                    }
                }
                for a in [0, 4 * (n - 1)] {
                    mesh.triangles.push([a, a + 1, a + 2]);
                    mesh.triangles.push([a, a + 2, a + 3]);
                }
                meshes.push(mesh);
                start = end;
            }
        }
    }
    meshes
}

/// Whether `p` lies inside any building or wall footprint (for tests).
#[cfg(test)]
pub(crate) fn inside_any_building(objects: &[StaticObject], p: V2) -> bool {
    objects.iter().any(|o| match (o.kind, o.shape) {
        (ObjectKind::Building | ObjectKind::Wall, Shape::Box(h)) => crate::surface::point_in_convex(
            p,
            &rectangle(V2::new(o.centre_m.x, o.centre_m.y), o.yaw_rad, h[0], h[1]),
        ),
        _ => false,
    })
}
