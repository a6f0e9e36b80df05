//! A tiny A2D2 `camera_lidar` tree, byte-compatible with the real layout (datasets.md §7
//! "A2D2"), written into a temporary folder by the tests themselves.

#![allow(dead_code)] // each test binary uses part of it
#![expect(
    clippy::cast_possible_truncation,
    clippy::cast_possible_wrap,
    reason = "fixtures build timestamps and pixel bytes from small known counts"
)]

use std::fs;
use std::io::{Cursor, Write};
use std::path::PathBuf;

use serde_json::{Value, json};

/// `cam_tstamp` of the first Gaimersheim frame, µs.
pub const T0_US: i64 = 1_533_906_467_050_016;
/// The second frame, 40 ms later, lands on the 614.25 error sentinel.
pub const T1_US: i64 = T0_US + 40_000;
/// The third frame lies 20 s later, outside every bus signal.
pub const T2_US: i64 = T0_US + 20_000_000;
/// The bus signals other than steering cover `[T0 − 1 s, T0 + 5 s]`.
pub const BUS_START_US: i64 = T0_US - 1_000_000;
pub const BUS_END_US: i64 = T0_US + 5_000_000;
/// Speed of every drive, km/h (10 m/s).
pub const SPEED_KMH: f64 = 36.0;

pub const GAIMERSHEIM: &str = "20180810_150607";
pub const INGOLSTADT: &str = "20190401_145936";
pub const MUNICH: &str = "20190401_121727";

/// The front-centre LiDAR points in the camera view frame, with reflectance, lidar_id and
/// valid.
pub const POINTS: [([f64; 3], i64, i64, bool); 3] = [
    ([10.0, 1.0, 0.0], 10, 0, true),
    ([5.0, -2.0, 0.5], 20, 1, false),
    ([7.0, 0.0, -1.0], 30, 3, true),
];

/// A unique folder under the system temp dir, removed on drop (also when a test fails).
pub struct TempTree(pub PathBuf);

