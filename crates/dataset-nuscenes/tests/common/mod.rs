//! A tiny nuScenes tree, byte-compatible with the real layout (datasets.md §7 "nuScenes"),
//! written into a temporary folder by the tests themselves.

#![allow(dead_code)] // each test binary uses part of it
#![expect(
    clippy::cast_possible_truncation,
    clippy::cast_possible_wrap,
    reason = "fixtures build timestamps and pixel bytes from small known counts"
)]

use std::fs;
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

/// First sample time of the first scene, µs (the real sample's LIDAR_TOP time).
pub const T0_US: i64 = 1_532_402_927_647_951;
/// Key frames are 0.5 s apart; sweeps sit half-way; CAM_FRONT fires 35 ms before the LiDAR.
pub const KEY_STEP_US: i64 = 500_000;
pub const SWEEP_OFFSET_US: i64 = 250_000;
pub const CAMERA_LEAD_US: i64 = 35_000;
/// Speed of every fixture drive, m/s.
pub const SPEED_MPS: f64 = 5.0;
/// The LiDAR points of every sweep: x, y, z, intensity, ring.
pub const POINTS: [[f32; 5]; 2] = [[0.0, 10.0, 0.0, 12.0, 5.0], [1.0, 2.0, 3.0, 100.0, 31.0]];
pub const LOG: &str = "n015-2018-07-24-11-22-45+0800";
/// cos 45° as the §7 recipe writes it (8 digits, like the real `calibrated_sensor.json`), not
/// the exact constant: the reader must cope with the rounding.
#[allow(clippy::approx_constant)]
pub const COS_45_8_DIGITS: f64 = 0.70710678;

/// A unique folder under the system temp dir, removed on drop (also when a test fails).
pub struct TempTree(pub PathBuf);

impl TempTree {
    pub fn new(name: &str) -> Self {
        let root = std::env::temp_dir().join(format!("dataset-nuscenes-test-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        fs::create_dir_all(&root).expect("create temp dir");
        Self(root)
    }

    pub fn write(&self, rel: &str, bytes: impl AsRef<[u8]>) -> PathBuf {
        let path = self.0.join(rel);
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent).expect("create dir");
        }
        fs::write(&path, bytes).expect("write file");
        path
    }

    pub fn path(&self, rel: &str) -> PathBuf {
        self.0.join(rel)
    }
}

impl Drop for TempTree {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

/// Which CAN bus files a scene gets.
#[derive(Clone, Copy)]
pub struct Can {
    pub steer: bool,
    pub pose: bool,
    pub monitor: bool,
}

pub const ALL_CAN: Can = Can {
    steer: true,
    pose: true,
    monitor: true,
};
pub const NO_CAN: Can = Can {
    steer: false,
    pose: false,
    monitor: false,
};

/// One scene of the fixture: `samples` key frames of a drive at [`SPEED_MPS`] along +x_global
/// from `start_xy`, turning at `yaw_rate` rad/s (positive = left).
pub struct SceneSpec {
    pub name: &'static str,
    pub samples: usize,
    pub yaw_rate: f64,
    pub can: Can,
}

/// The three scenes of the standard fixture: a left curve with all CAN files, a straight drive
/// with only steering, and a right curve in a CAN-blacklisted scene without CAN files.
pub fn standard_scenes() -> Vec<SceneSpec> {
    vec![
        SceneSpec {
            name: "scene-0001",
            samples: 8,
            yaw_rate: 0.25,
            can: ALL_CAN,
        },
        SceneSpec {
            name: "scene-0061",
            samples: 8,
            yaw_rate: 0.0,
            can: Can {
                steer: true,
                pose: false,
                monitor: false,
            },
        },
        SceneSpec {
            name: "scene-0161",
            samples: 8,
            yaw_rate: -0.25,
            can: NO_CAN,
        },
    ]
}

/// Start time of scene `k` (scenes are 100 s apart).
pub fn scene_t0(k: usize) -> i64 {
    T0_US + k as i64 * 100_000_000
}

/// Ego position (x, y) and heading of scene `k` at `t_us`.
pub fn ego_at(k: usize, spec: &SceneSpec, t_us: i64) -> (f64, f64, f64) {
    let t = (t_us - scene_t0(k)) as f64 * 1e-6;
    let (x0, y0) = (1000.0 + 100.0 * k as f64, 500.0);
    let psi = spec.yaw_rate * t;
    if spec.yaw_rate == 0.0 {
        (x0 + SPEED_MPS * t, y0, 0.0)
    } else {
        let r = SPEED_MPS / spec.yaw_rate;
        (x0 + r * psi.sin(), y0 + r * (1.0 - psi.cos()), psi)
    }
}

/// `[w, x, y, z]` of a yaw about +z.
pub fn yaw_wxyz(psi: f64) -> [f64; 4] {
    [(psi / 2.0).cos(), 0.0, 0.0, (psi / 2.0).sin()]
}

pub fn pcd_bin(points: &[[f32; 5]]) -> Vec<u8> {
    points
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect()
}

pub fn jpeg(w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 13) as u8, (y * 29) as u8, 128]));
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 90)
        .encode_image(&img)
        .expect("encode jpeg");
    bytes
}

