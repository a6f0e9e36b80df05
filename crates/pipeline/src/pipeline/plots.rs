//! The report's PNG plots (plotters' bitmap backend, text in the embedded DejaVu Sans, encoded
//! by `image`): trajectories, steering over time, training curves, and a map of every
//! closed-loop drive with its infractions.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::Context as _;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use spatial::text::parse_tum;

use super::learn::TrainingDrive;
use super::predictions;
use super::report::Report;
use crate::fsio::read_text;

const W: u32 = 1200;
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e:?}")
}

fn fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

/// Renders into an RGB buffer and writes it as PNG.
fn png(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> anyhow::Result<()>,
) -> anyhow::Result<PathBuf> {
    fonts();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        draw(&root)?;
        root.present().map_err(err)?;
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    }
    image::RgbImage::from_raw(w, h, buf)
        .context("plot buffer")?
        .save(path)
        .with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(path.to_path_buf())
}

/// The range of `values` with a margin; a unit range when empty or flat.
fn range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let pad = ((hi - lo) * 0.05).max(1e-3);
    (lo - pad)..(hi + pad)
}

/// An equal-aspect box around 2D points.
fn square(points: &[(f64, f64)]) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let x = range(points.iter().map(|p| p.0));
    let y = range(points.iter().map(|p| p.1));
    let half = ((x.end - x.start).max(y.end - y.start)) / 2.0;
    let (cx, cy) = ((x.start + x.end) / 2.0, (y.start + y.end) / 2.0);
    ((cx - half)..(cx + half), (cy - half)..(cy + half))
}

fn xy_of(path: &Path) -> anyhow::Result<Vec<(f64, f64)>> {
    let t = parse_tum(&read_text(path)?).with_context(|| path.display().to_string())?;
    Ok(t.poses()
        .iter()
        .map(|p| (p.translation.x, p.translation.y))
        .collect())
}

fn grid(n: usize) -> (usize, usize) {
    let cols = n.clamp(1, 3);
    (n.div_ceil(cols).max(1), cols)
}

/// Writes every plot under `out/plots`; returns the files.
///
/// # Errors
/// When an input file cannot be read or a PNG cannot be written.
pub fn write_all(
    r: &Report,
    out: &Path,
    drives: &[TrainingDrive],
    label_dirs: &[PathBuf],
) -> anyhow::Result<Vec<PathBuf>> {
    let dir = out.join("plots");
    let mut files = vec![
        trajectories(&dir, r, label_dirs)?,
        steering(&dir, r, out, drives)?,
        training_curves(&dir, r)?,
    ];
    files.extend(closed_loop_maps(&dir, r, out)?);
    Ok(files)
}

/// `trajectories.png`: ground truth vs odometry, one panel per training drive.
fn trajectories(dir: &Path, r: &Report, label_dirs: &[PathBuf]) -> anyhow::Result<PathBuf> {
    let (rows, cols) = grid(label_dirs.len());
    #[expect(
        clippy::cast_possible_truncation,
        reason = "a few rows of panels, one per three drives"
    )]
    let size = (W, 400 * rows as u32);
    png(&dir.join("trajectories.png"), size, |root| {
        for (area, (ld, (name, _))) in root
            .split_evenly((rows, cols))
            .iter()
            .zip(label_dirs.iter().zip(&r.labels))
        {
            let gt = ld.join("ground_truth.tum");
            let truth = if gt.is_file() { xy_of(&gt)? } else { Vec::new() };
            let est = xy_of(&ld.join("poses.tum"))?;
            let mut chart = map_chart(area, name, 16, "x m (first sweep)", &[&truth, &est])?;
            chart
                .draw_series(LineSeries::new(truth, BLACK.stroke_width(2)))
                .map_err(err)?
                .label("ground truth")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK));
            chart
                .draw_series(LineSeries::new(est, PALETTE[3].stroke_width(1)))
                .map_err(err)?
                .label("odometry")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], PALETTE[3]));
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(err)?;
        }
        Ok(())
    })
}

