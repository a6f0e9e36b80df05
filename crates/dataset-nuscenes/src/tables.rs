//! The JSON tables of `v1.0-<split>/` and the indices the devkit builds from them.

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::{Component, Path, PathBuf};

use nalgebra::{Quaternion, Translation3, UnitQuaternion};
use serde::Deserialize;
use serde::de::DeserializeOwned;
use spatial::Pose;

use crate::NuscenesError;

/// The table files read, in the order they are checked.
pub const TABLES: [&str; 7] = [
    "scene",
    "sample",
    "sample_data",
    "ego_pose",
    "calibrated_sensor",
    "sensor",
    "log",
];

#[derive(Deserialize)]
pub(crate) struct SceneRec {
    pub token: String,
    pub name: String,
    pub log_token: String,
    pub first_sample_token: String,
    #[serde(default)]
    pub nbr_samples: Option<usize>,
}

#[derive(Deserialize)]
pub(crate) struct SampleRec {
    pub token: String,
    pub timestamp: i64,
    pub scene_token: String,
    pub next: String,
}

#[derive(Deserialize)]
pub(crate) struct SampleDataRec {
    pub token: String,
    pub sample_token: String,
    pub ego_pose_token: String,
    pub calibrated_sensor_token: String,
    pub filename: String,
    pub timestamp: i64,
    pub is_key_frame: bool,
    pub next: String,
    pub prev: String,
}

#[derive(Deserialize)]
struct PoseRec {
    token: String,
    translation: Vec<f64>,
    rotation: Vec<f64>,
}

#[derive(Deserialize)]
struct CalibRec {
    token: String,
    sensor_token: String,
    translation: Vec<f64>,
    rotation: Vec<f64>,
}

#[derive(Deserialize)]
pub(crate) struct SensorRec {
    pub token: String,
    pub channel: String,
}

#[derive(Deserialize)]
pub(crate) struct LogRec {
    pub token: String,
    #[serde(default)]
    pub location: String,
}

/// The raw text of each table file, for [`NuscenesTables::parse`].
#[derive(Debug, Clone, Copy)]
pub struct TableTexts<'a> {
    /// `scene.json`.
    pub scene: &'a str,
    /// `sample.json`.
    pub sample: &'a str,
    /// `sample_data.json`.
    pub sample_data: &'a str,
    /// `ego_pose.json`.
    pub ego_pose: &'a str,
    /// `calibrated_sensor.json`.
    pub calibrated_sensor: &'a str,
    /// `sensor.json`.
    pub sensor: &'a str,
    /// `log.json`.
    pub log: &'a str,
}

/// The tables of one nuScenes version folder (`v1.0-mini`, `v1.0-trainval`, …) with every token
/// reference resolved and the `sample.data` index rebuilt: for each sample, the key-frame
/// `sample_data` of each channel (DK `__make_reverse_index__`; the raw JSON does not hold it).
pub struct NuscenesTables {
    pub(crate) dir: PathBuf,
    pub(crate) scenes: Vec<SceneRec>,
    pub(crate) scene_log: Vec<usize>,
    pub(crate) samples: Vec<SampleRec>,
    pub(crate) sample_scene: Vec<usize>,
    pub(crate) sample_by_token: HashMap<String, usize>,
    pub(crate) sample_data: Vec<SampleDataRec>,
    pub(crate) sd_by_token: HashMap<String, usize>,
    pub(crate) sd_sample: Vec<usize>,
    pub(crate) sd_ego: Vec<usize>,
    pub(crate) sd_calib: Vec<usize>,
    /// `world_from_ego` of each `ego_pose` record.
    pub(crate) global_from_ego: Vec<Pose>,
    /// `ego_from_sensor` of each `calibrated_sensor` record.
    pub(crate) ego_from_sensor: Vec<Pose>,
    pub(crate) calib_sensor: Vec<usize>,
    pub(crate) sensors: Vec<SensorRec>,
    pub(crate) logs: Vec<LogRec>,
    /// The rebuilt `sample.data`: channel → key-frame `sample_data` index, per sample.
    pub(crate) key_data: Vec<BTreeMap<String, usize>>,
}

fn parse_array<T: DeserializeOwned>(text: &str, path: &Path) -> Result<Vec<T>, NuscenesError> {
    serde_json::from_str(text).map_err(|e| NuscenesError::from(e).in_file(path))
}