fn png(w: u32, h: u32) -> Vec<u8> {
    let img = image::GrayImage::from_pixel(w, h, image::Luma([255]));
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .expect("encode png");
    bytes.into_inner()
}

/// The steering value (rad, positive-left, as nuScenes stores it) of scene `k` at `t_us`.
pub fn steer_left_rad(k: usize, t_us: i64) -> f64 {
    0.5 + 0.2 * (t_us - scene_t0(k)) as f64 * 1e-6
}

/// How long after a scene's start its steering messages end, µs.
pub const STEER_END_US: i64 = 2_000_000;

struct Tables {
    sample: Vec<Value>,
    sample_data: Vec<Value>,
    ego_pose: Vec<Value>,
    scene: Vec<Value>,
}

/// One sensor record chain (key frames + sweeps) of a scene.
fn sensor_records(
    tables: &mut Tables,
    k: usize,
    spec: &SceneSpec,
    channel: &str,
    lead_us: i64,
    tree: &TempTree,
) {
    let t0 = scene_t0(k);
    let mut entries = Vec::new();
    for i in 0..spec.samples {
        let ts = t0 + i as i64 * KEY_STEP_US - lead_us;
        entries.push((ts, i, true));
        if i + 1 < spec.samples {
            // A sweep belongs to the next sample, as in nuScenes.
            entries.push((ts + SWEEP_OFFSET_US, i + 1, false));
        }
    }
    let token = |j: usize| format!("sd-{}-{channel}-{j:02}", spec.name);
    for (j, &(ts, sample, key)) in entries.iter().enumerate() {
        let folder = if key { "samples" } else { "sweeps" };
        let ext = if channel == "LIDAR_TOP" { "pcd.bin" } else { "jpg" };
        let filename = format!("{folder}/{channel}/{LOG}__{channel}__{ts}.{ext}");
        if channel == "LIDAR_TOP" {
            tree.write(&filename, pcd_bin(&POINTS));
        } else {
            tree.write(&filename, jpeg(16, 9));
        }
        let ego_token = format!("ego-{}", token(j));
        let (x, y, psi) = ego_at(k, spec, ts);
        tables.ego_pose.push(json!({
            "token": ego_token, "timestamp": ts, "translation": [x, y, 0.0], "rotation": yaw_wxyz(psi)
        }));
        let is_camera = channel == "CAM_FRONT";
        tables.sample_data.push(json!({
            "token": token(j),
            "sample_token": format!("sample-{}-{sample:02}", spec.name),
            "ego_pose_token": ego_token,
            "calibrated_sensor_token": if is_camera { "cs-cam" } else { "cs-lidar" },
            "timestamp": ts,
            "fileformat": if is_camera { "jpg" } else { "pcd" },
            "is_key_frame": key,
            "height": if is_camera { 9 } else { 0 },
            "width": if is_camera { 16 } else { 0 },
            "filename": filename,
            "prev": if j == 0 { String::new() } else { token(j - 1) },
            "next": if j + 1 == entries.len() { String::new() } else { token(j + 1) },
        }));
    }
}

fn write_can(tree: &TempTree, k: usize, spec: &SceneSpec) {
    let t0 = scene_t0(k);
    let end = t0 + spec.samples as i64 * KEY_STEP_US;
    if spec.can.steer {
        // 100 Hz, 3 ms off the frame times so that frames fall between messages.
        let msgs: Vec<Value> = (0..)
            .map(|j| t0 - 97_000 + 10_000 * j)
            .take_while(|&t| t <= t0 + STEER_END_US)
            .map(|t| json!({"utime": t, "value": steer_left_rad(k, t)}))
            .collect();
        tree.write(
            &format!("can_bus/{}_steeranglefeedback.json", spec.name),
            serde_json::to_string(&msgs).expect("json"),
        );
    }
    if spec.can.pose {
        let msgs: Vec<Value> = (0..)
            .map(|j| t0 - 200_000 + 20_000 * j)
            .take_while(|&t| t <= end)
            .map(|t| {
                let (x, y, psi) = ego_at(k, spec, t);
                json!({"utime": t, "pos": [x, y, 0.0], "orientation": yaw_wxyz(psi),
                       "vel": [SPEED_MPS, 0.0, 0.0], "accel": [0.0, 0.0, 9.81],
                       "rotation_rate": [0.0, 0.0, spec.yaw_rate]})
            })
            .collect();
        tree.write(
            &format!("can_bus/{}_pose.json", spec.name),
            serde_json::to_string(&msgs).expect("json"),
        );
    }
    if spec.can.monitor {
        let msgs: Vec<Value> = (0..)
            .map(|j| t0 - 300_000 + 500_000 * j)
            .take_while(|&t| t <= end)
            .map(|t| {
                json!({"utime": t, "available_distance": 120, "battery_level": 80, "brake": 0,
                       "brake_switch": 1, "gear_position": 7, "left_signal": 0, "right_signal": 0,
                       "rear_left_rpm": 200.0, "rear_right_rpm": 200.0, "steering": -28.6,
                       "steering_speed": 0.0, "throttle": 120, "vehicle_speed": SPEED_MPS * 3.6,
                       "yaw_rate": spec.yaw_rate.to_degrees()})
            })
            .collect();
        tree.write(
            &format!("can_bus/{}_vehicle_monitor.json", spec.name),
            serde_json::to_string(&msgs).expect("json"),
        );
    }
}

