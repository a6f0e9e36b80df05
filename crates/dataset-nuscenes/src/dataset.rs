//! [`NuscenesDataset`]: a nuScenes data root opened for reading frames.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use dataset::{BoxError, CameraImage, DrivingDataset, Frame, LidarScan, SceneInfo, SceneTable};
use spatial::{Timestamp, Trajectory};

use crate::scene::{FrameRecord, SceneData, build_scene};
use crate::tables::NuscenesTables;
use crate::{ConfigReason, NuscenesConfig, NuscenesError, parse_jpeg, parse_pcd_bin};

/// A nuScenes data root: `dataroot/{samples, sweeps, v1.0-<version>/*.json, can_bus/}`.
///
/// Opening reads the tables, follows every scene's sample chain (and sweep chain), resolves the
/// transform chain `LIDAR_TOP → ego → global`, looks up the CAN bus signals at every frame and
/// labels every frame with the VAD instruction; [`DrivingDataset::frame`] then reads only the
/// LiDAR and camera files. Scenes are ordered by name.
///
/// Frames carry, in SSIL axes (X right, Y forward, Z up):
/// - `vehicle_from_lidar = ssil_from_iso · ego_from_lidar` (the ego frame is ISO 8855, origin at
///   the rear axle);
/// - `world_from_vehicle = global_from_ego · iso_from_ssil` (the world is nuScenes' global map
///   frame, unchanged);
/// - `steering_wheel_angle_rad = −steeranglefeedback` (nuScenes is positive-left);
/// - `speed_mps = pose.vel[0]`, else `vehicle_monitor.vehicle_speed / 3.6`.
#[derive(Debug)]
pub struct NuscenesDataset {
    root: PathBuf,
    config: NuscenesConfig,
    scenes: SceneTable<SceneData, FrameRecord>,
}

fn read(path: &Path) -> Result<Vec<u8>, NuscenesError> {
    fs::read(path).map_err(|cause| {
        if cause.kind() == io::ErrorKind::NotFound {
            NuscenesError::Missing {
                path: path.to_owned(),
            }
        } else {
            NuscenesError::Io {
                path: path.to_owned(),
                cause,
            }
        }
    })
}