/// `steering.png`: steering over time: the first training drive's recorded frames (measured, expert,
/// pseudo; its extra views share their frame's time and would zigzag) and the test drive
/// (expert and every model's prediction).
fn steering(dir: &Path, r: &Report, out: &Path, drives: &[TrainingDrive]) -> anyhow::Result<PathBuf> {
    png(&dir.join("steering.png"), (W, 800), |root| {
        let panels = root.split_evenly((2, 1));
        if let Some(d) = drives.first() {
            let t0 = d.frames.index.frames.first().map_or(0, |f| f.t_ns);
            let t = |ns: i64| (ns - t0) as f64 * 1e-9;
            let mut series: Vec<(String, Vec<(f64, f64)>)> = vec![
                (
                    "measured".into(),
                    d.frames
                        .index
                        .frames
                        .iter()
                        .filter(|f| f.view.is_none())
                        .filter_map(|f| Some((t(f.t_ns), f.measured_sw_rad?)))
                        .collect(),
                ),
                (
                    "expert (SIL label)".into(),
                    d.frames
                        .index
                        .frames
                        .iter()
                        .filter(|f| f.view.is_none())
                        .filter_map(|f| Some((t(f.t_ns), f.expert_sw_rad?)))
                        .collect(),
                ),
            ];
            for key in ["ackermann_k1", "pid"] {
                if let Some(v) = d.targets.steering_wheel_rad.get(key) {
                    series.push((
                        format!("pseudo {key}"),
                        v.iter()
                            .zip(&d.frames.index.frames)
                            .filter(|(_, f)| f.view.is_none())
                            .filter_map(|(s, f)| Some((t(f.t_ns), (*s)?)))
                            .collect(),
                    ));
                }
            }
            let caption = format!("training drive {}", r.labels.first().map_or("", |l| l.0.as_str()));
            lines(&panels[0], &caption, "steering-wheel angle rad", &series)?;
        }
        let mut series = Vec::new();
        for (i, m) in r.models.iter().enumerate() {
            let p = out.join("open-loop").join(m.spec.name()).join("predictions.csv");
            let rows = predictions::read(&p)?;
            if i == 0 {
                series.push((
                    "expert".to_owned(),
                    rows.iter().map(|r| (r.t_s, r.expert_sw_rad)).collect(),
                ));
            }
            series.push((
                m.spec.name(),
                rows.iter().map(|r| (r.t_s, r.predicted_sw_rad)).collect(),
            ));
        }
        lines(
            &panels[1],
            "test town: expert and predictions",
            "steering-wheel angle rad",
            &series,
        )
    })
}

/// `training.png`: training loss and validation MSE per epoch.
fn training_curves(dir: &Path, r: &Report) -> anyhow::Result<PathBuf> {
    png(&dir.join("training.png"), (W, 450), |root| {
        let panels = root.split_evenly((1, 2));
        let train: Vec<(String, Vec<(f64, f64)>)> = r
            .models
            .iter()
            .map(|m| {
                let pts = m
                    .train
                    .history
                    .iter()
                    .map(|e| ((e.epoch + 1) as f64, e.train_loss))
                    .collect();
                (m.spec.name(), pts)
            })
            .collect();
        let val: Vec<(String, Vec<(f64, f64)>)> = r
            .models
            .iter()
            .map(|m| {
                let pts = m
                    .train
                    .history
                    .iter()
                    .filter_map(|e| Some(((e.epoch + 1) as f64, e.val_mse?)))
                    .collect();
                (m.spec.name(), pts)
            })
            .collect();
        lines(&panels[0], "training loss (scaled targets)", "loss", &train)?;
        lines(&panels[1], "validation MSE (scaled targets)", "MSE", &val)
    })
}

