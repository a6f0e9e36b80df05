//! Town specs: the TOML descriptors under `datasets/towns/`, parsed from `&str`.
//!
//! A spec fixes a town's road layout, objects, traffic density and appearance. The layout and
//! the static objects are drawn from `layout_seed` (when given), so a town is the same map for
//! every episode seed, as CARLA's towns are; the episode seed of [`crate::World::new`] varies
//! traffic, weather, sensor noise and sampled routes.

use serde::Deserialize;

use crate::SimError;

/// Whether a town is for training or held out for testing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// A training town.
    Train,
    /// The held-out test town.
    Test,
}

/// How the road network is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LayoutKind {
    /// Nodes on a rectangular grid (optionally jittered); edges between grid neighbours.
    Grid,
    /// Concentric rings joined by radial spokes: ring roads are circular arcs.
    Radial,
}

/// The centre line's paint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CentreLine {
    /// 3 m dashes every 9 m.
    Dashed,
    /// A continuous line.
    Solid,
}

/// `[layout]`: the road network's shape.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayoutSpec {
    /// Grid or radial.
    pub kind: LayoutKind,
    /// Grid: number of blocks along x and y.
    #[serde(default = "default_blocks")]
    pub blocks: [usize; 2],
    /// Grid: block side lengths are drawn uniformly from this range, metres.
    #[serde(default = "default_block_size")]
    pub block_size_m: [f64; 2],
    /// Grid: each node moves by up to this much in x and y, metres (0: a regular grid).
    #[serde(default)]
    pub jitter_m: f64,
    /// Radial: number of rings.
    #[serde(default = "default_rings")]
    pub rings: usize,
    /// Radial: number of spokes (nodes per ring).
    #[serde(default = "default_spokes")]
    pub spokes: usize,
    /// Radial: radius of the innermost ring, metres.
    #[serde(default = "default_inner_radius")]
    pub inner_radius_m: f64,
    /// Radial: distance between rings, metres.
    #[serde(default = "default_ring_spacing")]
    pub ring_spacing_m: f64,
    /// Probability that an edge is removed (never disconnecting the network or leaving a dead
    /// end): makes T junctions and corners out of X junctions.
    #[serde(default)]
    pub drop_edge_probability: f64,
    /// Probability that a straight edge becomes a circular arc.
    #[serde(default)]
    pub curved_edge_probability: f64,
    /// Sagitta range of curved edges, metres (the sign is drawn at random).
    #[serde(default = "default_sagitta")]
    pub sagitta_m: [f64; 2],
    /// Radius of the curve that joins the two roads of a corner (a degree-2 node), metres.
    #[serde(default = "default_corner_radius")]
    pub corner_radius_m: f64,
}

/// `[road]`: cross-section and rules.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadSpec {
    /// Width of each of the two lanes, metres.
    #[serde(default = "default_lane_width")]
    pub lane_width_m: f64,
    /// Paved shoulder / parking strip beyond each lane, metres.
    #[serde(default = "default_shoulder")]
    pub shoulder_width_m: f64,
    /// Raised sidewalk beyond the kerb, metres.
    #[serde(default = "default_sidewalk")]
    pub sidewalk_width_m: f64,
    /// Kerb height (the sidewalk's top above the road), metres.
    #[serde(default = "default_kerb")]
    pub kerb_height_m: f64,
    /// Extra clearance between a junction's centre and the lanes' ends, metres.
    #[serde(default = "default_junction_margin")]
    pub junction_margin_m: f64,
    /// Speed limit, m/s.
    #[serde(default = "default_speed_limit")]
    pub speed_limit_mps: f64,
    /// Centre-line paint.
    #[serde(default = "default_centre_line")]
    pub centre_line: CentreLine,
}

/// `[terrain]`: undulation and slope (flat ground makes LiDAR odometry drift vertically).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainSpec {
    /// Peak amplitude of the undulation, metres.
    #[serde(default = "default_amplitude")]
    pub amplitude_m: f64,
    /// Dominant wavelength of the undulation, metres.
    #[serde(default = "default_wavelength")]
    pub wavelength_m: f64,
    /// Constant gradient `[dz/dx, dz/dy]` (dimensionless).
    #[serde(default)]
    pub slope: [f64; 2],
}