fn index_by_token<'a>(
    tokens: impl Iterator<Item = &'a str>,
    path: &Path,
) -> Result<HashMap<String, usize>, NuscenesError> {
    let mut map = HashMap::new();
    for (index, token) in tokens.enumerate() {
        if map.insert(token.to_owned(), index).is_some() {
            return Err(NuscenesError::Record {
                index,
                token: token.to_owned(),
                field: "token",
                reason: "the token is used by an earlier record too".to_owned(),
            }
            .in_file(path));
        }
    }
    Ok(map)
}

struct Resolver<'a> {
    map: &'a HashMap<String, usize>,
    table: &'static str,
    path: &'a Path,
}

impl Resolver<'_> {
    fn get(
        &self,
        index: usize,
        token: &str,
        field: &'static str,
        target: &str,
    ) -> Result<usize, NuscenesError> {
        self.map.get(target).copied().ok_or_else(|| {
            NuscenesError::UnknownToken {
                index,
                token: token.to_owned(),
                field,
                table: self.table,
                target: target.to_owned(),
            }
            .in_file(self.path)
        })
    }
}

/// A `[w, x, y, z]` rotation and `[x, y, z]` translation as `target_from_source`.
fn pose_of(
    translation: &[f64],
    rotation_wxyz: &[f64],
    index: usize,
    token: &str,
) -> Result<Pose, NuscenesError> {
    let bad = |field: &'static str, reason: String| NuscenesError::Record {
        index,
        token: token.to_owned(),
        field,
        reason,
    };
    let t: [f64; 3] = translation.try_into().map_err(|_| {
        bad(
            "translation",
            format!("expected 3 numbers, found {}", translation.len()),
        )
    })?;
    let q: [f64; 4] = rotation_wxyz.try_into().map_err(|_| {
        bad(
            "rotation",
            format!("expected 4 numbers [w, x, y, z], found {}", rotation_wxyz.len()),
        )
    })?;
    // nuScenes stores quaternions w first; nalgebra's constructor takes w first too.
    let q = Quaternion::new(q[0], q[1], q[2], q[3]);
    let norm = q.norm();
    if !norm.is_finite() || (norm - 1.0).abs() > 1e-2 {
        return Err(bad("rotation", format!("not a unit quaternion (norm {norm})")));
    }
    Ok(Pose::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// A `filename` that stays inside the data root: relative, without `..`.
fn check_relative(filename: &str, index: usize, token: &str) -> Result<(), NuscenesError> {
    let path = Path::new(filename);
    let ok = !filename.is_empty() && path.components().all(|c| matches!(c, Component::Normal(_)));
    if ok {
        Ok(())
    } else {
        Err(NuscenesError::Record {
            index,
            token: token.to_owned(),
            field: "filename",
            reason: format!("{filename:?} is not a relative path inside the data root"),
        })
    }
}

impl NuscenesTables {
    /// Reads the seven tables from a version folder such as `dataroot/v1.0-mini`.
    ///
    /// # Errors
    /// A missing or unreadable table file; then as [`NuscenesTables::parse`].
    pub fn load(dir: &Path) -> Result<Self, NuscenesError> {
        let mut texts = Vec::with_capacity(TABLES.len());
        for name in TABLES {
            let path = dir.join(format!("{name}.json"));
            if !path.is_file() {
                return Err(NuscenesError::Missing { path });
            }
            texts.push(fs::read_to_string(&path).map_err(|cause| NuscenesError::Io { path, cause })?);
        }
        Self::parse(
            &TableTexts {
                scene: &texts[0],
                sample: &texts[1],
                sample_data: &texts[2],
                ego_pose: &texts[3],
                calibrated_sensor: &texts[4],
                sensor: &texts[5],
                log: &texts[6],
            },
            dir,
        )
    }

    /// Parses the tables from their text; `dir` is the version folder, used only to name files
    /// in errors.
    ///
    /// # Errors
    /// [`NuscenesError::File`] naming the table file around: malformed JSON or a missing field
    /// ([`NuscenesError::Json`]), a bad translation or rotation, a duplicate token or a
    /// duplicate key frame of one channel in one sample, a filename outside the data root
    /// ([`NuscenesError::Record`]), or a token that names no record
    /// ([`NuscenesError::UnknownToken`]).
    pub fn parse(texts: &TableTexts<'_>, dir: &Path) -> Result<Self, NuscenesError> {
        let path = |name: &str| dir.join(format!("{name}.json"));
        let (p_scene, p_sample, p_sd) = (path("scene"), path("sample"), path("sample_data"));
        let (p_ego, p_calib, p_sensor, p_log) = (
            path("ego_pose"),
            path("calibrated_sensor"),
            path("sensor"),
            path("log"),
        );
        let scenes: Vec<SceneRec> = parse_array(texts.scene, &p_scene)?;
        let samples: Vec<SampleRec> = parse_array(texts.sample, &p_sample)?;
        let sample_data: Vec<SampleDataRec> = parse_array(texts.sample_data, &p_sd)?;
        let ego_recs: Vec<PoseRec> = parse_array(texts.ego_pose, &p_ego)?;
        let calib_recs: Vec<CalibRec> = parse_array(texts.calibrated_sensor, &p_calib)?;
        let sensors: Vec<SensorRec> = parse_array(texts.sensor, &p_sensor)?;
        let logs: Vec<LogRec> = parse_array(texts.log, &p_log)?;

        let scene_by_token = index_by_token(scenes.iter().map(|r| r.token.as_str()), &p_scene)?;
        let sample_by_token = index_by_token(samples.iter().map(|r| r.token.as_str()), &p_sample)?;
        let sd_by_token = index_by_token(sample_data.iter().map(|r| r.token.as_str()), &p_sd)?;
        let ego_by_token = index_by_token(ego_recs.iter().map(|r| r.token.as_str()), &p_ego)?;
        let calib_by_token = index_by_token(calib_recs.iter().map(|r| r.token.as_str()), &p_calib)?;
        let sensor_by_token = index_by_token(sensors.iter().map(|r| r.token.as_str()), &p_sensor)?;
        let log_by_token = index_by_token(logs.iter().map(|r| r.token.as_str()), &p_log)?;

        let logs_of = Resolver {
            map: &log_by_token,
            table: "log",
            path: &p_scene,
        };
        let scene_log = scenes
            .iter()
            .enumerate()
            .map(|(i, r)| logs_of.get(i, &r.token, "log_token", &r.log_token))
            .collect::<Result<Vec<_>, _>>()?;
        let scenes_of = Resolver {
            map: &scene_by_token,
            table: "scene",
            path: &p_sample,
        };
        let sample_scene = samples
            .iter()
            .enumerate()
            .map(|(i, r)| scenes_of.get(i, &r.token, "scene_token", &r.scene_token))
            .collect::<Result<Vec<_>, _>>()?;

        let global_from_ego = ego_recs
            .iter()
            .enumerate()
            .map(|(i, r)| pose_of(&r.translation, &r.rotation, i, &r.token).map_err(|e| e.in_file(&p_ego)))
            .collect::<Result<Vec<_>, _>>()?;
        let ego_from_sensor = calib_recs
            .iter()
            .enumerate()
            .map(|(i, r)| pose_of(&r.translation, &r.rotation, i, &r.token).map_err(|e| e.in_file(&p_calib)))
            .collect::<Result<Vec<_>, _>>()?;
        let sensors_of = Resolver {
            map: &sensor_by_token,
            table: "sensor",
            path: &p_calib,
        };
        let calib_sensor = calib_recs
            .iter()
            .enumerate()
            .map(|(i, r)| sensors_of.get(i, &r.token, "sensor_token", &r.sensor_token))
            .collect::<Result<Vec<_>, _>>()?;

        let (samples_of, egos_of, calibs_of) = (
            Resolver {
                map: &sample_by_token,
                table: "sample",
                path: &p_sd,
            },
            Resolver {
                map: &ego_by_token,
                table: "ego_pose",
                path: &p_sd,
            },
            Resolver {
                map: &calib_by_token,
                table: "calibrated_sensor",
                path: &p_sd,
            },
        );
        let n = sample_data.len();
        let (mut sd_sample, mut sd_ego, mut sd_calib) = (
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        let mut key_data = vec![BTreeMap::new(); samples.len()];
        for (i, r) in sample_data.iter().enumerate() {
            check_relative(&r.filename, i, &r.token).map_err(|e| e.in_file(&p_sd))?;
            let sample = samples_of.get(i, &r.token, "sample_token", &r.sample_token)?;
            let calib = calibs_of.get(i, &r.token, "calibrated_sensor_token", &r.calibrated_sensor_token)?;
            sd_sample.push(sample);
            sd_ego.push(egos_of.get(i, &r.token, "ego_pose_token", &r.ego_pose_token)?);
            sd_calib.push(calib);
            if r.is_key_frame {
                let channel = sensors[calib_sensor[calib]].channel.clone();
                if key_data[sample].insert(channel.clone(), i).is_some() {
                    return Err(NuscenesError::Record {
                        index: i,
                        token: r.token.clone(),
                        field: "sample_token",
                        reason: format!("a second {channel} key frame of sample {}", r.sample_token),
                    }
                    .in_file(&p_sd));
                }
            }
        }
        Ok(Self {
            dir: dir.to_owned(),
            scenes,
            scene_log,
            samples,
            sample_scene,
            sample_by_token,
            sample_data,
            sd_by_token,
            sd_sample,
            sd_ego,
            sd_calib,
            global_from_ego,
            ego_from_sensor,
            calib_sensor,
            sensors,
            logs,
            key_data,
        })
    }

    /// The version folder the tables came from.
    #[must_use]
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The scene names in table order.
    pub fn scene_names(&self) -> impl Iterator<Item = &str> {
        self.scenes.iter().map(|s| s.name.as_str())
    }

    /// The rebuilt `sample.data[channel]`: the token of the key-frame `sample_data` of
    /// `channel` (`LIDAR_TOP`, `CAM_FRONT`, …) in the sample `sample_token`.
    #[must_use]
    pub fn key_frame(&self, sample_token: &str, channel: &str) -> Option<&str> {
        let sample = *self.sample_by_token.get(sample_token)?;
        let sd = *self.key_data[sample].get(channel)?;
        Some(self.sample_data[sd].token.as_str())
    }

    /// The channel of a `sample_data` record (`sensor(calibrated_sensor(sd)).channel`, the
    /// devkit's `sample_data.channel`).
    #[must_use]
    pub fn channel(&self, sample_data_token: &str) -> Option<&str> {
        let sd = *self.sd_by_token.get(sample_data_token)?;
        Some(self.channel_of(sd))
    }

    pub(crate) fn channel_of(&self, sd: usize) -> &str {
        &self.sensors[self.calib_sensor[self.sd_calib[sd]]].channel
    }

    /// The `location` of the scene's log (`boston-seaport`, `singapore-onenorth`, …).
    pub(crate) fn location_of(&self, scene: usize) -> &str {
        &self.logs[self.scene_log[scene]].location
    }

    /// `world_from_ego` at the time of a `sample_data` record.
    pub(crate) fn global_from_ego_of(&self, sd: usize) -> Pose {
        self.global_from_ego[self.sd_ego[sd]]
    }

    /// `ego_from_sensor` of a `sample_data` record.
    pub(crate) fn ego_from_sensor_of(&self, sd: usize) -> Pose {
        self.ego_from_sensor[self.sd_calib[sd]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Point3;
    use proptest::prelude::*;

    const SCENE: &str = r#"[{"token": "sc", "name": "scene-0001", "description": "", "log_token": "lg",
        "nbr_samples": 1, "first_sample_token": "s0", "last_sample_token": "s0"}]"#;
    const SAMPLE: &str =
        r#"[{"token": "s0", "timestamp": 1000000, "scene_token": "sc", "next": "", "prev": ""}]"#;
    const SAMPLE_DATA: &str = r#"[
        {"token": "d0", "sample_token": "s0", "ego_pose_token": "e0", "calibrated_sensor_token": "c0",
         "filename": "samples/LIDAR_TOP/a.pcd.bin", "fileformat": "pcd", "width": 0, "height": 0,
         "timestamp": 1000000, "is_key_frame": true, "next": "", "prev": ""}]"#;
    const EGO: &str = r#"[{"token": "e0", "timestamp": 1000000, "translation": [100, 200, 0],
        "rotation": [0.7071067811865476, 0, 0, 0.7071067811865476]}]"#;
    const CALIB: &str = r#"[{"token": "c0", "sensor_token": "se", "translation": [0.94, 0, 1.84],
        "rotation": [0.70710678, 0, 0, -0.70710678], "camera_intrinsic": []}]"#;
    const SENSOR: &str = r#"[{"token": "se", "channel": "LIDAR_TOP", "modality": "lidar"}]"#;
    const LOG: &str = r#"[{"token": "lg", "logfile": "n015", "vehicle": "n015", "date_captured": "2018-07-24",
        "location": "singapore-onenorth"}]"#;

    fn texts() -> TableTexts<'static> {
        TableTexts {
            scene: SCENE,
            sample: SAMPLE,
            sample_data: SAMPLE_DATA,
            ego_pose: EGO,
            calibrated_sensor: CALIB,
            sensor: SENSOR,
            log: LOG,
        }
    }

    #[test]
    fn builds_the_reverse_index_and_the_poses() {
        let t = NuscenesTables::parse(&texts(), Path::new("v1.0-mini")).expect("valid");
        assert_eq!(t.scene_names().collect::<Vec<_>>(), ["scene-0001"]);
        assert_eq!(t.key_frame("s0", "LIDAR_TOP"), Some("d0"));
        assert_eq!(t.key_frame("s0", "CAM_FRONT"), None);
        assert_eq!(t.channel("d0"), Some("LIDAR_TOP"));
        assert_eq!(t.location_of(0), "singapore-onenorth");
        // w-first: [cos 45°, 0, 0, sin 45°] is +90° about z.
        let p = t.global_from_ego_of(0) * Point3::new(1.0, 0.0, 0.0);
        assert_relative_eq!(p, Point3::new(100.0, 201.0, 0.0), epsilon = 1e-12);
        let p = t.ego_from_sensor_of(0) * Point3::new(0.0, 10.0, 0.0);
        assert_relative_eq!(p, Point3::new(10.94, 0.0, 1.84), epsilon = 1e-7);
    }

    #[test]
    fn errors_name_the_file_record_and_field() {
        let dir = Path::new("v1.0-mini");
        let bad_rot = CALIB.replace("[0.70710678, 0, 0, -0.70710678]", "[0.7, 0, 0]");
        let err = NuscenesTables::parse(
            &TableTexts {
                calibrated_sensor: &bad_rot,
                ..texts()
            },
            dir,
        )
        .err()
        .map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some(
                "v1.0-mini/calibrated_sensor.json: record 0 (token \"c0\"), field `rotation`: expected 4 \
                 numbers [w, x, y, z], found 3"
            )
        );
        let zero_rot = EGO.replace("[0.7071067811865476, 0, 0, 0.7071067811865476]", "[0, 0, 0, 0]");
        let err = NuscenesTables::parse(
            &TableTexts {
                ego_pose: &zero_rot,
                ..texts()
            },
            dir,
        );
        assert!(err.is_err_and(|e| e.to_string().contains("field `rotation`: not a unit quaternion")));
        let dangling = SAMPLE_DATA.replace("\"e0\"", "\"e9\"");
        let err = NuscenesTables::parse(
            &TableTexts {
                sample_data: &dangling,
                ..texts()
            },
            dir,
        )
        .err()
        .map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some(
                "v1.0-mini/sample_data.json: record 0 (token \"d0\"), field `ego_pose_token`: no ego_pose \
                 record has token \"e9\""
            )
        );
        let escape = SAMPLE_DATA.replace("samples/LIDAR_TOP/a.pcd.bin", "../../etc/passwd");
        let err = NuscenesTables::parse(
            &TableTexts {
                sample_data: &escape,
                ..texts()
            },
            dir,
        );
        assert!(err.is_err_and(|e| e.to_string().contains("field `filename`")));
        let missing = SAMPLE.replace("\"timestamp\": 1000000, ", "");
        let err = NuscenesTables::parse(
            &TableTexts {
                sample: &missing,
                ..texts()
            },
            dir,
        );
        assert!(err.is_err_and(|e| {
            let s = e.to_string();
            s.starts_with("v1.0-mini/sample.json: missing field `timestamp`")
        }));
    }

    proptest! {
        #[test]
        fn random_tables_never_panic(text in "\\PC{0,120}", which in 0usize..7) {
            let mut t = texts();
            match which {
                0 => t.scene = &text,
                1 => t.sample = &text,
                2 => t.sample_data = &text,
                3 => t.ego_pose = &text,
                4 => t.calibrated_sensor = &text,
                5 => t.sensor = &text,
                _ => t.log = &text,
            }
            let _ = NuscenesTables::parse(&t, Path::new("v"));
        }
    }
}