/// `closed-loop-<model>.png`: the map of each closed-loop drive with its infractions.
fn closed_loop_maps(dir: &Path, r: &Report, out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let mut drives_cl: Vec<(String, PathBuf)> = r
        .models
        .iter()
        .filter(|m| m.closed_loop.is_some())
        .map(|m| (m.spec.name(), out.join("closed-loop").join(m.spec.name())))
        .collect();
    if r.expert.is_some() {
        drives_cl.push(("expert".into(), out.join("closed-loop/expert")));
    }
    for (name, d) in drives_cl {
        let traces: Vec<super::drive::Trace> = serde_json::from_str(&read_text(&d.join("traces.json"))?)
            .with_context(|| format!("{}: malformed", d.join("traces.json").display()))?;
        let summary = if name == "expert" {
            r.expert.as_ref()
        } else {
            r.models
                .iter()
                .find(|m| m.spec.name() == name)
                .and_then(|m| m.closed_loop.as_ref())
        }
        .context("closed-loop summary")?;
        let (rows, cols) = grid(traces.len());
        #[expect(
            clippy::cast_possible_truncation,
            reason = "a few rows of panels, one per three routes"
        )]
        let size = (W, 400 * rows as u32);
        files.push(png(&dir.join(format!("closed-loop-{name}.png")), size, |root| {
            for (i, (area, tr)) in root.split_evenly((rows, cols)).iter().zip(&traces).enumerate() {
                let route: Vec<(f64, f64)> = tr.route_xy.iter().map(|p| (p[0], p[1])).collect();
                let ego: Vec<(f64, f64)> = tr.ego_xy.iter().map(|p| (p[0], p[1])).collect();
                let res = summary.routes.get(i);
                let caption = res.map_or(format!("route {i}"), |s| {
                    format!(
                        "{name} route {i}: RC {:.0} % DS {:.0} % ({})",
                        s.route_completion_pct, s.driving_score_pct, s.status
                    )
                });
                let mut chart = map_chart(area, &caption, 14, "x m", &[&route, &ego])?;
                chart
                    .draw_series(LineSeries::new(route, RGBColor(170, 170, 170).stroke_width(4)))
                    .map_err(err)?;
                chart
                    .draw_series(LineSeries::new(ego, PALETTE[0].stroke_width(2)))
                    .map_err(err)?;
                if let Some(s) = res {
                    chart
                        .draw_series(
                            // The outside-route-lanes entry is a share of the route, not a place.
                            s.infractions
                                .iter()
                                .filter(|(kind, _, _)| kind != "outside_route_lanes")
                                .map(|(_, x, y)| Cross::new((*x, *y), 6, PALETTE[3].stroke_width(2))),
                        )
                        .map_err(err)?;
                }
            }
            Ok(())
        })?);
    }
    Ok(files)
}

/// An equal-aspect x/y chart (metres) around every point of `paths`, with its mesh drawn.
fn map_chart<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    caption: &str,
    font: u32,
    x_desc: &str,
    paths: &[&Vec<(f64, f64)>],
) -> anyhow::Result<ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>> {
    let all: Vec<(f64, f64)> = paths.iter().flat_map(|p| p.iter().copied()).collect();
    let (xr, yr) = square(&all);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", font))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(44)
        .build_cartesian_2d(xr, yr)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("y m")
        .draw()
        .map_err(err)?;
    Ok(chart)
}

/// A line chart of named series with a legend.
fn lines(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    caption: &str,
    y_desc: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> anyhow::Result<()> {
    let xr = range(series.iter().flat_map(|s| s.1.iter().map(|p| p.0)));
    let yr = range(series.iter().flat_map(|s| s.1.iter().map(|p| p.1)));
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(50)
        .build_cartesian_2d(xr, yr)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("s")
        .y_desc(y_desc)
        .draw()
        .map_err(err)?;
    for (i, (name, pts)) in series.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(1)))
            .map_err(err)?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    Ok(())
}
