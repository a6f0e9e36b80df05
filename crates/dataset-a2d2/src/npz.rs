//! LiDAR `.npz` files: a ZIP (DEFLATE) of `.npy` members, in either of A2D2's two key sets.

use std::io::{Cursor, Read};

use crate::{A2d2Error, NpyArray, parse_npy};

/// Largest decompressed member read, bytes (a real A2D2 npz member is a few MB).
pub const MAX_MEMBER_BYTES: u64 = 1 << 30;

/// Which names an `.npz` uses (datasets.md §2.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NpzKeySet {
    /// The raw sensor-fusion set: `pcloud_points`, `pcloud_attr.reflectance`, …,
    /// `pcloud_attr.valid`.
    SensorFusion,
    /// The semantic / bounding-box sets: `points`, `reflectance`, … (no `valid`, no `rectime`).
    Semantic,
}

impl NpzKeySet {
    /// The member name of a column: `points` → `pcloud_points.npy` or `points.npy`,
    /// `reflectance` → `pcloud_attr.reflectance.npy` or `reflectance.npy`.
    #[must_use]
    pub fn member(self, column: &str) -> String {
        match (self, column) {
            (Self::SensorFusion, "points") => "pcloud_points.npy".to_owned(),
            (Self::SensorFusion, c) => format!("pcloud_attr.{c}.npy"),
            (Self::Semantic, c) => format!("{c}.npy"),
        }
    }
}

/// The columns of an `.npz` this crate uses, with the `valid == false` points already dropped.
#[derive(Debug, Clone, PartialEq)]
pub struct NpzCloud {
    /// The key set the file uses.
    pub key_set: NpzKeySet,
    /// x, y, z in metres in the **camera view frame** of the folder's camera (float64 in the
    /// file, single-precision data).
    pub points_m: Vec<[f64; 3]>,
    /// VLP-16 reflectivity, if present.
    pub reflectance: Option<Vec<f64>>,
    /// Recording time of each point, µs, on the master clock (the camera's), if present.
    pub rectime_us: Option<Vec<i64>>,
    /// Receive time of each point's packet, µs, on the GNSS clock, if present.
    pub timestamp_us: Option<Vec<i64>>,
    /// Index into the frame JSON's `lidar_ids`, if present.
    pub lidar_id: Option<Vec<i64>>,
    /// Points dropped because `valid` was false.
    pub dropped_invalid: usize,
}

struct Members<'a> {
    archive: zip::ZipArchive<Cursor<&'a [u8]>>,
}

impl Members<'_> {
    fn has(&self, name: &str) -> bool {
        self.archive.index_for_name(name).is_some()
    }

    fn read(&mut self, name: &str) -> Result<Option<NpyArray>, A2d2Error> {
        let Some(index) = self.archive.index_for_name(name) else {
            return Ok(None);
        };
        let member_err = |reason: String| A2d2Error::Member {
            member: name.to_owned(),
            reason,
        };
        let mut file = self.archive.by_index(index)?;
        let declared = file.size();
        if declared > MAX_MEMBER_BYTES {
            return Err(member_err(format!(
                "declares {declared} bytes, more than the {MAX_MEMBER_BYTES} read"
            )));
        }
        let mut bytes = Vec::new();
        (&mut file)
            .take(MAX_MEMBER_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(|e| member_err(format!("does not decompress: {e}")))?;
        if bytes.len() as u64 > MAX_MEMBER_BYTES {
            return Err(member_err(format!(
                "decompresses to more than {MAX_MEMBER_BYTES} bytes"
            )));
        }
        parse_npy(&bytes).map(Some).map_err(|cause| A2d2Error::Npy {
            member: name.to_owned(),
            cause,
        })
    }
}

fn column_len(name: &str, a: &NpyArray, points: usize) -> Result<(), A2d2Error> {
    let shape_ok = matches!(a.shape.as_slice(), [n] | [n, 1] if *n == points);
    if shape_ok {
        Ok(())
    } else {
        Err(A2d2Error::Member {
            member: name.to_owned(),
            reason: format!("shape {:?}, expected ({points},) for {points} points", a.shape),
        })
    }
}