impl NuscenesDataset {
    /// Opens the data root `root` with the tables of `config.version`.
    ///
    /// # Errors
    /// A missing version folder or table, a malformed table (naming the file, record and field),
    /// or a broken sample or sweep chain. Missing sensor or CAN bus files are not errors here:
    /// they are listed in the scene's [`SceneInfo::warnings`], and a missing sensor file is an
    /// error of [`DrivingDataset::frame`].
    pub fn open(root: &Path, config: NuscenesConfig) -> Result<Self, NuscenesError> {
        if config.camera_tolerance_us < 0 {
            return Err(NuscenesError::Config {
                field: "camera_tolerance_us",
                reason: ConfigReason::Negative {
                    value: config.camera_tolerance_us,
                },
            });
        }
        let dir = root.join(&config.version);
        if !dir.is_dir() {
            return Err(NuscenesError::Missing { path: dir });
        }
        let tables = NuscenesTables::load(&dir)?;
        let mut order: Vec<usize> = (0..tables.scenes.len()).collect();
        order.sort_by(|&a, &b| tables.scenes[a].name.cmp(&tables.scenes[b].name));
        let mut scenes = SceneTable::new();
        for s in order {
            build_scene(&tables, s, root, &config, &mut scenes)?;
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
    pub fn config(&self) -> &NuscenesConfig {
        &self.config
    }

    /// The `location` of a scene's log (`boston-seaport`, `singapore-onenorth`, …).
    #[must_use]
    pub fn location(&self, scene: usize) -> Option<&str> {
        self.scenes.scene(scene).ok().map(|s| s.location.as_str())
    }

    /// The LIDAR_TOP file of a frame, if the frame has one.
    #[must_use]
    pub fn lidar_path(&self, scene: usize, index: usize) -> Option<&Path> {
        let rec = self.scenes.frame(scene, index).ok()?;
        rec.lidar.as_ref().map(|f| f.path.as_path())
    }

    /// The CAM_FRONT file of a frame, if the frame has one.
    #[must_use]
    pub fn camera_path(&self, scene: usize, index: usize) -> Option<&Path> {
        let rec = self.scenes.frame(scene, index).ok()?;
        rec.camera.as_ref().map(|f| f.path.as_path())
    }

    /// Reads only the LiDAR sweep of a frame (in the LIDAR_TOP frame, with its timestamp), for
    /// odometry without decoding images. `None` when the frame has no LIDAR_TOP record.
    ///
    /// # Errors
    /// An index past the end, a missing or unreadable file, or a malformed `.pcd.bin`
    /// (naming the file).
    pub fn lidar(&self, scene: usize, index: usize) -> Result<Option<LidarScan>, NuscenesError> {
        let rec = self.scenes.frame(scene, index)?;
        rec.lidar
            .as_ref()
            .map(|f| {
                let scan = parse_pcd_bin(&read(&f.path)?).map_err(|e| e.in_file(&f.path))?;
                Ok(scan.with_timestamp(Some(f.timestamp)))
            })
            .transpose()
    }

    /// The ground-truth trajectory of a scene: `world_from_vehicle` (SSIL axes for the vehicle,
    /// nuScenes' global frame) at each frame time, for the frames that have an ego pose.
    ///
    /// # Errors
    /// A scene index past the end, or frame times that do not strictly increase.
    pub fn ground_truth(&self, scene: usize) -> Result<Trajectory, NuscenesError> {
        let frames = self.scenes.frames(scene)?;
        let (poses, times): (Vec<_>, Vec<Timestamp>) = frames
            .iter()
            .filter_map(|f| f.world_from_vehicle.map(|p| (p, f.timestamp)))
            .unzip();
        Trajectory::new(poses, Some(times)).map_err(|e| NuscenesError::Chain {
            scene: self.scenes.infos()[scene].name.clone(),
            reason: e.to_string(),
        })
    }

    /// Loads one frame (see the type's documentation for what it holds).
    ///
    /// # Errors
    /// An index past the end; a missing or unreadable LiDAR or camera file, a malformed
    /// `.pcd.bin` or JPEG (naming the file); or a CAN bus file of the scene that could not be
    /// read when the dataset was opened ([`NuscenesError::CanBus`]).
    pub fn load_frame(&self, scene: usize, index: usize) -> Result<Frame, NuscenesError> {
        self.load(scene, index, true)
    }

    /// [`Self::load_frame`], the CAM_FRONT JPEG read and decoded only when `with_camera`.
    fn load(&self, scene: usize, index: usize, with_camera: bool) -> Result<Frame, NuscenesError> {
        let (data, rec) = self.scenes.scene_and_frame(scene, index)?;
        if let Some((path, message)) = &data.can_error {
            return Err(NuscenesError::CanBus {
                path: path.clone(),
                message: message.clone(),
            });
        }
        let lidar = self.lidar(scene, index)?;
        let camera = rec
            .camera
            .as_ref()
            .filter(|_| with_camera)
            .map(|f| {
                let image = parse_jpeg(&read(&f.path)?).map_err(|e| e.in_file(&f.path))?;
                Ok::<_, NuscenesError>(CameraImage {
                    timestamp: f.timestamp,
                    image,
                })
            })
            .transpose()?;
        Ok(Frame {
            timestamp: rec.timestamp,
            camera,
            lidar,
            vehicle_from_lidar: rec.vehicle_from_lidar,
            steering_wheel_angle_rad: rec.steering_left_rad.map(|v| -v),
            speed_mps: rec.speed_mps,
            instruction: rec.instruction,
            world_from_vehicle: rec.world_from_vehicle,
        })
    }
}

impl DrivingDataset for NuscenesDataset {
    fn kind(&self) -> &'static str {
        "nuscenes"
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

    /// LIDAR_TOP, a 32-beam Velodyne, spins at 20 Hz (nuScenes' sensor setup): a sweep lasts
    /// 0.05 s, half the 10 Hz sweep odometry otherwise assumes (which deskewed it twice over).
    fn lidar_sweep_period_s(&self) -> Option<f64> {
        Some(LIDAR_TOP_SWEEP_PERIOD_S)
    }
}

/// The duration of one LIDAR_TOP sweep, seconds (20 Hz).
pub const LIDAR_TOP_SWEEP_PERIOD_S: f64 = 0.05;
