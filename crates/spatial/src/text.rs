//! Trajectory text formats: KITTI poses, TUM trajectories and KITTI `times.txt`.
//!
//! Parsers take the file's text and return values or a [`ParseError`] naming the 1-based line;
//! the caller adds the file name. Writers produce text that the parsers (and `evo`) read back.

use std::fmt::Write as _;

use nalgebra::{Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::{Pose, Timestamp, Trajectory, TrajectoryError};

/// Largest accepted deviation of a parsed rotation from orthonormality (`‖RᵀR − I‖_F`) or of a
/// quaternion's norm from 1. Files print 6–7 significant digits, which gives about 1e-6.
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// A malformed line in a trajectory text.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("line {line}: {cause}")]
pub struct ParseError {
    /// 1-based line number (0 when the error concerns the whole text).
    pub line: usize,
    /// What is wrong with it.
    pub cause: String,
}

fn err(line: usize, cause: impl Into<String>) -> ParseError {
    ParseError {
        line,
        cause: cause.into(),
    }
}

fn parse_numbers(line_no: usize, line: &str, expected: usize, what: &str) -> Result<Vec<f64>, ParseError> {
    let mut out = Vec::with_capacity(expected);
    for (i, tok) in line.split_whitespace().enumerate() {
        let v: f64 = tok.parse().map_err(|_| {
            err(
                line_no,
                format!("field {} of {what}: `{tok}` is not a number", i + 1),
            )
        })?;
        if !v.is_finite() {
            return Err(err(
                line_no,
                format!("field {} of {what}: `{tok}` is not finite", i + 1),
            ));
        }
        out.push(v);
    }
    if out.len() != expected {
        return Err(err(
            line_no,
            format!("{what} needs {expected} numbers, found {}", out.len()),
        ));
    }
    Ok(out)
}

/// Lines with their 1-based numbers, rejecting blank lines before the last data line (a blank
/// line would silently shift every later frame index). Trailing blank lines are allowed.
fn data_lines(text: &str) -> Result<Vec<(usize, &str)>, ParseError> {
    let lines: Vec<(usize, &str)> = text.lines().enumerate().map(|(i, l)| (i + 1, l)).collect();
    let last_data = lines.iter().rposition(|(_, l)| !l.trim().is_empty());
    let Some(last_data) = last_data else {
        return Ok(Vec::new());
    };
    let mut out = Vec::with_capacity(last_data + 1);
    for &(n, l) in &lines[..=last_data] {
        if l.trim().is_empty() {
            return Err(err(n, "blank line inside the data (every line is one frame)"));
        }
        out.push((n, l));
    }
    Ok(out)
}

fn rotation_from_matrix(line_no: usize, m: Matrix3<f64>) -> Result<UnitQuaternion<f64>, ParseError> {
    let dev = (m.transpose() * m - Matrix3::identity()).norm();
    if dev > ROTATION_TOLERANCE || m.determinant() <= 0.0 {
        return Err(err(
            line_no,
            format!(
                "the 3×3 block is not a rotation (‖RᵀR − I‖ = {dev:.3e}, det = {:.6})",
                m.determinant()
            ),
        ));
    }
    // Project onto SO(3): the printed matrices are orthonormal only to their printed digits.
    let r = Rotation3::from_matrix_eps(&m, 1e-12, 100, Rotation3::identity());
    Ok(UnitQuaternion::from_rotation_matrix(&r))
}

/// Parses a KITTI pose file: per line 12 numbers, the row-major `3×4` matrix `[R | t]` of
/// `world_from_sensor`. Frame `i` is data line `i + 1`.
///
/// # Errors
/// A line without 12 finite numbers, a block that is not a rotation, or a blank line between
/// data lines.
pub fn parse_kitti_poses(text: &str) -> Result<Vec<Pose>, ParseError> {
    data_lines(text)?
        .into_iter()
        .map(|(n, line)| {
            let v = parse_numbers(n, line, 12, "a KITTI pose")?;
            let m = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
            let q = rotation_from_matrix(n, m)?;
            Ok(Pose::from_parts(Translation3::new(v[3], v[7], v[11]), q))
        })
        .collect()
}

/// Writes poses in KITTI format (12 numbers per line, `%e`-style with 9 significant digits).
#[must_use]
pub fn write_kitti_poses(world_from_sensor: &[Pose]) -> String {
    let mut out = String::with_capacity(world_from_sensor.len() * 12 * 17);
    for p in world_from_sensor {
        let m = p.to_homogeneous();
        for r in 0..3 {
            for c in 0..4 {
                if r + c > 0 {
                    out.push(' ');
                }
                // Writing to a String cannot fail.
                let _ = write!(out, "{:.9e}", m[(r, c)]);
            }
        }
        out.push('\n');
    }
    out
}

/// Parses a KITTI `times.txt`: one time in seconds per line.
///
/// # Errors
/// A line that is not one finite number, or a blank line between data lines.
pub fn parse_times(text: &str) -> Result<Vec<Timestamp>, ParseError> {
    data_lines(text)?
        .into_iter()
        .map(|(n, line)| {
            let v = parse_numbers(n, line, 1, "a time")?;
            Timestamp::try_from_secs_f64(v[0]).map_err(|e| err(n, e.to_string()))
        })
        .collect()
}

/// Parses a TUM trajectory: `timestamp tx ty tz qx qy qz qw` per line (seconds, metres, a unit
/// quaternion in x y z w order). Lines starting with `#` and blank lines are skipped, as in the
/// TUM tools; timestamps must strictly increase.
///
/// # Errors
/// A line without 8 finite numbers, a quaternion whose norm is not 1 within
/// [`ROTATION_TOLERANCE`], or timestamps that do not increase.
pub fn parse_tum(text: &str) -> Result<Trajectory, ParseError> {
    let mut poses = Vec::new();
    let mut stamps = Vec::new();
    let mut line_of = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let n = i + 1;
        let trimmed = line.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let v = parse_numbers(n, trimmed, 8, "a TUM pose")?;
        let q = Quaternion::new(v[7], v[4], v[5], v[6]);
        let norm = q.norm();
        if (norm - 1.0).abs() > ROTATION_TOLERANCE {
            return Err(err(n, format!("quaternion norm is {norm:.6}, not 1")));
        }
        stamps.push(Timestamp::try_from_secs_f64(v[0]).map_err(|e| err(n, e.to_string()))?);
        poses.push(Pose::from_parts(
            Translation3::from(Vector3::new(v[1], v[2], v[3])),
            UnitQuaternion::from_quaternion(q),
        ));
        line_of.push(n);
    }
    Trajectory::new(poses, Some(stamps)).map_err(|e| match e {
        TrajectoryError::NotIncreasing { index, .. } => err(line_of[index], e.to_string()),
        other => err(0, other.to_string()),
    })
}

