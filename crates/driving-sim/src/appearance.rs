//! Palettes (what things are painted) and weathers (how they are lit).
//!
//! Colours are linear RGB in `[0, 1]`; the camera applies exposure and a gamma of 2.2.

/// A linear RGB colour.
pub type Rgb = [f32; 3];

/// The colours of a town.
#[derive(Debug, Clone, PartialEq)]
pub struct Palette {
    /// The palette's name.
    pub name: &'static str,
    /// Road surface.
    pub asphalt: Rgb,
    /// Centre-line paint.
    pub centre_line: Rgb,
    /// Edge-line paint (between lane and shoulder).
    pub edge_line: Rgb,
    /// Sidewalk and kerb.
    pub sidewalk: Rgb,
    /// Open ground beyond the sidewalks.
    pub ground: Rgb,
    /// Building facades (one is drawn per building).
    pub facades: &'static [Rgb],
    /// Window glass.
    pub window: Rgb,
    /// Walls.
    pub walls: &'static [Rgb],
    /// Tree trunks.
    pub trunk: Rgb,
    /// Tree canopies.
    pub foliage: &'static [Rgb],
    /// Vehicle paint.
    pub cars: &'static [Rgb],
    /// Street-light poles.
    pub pole: Rgb,
}

const CARS: &[Rgb] = &[
    [0.60, 0.05, 0.04],
    [0.05, 0.10, 0.35],
    [0.75, 0.75, 0.78],
    [0.04, 0.04, 0.05],
    [0.85, 0.85, 0.85],
    [0.10, 0.30, 0.12],
    [0.70, 0.45, 0.05],
];