/// Parses an A2D2 LiDAR `.npz` of either key set (datasets.md §2.3), keeping the points whose
/// `valid` is true (all of them when there is no `valid` member) and counting the others.
///
/// Required: the points member, shape `(N, 3)`, a float dtype. Optional: `reflectance`
/// (any numeric dtype), `rectime`, `timestamp`, `lidar_id` (integers), `valid` (`|b1`, or an
/// integer 0/1), each of shape `(N,)`. Other members are not read.
///
/// # Errors
/// [`A2d2Error::Zip`] for a broken archive, [`A2d2Error::NoPoints`] without a points member,
/// [`A2d2Error::Npy`] for a member that is not valid NPY, [`A2d2Error::Member`] for a member of
/// the wrong dtype or shape or that does not decompress. Never panics, whatever the bytes.
pub fn parse_npz(bytes: &[u8]) -> Result<NpzCloud, A2d2Error> {
    let mut m = Members {
        archive: zip::ZipArchive::new(Cursor::new(bytes))?,
    };
    let key_set = if m.has("pcloud_points.npy") {
        NpzKeySet::SensorFusion
    } else if m.has("points.npy") {
        NpzKeySet::Semantic
    } else {
        return Err(A2d2Error::NoPoints {
            members: m
                .archive
                .file_names()
                .filter_map(Result::ok)
                .map(Into::into)
                .collect(),
        });
    };
    let name = |c: &str| key_set.member(c);
    let points_name = name("points");
    let points = m
        .read(&points_name)?
        .ok_or_else(|| A2d2Error::NoPoints { members: Vec::new() })?;
    let n = match points.shape.as_slice() {
        [n, 3] => *n,
        other => {
            return Err(A2d2Error::Member {
                member: points_name,
                reason: format!("shape {other:?}, expected (N, 3)"),
            });
        }
    };
    if points.data.to_i64().is_some() {
        return Err(A2d2Error::Member {
            member: points_name,
            reason: format!("dtype {}, expected a float", points.data.descr()),
        });
    }
    let flat = points.data.to_f64();
    let points_m: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            if points.fortran_order {
                [flat[i], flat[n + i], flat[2 * n + i]]
            } else {
                [flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]]
            }
        })
        .collect();

    let mut float_col = |c: &str| -> Result<Option<Vec<f64>>, A2d2Error> {
        let member = name(c);
        match m.read(&member)? {
            None => Ok(None),
            Some(a) => {
                column_len(&member, &a, n)?;
                Ok(Some(a.data.to_f64()))
            }
        }
    };
    let reflectance = float_col("reflectance")?;
    let mut int_col = |c: &str| -> Result<Option<Vec<i64>>, A2d2Error> {
        let member = name(c);
        match m.read(&member)? {
            None => Ok(None),
            Some(a) => {
                column_len(&member, &a, n)?;
                a.data.to_i64().map(Some).ok_or_else(|| A2d2Error::Member {
                    member,
                    reason: format!("dtype {}, expected an integer", a.data.descr()),
                })
            }
        }
    };
    let rectime_us = int_col("rectime")?;
    let timestamp_us = int_col("timestamp")?;
    let lidar_id = int_col("lidar_id")?;
    let valid_name = name("valid");
    let valid = match m.read(&valid_name)? {
        None => None,
        Some(a) => {
            column_len(&valid_name, &a, n)?;
            Some(a.data.to_bool().ok_or_else(|| A2d2Error::Member {
                member: valid_name,
                reason: format!(
                    "dtype {} is not boolean (|b1, or integers 0 and 1)",
                    a.data.descr()
                ),
            })?)
        }
    };
    let mut cloud = NpzCloud {
        key_set,
        points_m,
        reflectance,
        rectime_us,
        timestamp_us,
        lidar_id,
        dropped_invalid: 0,
    };
    if let Some(valid) = valid {
        cloud.dropped_invalid = valid.iter().filter(|v| !**v).count();
        if cloud.dropped_invalid > 0 {
            fn keep<T: Copy>(v: &mut Vec<T>, valid: &[bool]) {
                let mut it = valid.iter();
                v.retain(|_| it.next().copied().unwrap_or(false));
            }
            keep(&mut cloud.points_m, &valid);
            for col in [
                &mut cloud.rectime_us,
                &mut cloud.timestamp_us,
                &mut cloud.lidar_id,
            ]
            .into_iter()
            .flatten()
            {
                keep(col, &valid);
            }
            if let Some(r) = &mut cloud.reflectance {
                keep(r, &valid);
            }
        }
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use std::io::Write;

    use super::*;
    use crate::npy::write_npy;
    use proptest::prelude::*;

    fn zip(members: &[(&str, Vec<u8>)], deflate: bool) -> Vec<u8> {
        let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let method = if deflate {
            zip::CompressionMethod::Deflated
        } else {
            zip::CompressionMethod::Stored
        };
        let options = zip::write::SimpleFileOptions::default().compression_method(method);
        for (name, bytes) in members {
            w.start_file(*name, options).expect("start");
            w.write_all(bytes).expect("write");
        }
        w.finish().expect("finish").into_inner()
    }

    fn f8(v: &[f64]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn i8s(v: &[i64]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    const PTS: [f64; 9] = [10.0, 1.0, 0.0, 5.0, -2.0, 0.5, 7.0, 0.0, -1.0];

    fn sensor_fusion(valid: &[u8]) -> Vec<(&'static str, Vec<u8>)> {
        vec![
            (
                "pcloud_points.npy",
                write_npy(1, 64, "<f8", &[3, 3], false, &f8(&PTS)),
            ),
            (
                "pcloud_attr.reflectance.npy",
                write_npy(1, 64, "<i8", &[3], false, &i8s(&[10, 20, 30])),
            ),
            (
                "pcloud_attr.rectime.npy",
                write_npy(1, 64, "<i8", &[3], false, &i8s(&[100, 200, 300])),
            ),
            (
                "pcloud_attr.lidar_id.npy",
                write_npy(1, 64, "<i8", &[3], false, &i8s(&[0, 1, 3])),
            ),
            (
                "pcloud_attr.valid.npy",
                write_npy(1, 64, "|b1", &[3], false, valid),
            ),
        ]
    }

    #[test]
    fn reads_the_sensor_fusion_keys_and_drops_invalid_points() {
        for deflate in [true, false] {
            let c = parse_npz(&zip(&sensor_fusion(&[1, 0, 1]), deflate)).expect("valid");
            assert_eq!(c.key_set, NpzKeySet::SensorFusion);
            assert_eq!(c.dropped_invalid, 1);
            assert_eq!(c.points_m, vec![[10.0, 1.0, 0.0], [7.0, 0.0, -1.0]]);
            assert_eq!(c.reflectance, Some(vec![10.0, 30.0]));
            assert_eq!(c.rectime_us, Some(vec![100, 300]));
            assert_eq!(c.lidar_id, Some(vec![0, 3]));
            assert_eq!(c.timestamp_us, None);
        }
    }

    #[test]
    fn reads_the_semantic_keys_and_fortran_order() {
        // Column-major (N, 3): all x, then all y, then all z.
        let cols = [10.0, 5.0, 7.0, 1.0, -2.0, 0.0, 0.0, 0.5, -1.0];
        let c = parse_npz(&zip(
            &[
                ("points.npy", write_npy(2, 64, "<f8", &[3, 3], true, &f8(&cols))),
                (
                    "reflectance.npy",
                    write_npy(3, 64, "<i8", &[3], false, &i8s(&[1, 2, 3])),
                ),
            ],
            true,
        ))
        .expect("valid");
        assert_eq!(c.key_set, NpzKeySet::Semantic);
        assert_eq!(c.points_m[1], [5.0, -2.0, 0.5]);
        assert_eq!(c.dropped_invalid, 0);
    }

    #[test]
    fn errors_name_the_member() {
        let mut m = sensor_fusion(&[1, 1, 1]);
        m[1].1 = write_npy(1, 64, "<i8", &[2], false, &i8s(&[1, 2]));
        let err = parse_npz(&zip(&m, true)).map(|_| ()).map_err(|e| e.to_string());
        assert_eq!(
            err,
            Err("member pcloud_attr.reflectance.npy: shape [2], expected (3,) for 3 points".to_owned())
        );
        let mut m = sensor_fusion(&[1, 1, 1]);
        m[0].1 = write_npy(1, 64, "<f8", &[3, 2], false, &f8(&PTS[..6]));
        assert!(
            matches!(parse_npz(&zip(&m, true)), Err(A2d2Error::Member { member, .. }) if member == "pcloud_points.npy")
        );
        let mut m = sensor_fusion(&[1, 1, 1]);
        m[2].1 = write_npy(1, 64, "<f8", &[3], false, &f8(&[1.0, 2.0, 3.0]));
        assert!(parse_npz(&zip(&m, true)).is_err_and(|e| e.to_string().contains("expected an integer")));
        let mut m = sensor_fusion(&[1, 1, 1]);
        m[4].1 = b"\x93NUMPY\x01\x00garbage".to_vec();
        assert!(
            matches!(parse_npz(&zip(&m, true)), Err(A2d2Error::Npy { member, .. }) if member == "pcloud_attr.valid.npy")
        );
        let err = parse_npz(&zip(&[("other.npy", Vec::new())], false));
        assert!(matches!(err, Err(A2d2Error::NoPoints { members }) if members == ["other.npy"]));
        assert!(matches!(parse_npz(b"not a zip"), Err(A2d2Error::Zip(_))));
        // `valid` as int64 0/1 (A2R's documentation) works too.
        let mut m = sensor_fusion(&[1, 1, 1]);
        m[4].1 = write_npy(1, 64, "<i8", &[3], false, &i8s(&[0, 1, 1]));
        assert_eq!(parse_npz(&zip(&m, true)).map(|c| c.dropped_invalid).ok(), Some(1));
    }

    #[test]
    fn a_truncated_archive_is_an_error() {
        let bytes = zip(&sensor_fusion(&[1, 0, 1]), true);
        for cut in [10, bytes.len() / 2, bytes.len() - 5] {
            assert!(parse_npz(&bytes[..cut]).is_err(), "cut at {cut}");
        }
    }

    proptest! {
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = parse_npz(&bytes);
        }

        #[test]
        fn flipped_bytes_never_panic(seed in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6)) {
            let mut bytes = zip(&sensor_fusion(&[1, 0, 1]), true);
            for (at, v) in seed {
                let n = bytes.len();
                bytes[at % n] ^= v | 1;
            }
            let _ = parse_npz(&bytes);
        }
    }
}
