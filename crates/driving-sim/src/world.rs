//! [`World`]: a town built from its spec — road graph, ground, static objects, appearance — and
//! the routes driven in it.

use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use crate::SimError;
use crate::appearance::{Palette, Weather};
use crate::objects::{Mesh, ObjectKind, StaticObject, place_objects, sidewalk_meshes};
use crate::polyline::V2;
use crate::road_graph::{LaneKind, RoadGraph, layout_rng};
use crate::route::{Route, shortest_lanes};
use crate::surface::{SurfaceKind, SurfaceMap};
use crate::terrain::Terrain;
use crate::town::TownSpec;

/// How far beyond the roads the terrain is sampled for fast lookups, metres.
const TERRAIN_SAMPLED_MARGIN_M: f64 = 120.0;

/// A built town. Cheap to share: simulations borrow it and build their own physics scene.
#[derive(Debug, Clone)]
pub struct World {
    pub(crate) spec: TownSpec,
    pub(crate) seed: u64,
    pub(crate) graph: RoadGraph,
    pub(crate) surface: SurfaceMap,
    pub(crate) terrain: Terrain,
    pub(crate) objects: Vec<StaticObject>,
    pub(crate) sidewalks: Vec<Mesh>,
    pub(crate) palette: Palette,
}

/// Streams derived from the episode seed, one per purpose, so adding draws to one never shifts
/// another.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Stream {
    Routes = 1,
    Traffic = 2,
    Weather = 3,
    Sensors = 4,
    Evaluation = 5,
}

impl World {
    /// Builds the town of `spec` for the episode seed `seed`.
    ///
    /// The road layout and the static objects come from `spec.layout_seed` when it is set (the
    /// built-in towns set it, so each is one fixed map), otherwise from `seed`. Traffic, weather,
    /// sensor noise and sampled routes always come from `seed`.
    ///
    /// # Errors
    /// [`SimError::SpecValue`] for an invalid spec, [`SimError::Layout`] when no valid road
    /// network is found.
    pub fn new(spec: &TownSpec, seed: u64) -> Result<Self, SimError> {
        spec.validate()?;
        let mut rng = layout_rng(spec.layout_seed.unwrap_or(seed));
        let graph = RoadGraph::generate(spec, &mut rng)?;
        let surface = SurfaceMap::new(&graph, spec);
        let (lo, hi) = surface.bounds();
        let margin = TERRAIN_SAMPLED_MARGIN_M;
        let terrain = Terrain::new(&spec.terrain, &mut rng)
            .sampled([lo.x - margin, lo.y - margin], [hi.x + margin, hi.y + margin]);
        let palette = Palette::by_name(&spec.appearance.palette).ok_or_else(|| SimError::SpecValue {
            town: spec.name.clone(),
            field: "appearance.palette".to_owned(),
            reason: "unknown palette".to_owned(),
        })?;
        let objects = place_objects(spec, &graph, &surface, &terrain, &palette, &mut rng);
        let sidewalks = sidewalk_meshes(spec, &surface, &terrain);
        Ok(Self {
            spec: spec.clone(),
            seed,
            graph,
            surface,
            terrain,
            objects,
            sidewalks,
            palette,
        })
    }

    /// The spec the town was built from.
    #[must_use]
    pub fn spec(&self) -> &TownSpec {
        &self.spec
    }

    /// The episode seed.
    #[must_use]
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The road network.
    #[must_use]
    pub fn road_graph(&self) -> &RoadGraph {
        &self.graph
    }

    /// The ground's kind at world `(x, y)`.
    #[must_use]
    pub fn surface_at(&self, x_m: f64, y_m: f64) -> SurfaceKind {
        self.surface.classify(V2::new(x_m, y_m))
    }

    /// The terrain height at world `(x, y)`, metres (sidewalks are a kerb height above it).
    #[must_use]
    pub fn ground_height_m(&self, x_m: f64, y_m: f64) -> f64 {
        self.terrain.height_m(x_m, y_m)
    }

    /// How many static objects of each kind the town has.
    #[must_use]
    pub fn object_count(&self, kind: ObjectKind) -> usize {
        let mut ids: Vec<u32> = self
            .objects
            .iter()
            .filter(|o| o.kind == kind)
            .map(|o| o.id)
            .collect();
        ids.dedup();
        ids.len()
    }

    pub(crate) fn stream(&self, stream: Stream, index: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(crate::noise::hash3(self.seed, stream as u64, index))
    }

    /// The weather of this episode: one of the spec's, drawn from the seed.
    #[must_use]
    pub fn weather(&self) -> Weather {
        let names = &self.spec.appearance.weathers;
        let i = self.stream(Stream::Weather, 0).random_range(0..names.len());
        // Validated with the spec: every listed name resolves.
        Weather::by_name(&names[i])
            .unwrap_or_else(|| Weather::by_name("clear_noon").unwrap_or_else(|| unreachable!()))
    }

    /// The shortest route from road lane `from` to road lane `to`, ending half-way along `to`.
    #[must_use]
    pub fn plan_route(&self, from: usize, to: usize) -> Option<Route> {
        let lanes = shortest_lanes(&self.graph, from, to)?;
        Route::along(&self.graph, &lanes, 0.5)
    }

