//! `cams_lidars.json` and the view maths (datasets.md §2.5; the A2D2 tutorial's
//! `get_axes_of_a_view`, `get_transform_to_global`, `transform_from_to`).

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use spatial::{AxisConvention, Pose};

use crate::A2d2Error;

/// Axis vectors shorter than this are rejected (the tutorial's `EPSILON`).
pub const MIN_AXIS_NORM: f64 = 1e-10;

/// A sensor or vehicle "view": an origin and two axis directions, in the car's frame of
/// reference (metres).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct View {
    /// The frame's origin.
    pub origin: [f64; 3],
    /// The direction of its x axis (need not be unit length).
    #[serde(rename = "x-axis")]
    pub x_axis: [f64; 3],
    /// The direction of its y axis (need not be unit, nor exactly orthogonal to x).
    #[serde(rename = "y-axis")]
    pub y_axis: [f64; 3],
}

impl View {
    /// `global_from_view`, the tutorial's `get_transform_to_global`: `x = x-axis / |x-axis|`,
    /// `y` = `y-axis` with its `x` component removed, normalised, `z = x × y`; the rotation has
    /// the axes as its **columns** and the translation is the origin.
    ///
    /// `field` names the view in errors (`cameras.front_center.view`).
    ///
    /// # Errors
    /// [`A2d2Error::Field`] when an axis is shorter than [`MIN_AXIS_NORM`] or the two axes are
    /// parallel.
    pub fn global_from_view(&self, field: &str) -> Result<Pose, A2d2Error> {
        let unit = |v: Vector3<f64>, name: &str| -> Result<Vector3<f64>, A2d2Error> {
            let n = v.norm();
            if n.is_finite() && n >= MIN_AXIS_NORM {
                Ok(v / n)
            } else {
                Err(A2d2Error::field(
                    format!("{field}.{name}"),
                    format!("axis norm {n:e} is below {MIN_AXIS_NORM:e}"),
                ))
            }
        };
        let x = unit(Vector3::from(self.x_axis), "x-axis")?;
        let y = unit(Vector3::from(self.y_axis), "y-axis")?;
        let y = y - x * y.dot(&x);
        let n = y.norm();
        if n.is_nan() || n < MIN_AXIS_NORM {
            return Err(A2d2Error::field(
                format!("{field}.y-axis"),
                "is parallel to the x-axis".to_owned(),
            ));
        }
        let y = y / n;
        let z = x.cross(&y).normalize();
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let o = self.origin;
        if !o.iter().all(|v| v.is_finite()) {
            return Err(A2d2Error::field(
                format!("{field}.origin"),
                "is not finite".to_owned(),
            ));
        }
        Ok(Pose::from_parts(
            Translation3::new(o[0], o[1], o[2]),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ))
    }
}

/// `dst_from_src` between two views (the tutorial's `transform_from_to(src, dst)`):
/// `T_from_global(dst) · T_to_global(src)`.
///
/// # Errors
/// As [`View::global_from_view`].
pub fn transform_from_to(
    src: &View,
    src_field: &str,
    dst: &View,
    dst_field: &str,
) -> Result<Pose, A2d2Error> {
    Ok(dst.global_from_view(dst_field)?.inverse() * src.global_from_view(src_field)?)
}

/// One camera of `cams_lidars.json` (the fields this crate uses).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct CameraConfig {
    /// Where the camera is and how it is oriented.
    pub view: View,
    /// `[columns, rows]` of the image, if given.
    #[serde(rename = "Resolution", default)]
    pub resolution: Option<[u32; 2]>,
    /// `Telecam` or `Fisheye`, if given.
    #[serde(rename = "Lens", default)]
    pub lens: Option<String>,
    /// The camera's `tstamp_delay`, µs, if given (not applied by the raw set; datasets.md §2.7).
    #[serde(rename = "tstamp_delay", default)]
    pub tstamp_delay_us: Option<i64>,
    /// `CamMatrix`, the 3×3 intrinsics of the undistorted image (pixels), if given.
    #[serde(rename = "CamMatrix", default)]
    pub cam_matrix: Option<[[f64; 3]; 3]>,
    /// The second view some cameras carry (`view_`), as written. The A2R FAQ calls it unused
    /// and the reader never applies it; [`SensorConfig::sensor_poses`] reports it beside
    /// `view` where it is a whole view.
    #[serde(rename = "view_", default)]
    pub second_view: Option<serde_json::Value>,
}

#[derive(Deserialize)]
struct ViewHolder {
    view: View,
}

#[derive(Deserialize)]
struct RawConfig {
    vehicle: ViewHolder,
    cameras: BTreeMap<String, CameraConfig>,
    #[serde(default)]
    lidars: BTreeMap<String, ViewHolder>,
}