/// Writes the dataset tree for `scenes` under `tree/` (`v1.0-mini`, `samples`, `sweeps`,
/// `maps`, `can_bus`).
pub fn write_nuscenes(tree: &TempTree, scenes: &[SceneSpec]) {
    let mut t = Tables {
        sample: Vec::new(),
        sample_data: Vec::new(),
        ego_pose: Vec::new(),
        scene: Vec::new(),
    };
    for (k, spec) in scenes.iter().enumerate() {
        let sample = |i: usize| format!("sample-{}-{i:02}", spec.name);
        for i in 0..spec.samples {
            t.sample.push(json!({
                "token": sample(i),
                "timestamp": scene_t0(k) + i as i64 * KEY_STEP_US,
                "prev": if i == 0 { String::new() } else { sample(i - 1) },
                "next": if i + 1 == spec.samples { String::new() } else { sample(i + 1) },
                "scene_token": format!("scene-token-{}", spec.name),
            }));
        }
        t.scene.push(json!({
            "token": format!("scene-token-{}", spec.name),
            "log_token": "log-0",
            "nbr_samples": spec.samples,
            "first_sample_token": sample(0),
            "last_sample_token": sample(spec.samples - 1),
            "name": spec.name,
            "description": "fixture drive",
        }));
        sensor_records(&mut t, k, spec, "LIDAR_TOP", 0, tree);
        sensor_records(&mut t, k, spec, "CAM_FRONT", CAMERA_LEAD_US, tree);
        write_can(tree, k, spec);
    }
    // Scenes are listed out of name order on purpose.
    t.scene.reverse();
    let sensor = json!([
        {"token": "sensor-cam", "channel": "CAM_FRONT", "modality": "camera"},
        {"token": "sensor-lidar", "channel": "LIDAR_TOP", "modality": "lidar"},
    ]);
    let calibrated = json!([
        {"token": "cs-lidar", "sensor_token": "sensor-lidar", "translation": [0.94, 0.0, 1.84],
         "rotation": [COS_45_8_DIGITS, 0.0, 0.0, -COS_45_8_DIGITS], "camera_intrinsic": []},
        {"token": "cs-cam", "sensor_token": "sensor-cam", "translation": [1.70, 0.02, 1.51],
         "rotation": [0.5, -0.5, 0.5, -0.5],
         "camera_intrinsic": [[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]]},
    ]);
    let log = json!([{"token": "log-0", "logfile": LOG, "vehicle": "n015",
                      "date_captured": "2018-07-24", "location": "singapore-onenorth"}]);
    let map = json!([{"token": "map-0", "log_tokens": ["log-0"], "category": "semantic_prior",
                      "filename": "maps/m.png"}]);
    let dir = "v1.0-mini";
    for (name, value) in [
        ("scene", Value::from(t.scene)),
        ("sample", Value::from(t.sample)),
        ("sample_data", Value::from(t.sample_data)),
        ("ego_pose", Value::from(t.ego_pose)),
        ("sensor", sensor),
        ("calibrated_sensor", calibrated),
        ("log", log),
        ("map", map),
        ("category", json!([])),
        ("attribute", json!([])),
        ("visibility", json!([])),
        ("instance", json!([])),
        ("sample_annotation", json!([])),
    ] {
        tree.write(
            &format!("{dir}/{name}.json"),
            serde_json::to_string_pretty(&value).expect("json"),
        );
    }
    tree.write("maps/m.png", png(4, 4));
}

/// Rewrites a JSON file of the tree through `edit`.
pub fn edit_json(path: &Path, edit: impl FnOnce(&mut Value)) {
    let mut value: Value = serde_json::from_str(&fs::read_to_string(path).expect("read")).expect("json");
    edit(&mut value);
    fs::write(path, serde_json::to_string(&value).expect("json")).expect("write");
}
