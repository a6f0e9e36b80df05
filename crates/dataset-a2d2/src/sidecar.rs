//! The camera frame JSON beside each image (`<seqid>_camera_frontcenter_<idx9>.json`;
//! datasets.md §2.4).

use std::collections::BTreeMap;
use std::path::{Component, Path};

use serde::Deserialize;

use crate::{A2d2Error, View};

/// One camera frame's sidecar.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    /// Exposure time, µs, on the master clock (shared with the bus signals).
    pub cam_tstamp_us: i64,
    /// `front_center`, `front_left`, …
    pub cam_name: String,
    /// `image_zoom`, if given.
    pub image_zoom: Option<f64>,
    /// File name of the image, in the same folder.
    pub image_png: String,
    /// File name of the LiDAR `.npz`, in `lidar/cam_<view>/`.
    pub pcld_npz: String,
    /// The view the points are given in, if the sidecar states it.
    pub pcld_view: Option<View>,
    /// `lidar_id` → LiDAR name (`front_center`, `front_left`, `front_right`, `rear_left`,
    /// `rear_right`).
    pub lidar_ids: BTreeMap<i64, String>,
}

#[derive(Deserialize)]
struct Raw {
    cam_tstamp: i64,
    cam_name: String,
    #[serde(default)]
    image_zoom: Option<f64>,
    image_png: String,
    pcld_npz: String,
    #[serde(default)]
    pcld_view: Option<View>,
    #[serde(default)]
    lidar_ids: BTreeMap<String, String>,
}

/// A plain file name: one normal path component.
fn basename(field: &str, name: &str) -> Result<(), A2d2Error> {
    let mut parts = Path::new(name).components();
    match (parts.next(), parts.next()) {
        (Some(Component::Normal(_)), None) => Ok(()),
        _ => Err(A2d2Error::field(
            field,
            format!("{name:?} is not a plain file name"),
        )),
    }
}

/// Parses a camera frame JSON. `cam_tstamp`, `cam_name`, `image_png` and `pcld_npz` are
/// required; `image_zoom`, `pcld_view` and `lidar_ids` may be absent.
///
/// # Errors
/// [`A2d2Error::Json`] for malformed JSON or a missing or mistyped field;
/// [`A2d2Error::Field`] for a file name with a folder in it or a `lidar_ids` key that is not an
/// integer.
pub fn parse_camera_frame(text: &str) -> Result<CameraFrame, A2d2Error> {
    let raw: Raw = serde_json::from_str(text)?;
    basename("image_png", &raw.image_png)?;
    basename("pcld_npz", &raw.pcld_npz)?;
    let lidar_ids = raw
        .lidar_ids
        .into_iter()
        .map(|(k, v)| match k.parse::<i64>() {
            Ok(id) => Ok((id, v)),
            Err(_) => Err(A2d2Error::field(
                format!("lidar_ids.{k}"),
                "the key is not an integer",
            )),
        })
        .collect::<Result<_, _>>()?;
    Ok(CameraFrame {
        cam_tstamp_us: raw.cam_tstamp,
        cam_name: raw.cam_name,
        image_zoom: raw.image_zoom,
        image_png: raw.image_png,
        pcld_npz: raw.pcld_npz,
        pcld_view: raw.pcld_view,
        lidar_ids,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const GOOD: &str = r#"{"cam_tstamp": 1533906467050016, "cam_name": "front_center", "image_zoom": 1.0,
        "image_png": "20180810150607_camera_frontcenter_000000083.png",
        "pcld_npz": "20180810150607_lidar_frontcenter_000000083.npz",
        "pcld_view": {"origin": [1.7, 0, 1.3], "x-axis": [1, 0, 0], "y-axis": [0, 1, 0]},
        "lidar_ids": {"0": "front_center", "1": "front_left", "2": "front_right", "3": "rear_left", "4": "rear_right"}}"#;

    #[test]
    fn parses_all_seven_fields() {
        let f = parse_camera_frame(GOOD).expect("valid");
        assert_eq!(f.cam_tstamp_us, 1_533_906_467_050_016);
        assert_eq!(f.cam_name, "front_center");
        assert_eq!(f.lidar_ids.get(&2).map(String::as_str), Some("front_right"));
        assert_eq!(f.pcld_view.map(|v| v.origin), Some([1.7, 0.0, 1.3]));
    }

    #[test]
    fn bad_fields_are_named() {
        let err = parse_camera_frame(&GOOD.replace("\"cam_tstamp\": 1533906467050016, ", ""));
        assert!(err.is_err_and(|e| e.to_string().contains("missing field `cam_tstamp`")));
        let err = parse_camera_frame(&GOOD.replace("20180810150607_lidar", "../20180810150607_lidar"));
        assert!(err.is_err_and(|e| e.to_string().starts_with("field `pcld_npz`: ")));
        let err = parse_camera_frame(&GOOD.replace("\"3\": \"rear_left\"", "\"three\": \"rear_left\""));
        assert!(err.is_err_and(|e| e.to_string() == "field `lidar_ids.three`: the key is not an integer"));
    }

    proptest! {
        #[test]
        fn random_text_never_panics(text in "\\PC{0,200}") {
            let _ = parse_camera_frame(&text);
        }
    }
}