impl Palette {
    /// The names accepted by [`Palette::by_name`].
    pub const NAMES: [&'static str; 5] = ["temperate", "mediterranean", "northern", "industrial", "desert"];

    /// A palette by name.
    #[must_use]
    pub fn by_name(name: &str) -> Option<Self> {
        let p = match name {
            "temperate" => Self {
                name: "temperate",
                asphalt: [0.11, 0.11, 0.12],
                centre_line: [0.85, 0.85, 0.82],
                edge_line: [0.85, 0.85, 0.82],
                sidewalk: [0.42, 0.41, 0.40],
                ground: [0.12, 0.28, 0.07],
                facades: &[
                    [0.55, 0.35, 0.25],
                    [0.62, 0.58, 0.50],
                    [0.40, 0.38, 0.36],
                    [0.70, 0.62, 0.45],
                ],
                window: [0.08, 0.10, 0.14],
                walls: &[[0.45, 0.25, 0.18], [0.50, 0.50, 0.48]],
                trunk: [0.18, 0.12, 0.07],
                foliage: &[[0.07, 0.22, 0.05], [0.10, 0.28, 0.06]],
                cars: CARS,
                pole: [0.30, 0.30, 0.32],
            },
            "mediterranean" => Self {
                name: "mediterranean",
                asphalt: [0.14, 0.13, 0.13],
                centre_line: [0.88, 0.88, 0.85],
                edge_line: [0.88, 0.88, 0.85],
                sidewalk: [0.60, 0.55, 0.47],
                ground: [0.30, 0.30, 0.12],
                facades: &[
                    [0.85, 0.80, 0.68],
                    [0.80, 0.55, 0.35],
                    [0.90, 0.88, 0.82],
                    [0.75, 0.65, 0.45],
                ],
                window: [0.10, 0.12, 0.16],
                walls: &[[0.80, 0.72, 0.58], [0.70, 0.50, 0.35]],
                trunk: [0.25, 0.18, 0.10],
                foliage: &[[0.15, 0.25, 0.08], [0.20, 0.30, 0.10]],
                cars: CARS,
                pole: [0.20, 0.20, 0.22],
            },
            "northern" => Self {
                name: "northern",
                asphalt: [0.09, 0.09, 0.10],
                centre_line: [0.80, 0.80, 0.80],
                edge_line: [0.80, 0.80, 0.80],
                sidewalk: [0.35, 0.35, 0.37],
                ground: [0.10, 0.20, 0.10],
                facades: &[
                    [0.45, 0.10, 0.08],
                    [0.80, 0.70, 0.20],
                    [0.25, 0.30, 0.40],
                    [0.90, 0.90, 0.88],
                ],
                window: [0.05, 0.07, 0.10],
                walls: &[[0.30, 0.30, 0.32], [0.40, 0.20, 0.15]],
                trunk: [0.15, 0.12, 0.10],
                foliage: &[[0.04, 0.15, 0.06], [0.06, 0.18, 0.08]],
                cars: CARS,
                pole: [0.35, 0.35, 0.37],
            },
            "industrial" => Self {
                name: "industrial",
                asphalt: [0.16, 0.16, 0.16],
                centre_line: [0.80, 0.80, 0.78],
                edge_line: [0.80, 0.80, 0.78],
                sidewalk: [0.45, 0.45, 0.45],
                ground: [0.22, 0.22, 0.18],
                facades: &[
                    [0.50, 0.52, 0.55],
                    [0.35, 0.40, 0.45],
                    [0.60, 0.45, 0.30],
                    [0.25, 0.25, 0.27],
                ],
                window: [0.12, 0.15, 0.18],
                walls: &[[0.55, 0.55, 0.52], [0.35, 0.35, 0.33]],
                trunk: [0.20, 0.15, 0.10],
                foliage: &[[0.12, 0.22, 0.08]],
                cars: CARS,
                pole: [0.55, 0.45, 0.10],
            },
            // Held out for the test town: yellow centre lines, red-brown soil, sand facades.
            "desert" => Self {
                name: "desert",
                asphalt: [0.20, 0.18, 0.16],
                centre_line: [0.85, 0.65, 0.05],
                edge_line: [0.90, 0.90, 0.85],
                sidewalk: [0.62, 0.50, 0.38],
                ground: [0.55, 0.32, 0.16],
                facades: &[
                    [0.78, 0.62, 0.42],
                    [0.70, 0.45, 0.30],
                    [0.88, 0.78, 0.60],
                    [0.55, 0.60, 0.62],
                ],
                window: [0.15, 0.18, 0.20],
                walls: &[[0.72, 0.55, 0.38], [0.60, 0.40, 0.28]],
                trunk: [0.30, 0.22, 0.15],
                foliage: &[[0.25, 0.30, 0.10], [0.35, 0.35, 0.12]],
                cars: CARS,
                pole: [0.25, 0.22, 0.20],
            },
            _ => return None,
        };
        Some(p)
    }
}

/// Lighting and atmosphere of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Weather {
    /// The weather's name.
    pub name: &'static str,
    /// Sun elevation above the horizon, radians.
    pub sun_elevation_rad: f64,
    /// Sun azimuth, radians counter-clockwise from world +x.
    pub sun_azimuth_rad: f64,
    /// Colour of direct sunlight (times its intensity).
    pub sun: Rgb,
    /// Colour of the ambient sky light.
    pub ambient: Rgb,
    /// Sky colour straight up.
    pub sky_zenith: Rgb,
    /// Sky colour at the horizon.
    pub sky_horizon: Rgb,
    /// Distance at which fog hides 63 % of a surface, metres.
    pub visibility_m: f64,
    /// Exposure multiplier before the gamma.
    pub exposure: f32,
    /// Darkening of the road when wet, in `[0, 1)`.
    pub wetness: f32,
    /// Whether surfaces facing away from the sun are shadowed by ray casts.
    pub shadows: bool,
}

impl Weather {
    /// The names accepted by [`Weather::by_name`].
    pub const NAMES: [&'static str; 6] = [
        "clear_noon",
        "cloudy_noon",
        "clear_sunset",
        "wet_cloudy",
        "foggy",
        "overcast_dusk",
    ];

