//! [`A2d2Dataset`]: the sensor-fusion `camera_lidar` drives opened for reading frames.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use dataset::{BoxError, CameraImage, DrivingDataset, Frame, LidarScan, SceneInfo, SceneTable};
use nalgebra::Point3;
use spatial::{AxisConvention, Pose, Timestamp, Trajectory};

use crate::scene::{FrameRecord, SceneData, build_scene, read_text};
use crate::{
    A2d2Config, A2d2Error, CameraFrame, ConfigReason, NpzCloud, SensorConfig, parse_cams_lidars, parse_npz,
};

/// The name of the sensor configuration file.
pub const CAMS_LIDARS: &str = "cams_lidars.json";

/// One frame's LiDAR points in the SSIL vehicle frame, with what was dropped.
#[derive(Debug, Clone, PartialEq)]
pub struct A2d2Cloud {
    /// The points (SSIL axes, vehicle frame), reflectance as intensity, and per-point times
    /// from `rectime` relative to `cam_tstamp` when the file has them.
    pub scan: LidarScan,
    /// Points dropped because `valid` was false.
    pub dropped_invalid: usize,
    /// Points dropped because their LiDAR is not in [`A2d2Config::lidars`].
    pub dropped_by_lidar: usize,
}

/// A2D2's sensor-fusion set: `root/camera_lidar/<YYYYMMDD_hhmmss>/{camera,lidar}/cam_<view>/`
/// and `bus/<seqid>_bus_signals.json`, with `cams_lidars.json` in the drive folder, in
/// `camera_lidar/`, in the root or beside it (the first found wins).
///
/// Opening lists every drive, reads every sidecar JSON of the chosen camera (sorted by
/// `cam_tstamp`), the sensor configuration and the bus signals, looks steering and speed up at
/// each `cam_tstamp` (the bus shares the camera's master clock) and labels each frame with the
/// VAD instruction from the dead-reckoned trajectory; [`DrivingDataset::frame`] then reads the
/// PNG and the `.npz`.
///
/// Frames carry, in SSIL axes (X right, Y forward, Z up):
/// - `lidar`: the points moved from the camera view frame to the vehicle frame
///   (`cams_lidars.json`: `vehicle.view` ← `cameras.<view>.view`) and then to SSIL axes, so
///   `vehicle_from_lidar` is the identity;
/// - `steering_wheel_angle_rad`: `−radians(value · (sign == 1 ? −1 : +1))`
///   (A2D2 is positive-left degrees), `None` at the 614.10 / 614.25 sentinels;
/// - `speed_mps`: `vehicle_speed / 3.6`;
/// - `world_from_vehicle`: `None` (the dead-reckoned track is no ground truth; see
///   [`A2d2Dataset::dead_reckoned`]).
#[derive(Debug)]
pub struct A2d2Dataset {
    root: PathBuf,
    config: A2d2Config,
    scenes: SceneTable<SceneData, FrameRecord>,
}

fn is_scene_name(name: &str) -> bool {
    let b = name.as_bytes();
    b.len() == 15 && b[8] == b'_' && b.iter().enumerate().all(|(i, c)| i == 8 || c.is_ascii_digit())
}

fn read(path: &Path) -> Result<Vec<u8>, A2d2Error> {
    fs::read(path).map_err(|cause| {
        if cause.kind() == std::io::ErrorKind::NotFound {
            A2d2Error::Missing {
                path: path.to_owned(),
            }
        } else {
            A2d2Error::Io {
                path: path.to_owned(),
                cause,
            }
        }
    })
}

/// Decodes a PNG (A2D2 camera images are 8-bit PNG) into 8-bit RGB.
///
/// # Errors
/// [`A2d2Error::Image`] when the bytes are not a decodable PNG.
pub fn parse_png(bytes: &[u8]) -> Result<image::RgbImage, A2d2Error> {
    Ok(image::load_from_memory_with_format(bytes, image::ImageFormat::Png)?.to_rgb8())
}