/// `[objects]`: what lines the streets.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// Probability that a frontage slot holds a building.
    #[serde(default = "default_building_probability")]
    pub building_probability: f64,
    /// Probability that a frontage slot without a building holds a wall.
    #[serde(default = "default_wall_probability")]
    pub wall_probability: f64,
    /// Building heights, metres.
    #[serde(default = "default_building_height")]
    pub building_height_m: [f64; 2],
    /// Building frontage widths, metres.
    #[serde(default = "default_building_width")]
    pub building_width_m: [f64; 2],
    /// Building depths, metres.
    #[serde(default = "default_building_depth")]
    pub building_depth_m: [f64; 2],
    /// Distance between the sidewalk and the facade, metres.
    #[serde(default = "default_setback")]
    pub building_setback_m: [f64; 2],
    /// Spacing of tree slots along the sidewalk, metres.
    #[serde(default = "default_tree_spacing")]
    pub tree_spacing_m: f64,
    /// Probability that a tree slot holds a tree.
    #[serde(default = "default_tree_probability")]
    pub tree_probability: f64,
    /// Spacing of street lights along each side, metres.
    #[serde(default = "default_pole_spacing")]
    pub pole_spacing_m: f64,
    /// Probability that a parking slot (6.5 m of shoulder) holds a parked car.
    #[serde(default = "default_parked")]
    pub parked_car_probability: f64,
}

/// `[traffic]`: moving vehicles.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrafficSpec {
    /// Number of traffic vehicles.
    #[serde(default = "default_vehicles")]
    pub vehicles: usize,
    /// Each vehicle's desired speed is drawn from this range, m/s.
    #[serde(default = "default_traffic_speed")]
    pub speed_mps: [f64; 2],
}

/// `[appearance]`: colours and weather.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AppearanceSpec {
    /// A palette name of [`crate::Palette::NAMES`].
    #[serde(default = "default_palette")]
    pub palette: String,
    /// Weather names of [`crate::Weather::NAMES`]; each episode draws one.
    #[serde(default = "default_weathers")]
    pub weathers: Vec<String>,
}

/// `[evaluation]`: the closed-loop routes of this town.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationSpec {
    /// Number of routes.
    #[serde(default = "default_routes")]
    pub routes: usize,
    /// Route lengths, metres.
    #[serde(default = "default_route_length")]
    pub route_length_m: [f64; 2],
}

/// A town: everything needed to build a [`crate::World`] besides the episode seed.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TownSpec {
    /// Short name (`town01`).
    pub name: String,
    /// One line for humans.
    #[serde(default)]
    pub description: String,
    /// Training or test.
    pub split: Split,
    /// Seed of the layout and static objects; `None`: the episode seed is used.
    #[serde(default)]
    pub layout_seed: Option<u64>,
    /// Road network.
    pub layout: LayoutSpec,
    /// Road cross-section.
    #[serde(default = "default_road")]
    pub road: RoadSpec,
    /// Terrain.
    #[serde(default = "default_terrain")]
    pub terrain: TerrainSpec,
    /// Static objects.
    #[serde(default = "default_objects")]
    pub objects: ObjectSpec,
    /// Traffic.
    #[serde(default = "default_traffic")]
    pub traffic: TrafficSpec,
    /// Appearance.
    #[serde(default = "default_appearance")]
    pub appearance: AppearanceSpec,
    /// Evaluation routes.
    #[serde(default = "default_evaluation")]
    pub evaluation: EvaluationSpec,
}