    /// A weather by name.
    #[must_use]
    pub fn by_name(name: &str) -> Option<Self> {
        let w = match name {
            "clear_noon" => Self {
                name: "clear_noon",
                sun_elevation_rad: 60f64.to_radians(),
                sun_azimuth_rad: 200f64.to_radians(),
                sun: [1.00, 0.97, 0.90],
                ambient: [0.32, 0.36, 0.42],
                sky_zenith: [0.18, 0.35, 0.75],
                sky_horizon: [0.65, 0.75, 0.90],
                visibility_m: 2500.0,
                exposure: 1.0,
                wetness: 0.0,
                shadows: true,
            },
            "cloudy_noon" => Self {
                name: "cloudy_noon",
                sun_elevation_rad: 55f64.to_radians(),
                sun_azimuth_rad: 150f64.to_radians(),
                sun: [0.35, 0.35, 0.35],
                ambient: [0.60, 0.62, 0.65],
                sky_zenith: [0.50, 0.53, 0.58],
                sky_horizon: [0.75, 0.77, 0.80],
                visibility_m: 900.0,
                exposure: 1.05,
                wetness: 0.0,
                shadows: true,
            },
            "clear_sunset" => Self {
                name: "clear_sunset",
                sun_elevation_rad: 9f64.to_radians(),
                sun_azimuth_rad: 300f64.to_radians(),
                sun: [1.10, 0.65, 0.35],
                ambient: [0.25, 0.22, 0.30],
                sky_zenith: [0.15, 0.20, 0.45],
                sky_horizon: [0.95, 0.55, 0.30],
                visibility_m: 1500.0,
                exposure: 1.25,
                wetness: 0.0,
                shadows: true,
            },
            "wet_cloudy" => Self {
                name: "wet_cloudy",
                sun_elevation_rad: 45f64.to_radians(),
                sun_azimuth_rad: 80f64.to_radians(),
                sun: [0.25, 0.25, 0.27],
                ambient: [0.50, 0.52, 0.56],
                sky_zenith: [0.38, 0.40, 0.44],
                sky_horizon: [0.60, 0.62, 0.65],
                visibility_m: 500.0,
                exposure: 1.15,
                wetness: 0.45,
                shadows: false,
            },
            "foggy" => Self {
                name: "foggy",
                sun_elevation_rad: 35f64.to_radians(),
                sun_azimuth_rad: 120f64.to_radians(),
                sun: [0.20, 0.20, 0.20],
                ambient: [0.65, 0.65, 0.66],
                sky_zenith: [0.70, 0.70, 0.72],
                sky_horizon: [0.78, 0.78, 0.79],
                visibility_m: 90.0,
                exposure: 1.0,
                wetness: 0.1,
                shadows: false,
            },
            "overcast_dusk" => Self {
                name: "overcast_dusk",
                sun_elevation_rad: 4f64.to_radians(),
                sun_azimuth_rad: 20f64.to_radians(),
                sun: [0.30, 0.22, 0.18],
                ambient: [0.22, 0.22, 0.28],
                sky_zenith: [0.10, 0.11, 0.18],
                sky_horizon: [0.40, 0.32, 0.35],
                visibility_m: 600.0,
                exposure: 1.6,
                wetness: 0.2,
                shadows: false,
            },
            _ => return None,
        };
        Some(w)
    }

    /// The unit vector towards the sun, world frame (z up).
    #[must_use]
    pub fn sun_direction(&self) -> [f64; 3] {
        let (se, ce) = self.sun_elevation_rad.sin_cos();
        let (sa, ca) = self.sun_azimuth_rad.sin_cos();
        [ce * ca, ce * sa, se]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_resolves() {
        for n in Palette::NAMES {
            assert_eq!(Palette::by_name(n).map(|p| p.name), Some(n));
        }
        for n in Weather::NAMES {
            let w = Weather::by_name(n).expect("weather");
            assert_eq!(w.name, n);
            let d = w.sun_direction();
            assert!(((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) - 1.0).abs() < 1e-12);
        }
        assert!(Palette::by_name("x").is_none() && Weather::by_name("x").is_none());
    }
}