/// Moves an `.npz` cloud from the camera view frame to the SSIL vehicle frame with
/// `ssil_from_view`, keeping the points of `lidars` (names decoded through the frame's
/// `lidar_ids`; all points when `None`). Reflectance becomes the intensity and `rectime` the
/// per-point time relative to `cam_tstamp`.
///
/// # Errors
/// [`A2d2Error::Member`] when `lidars` is given but the file has no `lidar_id`,
/// [`A2d2Error::LidarId`] for an id the sidecar does not name, [`A2d2Error::Scan`] for a
/// non-finite value.
pub fn cloud_to_vehicle(
    cloud: &NpzCloud,
    sidecar: &CameraFrame,
    ssil_from_view: &Pose,
    lidars: Option<&[String]>,
) -> Result<A2d2Cloud, A2d2Error> {
    let n = cloud.points_m.len();
    let keep: Vec<bool> = match lidars {
        None => vec![true; n],
        Some(names) => {
            let ids = cloud.lidar_id.as_ref().ok_or_else(|| A2d2Error::Member {
                member: cloud.key_set.member("lidar_id"),
                reason: "is missing, so the points cannot be filtered by LiDAR".to_owned(),
            })?;
            ids.iter()
                .enumerate()
                .map(|(index, id)| {
                    let name = sidecar
                        .lidar_ids
                        .get(id)
                        .ok_or(A2d2Error::LidarId { index, id: *id })?;
                    Ok(names.iter().any(|k| k == name))
                })
                .collect::<Result<_, A2d2Error>>()?
        }
    };
    let pick = |i: &usize| keep[*i];
    let kept: Vec<usize> = (0..n).filter(pick).collect();
    #[expect(
        clippy::cast_possible_truncation,
        reason = "f64 → f32 on purpose: single-precision data"
    )]
    let points: Vec<[f32; 3]> = kept
        .iter()
        .map(|&i| {
            let p = ssil_from_view * Point3::from(cloud.points_m[i]);
            [p.x as f32, p.y as f32, p.z as f32]
        })
        .collect();
    let t = Timestamp::from_micros(sidecar.cam_tstamp_us);
    let mut scan = LidarScan::new(Some(t), points, AxisConvention::Ssil)?;
    #[expect(
        clippy::cast_possible_truncation,
        reason = "f64 → f32 on purpose: single-precision intensities"
    )]
    if let Some(r) = &cloud.reflectance {
        scan = scan.with_intensity(kept.iter().map(|&i| r[i] as f32).collect())?;
    }
    #[expect(
        clippy::cast_possible_truncation,
        reason = "f64 → f32 on purpose: time offsets within one sweep, single precision"
    )]
    if let Some(rt) = &cloud.rectime_us {
        let dt = |us: i64| ((i128::from(us) - i128::from(sidecar.cam_tstamp_us)) as f64 * 1e-6) as f32;
        scan = scan.with_time_offset_s(kept.iter().map(|&i| dt(rt[i])).collect())?;
    }
    Ok(A2d2Cloud {
        scan,
        dropped_invalid: cloud.dropped_invalid,
        dropped_by_lidar: n - kept.len(),
    })
}

/// The sensor configuration for a drive folder: the first `cams_lidars.json` of the drive
/// folder, the subset folder, the root, the root's parent ("beside the data root").
fn find_sensors(scene_dir: &Path, base: &Path, root: &Path) -> Result<PathBuf, A2d2Error> {
    let mut candidates = vec![
        scene_dir.join(CAMS_LIDARS),
        base.join(CAMS_LIDARS),
        root.join(CAMS_LIDARS),
    ];
    candidates.extend(root.parent().map(|p| p.join(CAMS_LIDARS)));
    candidates
        .into_iter()
        .find(|p| p.is_file())
        .ok_or_else(|| A2d2Error::Missing {
            path: root.join(CAMS_LIDARS),
        })
}

