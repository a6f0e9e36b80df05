//! `ssil inspect FILE`: what a reader makes of one file, as JSON (for checks on real data).

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use clap::Args;
use dataset::LidarScan;
use serde_json::{Value, json};
use spatial::AxisConvention;

/// Arguments of `ssil inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// A nuScenes `.pcd.bin`, a KITTI velodyne `.bin`, a `.pcd`, a `.jpg`/`.png` image or an `.mcap` bag.
    pub file: PathBuf,
}

fn scan_summary(scan: &LidarScan) -> Value {
    let ring = scan.ring().map(|r| {
        let mut seen = [false; 65_536];
        r.iter().for_each(|&v| seen[usize::from(v)] = true);
        json!({
            "min": r.iter().min(),
            "max": r.iter().max(),
            "distinct": seen.iter().filter(|s| **s).count(),
        })
    });
    let intensity = scan.intensity().map(|i| {
        json!({
            "min": i.iter().copied().fold(f32::INFINITY, f32::min),
            "max": i.iter().copied().fold(f32::NEG_INFINITY, f32::max),
        })
    });
    json!({ "kind": "lidar", "points": scan.len(), "ring": ring, "intensity": intensity })
}

fn inspect(path: &Path) -> anyhow::Result<Value> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    if name.ends_with(".mcap") {
        let s = dataset_mcap::BagSummary::read(path)?;
        let topics: serde_json::Map<String, Value> = s
            .topics
            .iter()
            .map(|t| {
                let v = json!({ "schema": t.schema_name, "encoding": t.message_encoding, "messages": t.message_count });
                (t.topic.clone(), v)
            })
            .collect();
        return Ok(json!({
            "format": "mcap",
            "kind": "bag",
            "profile": s.profile,
            "chunks": s.chunks,
            "messages": s.topics.iter().map(|t| t.message_count).sum::<u64>(),
            "undefined_channel_messages": s.undefined_channel_messages,
            "topics": topics,
        }));
    }
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let at = |e: &dyn std::fmt::Display| anyhow::anyhow!("{}: {e}", path.display());
    let v = if name.ends_with(".pcd.bin") {
        summary_with(
            "nuscenes-pcd-bin",
            scan_summary(&dataset_nuscenes::parse_pcd_bin(&bytes).map_err(|e| at(&e))?),
        )
    } else if name.ends_with(".bin") {
        summary_with(
            "kitti-bin",
            scan_summary(&dataset_kitti::parse_velodyne_bin(&bytes).map_err(|e| at(&e))?),
        )
    } else if name.ends_with(".pcd") {
        let cloud = dataset_pcd::parse_pcd(&bytes, AxisConvention::Iso8855).map_err(|e| at(&e))?;
        let mut v = summary_with("pcd", scan_summary(&cloud.scan));
        v["dropped_non_finite"] = json!(cloud.dropped_non_finite);
        v
    } else if name.ends_with(".jpg") || name.ends_with(".jpeg") || name.ends_with(".png") {
        let img = image::load_from_memory(&bytes).map_err(|e| at(&e))?;
        json!({ "format": "image", "kind": "image", "width": img.width(), "height": img.height() })
    } else {
        bail!(
            "{}: unknown file kind (expected .pcd.bin, .bin, .pcd, .jpg or .png)",
            path.display()
        );
    };
    Ok(v)
}

fn summary_with(format: &str, mut v: Value) -> Value {
    v["format"] = json!(format);
    v
}

/// Runs `ssil inspect`.
pub fn run(args: &InspectArgs) -> anyhow::Result<()> {
    let v = inspect(&args.file)?;
    #[allow(clippy::print_stdout)]
    {
        println!("{v}");
    }
    Ok(())
}
