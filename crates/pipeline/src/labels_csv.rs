//! The label CSV: `frame,timestamp_s,curvature_per_m,wheel_angle_rad,steering_wheel_angle_rad,speed_mps,valid,reason`.

use std::fmt::Write as _;

use ackermann_geometry::Label;

/// The exact header line.
pub const HEADER: &str =
    "frame,timestamp_s,curvature_per_m,wheel_angle_rad,steering_wheel_angle_rad,speed_mps,valid,reason";

fn opt(v: Option<f64>) -> String {
    // Shortest text that parses back to the same f64.
    v.map(|x| x.to_string()).unwrap_or_default()
}

fn quoted(field: &str) -> String {
    if field.contains([',', '"', '\n']) {
        format!("\"{}\"", field.replace('"', "\"\""))
    } else {
        field.to_owned()
    }
}

/// One row per label, header first.
pub fn to_csv(labels: &[Label]) -> String {
    let mut out = String::with_capacity(64 * (labels.len() + 1));
    out.push_str(HEADER);
    out.push('\n');
    for l in labels {
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{}",
            l.frame,
            l.timestamp.map(|t| t.to_string()).unwrap_or_default(),
            opt(l.curvature_per_m),
            opt(l.wheel_angle_rad),
            opt(l.steering_wheel_angle_rad),
            opt(l.speed_mps),
            l.status.is_valid(),
            quoted(&l.status.to_string()),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use ackermann_geometry::LabelStatus;
    use spatial::Timestamp;

    #[test]
    fn rows_are_byte_exact() {
        let labels = [
            Label {
                frame: 0,
                timestamp: Some(Timestamp::from_nanos(0)),
                curvature_per_m: None,
                wheel_angle_rad: None,
                steering_wheel_angle_rad: None,
                speed_mps: None,
                status: LabelStatus::NoPredecessor { k: 1 },
            },
            Label {
                frame: 1,
                timestamp: Some(Timestamp::from_nanos(103_735_900)),
                curvature_per_m: Some(0.05),
                wheel_angle_rad: Some(-0.125),
                steering_wheel_angle_rad: Some(-1.975),
                speed_mps: Some(8.25),
                status: LabelStatus::Valid,
            },
        ];
        assert_eq!(
            to_csv(&labels),
            format!(
                "{HEADER}\n0,0.000000000,,,,,false,no predecessor: frame < k = 1\n\
                 1,0.103735900,0.05,-0.125,-1.975,8.25,true,\n"
            )
        );
        assert_eq!(quoted("a,b"), "\"a,b\"");
    }
}