/// `cams_lidars.json`: the vehicle view, the cameras and the LiDARs.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorConfig {
    /// `vehicle.view` (the vehicle frame, ISO 8855: x forward, y left, z up).
    pub vehicle: View,
    /// `cameras.<name>` (`front_center`, `front_left`, …).
    pub cameras: BTreeMap<String, CameraConfig>,
    /// `lidars.<name>.view`.
    pub lidars: BTreeMap<String, View>,
}

/// Parses `cams_lidars.json`; fields other than the views, `Resolution`, `Lens` and
/// `tstamp_delay` are ignored.
///
/// # Errors
/// [`A2d2Error::Json`] for malformed JSON or a missing or mistyped field.
pub fn parse_cams_lidars(text: &str) -> Result<SensorConfig, A2d2Error> {
    let raw: RawConfig = serde_json::from_str(text)?;
    Ok(SensorConfig {
        vehicle: raw.vehicle.view,
        cameras: raw.cameras,
        lidars: raw.lidars.into_iter().map(|(k, v)| (k, v.view)).collect(),
    })
}

/// What kind of sensor a [`SensorPose`] belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SensorKind {
    /// A camera's `view`.
    Camera,
    /// A camera's second `view_` (unused by the reader).
    CameraSecondView,
    /// A LiDAR's `view`.
    Lidar,
}

/// One sensor view of `cams_lidars.json` in the vehicle frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorPose {
    /// The view's field path (`cameras.front_center.view`, `lidars.front_left.view`).
    pub field: String,
    /// The sensor's name (`front_center`).
    pub name: String,
    /// Camera, camera second view, or LiDAR.
    pub kind: SensorKind,
    /// `vehicle_from_sensor` in the vehicle's own axes (ISO 8855: x forward, y left, z up),
    /// through `vehicle.view`.
    pub vehicle_from_sensor: Pose,
}

impl SensorConfig {
    /// Every sensor view in the vehicle frame: each camera's `view` (then its `view_` where it
    /// parses as a view), then each LiDAR's, by name within each group.
    ///
    /// # Errors
    /// A degenerate view (named by its field), including a `view_` that is a view with
    /// degenerate axes. A `view_` that is not a view at all (`{}`) is skipped: the A2R FAQ
    /// says to ignore those fields.
    pub fn sensor_poses(&self) -> Result<Vec<SensorPose>, A2d2Error> {
        let mut out = Vec::new();
        let mut push = |view: &View, field: String, name: &str, kind| -> Result<(), A2d2Error> {
            let vehicle_from_sensor = transform_from_to(view, &field, &self.vehicle, "vehicle.view")?;
            out.push(SensorPose {
                field,
                name: name.to_owned(),
                kind,
                vehicle_from_sensor,
            });
            Ok(())
        };
        for (name, camera) in &self.cameras {
            push(
                &camera.view,
                format!("cameras.{name}.view"),
                name,
                SensorKind::Camera,
            )?;
            let second = camera
                .second_view
                .as_ref()
                .and_then(|v| View::deserialize(v).ok());
            if let Some(second) = second {
                push(
                    &second,
                    format!("cameras.{name}.view_"),
                    name,
                    SensorKind::CameraSecondView,
                )?;
            }
        }
        for (name, view) in &self.lidars {
            push(view, format!("lidars.{name}.view"), name, SensorKind::Lidar)?;
        }
        Ok(out)
    }

    fn camera_view(&self, camera: &str) -> Result<&View, A2d2Error> {
        self.cameras
            .get(camera)
            .map(|c| &c.view)
            .ok_or_else(|| A2d2Error::field(format!("cameras.{camera}"), "is missing".to_owned()))
    }

    /// `vehicle_from_camera` in the vehicle's own axes (ISO 8855), through `vehicle.view`.
    ///
    /// # Errors
    /// An unknown camera, or a degenerate view.
    pub fn vehicle_from_camera(&self, camera: &str) -> Result<Pose, A2d2Error> {
        transform_from_to(
            self.camera_view(camera)?,
            &format!("cameras.{camera}.view"),
            &self.vehicle,
            "vehicle.view",
        )
    }

