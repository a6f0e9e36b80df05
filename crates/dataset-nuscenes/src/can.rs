//! The CAN bus expansion: `can_bus/<scene>_pose.json`, `_steeranglefeedback.json` and
//! `_vehicle_monitor.json` (datasets.md §3.6).

use serde::Deserialize;

use crate::NuscenesError;

/// One `steeranglefeedback` message (100 Hz).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteerAngleFeedback {
    /// Measurement time, µs (the sample clock).
    pub utime_us: i64,
    /// Steering-**wheel** angle, radians, positive = **left** (nuScenes' sign; the dataset
    /// flips it to SSIL's positive-right).
    pub angle_left_rad: f64,
}

/// One `pose` message (50 Hz).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanPose {
    /// Measurement time, µs.
    pub utime_us: i64,
    /// Position in the global map frame, metres (as `ego_pose.translation`, denser).
    pub pos_m: [f64; 3],
    /// Orientation as a quaternion, stored `[w, x, y, z]` as in the tables.
    pub orientation_wxyz: [f64; 4],
    /// Velocity in the ego frame (x forward, y left, z up), m/s; `[0]` is the speed along the
    /// vehicle.
    pub vel_mps: [f64; 3],
    /// Acceleration in the ego frame, m/s².
    pub accel_mps2: [f64; 3],
    /// Angular velocity in the ego frame, rad/s.
    pub rotation_rate_radps: [f64; 3],
}

/// One `vehicle_monitor` message (2 Hz).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleMonitor {
    /// Measurement time, µs.
    pub utime_us: i64,
    /// Steering-wheel angle, degrees (0.1° resolution; same sign as `steeranglefeedback`
    /// according to datasets.md §8, unverified).
    pub steering_deg: f64,
    /// Vehicle speed, km/h.
    pub vehicle_speed_kmh: f64,
    /// Yaw rate, degrees per second.
    pub yaw_rate_dps: f64,
    /// Left turn signal (0/1), if present.
    pub left_signal: Option<i64>,
    /// Right turn signal (0/1), if present.
    pub right_signal: Option<i64>,
}

#[derive(Deserialize)]
struct RawSteer {
    utime: i64,
    value: f64,
}

#[derive(Deserialize)]
struct RawPose {
    utime: i64,
    pos: Vec<f64>,
    orientation: Vec<f64>,
    vel: Vec<f64>,
    accel: Vec<f64>,
    rotation_rate: Vec<f64>,
}

#[derive(Deserialize)]
struct RawMonitor {
    utime: i64,
    steering: f64,
    vehicle_speed: f64,
    yaw_rate: f64,
    #[serde(default)]
    left_signal: Option<i64>,
    #[serde(default)]
    right_signal: Option<i64>,
}

fn fixed<const N: usize>(v: &[f64], index: usize, field: &'static str) -> Result<[f64; N], NuscenesError> {
    v.try_into().map_err(|_| NuscenesError::Record {
        index,
        token: String::new(),
        field,
        reason: format!("expected {N} numbers, found {}", v.len()),
    })
}

/// Parses `can_bus/<scene>_steeranglefeedback.json`: a JSON list of `{"utime", "value"}`.
///
/// # Errors
/// [`NuscenesError::Json`] for malformed JSON or a missing or mistyped field.
pub fn parse_steer_angle_feedback(text: &str) -> Result<Vec<SteerAngleFeedback>, NuscenesError> {
    let raw: Vec<RawSteer> = serde_json::from_str(text)?;
    Ok(raw
        .into_iter()
        .map(|r| SteerAngleFeedback {
            utime_us: r.utime,
            angle_left_rad: r.value,
        })
        .collect())
}