impl A2d2Dataset {
    /// Opens the A2D2 data root `root` (the folder holding `camera_lidar/`, or `camera_lidar/`
    /// itself).
    ///
    /// # Errors
    /// No drive folders; no `cams_lidars.json`, or one that does not parse or lacks the camera
    /// (naming the file and field); an unreadable folder. Missing images, npz files and bus
    /// signals, and unreadable sidecars, are not errors here: they are listed in the scene's
    /// [`SceneInfo::warnings`], and a missing file is an error of [`DrivingDataset::frame`].
    pub fn open(root: &Path, config: A2d2Config) -> Result<Self, A2d2Error> {
        if config.dead_reckoning_step_us <= 0 {
            return Err(A2d2Error::Config {
                field: "dead_reckoning_step_us",
                reason: ConfigReason::NotPositive {
                    value: config.dead_reckoning_step_us,
                },
            });
        }
        let nested = root.join(&config.subset_dir);
        let base = if nested.is_dir() { nested } else { root.to_owned() };
        let io = |cause| A2d2Error::Io {
            path: base.clone(),
            cause,
        };
        let mut names = Vec::new();
        for entry in fs::read_dir(&base).map_err(io)? {
            let entry = entry.map_err(io)?;
            if let Some(name) = entry.file_name().to_str()
                && is_scene_name(name)
                && entry.path().is_dir()
            {
                names.push(name.to_owned());
            }
        }
        if names.is_empty() {
            return Err(A2d2Error::NoScenes { dir: base });
        }
        names.sort();
        let mut configs: BTreeMap<PathBuf, SensorConfig> = BTreeMap::new();
        let mut scenes = SceneTable::new();
        for name in names {
            let dir = base.join(&name);
            let sensors_path = find_sensors(&dir, &base, root)?;
            if !configs.contains_key(&sensors_path) {
                let parsed =
                    parse_cams_lidars(&read_text(&sensors_path)?).map_err(|e| e.in_file(&sensors_path))?;
                configs.insert(sensors_path.clone(), parsed);
            }
            let sensors = &configs[&sensors_path];
            build_scene(&dir, &name, sensors, &sensors_path, &config, &mut scenes)?;
        }
        Ok(Self {
            root: root.to_owned(),
            config,
            scenes,
        })
    }

    /// The data root.
    #[must_use]
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The configuration it was opened with.
    #[must_use]
    pub fn config(&self) -> &A2d2Config {
        &self.config
    }

    /// The sidecar of a frame.
    #[must_use]
    pub fn sidecar(&self, scene: usize, index: usize) -> Option<&CameraFrame> {
        self.scenes.frame(scene, index).ok().map(|r| &r.sidecar)
    }

    /// The image and `.npz` paths of a frame.
    #[must_use]
    pub fn paths(&self, scene: usize, index: usize) -> Option<(&Path, &Path)> {
        self.scenes
            .frame(scene, index)
            .ok()
            .map(|r| (r.image_path.as_path(), r.npz_path.as_path()))
    }

    /// `vehicle_from_view` of the camera view with the vehicle in SSIL axes: the transform the
    /// LiDAR points of this scene go through.
    #[must_use]
    pub fn ssil_from_view(&self, scene: usize) -> Option<Pose> {
        self.scenes.scene(scene).ok().map(|s| s.ssil_from_view)
    }

    /// Reads only the LiDAR points of a frame, in the SSIL vehicle frame, with the counts of
    /// dropped points.
    ///
    /// # Errors
    /// An index past the end, a missing or unreadable `.npz`, or one that does not parse
    /// (naming the file).
    pub fn cloud(&self, scene: usize, index: usize) -> Result<A2d2Cloud, A2d2Error> {
        let (data, rec) = self.scenes.scene_and_frame(scene, index)?;
        let path = &rec.npz_path;
        let npz = parse_npz(&read(path)?).map_err(|e| e.in_file(path))?;
        cloud_to_vehicle(
            &npz,
            &rec.sidecar,
            &data.ssil_from_view,
            self.config.lidars.as_deref(),
        )
        .map_err(|e| e.in_file(path))
    }

    /// The dead-reckoned `world_from_vehicle` (SSIL vehicle axes; the world is the vehicle at
    /// the start of the track) at the frames inside the track. `None` without speed and yaw
    /// rate.
    #[must_use]
    pub fn dead_reckoned(&self, scene: usize) -> Option<Trajectory> {
        let dr = self.scenes.scene(scene).ok()?.dead_reckoning.as_ref()?;
        let mut poses = Vec::new();
        let mut times: Vec<Timestamp> = Vec::new();
        for f in self.scenes.frames(scene).ok()? {
            let t = f
                .sidecar
                .cam_tstamp_us
                .saturating_add(self.config.bus_time_offset_us);
            let ts = Timestamp::from_micros(f.sidecar.cam_tstamp_us);
            if let Some(p) = dr.world_from_vehicle(t)
                && times.last().is_none_or(|&last| ts > last)
            {
                poses.push(p);
                times.push(ts);
            }
        }
        Trajectory::new(poses, Some(times)).ok()
    }

    /// Loads one frame (see the type's documentation for what it holds).
    ///
    /// # Errors
    /// An index past the end; a missing or unreadable PNG or `.npz`, or one that does not parse
    /// (naming the file); or bus signals that could not be read when the dataset was opened
    /// ([`A2d2Error::Bus`]).
    pub fn load_frame(&self, scene: usize, index: usize) -> Result<Frame, A2d2Error> {
        self.load(scene, index, true)
    }

