//! `open-loop/<model>/predictions.csv`: one row per test frame with the expert's command and the
//! network's prediction. The open-loop stage writes it and the plots read it, both through this
//! schema, so neither depends on the other's column order.
//!
//! What it does not do: score the predictions (the open-loop stage does) or draw them.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context as _, bail};

/// The exact header line.
pub const HEADER: &str = "frame,t_s,instruction,expert_sw_rad,predicted_sw_rad";

/// One test frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Index of the frame in the test drive's frame table.
    pub frame: usize,
    /// Time of the frame, seconds (written to the millisecond).
    pub t_s: f64,
    /// The instruction's name (`follow`, `left`, `right`, `straight`).
    pub instruction: String,
    /// The expert's steering-wheel command, rad, positive = right (written to 1e-6 rad).
    pub expert_sw_rad: f64,
    /// The network's steering-wheel angle, rad (written to 1e-6 rad).
    pub predicted_sw_rad: f64,
}

/// The CSV text of `rows`, header first.
#[must_use]
pub fn to_csv(rows: &[Prediction]) -> String {
    let mut out = String::with_capacity(48 * (rows.len() + 1));
    out.push_str(HEADER);
    out.push('\n');
    for r in rows {
        let _ = writeln!(
            out,
            "{},{:.3},{},{:.6},{:.6}",
            r.frame, r.t_s, r.instruction, r.expert_sw_rad, r.predicted_sw_rad
        );
    }
    out
}

/// Parses the CSV text of `path` (named in errors).
///
/// # Errors
/// A header other than [`HEADER`], a row without five fields, or a cell that is not a number
/// (or is not finite), naming the file, the line and the column.
pub fn parse(text: &str, path: &Path) -> anyhow::Result<Vec<Prediction>> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim_end() == HEADER => {}
        Some((_, h)) => bail!("{}: line 1: header `{h}`, expected `{HEADER}`", path.display()),
        None => bail!("{}: empty, expected the header `{HEADER}`", path.display()),
    }
    let columns: Vec<&str> = HEADER.split(',').collect();
    let mut rows = Vec::new();
    for (i, line) in lines {
        let at = || format!("{}: line {}", path.display(), i + 1);
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.trim_end().split(',').collect();
        if cells.len() != columns.len() {
            bail!("{}: {} fields, expected {}", at(), cells.len(), columns.len());
        }
        let number = |j: usize| -> anyhow::Result<f64> {
            let v: f64 = cells[j]
                .parse()
                .with_context(|| format!("{}: {} `{}` is not a number", at(), columns[j], cells[j]))?;
            if !v.is_finite() {
                bail!("{}: {} `{}` is not finite", at(), columns[j], cells[j]);
            }
            Ok(v)
        };
        rows.push(Prediction {
            frame: cells[0]
                .parse()
                .with_context(|| format!("{}: frame `{}` is not an index", at(), cells[0]))?,
            t_s: number(1)?,
            instruction: cells[2].to_owned(),
            expert_sw_rad: number(3)?,
            predicted_sw_rad: number(4)?,
        });
    }
    Ok(rows)
}

/// Reads and parses `path`.
///
/// # Errors
/// As [`parse`], or when the file cannot be read.
pub fn read(path: &Path) -> anyhow::Result<Vec<Prediction>> {
    parse(&crate::fsio::read_text(path)?, path)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip_at_the_written_precision_and_bad_cells_are_named() {
        let rows = vec![
            Prediction {
                frame: 3,
                t_s: 0.3,
                instruction: "left".into(),
                expert_sw_rad: -1.25,
                predicted_sw_rad: 0.5,
            },
            Prediction {
                frame: 4,
                t_s: 0.4,
                instruction: "follow".into(),
                expert_sw_rad: 0.000_001,
                predicted_sw_rad: -2.0,
            },
        ];
        let text = to_csv(&rows);
        assert_eq!(
            text,
            "frame,t_s,instruction,expert_sw_rad,predicted_sw_rad\n\
             3,0.300,left,-1.250000,0.500000\n4,0.400,follow,0.000001,-2.000000\n"
        );
        let p = Path::new("p.csv");
        assert_eq!(parse(&text, p).unwrap(), rows);

        let bad = |text: &str| parse(text, p).unwrap_err().to_string();
        assert!(bad("").contains("p.csv: empty"));
        assert!(bad("frame,t,x\n").contains("p.csv: line 1: header"));
        let e = bad(&format!("{HEADER}\n3,0.3,left,x,0.5\n"));
        assert!(
            e.contains("p.csv: line 2: expert_sw_rad `x` is not a number"),
            "{e}"
        );
        let e = bad(&format!("{HEADER}\n3,0.3,left,NaN,0.5\n"));
        assert!(e.contains("line 2: expert_sw_rad `NaN` is not finite"), "{e}");
        let e = bad(&format!("{HEADER}\n3,0.3,left,1\n"));
        assert!(e.contains("line 2: 4 fields, expected 5"), "{e}");
        let e = bad(&format!("{HEADER}\n-1,0.3,left,1,2\n"));
        assert!(e.contains("line 2: frame `-1` is not an index"), "{e}");
    }
}