/// Parses `can_bus/<scene>_pose.json`: a JSON list of `{"utime", "pos", "orientation", "vel",
/// "accel", "rotation_rate"}`.
///
/// # Errors
/// [`NuscenesError::Json`] for malformed JSON or a missing or mistyped field;
/// [`NuscenesError::Record`] (message index and field) for an array of the wrong length.
pub fn parse_can_pose(text: &str) -> Result<Vec<CanPose>, NuscenesError> {
    let raw: Vec<RawPose> = serde_json::from_str(text)?;
    raw.into_iter()
        .enumerate()
        .map(|(i, r)| {
            Ok(CanPose {
                utime_us: r.utime,
                pos_m: fixed(&r.pos, i, "pos")?,
                orientation_wxyz: fixed(&r.orientation, i, "orientation")?,
                vel_mps: fixed(&r.vel, i, "vel")?,
                accel_mps2: fixed(&r.accel, i, "accel")?,
                rotation_rate_radps: fixed(&r.rotation_rate, i, "rotation_rate")?,
            })
        })
        .collect()
}

/// Parses `can_bus/<scene>_vehicle_monitor.json`: a JSON list of messages with at least
/// `utime`, `steering`, `vehicle_speed` and `yaw_rate` (other fields are ignored).
///
/// # Errors
/// [`NuscenesError::Json`] for malformed JSON or a missing or mistyped field.
pub fn parse_vehicle_monitor(text: &str) -> Result<Vec<VehicleMonitor>, NuscenesError> {
    let raw: Vec<RawMonitor> = serde_json::from_str(text)?;
    Ok(raw
        .into_iter()
        .map(|r| VehicleMonitor {
            utime_us: r.utime,
            steering_deg: r.steering,
            vehicle_speed_kmh: r.vehicle_speed,
            yaw_rate_dps: r.yaw_rate,
            left_signal: r.left_signal,
            right_signal: r.right_signal,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_each_message_kind() {
        let steer =
            parse_steer_angle_feedback(r#"[{"utime": 1532402927600000, "value": 0.5}]"#).expect("valid");
        assert_eq!(
            steer,
            vec![SteerAngleFeedback {
                utime_us: 1_532_402_927_600_000,
                angle_left_rad: 0.5
            }]
        );
        let pose = parse_can_pose(
            r#"[{"utime": 5, "pos": [1, 2, 0], "orientation": [1, 0, 0, 0], "vel": [4.5, 0.1, 0],
                 "accel": [0, 0, 9.8], "rotation_rate": [0, 0, 0.2]}]"#,
        )
        .expect("valid");
        assert_eq!(pose[0].vel_mps, [4.5, 0.1, 0.0]);
        assert_eq!(pose[0].orientation_wxyz, [1.0, 0.0, 0.0, 0.0]);
        let vm = parse_vehicle_monitor(
            r#"[{"utime": 7, "steering": -12.3, "vehicle_speed": 18.0, "yaw_rate": 1.5,
                 "left_signal": 1, "brake": 0}]"#,
        )
        .expect("valid");
        assert_eq!(vm[0].vehicle_speed_kmh, 18.0);
        assert_eq!((vm[0].left_signal, vm[0].right_signal), (Some(1), None));
    }

    #[test]
    fn bad_messages_name_the_field() {
        let err = parse_can_pose(
            r#"[{"utime": 5, "pos": [1, 2], "orientation": [1, 0, 0, 0], "vel": [0, 0, 0],
                 "accel": [0, 0, 0], "rotation_rate": [0, 0, 0]}]"#,
        )
        .map_err(|e| e.to_string());
        assert_eq!(
            err,
            Err("record 0 (token \"\"), field `pos`: expected 3 numbers, found 2".to_owned())
        );
        let err = parse_steer_angle_feedback(r#"[{"utime": 5}]"#).map_err(|e| e.to_string());
        assert!(err.is_err_and(|e| e.contains("missing field `value`")));
        let err = parse_steer_angle_feedback(r#"[{"utime": 5.5, "value": 0}]"#);
        assert!(matches!(err, Err(NuscenesError::Json(_))));
    }

    proptest! {
        #[test]
        fn random_text_never_panics(text in "\\PC{0,200}") {
            let _ = parse_steer_angle_feedback(&text);
            let _ = parse_can_pose(&text);
            let _ = parse_vehicle_monitor(&text);
        }
    }
}