/// Writes a trajectory in TUM format. Frames without timestamps are written with their index as
/// the time in seconds (say so where it matters).
#[must_use]
pub fn write_tum(trajectory: &Trajectory) -> String {
    let mut out = String::with_capacity(trajectory.len() * 8 * 16);
    for (i, p) in trajectory.poses().iter().enumerate() {
        #[expect(clippy::cast_possible_wrap, reason = "a frame index, far below i64::MAX")]
        let t = trajectory
            .timestamps()
            .map_or_else(|| Timestamp((i as i64) * 1_000_000_000), |ts| ts[i]);
        let q = p.rotation.coords; // (x, y, z, w)
        let v = p.translation.vector;
        let _ = writeln!(
            out,
            "{t} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
            v.x, v.y, v.z, q.x, q.y, q.z, q.w
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// The first two lines of KITTI sequence 00 ground truth, verbatim.
    const KITTI_00: &str = "1.000000e+00 9.043680e-12 2.326809e-11 5.551115e-17 9.043683e-12 1.000000e+00 2.392370e-10 3.330669e-16 2.326810e-11 2.392370e-10 9.999999e-01 -4.440892e-16
9.999978e-01 5.272628e-04 -2.066935e-03 -4.690294e-02 -5.296506e-04 9.999992e-01 -1.154865e-03 -2.839928e-02 2.066324e-03 1.155958e-03 9.999971e-01 8.586941e-01
";

    #[test]
    fn parses_kitti_ground_truth_lines() {
        let poses = parse_kitti_poses(KITTI_00).expect("valid");
        assert_eq!(poses.len(), 2);
        assert_relative_eq!(
            poses[1].translation.vector,
            Vector3::new(-4.690294e-2, -2.839928e-2, 0.8586941)
        );
        let m = poses[1].rotation.to_rotation_matrix();
        assert_relative_eq!(m[(0, 2)], -2.066935e-3, epsilon = 1e-6);
        assert_relative_eq!(m[(2, 0)], 2.066324e-3, epsilon = 1e-6);
    }

    #[test]
    fn kitti_round_trip() {
        let poses = parse_kitti_poses(KITTI_00).expect("valid");
        let again = parse_kitti_poses(&write_kitti_poses(&poses)).expect("valid");
        for (a, b) in poses.iter().zip(&again) {
            assert_relative_eq!(a.to_homogeneous(), b.to_homogeneous(), epsilon = 1e-8);
        }
    }

    #[test]
    fn kitti_errors_name_the_line() {
        let bad = format!("{KITTI_00}1 0 0 0 0 1 0 0 0 0 1\n");
        assert_eq!(
            parse_kitti_poses(&bad).map(|_| ()),
            Err(err(3, "a KITTI pose needs 12 numbers, found 11"))
        );
        let bad = "1 0 0 0 0 1 0 0 0 0 1 x\n";
        assert_eq!(
            parse_kitti_poses(bad).map(|_| ()).map_err(|e| e.to_string()),
            Err("line 1: field 12 of a KITTI pose: `x` is not a number".to_owned())
        );
        let skew = "1 0 0 0 0 1 0 0 0 0 2 0\n";
        assert_eq!(parse_kitti_poses(skew).map_err(|e| e.line), Err(1));
        let mirrored = "1 0 0 0 0 1 0 0 0 0 -1 0\n";
        assert_eq!(parse_kitti_poses(mirrored).map_err(|e| e.line), Err(1));
        let gap = format!("{}\n\n{}", KITTI_00.lines().next().unwrap_or(""), KITTI_00);
        assert_eq!(parse_kitti_poses(&gap).map_err(|e| e.line), Err(2));
        let nan = "1 0 0 NaN 0 1 0 0 0 0 1 0\n";
        assert_eq!(parse_kitti_poses(nan).map_err(|e| e.line), Err(1));
        assert_eq!(parse_kitti_poses("").map(|p| p.len()), Ok(0));
    }

    #[test]
    fn tum_round_trip_and_errors() {
        let text = "# timestamp tx ty tz qx qy qz qw\n\
                    1.0 1 2 3 0 0 0 1\n\
                    \n\
                    1.1 1.5 2 3 0 0 0.0499792 0.9987503\n";
        let traj = parse_tum(text).expect("valid");
        assert_eq!(traj.len(), 2);
        assert_eq!(traj.timestamps().map(|t| t[1].as_nanos()), Some(1_100_000_000));
        let again = parse_tum(&write_tum(&traj)).expect("valid");
        assert_eq!(again.timestamps(), traj.timestamps());
        for (a, b) in traj.poses().iter().zip(again.poses()) {
            assert_relative_eq!(a.to_homogeneous(), b.to_homogeneous(), epsilon = 1e-8);
        }
        assert_eq!(parse_tum("1 0 0 0 0 0 0 2\n").map_err(|e| e.line), Err(1));
        let back_in_time = "2 0 0 0 0 0 0 1\n# c\n1 0 0 0 0 0 0 1\n";
        assert_eq!(parse_tum(back_in_time).map_err(|e| e.line), Err(3));
        assert_eq!(parse_tum("1 0 0 0 0 0 1\n").map_err(|e| e.line), Err(1));
    }

    #[test]
    fn times_parse_kitti_layout() {
        let ts = parse_times("0.000000e+00\n1.037359e-01\n").expect("valid");
        assert_eq!(ts[1].as_nanos(), 103_735_900);
        assert_eq!(parse_times("0\nabc\n").map_err(|e| e.line), Err(2));
    }
}