impl TempTree {
    pub fn new(name: &str) -> Self {
        let root = std::env::temp_dir().join(format!("dataset-a2d2-test-{}-{name}", std::process::id()));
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

/// An NPY v1.0 (or v2/v3) file as current numpy writes it: the header dict padded with spaces
/// to a multiple of 64 bytes, ending in `\n`.
pub fn npy(version: u8, descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(ToString::to_string).collect();
    let shape_text = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}");
    let fixed = if version == 1 { 10 } else { 12 };
    let total = (fixed + dict.len() + 1).div_ceil(64) * 64;
    dict.push_str(&" ".repeat(total - fixed - dict.len() - 1));
    dict.push('\n');
    let mut out = b"\x93NUMPY".to_vec();
    out.extend([version, 0]);
    if version == 1 {
        out.extend(u16::try_from(dict.len()).expect("short header").to_le_bytes());
    } else {
        out.extend(u32::try_from(dict.len()).expect("short header").to_le_bytes());
    }
    out.extend(dict.as_bytes());
    out.extend(data);
    out
}

pub fn f8(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub fn i8s(v: &[i64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A ZIP of `members` with DEFLATE, as numpy's `savez_compressed` writes.
pub fn npz(members: &[(String, Vec<u8>)]) -> Vec<u8> {
    let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let options =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    for (name, bytes) in members {
        w.start_file(name.as_str(), options).expect("start member");
        w.write_all(bytes).expect("write member");
    }
    w.finish().expect("finish zip").into_inner()
}

/// The sensor-fusion key set: every member of datasets.md §2.3, one point invalid.
pub fn sensor_fusion_npz(points: &[([f64; 3], i64, i64, bool)], t_us: i64) -> Vec<u8> {
    let n = points.len();
    let xyz: Vec<f64> = points.iter().flat_map(|p| p.0).collect();
    let col = |f: fn(usize) -> f64| f8(&(0..n).map(f).collect::<Vec<_>>());
    let attr = |k: &str| format!("pcloud_attr.{k}.npy");
    let mut members = vec![("pcloud_points.npy".to_owned(), npy(1, "<f8", &[n, 3], &f8(&xyz)))];
    for k in ["azimuth", "col", "row", "depth", "distance"] {
        members.push((attr(k), npy(1, "<f8", &[n], &col(|i| 1.5 + i as f64))));
    }
    let ints: [(&str, Vec<i64>); 5] = [
        ("boundary", vec![0; n]),
        ("lidar_id", points.iter().map(|p| p.2).collect()),
        (
            "rectime",
            (0..n as i64).map(|i| t_us - 50_000 + 1_000 * i).collect(),
        ),
        ("reflectance", points.iter().map(|p| p.1).collect()),
        // The GNSS clock: a constant offset from the master clock.
        (
            "timestamp",
            (0..n as i64).map(|i| t_us + 37_000_000 + 1_000 * i).collect(),
        ),
    ];
    for (k, v) in ints {
        members.push((attr(k), npy(1, "<i8", &[n], &i8s(&v))));
    }
    let valid: Vec<u8> = points.iter().map(|p| u8::from(p.3)).collect();
    members.push((attr("valid"), npy(1, "|b1", &[n], &valid)));
    npz(&members)
}

/// The semantic-set key set (`points`, `reflectance`, …), NPY v2 and v3 members.
pub fn semantic_npz(points: &[[f64; 3]]) -> Vec<u8> {
    let n = points.len();
    let xyz: Vec<f64> = points.iter().flatten().copied().collect();
    npz(&[
        ("points.npy".to_owned(), npy(2, "<f8", &[n, 3], &f8(&xyz))),
        (
            "reflectance.npy".to_owned(),
            npy(3, "<i8", &[n], &i8s(&vec![7; n])),
        ),
        ("lidar_id.npy".to_owned(), npy(1, "<i8", &[n], &i8s(&vec![0; n]))),
        ("distance.npy".to_owned(), npy(1, "<f8", &[n], &f8(&vec![3.0; n]))),
    ])
}

/// A 4×3 RGB PNG whose pixel (x, y) is `(50·x, 80·y, 200)`.
pub fn png() -> Vec<u8> {
    let img = image::RgbImage::from_fn(4, 3, |x, y| image::Rgb([(50 * x) as u8, (80 * y) as u8, 200]));
    let mut bytes = Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .expect("encode png");
    bytes.into_inner()
}

fn view(origin: [f64; 3], x: [f64; 3], y: [f64; 3]) -> Value {
    json!({"origin": origin, "x-axis": x, "y-axis": y})
}

fn camera(v: Value, lens: &str) -> Value {
    json!({
        "view": v, "Lens": lens,
        "CamMatrix": [[1.0, 0.0, 2.0], [0.0, 1.0, 1.5], [0.0, 0.0, 1.0]],
        "CamMatrixOriginal": [[1.1, 0.0, 2.0], [0.0, 1.1, 1.5], [0.0, 0.0, 1.0]],
        "Distortion": if lens == "Fisheye" { json!([[0.0, 0.0, 0.0, 0.0]]) } else { json!([[0.0, 0.0, 0.0, 0.0, 0.0]]) },
        "Resolution": [4, 3], "tstamp_delay": 0, "CorrectedImagePort": null,
    })
}

/// `cams_lidars.json`: vehicle = identity; front_center at (1.7, 0, 1.3) looking forward;
/// side_left yawed +90° at (0.5, 0.9, 1.2); front_left with a non-orthogonal y-axis.
pub fn cams_lidars() -> Value {
    json!({
        "vehicle": {"view": view([0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
                    "ego-dimensions": {"x-range": [-1.2, 3.9], "y-range": [-1.0, 1.0], "z-range": [0.0, 1.7]}},
        "lidars": {
            "front_center": {"view": view([1.7, 0.0, 1.3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])},
            "front_left": {"view": view([1.6, 0.7, 1.3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])},
            "front_right": {"view": view([1.6, -0.7, 1.3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])},
            "rear_left": {"view": view([-1.0, 0.7, 1.3], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0])},
            "rear_right": {"view": view([-1.0, -0.7, 1.3], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0])},
        },
        "cameras": {
            "front_center": camera(view([1.7, 0.0, 1.3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), "Telecam"),
            "side_left": camera(view([0.5, 0.9, 1.2], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]), "Fisheye"),
            "front_left": camera(view([1.6, 0.7, 1.3], [2.0, 0.0, 0.0], [0.3, 0.5, 0.0]), "Telecam"),
        },
    })
}

pub fn lidar_ids() -> Value {
    json!({"0": "front_center", "1": "front_left", "2": "front_right", "3": "rear_left", "4": "rear_right"})
}

/// Writes one camera frame (sidecar, PNG and npz) of `drive`.
pub fn write_frame(tree: &TempTree, drive: &str, view: &str, index: u32, t_us: i64, npz_bytes: &[u8]) {
    let seq = drive.replace('_', "");
    let token = view.replace('_', "");
    let base = format!("camera_lidar/{drive}");
    let png_name = format!("{seq}_camera_{token}_{index:09}.png");
    let npz_name = format!("{seq}_lidar_{token}_{index:09}.npz");
    let sidecar = json!({
        "cam_tstamp": t_us, "cam_name": view, "image_zoom": 1.0,
        "image_png": png_name, "pcld_npz": npz_name,
        "pcld_view": cams_lidars()["cameras"][view]["view"].clone(),
        "lidar_ids": lidar_ids(),
    });
    tree.write(&format!("{base}/camera/cam_{view}/{png_name}"), png());
    tree.write(
        &format!("{base}/camera/cam_{view}/{seq}_camera_{token}_{index:09}.json"),
        serde_json::to_string_pretty(&sidecar).expect("json"),
    );
    tree.write(&format!("{base}/lidar/cam_{view}/{npz_name}"), npz_bytes);
}

/// The bus signals of a drive: steering `steer` = `[(t, magnitude, sign)]`, and speed and yaw
/// rate (deg/s, positive = left) every 20 ms over `[BUS_START_US, BUS_END_US]`.
pub fn bus(steer: &[(i64, f64, i64)], yaw_rate_dps: f64) -> Value {
    let grid: Vec<i64> = (0..)
        .map(|k| BUS_START_US + 20_000 * k)
        .take_while(|&t| t <= BUS_END_US)
        .collect();
    json!({
        "steering_angle_calculated": {"unit": "Unit_DegreOfArc",
            "values": steer.iter().map(|s| json!([s.0, s.1])).collect::<Vec<_>>()},
        "steering_angle_calculated_sign": {"unit": null,
            "values": steer.iter().map(|s| json!([s.0, s.2])).collect::<Vec<_>>()},
        "vehicle_speed": {"unit": "Unit_KiloMeterPerHour",
            "values": grid.iter().map(|&t| json!([t, SPEED_KMH])).collect::<Vec<_>>()},
        "angular_velocity_omega_z": {"unit": "Unit_DegreOfArcPerSecon",
            "values": grid.iter().map(|&t| json!([t + 7_000, yaw_rate_dps])).collect::<Vec<_>>()},
        "brake_pressure": {"unit": "Unit_Bar", "values": [[BUS_START_US, 0.1]]},
        "acceleration_x": {"unit": "Unit_MeterPerSeconSquar", "values": [[BUS_START_US, 0.0]]},
    })
}

pub fn write_bus(tree: &TempTree, drive: &str, value: &Value) -> PathBuf {
    let seq = drive.replace('_', "");
    tree.write(
        &format!("camera_lidar/{drive}/bus/{seq}_bus_signals.json"),
        serde_json::to_string(value).expect("json"),
    )
}

/// The standard tree: Gaimersheim turns left (3 frames: t0, the sentinel, outside the bus),
/// Ingolstadt drives straight, Munich turns right; `cams_lidars.json` at the root.
pub fn write_a2d2(tree: &TempTree) {
    tree.write(
        "cams_lidars.json",
        serde_json::to_string_pretty(&cams_lidars()).expect("json"),
    );
    write_frame(
        tree,
        GAIMERSHEIM,
        "front_center",
        0,
        T0_US,
        &sensor_fusion_npz(&POINTS, T0_US),
    );
    write_frame(
        tree,
        GAIMERSHEIM,
        "front_center",
        1,
        T1_US,
        &semantic_npz(&[[2.0, 0.0, 0.0]]),
    );
    write_frame(
        tree,
        GAIMERSHEIM,
        "front_center",
        2,
        T2_US,
        &sensor_fusion_npz(&POINTS, T2_US),
    );
    write_frame(
        tree,
        GAIMERSHEIM,
        "side_left",
        0,
        T0_US,
        &semantic_npz(&[[2.0, 0.0, 0.0]]),
    );
    write_bus(
        tree,
        GAIMERSHEIM,
        &bus(&[(T0_US, 10.5, 1), (T1_US, 614.25, 0)], 10.0),
    );
    write_frame(
        tree,
        INGOLSTADT,
        "front_center",
        0,
        T0_US,
        &sensor_fusion_npz(&POINTS, T0_US),
    );
    write_bus(tree, INGOLSTADT, &bus(&[(T0_US, 0.0, 0)], 0.0));
    write_frame(
        tree,
        MUNICH,
        "front_center",
        0,
        T0_US,
        &sensor_fusion_npz(&POINTS, T0_US),
    );
    write_bus(
        tree,
        MUNICH,
        &bus(&[(T0_US - 10_000, 30.0, 1), (T0_US + 10_000, 32.0, 1)], -10.0),
    );
}
