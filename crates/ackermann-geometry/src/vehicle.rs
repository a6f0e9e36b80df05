//! Vehicle parameters and named presets (mirrored, with sources, in `datasets/vehicles.toml`).

use crate::error::{ConfigReason, LabelError};

/// What the label's steering value means for this vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SteeringOutput {
    /// A steering-wheel angle: `steering_ratio × wheel angle` (A2D2, nuScenes).
    SteeringWheel,
    /// The front-wheel angle itself (CARLA controls the wheels directly; ratio fixed at 1).
    WheelAngle,
}

/// The geometry of one vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleParams {
    /// Preset name (`q7`, `zoe`, …) or `custom`.
    pub name: String,
    /// Distance between the front and rear axles, metres.
    pub wheelbase_m: f64,
    /// Steering-wheel angle per front-wheel angle (dimensionless).
    pub steering_ratio: f64,
    /// Largest front-wheel angle, radians; maps the PID baseline's normalised command in
    /// `[-1, 1]` to an angle.
    pub max_wheel_angle_rad: f64,
    /// Whether labels are steering-wheel or wheel angles.
    pub output: SteeringOutput,
}

/// Default maximum front-wheel angle of a passenger car when the manufacturer's figure is not at
/// hand: 35° (typical lock of road cars; an assumption, stated wherever it is used).
pub const DEFAULT_MAX_WHEEL_ANGLE_DEG: f64 = 35.0;

impl VehicleParams {
    /// Names accepted by [`VehicleParams::preset`].
    pub const PRESETS: [&'static str; 4] = ["q7", "zoe", "zoe-paper", "model3"];

    /// Audi Q7 e-tron (A2D2): wheelbase 2.994 m, steering ratio 15.8 (paper, Table of setup).
    #[must_use]
    pub fn audi_q7_etron() -> Self {
        Self::named(
            "q7",
            2.994,
            15.8,
            DEFAULT_MAX_WHEEL_ANGLE_DEG,
            SteeringOutput::SteeringWheel,
        )
    }

    /// Renault Zoe (nuScenes) with the manufacturer's wheelbase 2.588 m (also used by VAD);
    /// steering ratio 15.2 as in the paper.
    #[must_use]
    pub fn renault_zoe() -> Self {
        Self::named(
            "zoe",
            2.588,
            15.2,
            DEFAULT_MAX_WHEEL_ANGLE_DEG,
            SteeringOutput::SteeringWheel,
        )
    }

    /// The Renault Zoe as the paper prints it (wheelbase 2.924 m, ratio 15.2), kept to reproduce
    /// the paper's numbers.
    #[must_use]
    pub fn renault_zoe_paper() -> Self {
        Self::named(
            "zoe-paper",
            2.924,
            15.2,
            DEFAULT_MAX_WHEEL_ANGLE_DEG,
            SteeringOutput::SteeringWheel,
        )
    }

    /// Tesla Model 3 as in CARLA: wheelbase 3.005 m; CARLA uses the wheel angle directly
    /// (ratio 1). Maximum wheel angle 70°, CARLA's default `max_steer_angle` of a front wheel
    /// (not verified against the blueprint).
    #[must_use]
    pub fn tesla_model3_carla() -> Self {
        Self::named("model3", 3.005, 1.0, 70.0, SteeringOutput::WheelAngle)
    }

    /// A preset by name (see [`VehicleParams::PRESETS`]).
    #[must_use]
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "q7" => Some(Self::audi_q7_etron()),
            "zoe" => Some(Self::renault_zoe()),
            "zoe-paper" => Some(Self::renault_zoe_paper()),
            "model3" => Some(Self::tesla_model3_carla()),
            _ => None,
        }
    }

    /// A custom vehicle.
    ///
    /// # Errors
    /// [`LabelError::InvalidVehicle`] if a value is not finite and positive, or the maximum wheel
    /// angle is not in (0, π/2).
    pub fn custom(
        wheelbase_m: f64,
        steering_ratio: f64,
        max_wheel_angle_rad: f64,
    ) -> Result<Self, LabelError> {
        let v = Self {
            name: "custom".to_owned(),
            wheelbase_m,
            steering_ratio,
            max_wheel_angle_rad,
            output: SteeringOutput::SteeringWheel,
        };
        v.validate()?;
        Ok(v)
    }

    /// Checks the invariants of the parameters.
    ///
    /// # Errors
    /// [`LabelError::InvalidVehicle`] naming the offending parameter.
    pub fn validate(&self) -> Result<(), LabelError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.wheelbase_m) {
            return Err(LabelError::vehicle(
                "wheelbase_m",
                ConfigReason::NotPositive {
                    value: self.wheelbase_m,
                },
            ));
        }
        if !positive(self.steering_ratio) {
            return Err(LabelError::vehicle(
                "steering_ratio",
                ConfigReason::NotPositive {
                    value: self.steering_ratio,
                },
            ));
        }
        if !positive(self.max_wheel_angle_rad) || self.max_wheel_angle_rad >= std::f64::consts::FRAC_PI_2 {
            return Err(LabelError::vehicle(
                "max_wheel_angle_rad",
                ConfigReason::OutOfRange {
                    value: self.max_wheel_angle_rad,
                    range: "(0, π/2)",
                },
            ));
        }
        Ok(())
    }

    fn named(name: &str, wheelbase_m: f64, ratio: f64, max_wheel_deg: f64, output: SteeringOutput) -> Self {
        Self {
            name: name.to_owned(),
            wheelbase_m,
            steering_ratio: ratio,
            max_wheel_angle_rad: max_wheel_deg.to_radians(),
            output,
        }
    }

    /// Steering-wheel (or, for [`SteeringOutput::WheelAngle`], wheel) angle for a wheel angle.
    #[must_use]
    pub fn steering_from_wheel_angle(&self, wheel_angle_rad: f64) -> f64 {
        match self.output {
            SteeringOutput::SteeringWheel => self.steering_ratio * wheel_angle_rad,
            SteeringOutput::WheelAngle => wheel_angle_rad,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_named() {
        for name in VehicleParams::PRESETS {
            let v = VehicleParams::preset(name).expect("preset exists");
            assert_eq!(v.name, name);
            assert_eq!(v.validate(), Ok(()));
        }
        assert!(VehicleParams::preset("custom").is_none());
        assert_eq!(
            VehicleParams::custom(0.0, 15.0, 0.5),
            Err(LabelError::InvalidVehicle {
                field: "wheelbase_m",
                reason: ConfigReason::NotPositive { value: 0.0 }
            })
        );
        assert!(matches!(
            VehicleParams::custom(2.7, f64::NAN, 0.5),
            Err(LabelError::InvalidVehicle {
                field: "steering_ratio",
                reason: ConfigReason::NotPositive { value }
            }) if value.is_nan()
        ));
        let wide = VehicleParams::custom(2.7, 15.0, 2.0).expect_err("over 90°");
        assert_eq!(
            wide,
            LabelError::InvalidVehicle {
                field: "max_wheel_angle_rad",
                reason: ConfigReason::OutOfRange {
                    value: 2.0,
                    range: "(0, π/2)"
                }
            }
        );
        assert_eq!(
            wide.to_string(),
            "invalid vehicle parameter: max_wheel_angle_rad must be in (0, π/2), got 2"
        );
        let m3 = VehicleParams::tesla_model3_carla();
        assert_eq!(m3.steering_from_wheel_angle(0.1), 0.1);
        assert!((VehicleParams::audi_q7_etron().steering_from_wheel_angle(0.1) - 1.58).abs() < 1e-12);
    }
}