fn default_blocks() -> [usize; 2] {
    [3, 3]
}
fn default_block_size() -> [f64; 2] {
    [70.0, 90.0]
}
fn default_rings() -> usize {
    2
}
fn default_spokes() -> usize {
    6
}
fn default_inner_radius() -> f64 {
    70.0
}
fn default_ring_spacing() -> f64 {
    70.0
}
fn default_sagitta() -> [f64; 2] {
    [4.0, 10.0]
}
fn default_corner_radius() -> f64 {
    16.0
}
fn default_lane_width() -> f64 {
    3.5
}
fn default_shoulder() -> f64 {
    2.2
}
fn default_sidewalk() -> f64 {
    3.0
}
fn default_kerb() -> f64 {
    0.15
}
fn default_junction_margin() -> f64 {
    4.0
}
fn default_speed_limit() -> f64 {
    10.0
}
fn default_centre_line() -> CentreLine {
    CentreLine::Dashed
}
fn default_amplitude() -> f64 {
    0.6
}
fn default_wavelength() -> f64 {
    90.0
}
fn default_building_probability() -> f64 {
    0.75
}
fn default_wall_probability() -> f64 {
    0.3
}
fn default_building_height() -> [f64; 2] {
    [6.0, 22.0]
}
fn default_building_width() -> [f64; 2] {
    [10.0, 24.0]
}
fn default_building_depth() -> [f64; 2] {
    [8.0, 16.0]
}
fn default_setback() -> [f64; 2] {
    [1.0, 4.0]
}
fn default_tree_spacing() -> f64 {
    12.0
}
fn default_tree_probability() -> f64 {
    0.5
}
fn default_pole_spacing() -> f64 {
    30.0
}
fn default_parked() -> f64 {
    0.15
}
fn default_vehicles() -> usize {
    16
}
fn default_traffic_speed() -> [f64; 2] {
    [6.0, 9.0]
}
fn default_palette() -> String {
    "temperate".to_owned()
}
fn default_weathers() -> Vec<String> {
    vec!["clear_noon".to_owned()]
}
fn default_routes() -> usize {
    6
}
fn default_route_length() -> [f64; 2] {
    [300.0, 800.0]
}
fn default_road() -> RoadSpec {
    RoadSpec {
        lane_width_m: default_lane_width(),
        shoulder_width_m: default_shoulder(),
        sidewalk_width_m: default_sidewalk(),
        kerb_height_m: default_kerb(),
        junction_margin_m: default_junction_margin(),
        speed_limit_mps: default_speed_limit(),
        centre_line: default_centre_line(),
    }
}
fn default_terrain() -> TerrainSpec {
    TerrainSpec {
        amplitude_m: default_amplitude(),
        wavelength_m: default_wavelength(),
        slope: [0.0, 0.0],
    }
}
fn default_objects() -> ObjectSpec {
    ObjectSpec {
        building_probability: default_building_probability(),
        wall_probability: default_wall_probability(),
        building_height_m: default_building_height(),
        building_width_m: default_building_width(),
        building_depth_m: default_building_depth(),
        building_setback_m: default_setback(),
        tree_spacing_m: default_tree_spacing(),
        tree_probability: default_tree_probability(),
        pole_spacing_m: default_pole_spacing(),
        parked_car_probability: default_parked(),
    }
}
fn default_traffic() -> TrafficSpec {
    TrafficSpec {
        vehicles: default_vehicles(),
        speed_mps: default_traffic_speed(),
    }
}
fn default_appearance() -> AppearanceSpec {
    AppearanceSpec {
        palette: default_palette(),
        weathers: default_weathers(),
    }
}
fn default_evaluation() -> EvaluationSpec {
    EvaluationSpec {
        routes: default_routes(),
        route_length_m: default_route_length(),
    }
}

/// The built-in towns, embedded from `datasets/towns/` so the crate works without a path.
const BUILTIN: [(&str, &str); 6] = [
    ("town01", include_str!("../../../datasets/towns/town01.toml")),
    ("town02", include_str!("../../../datasets/towns/town02.toml")),
    ("town03", include_str!("../../../datasets/towns/town03.toml")),
    ("town04", include_str!("../../../datasets/towns/town04.toml")),
    ("town05", include_str!("../../../datasets/towns/town05.toml")),
    ("town10", include_str!("../../../datasets/towns/town10.toml")),
];