    /// [`Self::load_frame`], the camera PNG read and decoded only when `with_camera`.
    fn load(&self, scene: usize, index: usize, with_camera: bool) -> Result<Frame, A2d2Error> {
        let (data, rec) = self.scenes.scene_and_frame(scene, index)?;
        if let Some((path, message)) = &data.bus_error {
            return Err(A2d2Error::Bus {
                path: path.clone(),
                message: message.clone(),
            });
        }
        let timestamp = Timestamp::from_micros(rec.sidecar.cam_tstamp_us);
        let camera = if with_camera {
            let image = parse_png(&read(&rec.image_path)?).map_err(|e| e.in_file(&rec.image_path))?;
            Some(CameraImage { timestamp, image })
        } else {
            None
        };
        let cloud = self.cloud(scene, index)?;
        Ok(Frame {
            timestamp,
            camera,
            lidar: Some(cloud.scan),
            vehicle_from_lidar: Some(Pose::identity()),
            steering_wheel_angle_rad: rec.steering_rad,
            speed_mps: rec.speed_mps,
            instruction: rec.instruction,
            world_from_vehicle: None,
        })
    }
}

impl DrivingDataset for A2d2Dataset {
    fn kind(&self) -> &'static str {
        "a2d2"
    }

    fn scenes(&self) -> &[SceneInfo] {
        self.scenes.infos()
    }

    fn frame(&self, scene: usize, index: usize) -> Result<Frame, BoxError> {
        Ok(self.load_frame(scene, index)?)
    }

    fn frame_without_camera(&self, scene: usize, index: usize) -> Result<Frame, BoxError> {
        Ok(self.load(scene, index, false)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::NpzKeySet;
    use proptest::prelude::*;

    fn sidecar() -> CameraFrame {
        CameraFrame {
            cam_tstamp_us: 1_000_000,
            cam_name: "front_center".to_owned(),
            image_zoom: None,
            image_png: "a.png".to_owned(),
            pcld_npz: "a.npz".to_owned(),
            pcld_view: None,
            lidar_ids: [(0, "front_center".to_owned()), (3, "rear_left".to_owned())].into(),
        }
    }

    fn cloud(lidar_id: Option<Vec<i64>>) -> NpzCloud {
        NpzCloud {
            key_set: NpzKeySet::SensorFusion,
            points_m: vec![[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
            reflectance: None,
            rectime_us: Some(vec![999_000, 1_002_000]),
            timestamp_us: None,
            lidar_id,
            dropped_invalid: 0,
        }
    }

    #[test]
    fn filters_by_lidar_name_and_reports_unknown_ids() {
        let keep = ["front_center".to_owned()];
        let out = cloud_to_vehicle(
            &cloud(Some(vec![0, 3])),
            &sidecar(),
            &Pose::identity(),
            Some(&keep),
        )
        .expect("valid");
        assert_eq!((out.scan.len(), out.dropped_by_lidar), (1, 1));
        assert_eq!(out.scan.time_offset_s(), Some([-0.001].as_slice()));
        let err = cloud_to_vehicle(
            &cloud(Some(vec![0, 7])),
            &sidecar(),
            &Pose::identity(),
            Some(&keep),
        );
        assert!(matches!(err, Err(A2d2Error::LidarId { index: 1, id: 7 })));
        let err = cloud_to_vehicle(&cloud(None), &sidecar(), &Pose::identity(), Some(&keep));
        assert!(err.is_err_and(|e| e.to_string().starts_with("member pcloud_attr.lidar_id.npy")));
        let all = cloud_to_vehicle(&cloud(None), &sidecar(), &Pose::identity(), None).expect("valid");
        assert_eq!(all.scan.len(), 2);
    }

    #[test]
    fn png_decodes_to_rgb() {
        #[expect(
            clippy::cast_possible_truncation,
            reason = "pixel coordinates of a 3 × 2 image"
        )]
        let img = image::RgbImage::from_fn(3, 2, |x, y| image::Rgb([x as u8, y as u8, 9]));
        let mut bytes = std::io::Cursor::new(Vec::new());
        img.write_to(&mut bytes, image::ImageFormat::Png).expect("encode");
        assert_eq!(parse_png(bytes.get_ref()).expect("decode"), img);
        assert!(matches!(parse_png(b"\x89PNG broken"), Err(A2d2Error::Image(_))));
    }

    proptest! {
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = parse_png(&bytes);
        }
    }
}