    fn random_route(
        &self,
        rng: &mut ChaCha8Rng,
        min_length_m: f64,
        max_length_m: f64,
    ) -> Result<Route, SimError> {
        let road_lanes: Vec<usize> = (0..self.graph.lanes.len())
            .filter(|&l| matches!(self.graph.lanes[l].kind, LaneKind::Road { .. }))
            .collect();
        for _ in 0..2000 {
            let from = road_lanes[rng.random_range(0..road_lanes.len())];
            let to = road_lanes[rng.random_range(0..road_lanes.len())];
            if from == to {
                continue;
            }
            if let Some(route) = self.plan_route(from, to)
                && (min_length_m..=max_length_m).contains(&route.length_m())
            {
                return Ok(route);
            }
        }
        Err(SimError::NoRoute {
            town: self.spec.name.clone(),
            min_length_m,
            max_length_m,
        })
    }

    /// Route number `index` of this episode seed, between `min_length_m` and `max_length_m`
    /// long, between two random lanes (for data collection).
    ///
    /// # Errors
    /// [`SimError::NoRoute`] when no such route was found in 2000 draws.
    pub fn sample_route(&self, index: u64, min_length_m: f64, max_length_m: f64) -> Result<Route, SimError> {
        self.random_route(
            &mut self.stream(Stream::Routes, index),
            min_length_m,
            max_length_m,
        )
    }

    /// The town's closed-loop evaluation routes (`[evaluation]` of the spec). They depend only
    /// on the spec, not on the episode seed, so scores of different seeds are comparable.
    ///
    /// # Errors
    /// [`SimError::NoRoute`] when the spec asks for lengths the network does not have.
    pub fn evaluation_routes(&self) -> Result<Vec<Route>, SimError> {
        let e = &self.spec.evaluation;
        self.evaluation_routes_with(e.routes, e.route_length_m)
    }

    /// `count` evaluation routes between `length_m[0]` and `length_m[1]` long, drawn like
    /// [`Self::evaluation_routes`] from the layout alone (not the episode seed), so every seed
    /// and weather drives the same routes.
    ///
    /// # Errors
    /// [`SimError::NoRoute`] when the network has no route of such a length.
    pub fn evaluation_routes_with(&self, count: usize, length_m: [f64; 2]) -> Result<Vec<Route>, SimError> {
        let seed = self.spec.layout_seed.unwrap_or(self.seed);
        let mut rng = ChaCha8Rng::seed_from_u64(crate::noise::hash3(seed, Stream::Evaluation as u64, 0));
        let mut routes: Vec<Route> = Vec::with_capacity(count);
        // Distinct routes: a short range may hold few, and a repeat would only weigh one twice.
        let mut tries = 0;
        while routes.len() < count {
            let r = self.random_route(&mut rng, length_m[0], length_m[1])?;
            let same = |o: &Route| {
                let (a, b) = (o.points(), r.points());
                a.len() == b.len() && a.first() == b.first() && a.last() == b.last()
            };
            tries += 1;
            if !routes.iter().any(same) {
                routes.push(r);
            } else if tries > 200 {
                return Err(SimError::NoRoute {
                    town: self.spec.name.clone(),
                    min_length_m: length_m[0],
                    max_length_m: length_m[1],
                });
            }
        }
        Ok(routes)
    }

    /// The names of the weathers this town draws its episodes' weather from.
    #[must_use]
    pub fn weather_names(&self) -> &[String] {
        &self.spec.appearance.weathers
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_town_builds_with_objects_of_every_kind() {
        for name in TownSpec::BUILTIN_NAMES {
            let spec = TownSpec::builtin(name).expect("spec");
            let w = World::new(&spec, 1).expect("world");
            for kind in [
                ObjectKind::Building,
                ObjectKind::Wall,
                ObjectKind::Pole,
                ObjectKind::Trunk,
            ] {
                assert!(w.object_count(kind) > 0, "{name} has no {kind:?}");
            }
            if spec.road.shoulder_width_m >= 1.9 {
                assert!(
                    w.object_count(ObjectKind::ParkedCar) > 0,
                    "{name} has no parked car"
                );
            }
            assert!(w.sidewalks.iter().all(|m| !m.triangles.is_empty()) && !w.sidewalks.is_empty());
            let routes = w.evaluation_routes().expect("routes");
            assert_eq!(routes.len(), spec.evaluation.routes);
            // Route centres are on the road, never inside a building.
            for r in &routes {
                for p in r.points().iter().step_by(5) {
                    let q = V2::new(p.position_m[0], p.position_m[1]);
                    assert!(
                        w.surface.classify(q).is_drivable(),
                        "{name}: route leaves the road at {q:?}"
                    );
                    assert!(!crate::objects::inside_any_building(&w.objects, q));
                }
            }
        }
    }

    #[test]
    fn layout_is_fixed_by_the_spec_and_episodes_by_the_seed() {
        let spec = TownSpec::builtin("town02").expect("spec");
        let a = World::new(&spec, 1).expect("world");
        let b = World::new(&spec, 2).expect("world");
        assert_eq!(a.objects, b.objects);
        assert_eq!(
            a.evaluation_routes().expect("r"),
            b.evaluation_routes().expect("r")
        );
        assert_ne!(
            a.sample_route(0, 100.0, 2000.0).expect("r"),
            b.sample_route(0, 100.0, 2000.0).expect("r")
        );
    }
}