impl TownSpec {
    /// Names of the built-in towns, training towns first.
    pub const BUILTIN_NAMES: [&'static str; 6] = ["town01", "town02", "town03", "town04", "town05", "town10"];

    /// Parses and validates a spec.
    ///
    /// # Errors
    /// [`SimError::SpecSyntax`] for malformed TOML or unknown fields (the message names the line),
    /// [`SimError::SpecValue`] for a value outside its domain.
    pub fn from_toml(text: &str) -> Result<Self, SimError> {
        let spec: Self = toml::from_str(text).map_err(|e| SimError::SpecSyntax {
            message: e.to_string(),
        })?;
        spec.validate()?;
        Ok(spec)
    }

    /// A built-in town by name (see [`TownSpec::BUILTIN_NAMES`]).
    ///
    /// # Errors
    /// [`SimError::UnknownTown`] for another name.
    pub fn builtin(name: &str) -> Result<Self, SimError> {
        let text = BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| *t)
            .ok_or_else(|| SimError::UnknownTown {
                name: name.to_owned(),
                known: Self::BUILTIN_NAMES.join(", "),
            })?;
        Self::from_toml(text)
    }

    /// The TOML text of a built-in town, for writing it out or editing a copy.
    #[must_use]
    pub fn builtin_text(name: &str) -> Option<&'static str> {
        BUILTIN.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
    }

    /// All built-in towns of a split.
    ///
    /// # Errors
    /// Only if an embedded spec is invalid (a test keeps them valid).
    pub fn builtin_split(split: Split) -> Result<Vec<Self>, SimError> {
        let mut out = Vec::new();
        for name in Self::BUILTIN_NAMES {
            let spec = Self::builtin(name)?;
            if spec.split == split {
                out.push(spec);
            }
        }
        Ok(out)
    }

    /// A built-in town by name, or a procedural variant of one: `town01-v3` is `town01`'s
    /// layout kind, road, terrain and object rules with a new layout seed (another road network
    /// and other objects, as MetaDrive varies its maps) and the palette of another built-in town
    /// of the same split, cycling with the variant number. A variant of a training town never
    /// takes the test town's palette.
    ///
    /// # Errors
    /// [`SimError::UnknownTown`] when the base is not a built-in town.
    pub fn builtin_or_variant(name: &str) -> Result<Self, SimError> {
        let Some((base, n)) = name
            .rsplit_once("-v")
            .and_then(|(b, n)| Some((b, n.parse::<u64>().ok().filter(|n| *n > 0)?)))
        else {
            return Self::builtin(name);
        };
        let mut spec = Self::builtin(base)?;
        spec.name = name.to_owned();
        spec.description = format!("variant {n} of {base}: {}", spec.description);
        spec.layout_seed = Some(crate::noise::hash3(spec.layout_seed.unwrap_or(0), 0x7661_7269, n));
        let mut palettes: Vec<String> = Vec::new();
        for other in Self::builtin_split(spec.split)? {
            if !palettes.contains(&other.appearance.palette) {
                palettes.push(other.appearance.palette.clone());
            }
        }
        let own = palettes
            .iter()
            .position(|p| *p == spec.appearance.palette)
            .unwrap_or(0);
        #[expect(
            clippy::cast_possible_truncation,
            reason = "the variant number picks a palette cyclically (usize holds it on the 64-bit targets we build)"
        )]
        let pick = (own + n as usize) % palettes.len().max(1);
        if let Some(p) = palettes.get(pick) {
            spec.appearance.palette.clone_from(p);
        }
        spec.validate()?;
        Ok(spec)
    }

    /// The half width of the paved road (lanes and shoulders), metres.
    #[must_use]
    pub fn road_half_width_m(&self) -> f64 {
        self.road.lane_width_m + self.road.shoulder_width_m
    }

    /// Checks every value's domain.
    ///
    /// # Errors
    /// [`SimError::SpecValue`] naming the first bad field.
    pub fn validate(&self) -> Result<(), SimError> {
        let err = |field: &str, reason: String| SimError::SpecValue {
            town: self.name.clone(),
            field: field.to_owned(),
            reason,
        };
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(err(field, format!("must be a positive number, got {v}")))
            }
        };
        let non_negative = |field: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(err(field, format!("must be a number ≥ 0, got {v}")))
            }
        };
        let probability = |field: &str, v: f64| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(err(field, format!("must be a probability in [0, 1], got {v}")))
            }
        };
        let range = |field: &str, r: [f64; 2]| {
            if r[0].is_finite() && r[1].is_finite() && r[0] >= 0.0 && r[0] <= r[1] {
                Ok(())
            } else {
                Err(err(
                    field,
                    format!("must be [min, max] with 0 ≤ min ≤ max, got {r:?}"),
                ))
            }
        };
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(err(
                "name",
                format!(
                    "must be non-empty ASCII letters, digits, - or _, got {:?}",
                    self.name
                ),
            ));
        }
        let l = &self.layout;
        match l.kind {
            LayoutKind::Grid => {
                if l.blocks[0] == 0 || l.blocks[1] == 0 || l.blocks[0] * l.blocks[1] > 64 {
                    return Err(err(
                        "layout.blocks",
                        format!("must be ≥ 1 each and at most 64 blocks, got {:?}", l.blocks),
                    ));
                }
                range("layout.block_size_m", l.block_size_m)?;
                if l.block_size_m[0] < 40.0 {
                    return Err(err(
                        "layout.block_size_m",
                        "blocks shorter than 40 m leave no room for junctions".to_owned(),
                    ));
                }
                non_negative("layout.jitter_m", l.jitter_m)?;
                if l.jitter_m > 0.25 * l.block_size_m[0] {
                    return Err(err(
                        "layout.jitter_m",
                        "must be at most a quarter of the smallest block".to_owned(),
                    ));
                }
            }
            LayoutKind::Radial => {
                if !(1..=6).contains(&l.rings) || !(3..=16).contains(&l.spokes) {
                    return Err(err(
                        "layout.rings",
                        "rings must be in 1..=6 and spokes in 3..=16".to_owned(),
                    ));
                }
                positive("layout.inner_radius_m", l.inner_radius_m)?;
                positive("layout.ring_spacing_m", l.ring_spacing_m)?;
                if l.ring_spacing_m < 40.0 {
                    return Err(err("layout.ring_spacing_m", "must be at least 40 m".to_owned()));
                }
            }
        }
        probability("layout.drop_edge_probability", l.drop_edge_probability)?;
        probability("layout.curved_edge_probability", l.curved_edge_probability)?;
        range("layout.sagitta_m", l.sagitta_m)?;
        positive("layout.corner_radius_m", l.corner_radius_m)?;
        let r = &self.road;
        positive("road.lane_width_m", r.lane_width_m)?;
        non_negative("road.shoulder_width_m", r.shoulder_width_m)?;
        positive("road.sidewalk_width_m", r.sidewalk_width_m)?;
        non_negative("road.kerb_height_m", r.kerb_height_m)?;
        if r.kerb_height_m > 0.3 {
            return Err(err(
                "road.kerb_height_m",
                "must be at most 0.3 m (the vehicles' ground clearance)".to_owned(),
            ));
        }
        non_negative("road.junction_margin_m", r.junction_margin_m)?;
        positive("road.speed_limit_mps", r.speed_limit_mps)?;
        if l.corner_radius_m < self.road_half_width_m() + r.sidewalk_width_m + 1.0 {
            return Err(err(
                "layout.corner_radius_m",
                "must exceed the road half width plus the sidewalk".to_owned(),
            ));
        }
        let t = &self.terrain;
        non_negative("terrain.amplitude_m", t.amplitude_m)?;
        positive("terrain.wavelength_m", t.wavelength_m)?;
        if t.slope.iter().any(|s| !s.is_finite() || s.abs() > 0.08) {
            return Err(err(
                "terrain.slope",
                format!("each gradient must be within ±0.08, got {:?}", t.slope),
            ));
        }
        let o = &self.objects;
        probability("objects.building_probability", o.building_probability)?;
        probability("objects.wall_probability", o.wall_probability)?;
        probability("objects.tree_probability", o.tree_probability)?;
        probability("objects.parked_car_probability", o.parked_car_probability)?;
        range("objects.building_height_m", o.building_height_m)?;
        range("objects.building_width_m", o.building_width_m)?;
        range("objects.building_depth_m", o.building_depth_m)?;
        range("objects.building_setback_m", o.building_setback_m)?;
        positive("objects.building_width_m", o.building_width_m[0])?;
        positive("objects.building_depth_m", o.building_depth_m[0])?;
        positive("objects.tree_spacing_m", o.tree_spacing_m)?;
        positive("objects.pole_spacing_m", o.pole_spacing_m)?;
        if self.traffic.vehicles > 200 {
            return Err(err("traffic.vehicles", "at most 200".to_owned()));
        }
        range("traffic.speed_mps", self.traffic.speed_mps)?;
        crate::appearance::Palette::by_name(&self.appearance.palette).ok_or_else(|| {
            err(
                "appearance.palette",
                format!(
                    "unknown palette {:?}; known: {}",
                    self.appearance.palette,
                    crate::appearance::Palette::NAMES.join(", ")
                ),
            )
        })?;
        if self.appearance.weathers.is_empty() {
            return Err(err("appearance.weathers", "list at least one weather".to_owned()));
        }
        for w in &self.appearance.weathers {
            crate::appearance::Weather::by_name(w).ok_or_else(|| {
                err(
                    "appearance.weathers",
                    format!(
                        "unknown weather {w:?}; known: {}",
                        crate::appearance::Weather::NAMES.join(", ")
                    ),
                )
            })?;
        }
        range("evaluation.route_length_m", self.evaluation.route_length_m)?;
        if self.evaluation.route_length_m[1] < 50.0 {
            return Err(err(
                "evaluation.route_length_m",
                "routes must be allowed to reach 50 m".to_owned(),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_variant_is_another_layout_of_the_same_kind_in_a_palette_of_its_split() {
        let base = TownSpec::builtin("town01").expect("town01");
        let v1 = TownSpec::builtin_or_variant("town01-v1").expect("variant");
        assert_eq!(v1, TownSpec::builtin_or_variant("town01-v1").expect("again"));
        assert_eq!(v1.name, "town01-v1");
        assert_eq!(v1.split, Split::Train);
        assert_eq!(v1.layout, base.layout);
        assert_ne!(v1.layout_seed, base.layout_seed);
        assert_ne!(v1.appearance.palette, base.appearance.palette);
        let test = TownSpec::builtin("town10").expect("town10");
        for n in 1..=8 {
            let v = TownSpec::builtin_or_variant(&format!("town03-v{n}")).expect("variant");
            assert_ne!(
                v.appearance.palette, test.appearance.palette,
                "the test palette stays held out"
            );
        }
        let a = crate::World::new(&base, 1).expect("world");
        let b = crate::World::new(&v1, 1).expect("world");
        assert_ne!(a.graph.nodes.len() + a.objects.len(), 0);
        assert!(
            a.objects.len() != b.objects.len()
                || a.objects.first().map(|o| o.centre_m) != b.objects.first().map(|o| o.centre_m),
            "another layout"
        );
        assert_eq!(TownSpec::builtin_or_variant("town01").expect("plain"), base);
        for bad in ["town01-v0", "town01-vx", "nowhere-v2"] {
            assert!(TownSpec::builtin_or_variant(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn builtin_towns_parse_and_validate() {
        for name in TownSpec::BUILTIN_NAMES {
            let spec = TownSpec::builtin(name).expect(name);
            assert_eq!(spec.name, name);
        }
        assert_eq!(TownSpec::builtin_split(Split::Train).expect("train").len(), 5);
        assert_eq!(TownSpec::builtin_split(Split::Test).expect("test").len(), 1);
        assert!(matches!(
            TownSpec::builtin("nope"),
            Err(SimError::UnknownTown { .. })
        ));
    }

    #[test]
    fn bad_values_name_the_field() {
        let text = TownSpec::builtin_text("town01").expect("town01");
        let bad = text.replace("lane_width_m = 3.5", "lane_width_m = -1.0");
        assert_ne!(bad, text, "the fixture must contain the replaced line");
        match TownSpec::from_toml(&bad) {
            Err(SimError::SpecValue { field, .. }) => assert_eq!(field, "road.lane_width_m"),
            other => panic!("expected a SpecValue error, got {other:?}"),
        }
        let typo = format!("{text}\n[unknown_section]\nx = 1\n");
        assert!(matches!(
            TownSpec::from_toml(&typo),
            Err(SimError::SpecSyntax { .. })
        ));
    }
}