    /// `vehicle_from_camera` with the vehicle in **SSIL** axes (X right, Y forward, Z up):
    /// `ssil_from_iso · vehicle_from_camera`. A2D2 LiDAR points, given in the camera view
    /// frame, map to the SSIL vehicle frame with it.
    ///
    /// # Errors
    /// As [`SensorConfig::vehicle_from_camera`].
    pub fn ssil_vehicle_from_camera(&self, camera: &str) -> Result<Pose, A2d2Error> {
        Ok(AxisConvention::Iso8855.to_from_pose(AxisConvention::Ssil) * self.vehicle_from_camera(camera)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Point3;
    use proptest::prelude::*;

    fn view(origin: [f64; 3], x: [f64; 3], y: [f64; 3]) -> View {
        View {
            origin,
            x_axis: x,
            y_axis: y,
        }
    }

    const IDENTITY: View = View {
        origin: [0.0; 3],
        x_axis: [1.0, 0.0, 0.0],
        y_axis: [0.0, 1.0, 0.0],
    };

    #[test]
    fn axes_are_the_columns() {
        // A camera yawed +90°: its x axis points along the vehicle's y.
        let cam = view([1.7, 0.0, 1.3], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]);
        let vehicle_from_cam = transform_from_to(&cam, "cam", &IDENTITY, "vehicle").expect("valid");
        assert_relative_eq!(
            vehicle_from_cam * Point3::new(1.0, 0.0, 0.0),
            Point3::new(1.7, 1.0, 1.3),
            epsilon = 1e-12
        );
        assert_relative_eq!(
            vehicle_from_cam * Point3::new(0.0, 2.0, 0.0),
            Point3::new(-0.3, 0.0, 1.3),
            epsilon = 1e-12
        );
        // And back.
        let cam_from_vehicle = transform_from_to(&IDENTITY, "vehicle", &cam, "cam").expect("valid");
        assert_relative_eq!(
            (cam_from_vehicle * vehicle_from_cam).to_homogeneous(),
            Pose::identity().to_homogeneous(),
            epsilon = 1e-12
        );
    }

    #[test]
    fn a_non_orthogonal_y_axis_is_re_orthogonalised() {
        let skewed = view([0.5, -0.2, 1.0], [2.0, 0.0, 0.0], [0.3, 0.5, 0.0]);
        let clean = view([0.5, -0.2, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let a = skewed.global_from_view("a").expect("valid");
        let b = clean.global_from_view("b").expect("valid");
        assert_relative_eq!(a.to_homogeneous(), b.to_homogeneous(), epsilon = 1e-12);
        let r = a.rotation.to_rotation_matrix();
        assert_relative_eq!(r.matrix().determinant(), 1.0, epsilon = 1e-12);
    }

    #[test]
    fn degenerate_axes_are_rejected_with_the_field() {
        let tiny = view([0.0; 3], [1e-11, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let err = tiny
            .global_from_view("cameras.front_center.view")
            .map_err(|e| e.to_string());
        assert_eq!(
            err,
            Err("field `cameras.front_center.view.x-axis`: axis norm 1e-11 is below 1e-10".to_owned())
        );
        let parallel = view([0.0; 3], [1.0, 1.0, 0.0], [2.0, 2.0, 0.0]);
        assert!(
            parallel
                .global_from_view("v")
                .is_err_and(|e| e.to_string() == "field `v.y-axis`: is parallel to the x-axis")
        );
    }

    #[test]
    fn parses_the_sensor_config_and_maps_to_ssil() {
        let text = r#"{
          "vehicle": {"view": {"origin": [0, 0, 0], "x-axis": [1, 0, 0], "y-axis": [0, 1, 0]},
                      "ego-dimensions": {"x-range": [-1.5, 3.5], "y-range": [-1, 1], "z-range": [0, 1.9]}},
          "lidars": {"front_center": {"view": {"origin": [1.7, 0, 1.3], "x-axis": [1, 0, 0], "y-axis": [0, 1, 0]}}},
          "cameras": {"front_center": {"view": {"origin": [1.7, 0, 1.3], "x-axis": [1, 0, 0], "y-axis": [0, 1, 0]},
                      "Lens": "Telecam", "CamMatrix": [[1, 0, 2], [0, 1, 1.5], [0, 0, 1]],
                      "CamMatrixOriginal": [[1, 0, 2], [0, 1, 1.5], [0, 0, 1]],
                      "Distortion": [[0, 0, 0, 0, 0]], "Resolution": [4, 3], "tstamp_delay": 0,
                      "CorrectedImagePort": null, "view_": {}}}
        }"#;
        let cfg = parse_cams_lidars(text).expect("valid");
        assert_eq!(cfg.cameras["front_center"].resolution, Some([4, 3]));
        assert_eq!(cfg.lidars.len(), 1);
        // 10 m ahead of the camera, 1 m to its left: vehicle (11.7, 1, 1.3) → S (−1, 11.7, 1.3).
        let s = cfg.ssil_vehicle_from_camera("front_center").expect("valid") * Point3::new(10.0, 1.0, 0.0);
        assert_relative_eq!(s, Point3::new(-1.0, 11.7, 1.3), epsilon = 1e-12);
        assert!(
            cfg.vehicle_from_camera("side_left")
                .is_err_and(|e| e.to_string() == "field `cameras.side_left`: is missing")
        );
        assert!(
            parse_cams_lidars(r#"{"vehicle": {}}"#)
                .is_err_and(|e| e.to_string().contains("missing field `view`"))
        );
    }

    #[test]
    fn sensor_poses_list_every_view_through_the_vehicle_view() {
        // The vehicle view is shifted 1 m forward and yawed +90°; a camera 2 m ahead of the
        // car's origin looking along the car's x, with a whole second view 1° off, a LiDAR
        // 1.1 m up with its x axis to the right, and a camera whose `view_` is empty.
        let text = r#"{
          "vehicle": {"view": {"origin": [1, 0, 0], "x-axis": [0, 1, 0], "y-axis": [-1, 0, 0]}},
          "lidars": {"top": {"view": {"origin": [1, 0, 1.1], "x-axis": [0, -1, 0], "y-axis": [1, 0, 0]}}},
          "cameras": {
            "front_center": {"view": {"origin": [2, 0, 1], "x-axis": [1, 0, 0], "y-axis": [0, 1, 0]},
                             "view_": {"origin": [2, 0, 1], "x-axis": [0.9998477, 0.0174524, 0], "y-axis": [-0.0174524, 0.9998477, 0]},
                             "CamMatrix": [[1000, 0, 960], [0, 1000, 604], [0, 0, 1]]},
            "rear_center": {"view": {"origin": [-1, 0, 1], "x-axis": [-1, 0, 0], "y-axis": [0, -1, 0]}, "view_": {}}
          }
        }"#;
        let cfg = parse_cams_lidars(text).expect("valid");
        assert_eq!(
            cfg.cameras["front_center"].cam_matrix.map(|m| m[0][2]),
            Some(960.0)
        );
        let poses = cfg.sensor_poses().expect("valid");
        let fields: Vec<&str> = poses.iter().map(|p| p.field.as_str()).collect();
        assert_eq!(
            fields,
            [
                "cameras.front_center.view",
                "cameras.front_center.view_",
                "cameras.rear_center.view",
                "lidars.top.view"
            ]
        );
        assert_eq!(poses[1].kind, SensorKind::CameraSecondView);
        // In the vehicle view's axes (x along the car's y): the camera sits at (0, -1, 1) and
        // looks along the vehicle's -y.
        let front = poses[0].vehicle_from_sensor;
        assert_relative_eq!(
            front * Point3::origin(),
            Point3::new(0.0, -1.0, 1.0),
            epsilon = 1e-12
        );
        assert_relative_eq!(front * Vector3::x(), -Vector3::y(), epsilon = 1e-12);
        // The second view is 1° of yaw from the first.
        let angle = poses[0]
            .vehicle_from_sensor
            .rotation
            .angle_to(&poses[1].vehicle_from_sensor.rotation);
        assert_relative_eq!(angle.to_degrees(), 1.0, epsilon = 1e-4);
        let lidar = poses[3].vehicle_from_sensor;
        assert_relative_eq!(
            lidar * Point3::origin(),
            Point3::new(0.0, 0.0, 1.1),
            epsilon = 1e-12
        );
        // A degenerate second view is an error naming it.
        let bad = text.replace(r#""x-axis": [0.9998477, 0.0174524, 0]"#, r#""x-axis": [0, 0, 0]"#);
        assert!(
            parse_cams_lidars(&bad)
                .expect("valid JSON")
                .sensor_poses()
                .is_err_and(|e| e
                    .to_string()
                    .starts_with("field `cameras.front_center.view_.x-axis`"))
        );
    }

    proptest! {
        #[test]
        fn views_are_rigid_or_rejected(o in proptest::array::uniform3(-5.0f64..5.0),
                                       x in proptest::array::uniform3(-1.0f64..1.0),
                                       y in proptest::array::uniform3(-1.0f64..1.0)) {
            if let Ok(p) = view(o, x, y).global_from_view("v") {
                let r = p.rotation.to_rotation_matrix();
                prop_assert!((r.matrix().determinant() - 1.0).abs() < 1e-9);
                prop_assert!((r.matrix().transpose() * r.matrix() - Matrix3::identity()).norm() < 1e-9);
                // The x axis keeps its direction.
                let xn = Vector3::from(x).normalize();
                prop_assert!((r * Vector3::x() - xn).norm() < 1e-9);
            }
        }

        #[test]
        fn random_text_never_panics(text in "\\PC{0,200}") {
            let _ = parse_cams_lidars(&text);
        }
    }
}
