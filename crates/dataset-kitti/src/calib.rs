//! `calib.txt`: projection matrices and the velodyne-to-camera transform.

use nalgebra::{Matrix3, Matrix3x4, Rotation3, Translation3, UnitQuaternion};
use spatial::Pose;
use spatial::text::ROTATION_TOLERANCE;

use crate::KittiError;

/// The calibration of one KITTI odometry sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiCalib {
    /// `Tr`: maps velodyne coordinates to (rectified) camera 0 coordinates,
    /// `p_cam0 = cam0_from_velo * p_velo`. The printed rotation is projected onto SO(3).
    pub cam0_from_velo: Pose,
    /// `P0`..`P3`: the `3×4` projection matrices of the rectified cameras 0..3
    /// (`x_img = P_i · p_cam0`), `None` for keys absent from the file.
    pub projections: [Option<Matrix3x4<f64>>; 4],
}

fn line_err(line: usize, key: &str, reason: impl Into<String>) -> KittiError {
    KittiError::CalibLine {
        line,
        key: key.to_owned(),
        reason: reason.into(),
    }
}

fn parse_matrix(line: usize, key: &str, values: &str) -> Result<Matrix3x4<f64>, KittiError> {
    let mut v = Vec::with_capacity(12);
    for (i, tok) in values.split_whitespace().enumerate() {
        let x: f64 = tok.parse().map_err(|_| {
            line_err(
                line,
                key,
                format!("value {} of {key}: `{tok}` is not a number", i + 1),
            )
        })?;
        if !x.is_finite() {
            return Err(line_err(
                line,
                key,
                format!("value {} of {key} is not finite", i + 1),
            ));
        }
        v.push(x);
    }
    if v.len() != 12 {
        return Err(line_err(
            line,
            key,
            format!("{key} needs 12 numbers (3×4 row-major), found {}", v.len()),
        ));
    }
    Ok(Matrix3x4::from_row_slice(&v))
}

fn pose_from_matrix(line: usize, m: &Matrix3x4<f64>) -> Result<Pose, KittiError> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let dev = (r.transpose() * r - Matrix3::identity()).norm();
    if dev > ROTATION_TOLERANCE || r.determinant() <= 0.0 {
        return Err(line_err(
            line,
            "Tr",
            format!(
                "the 3×3 block of Tr is not a rotation (‖RᵀR − I‖ = {dev:.3e}, det = {:.6})",
                r.determinant()
            ),
        ));
    }
    let rot = Rotation3::from_matrix_eps(&r, 1e-12, 100, Rotation3::identity());
    Ok(Pose::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// Parses a KITTI odometry `calib.txt`: lines `KEY: 12 numbers` (row-major `3×4`) for the keys
/// `P0`..`P3` and `Tr`. Blank lines and lines with other keys are ignored.
///
/// # Errors
/// [`KittiError::CalibLine`] for a line without `KEY:`, a known key without 12 finite numbers, a
/// repeated key, or a `Tr` that is not a rigid transform; [`KittiError::MissingTr`] when there is
/// no `Tr` line.
pub fn parse_calib(text: &str) -> Result<KittiCalib, KittiError> {
    let mut projections: [Option<Matrix3x4<f64>>; 4] = [None; 4];
    let mut tr: Option<Pose> = None;
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let trimmed = raw.trim();
        if trimmed.is_empty() {
            continue;
        }
        let Some((key, values)) = trimmed.split_once(':') else {
            return Err(line_err(line, "", "expected `KEY: 12 numbers`"));
        };
        let key = key.trim();
        let slot = match key {
            "P0" => 0,
            "P1" => 1,
            "P2" => 2,
            "P3" => 3,
            "Tr" => 4,
            _ => continue,
        };
        let m = parse_matrix(line, key, values)?;
        let repeated = if slot == 4 {
            tr.replace(pose_from_matrix(line, &m)?).is_some()
        } else {
            projections[slot].replace(m).is_some()
        };
        if repeated {
            return Err(line_err(line, key, format!("{key} appears twice")));
        }
    }
    let cam0_from_velo = tr.ok_or(KittiError::MissingTr)?;
    Ok(KittiCalib {
        cam0_from_velo,
        projections,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Point3, Vector3};

    const CALIB: &str = "P0: 7.188560e+02 0 6.071928e+02 0 0 7.188560e+02 1.852157e+02 0 0 0 1 0
P1: 7.188560e+02 0 6.071928e+02 -3.861448e+02 0 7.188560e+02 1.852157e+02 0 0 0 1 0
P2: 7.188560e+02 0 6.071928e+02 4.538225e+01 0 7.188560e+02 1.852157e+02 -1.130887e-01 0 0 1 3.779761e-03
P3: 7.188560e+02 0 6.071928e+02 -3.372877e+02 0 7.188560e+02 1.852157e+02 2.369057e+00 0 0 1 4.915215e-03
Tr: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27
";

    #[test]
    fn parses_projections_and_tr() {
        let c = parse_calib(CALIB).expect("valid");
        let p1 = c.projections[1].expect("P1");
        assert_eq!(p1[(0, 3)], -3.861448e+02);
        assert_eq!(c.projections[2].map(|p| p[(2, 3)]), Some(3.779761e-03));
        // A point 10 m ahead of the velodyne is 10 m ahead (z) of camera 0.
        let p = c.cam0_from_velo * Point3::new(10.0, 0.0, 0.0);
        assert_relative_eq!(p.coords, Vector3::new(0.0, -0.08, 9.73), epsilon = 1e-9);
        // A point to the left (+y) of the velodyne is at -x (left) in camera 0.
        let p = c.cam0_from_velo * Point3::new(0.0, 1.0, 0.0);
        assert_relative_eq!(p.coords, Vector3::new(-1.0, -0.08, -0.27), epsilon = 1e-9);
    }

    #[test]
    fn missing_tr_is_an_error_and_p_keys_are_optional() {
        let no_tr: String = CALIB.lines().take(4).map(|l| format!("{l}\n")).collect();
        assert!(matches!(parse_calib(&no_tr), Err(KittiError::MissingTr)));
        let only_tr = "\nTr: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n";
        let c = parse_calib(only_tr).expect("valid");
        assert_eq!(c.projections, [None; 4]);
    }

    #[test]
    fn errors_name_the_line() {
        let short = CALIB.replace("P2: 7.188560e+02 0 ", "P2: ");
        let err = parse_calib(&short).map(|_| ()).map_err(|e| e.to_string());
        assert_eq!(
            err,
            Err("line 3: P2 needs 12 numbers (3×4 row-major), found 10".to_owned())
        );
        let word = format!("{CALIB}Tr: 0 -1 0 0 0 0 -1 x 1 0 0 -0.27\n");
        assert!(matches!(
            parse_calib(&word),
            Err(KittiError::CalibLine { line: 6, ref key, .. }) if key == "Tr"
        ));
        let twice = format!("{CALIB}Tr: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n");
        assert!(matches!(
            parse_calib(&twice),
            Err(KittiError::CalibLine { line: 6, .. })
        ));
        let no_colon = "P0 1 2 3\n";
        assert!(matches!(
            parse_calib(no_colon),
            Err(KittiError::CalibLine { line: 1, .. })
        ));
        let scaled = "Tr: 2 0 0 0 0 1 0 0 0 0 1 0\n";
        assert!(matches!(
            parse_calib(scaled),
            Err(KittiError::CalibLine { line: 1, .. })
        ));
    }
}
