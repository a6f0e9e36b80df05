//! `sensor_msgs/msg/PointCloud2` and its conversion from and to [`LidarScan`]
//! (datasets.md §5.5).
//!
//! Writing lays out `x, y, z` (`float32`), then whichever of `intensity` (`float32`), `ring`
//! (`uint16`) and `t` (`float32`, seconds relative to the header stamp) the scan has, each at its
//! natural alignment, little-endian, `height = 1`, `is_dense = true`. With x, y, z and intensity
//! the layout is the common 16-byte point of the golden vector.
//!
//! Reading follows the declared layout, never a fixed one: fields are looked up by name in any
//! order, any datatype is converted, `point_step` padding and `row_step` are honoured, organized
//! clouds (`height > 1`) are read row by row, `is_bigendian` is respected. Points with a NaN or
//! infinite coordinate (or intensity / time) are skipped and **counted** in
//! [`DecodedCloud::skipped_non_finite`], whatever `is_dense` claims.

use dataset::LidarScan;
use spatial::{AxisConvention, Timestamp};

use crate::cdr::{CdrReader, CdrWriter, RosMessage};
use crate::error::CdrError;
use crate::header::Header;

/// `sensor_msgs/msg/PointField` datatype constants.
pub mod datatype {
    /// `int8`.
    pub const INT8: u8 = 1;
    /// `uint8`.
    pub const UINT8: u8 = 2;
    /// `int16`.
    pub const INT16: u8 = 3;
    /// `uint16`.
    pub const UINT16: u8 = 4;
    /// `int32`.
    pub const INT32: u8 = 5;
    /// `uint32`.
    pub const UINT32: u8 = 6;
    /// `float32`.
    pub const FLOAT32: u8 = 7;
    /// `float64`.
    pub const FLOAT64: u8 = 8;

    /// Bytes of one element of `datatype`, `None` for an unknown code.
    #[must_use]
    pub fn size(datatype: u8) -> Option<usize> {
        match datatype {
            INT8 | UINT8 => Some(1),
            INT16 | UINT16 => Some(2),
            INT32 | UINT32 | FLOAT32 => Some(4),
            FLOAT64 => Some(8),
            _ => None,
        }
    }
}

/// `sensor_msgs/msg/PointField`: one named column of the point layout.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointField {
    /// Column name (`x`, `intensity`, ...).
    pub name: String,
    /// Byte offset within a point.
    pub offset: u32,
    /// One of [`datatype`].
    pub datatype: u8,
    /// Number of consecutive elements (1 for scalars).
    pub count: u32,
}

/// `sensor_msgs/msg/PointCloud2`, as on the wire.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointCloud2 {
    /// Sweep time and sensor frame.
    pub header: Header,
    /// Rows (1 for an unordered cloud).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The point layout.
    pub fields: Vec<PointField>,
    /// Whether the point data is big-endian (independent of the CDR encapsulation).
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points, `row_step · height` bytes.
    pub data: Vec<u8>,
    /// Whether the cloud has no invalid (NaN) points.
    pub is_dense: bool,
}

impl RosMessage for PointCloud2 {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/PointCloud2";

    fn encode(&self, w: &mut CdrWriter) {
        self.header.encode(w);
        w.u32(self.height);
        w.u32(self.width);
        w.sequence_len("fields", self.fields.len());
        for f in &self.fields {
            w.string("fields.name", &f.name);
            w.u32(f.offset);
            w.u8(f.datatype);
            w.u32(f.count);
        }
        w.bool(self.is_bigendian);
        w.u32(self.point_step);
        w.u32(self.row_step);
        w.bytes("data", &self.data);
        w.bool(self.is_dense);
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let header = Header::decode(r)?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        // name count + offset + datatype + count.
        let n = r.sequence_len("fields", 4 + 4 + 1 + 4)?;
        let mut fields = Vec::with_capacity(n);
        for _ in 0..n {
            fields.push(PointField {
                name: r.string("fields.name")?,
                offset: r.u32("fields.offset")?,
                datatype: r.u8("fields.datatype")?,
                count: r.u32("fields.count")?,
            });
        }
        Ok(Self {
            header,
            height,
            width,
            fields,
            is_bigendian: r.bool("is_bigendian")?,
            point_step: r.u32("point_step")?,
            row_step: r.u32("row_step")?,
            data: r.bytes("data")?.to_vec(),
            is_dense: r.bool("is_dense")?,
        })
    }
}

fn too_long(field: &'static str, len: usize) -> CdrError {
    CdrError::TooLong { field, len }
}

/// A cloud of `scan`'s points exactly as they are (no change of axes: the caller picks the
/// frame), with the layout described in the module documentation.
///
/// # Errors
/// [`CdrError::TooLong`] for a scan whose byte size does not fit `uint32`.
pub fn cloud_from_scan(header: Header, scan: &LidarScan) -> Result<PointCloud2, CdrError> {
    let mut fields = Vec::with_capacity(6);
    let mut next = 0u32;
    let mut push = |name: &str, datatype: u8, fields: &mut Vec<PointField>| {
        // Natural alignment; every size here divides 4.
        #[expect(
            clippy::cast_possible_truncation,
            reason = "a datatype's size: 1, 2, 4 or 8 bytes"
        )]
        let size = datatype::size(datatype).map_or(1, |s| s as u32);
        next = next.div_ceil(size) * size;
        fields.push(PointField {
            name: name.to_owned(),
            offset: next,
            datatype,
            count: 1,
        });
        next += size;
        next - size
    };
    let ox = push("x", datatype::FLOAT32, &mut fields);
    let oy = push("y", datatype::FLOAT32, &mut fields);
    let oz = push("z", datatype::FLOAT32, &mut fields);
    let oi = scan
        .intensity()
        .map(|_| push("intensity", datatype::FLOAT32, &mut fields));
    let or = scan.ring().map(|_| push("ring", datatype::UINT16, &mut fields));
    let ot = scan
        .time_offset_s()
        .map(|_| push("t", datatype::FLOAT32, &mut fields));
    let point_step = next.div_ceil(4) * 4;

    let n = scan.len();
    let width = u32::try_from(n).map_err(|_| too_long("width", n))?;
    let bytes = n
        .checked_mul(point_step as usize)
        .ok_or_else(|| too_long("data", n))?;
    let row_step = u32::try_from(bytes).map_err(|_| too_long("row_step", bytes))?;
    let mut data = vec![0u8; bytes];
    let put = |data: &mut [u8], at: usize, b: &[u8]| data[at..at + b.len()].copy_from_slice(b);
    for (i, p) in scan.points_m().iter().enumerate() {
        let base = i * point_step as usize;
        put(&mut data, base + ox as usize, &p[0].to_le_bytes());
        put(&mut data, base + oy as usize, &p[1].to_le_bytes());
        put(&mut data, base + oz as usize, &p[2].to_le_bytes());
        if let (Some(o), Some(col)) = (oi, scan.intensity()) {
            put(&mut data, base + o as usize, &col[i].to_le_bytes());
        }
        if let (Some(o), Some(col)) = (or, scan.ring()) {
            put(&mut data, base + o as usize, &col[i].to_le_bytes());
        }
        if let (Some(o), Some(col)) = (ot, scan.time_offset_s()) {
            put(&mut data, base + o as usize, &col[i].to_le_bytes());
        }
    }
    Ok(PointCloud2 {
        header,
        height: 1,
        width,
        fields,
        is_bigendian: false,
        point_step,
        row_step,
        data,
        is_dense: true,
    })
}

/// The field names [`scan_from_cloud`] looks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CloudFields {
    /// Intensity (any numeric type, converted to `f32`).
    pub intensity: String,
    /// Ring / beam index (any integer type that fits `uint16`).
    pub ring: String,
    /// Per-point time relative to the header stamp: a float type is seconds, an integer type is
    /// nanoseconds (Ouster's `t`).
    pub time: String,
}

impl Default for CloudFields {
    /// `intensity`, `ring`, `t` (what [`cloud_from_scan`] writes).
    fn default() -> Self {
        Self {
            intensity: "intensity".into(),
            ring: "ring".into(),
            time: "t".into(),
        }
    }
}

/// A scan read from a cloud, with what had to be left out.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedCloud {
    /// The finite points, timestamped with the header stamp.
    pub scan: LidarScan,
    /// Points dropped because a coordinate, the intensity or the time was NaN or infinite.
    pub skipped_non_finite: usize,
}

#[derive(Debug, Clone, Copy)]
struct Column {
    offset: usize,
    datatype: u8,
}

fn invalid(field: &'static str, reason: String) -> CdrError {
    CdrError::InvalidValue { field, reason }
}

fn find_column(cloud: &PointCloud2, name: &str, required: bool) -> Result<Option<Column>, CdrError> {
    let Some(f) = cloud.fields.iter().find(|f| f.name == name) else {
        if required {
            let names: Vec<&str> = cloud.fields.iter().map(|f| f.name.as_str()).collect();
            return Err(invalid(
                "fields",
                format!("no field named {name:?} (fields: {names:?})"),
            ));
        }
        return Ok(None);
    };
    let Some(size) = datatype::size(f.datatype) else {
        return Err(invalid(
            "fields.datatype",
            format!("field {name:?} has unknown datatype {}", f.datatype),
        ));
    };
    if f.count == 0 {
        return Err(invalid("fields.count", format!("field {name:?} has count 0")));
    }
    if u64::from(f.offset) + size as u64 > u64::from(cloud.point_step) {
        return Err(invalid(
            "fields.offset",
            format!(
                "field {name:?} at offset {} ({size} bytes) overruns point_step {}",
                f.offset, cloud.point_step
            ),
        ));
    }
    Ok(Some(Column {
        offset: f.offset as usize,
        datatype: f.datatype,
    }))
}

/// One element as `f64`, or, for integer types, also exactly as `i64`.
fn read_value(data: &[u8], at: usize, datatype: u8, big: bool) -> Option<(f64, Option<i64>)> {
    macro_rules! get {
        ($t:ty) => {{
            let bytes: [u8; size_of::<$t>()] = data.get(at..at + size_of::<$t>())?.try_into().ok()?;
            if big {
                <$t>::from_be_bytes(bytes)
            } else {
                <$t>::from_le_bytes(bytes)
            }
        }};
    }
    Some(match datatype {
        datatype::INT8 => {
            let v = get!(i8);
            (f64::from(v), Some(i64::from(v)))
        }
        datatype::UINT8 => {
            let v = get!(u8);
            (f64::from(v), Some(i64::from(v)))
        }
        datatype::INT16 => {
            let v = get!(i16);
            (f64::from(v), Some(i64::from(v)))
        }
        datatype::UINT16 => {
            let v = get!(u16);
            (f64::from(v), Some(i64::from(v)))
        }
        datatype::INT32 => {
            let v = get!(i32);
            (f64::from(v), Some(i64::from(v)))
        }
        datatype::UINT32 => {
            let v = get!(u32);
            (f64::from(v), Some(i64::from(v)))
        }
        datatype::FLOAT32 => (f64::from(get!(f32)), None),
        datatype::FLOAT64 => (get!(f64), None),
        _ => return None,
    })
}

/// Checks that every point of the declared layout lies inside `data`.
fn check_extent(cloud: &PointCloud2) -> Result<(), CdrError> {
    let (w, h) = (u64::from(cloud.width), u64::from(cloud.height));
    if w == 0 || h == 0 {
        return Ok(());
    }
    let row_bytes = w * u64::from(cloud.point_step);
    if h > 1 && u64::from(cloud.row_step) < row_bytes {
        return Err(invalid(
            "row_step",
            format!(
                "row_step {} is less than width {} × point_step {}",
                cloud.row_step, cloud.width, cloud.point_step
            ),
        ));
    }
    let needed = (h - 1) * u64::from(cloud.row_step) + row_bytes;
    if needed > cloud.data.len() as u64 {
        return Err(invalid(
            "data",
            format!(
                "{} bytes, but {}×{} points with point_step {} and row_step {} need {needed}",
                cloud.data.len(),
                cloud.height,
                cloud.width,
                cloud.point_step,
                cloud.row_step
            ),
        ));
    }
    Ok(())
}

/// Reads a cloud into a [`LidarScan`] whose axes are `axes` (the sensor frame's convention,
/// REP-103 [`AxisConvention::Iso8855`] for ROS sensors) and whose time is the header stamp.
///
/// # Errors
/// [`CdrError::InvalidValue`] for a missing `x`/`y`/`z`, an unknown datatype, a field that
/// overruns `point_step`, data shorter than the layout needs, or a ring value outside `uint16`.
pub fn scan_from_cloud(
    cloud: &PointCloud2,
    names: &CloudFields,
    axes: AxisConvention,
) -> Result<DecodedCloud, CdrError> {
    let x = find_column(cloud, "x", true)?;
    let y = find_column(cloud, "y", true)?;
    let z = find_column(cloud, "z", true)?;
    let (Some(x), Some(y), Some(z)) = (x, y, z) else {
        return Err(invalid("fields", "no x, y, z".into()));
    };
    let intensity = find_column(cloud, &names.intensity, false)?;
    let ring = find_column(cloud, &names.ring, false)?;
    let time = find_column(cloud, &names.time, false)?;
    check_extent(cloud)?;

    let (w, h) = (cloud.width as usize, cloud.height as usize);
    // Bounded by check_extent: every point occupies point_step >= 1 bytes of `data`.
    let n = w * h;
    let mut points = Vec::with_capacity(n);
    let mut col_i = intensity.map(|_| Vec::with_capacity(n));
    let mut col_r = ring.map(|_| Vec::with_capacity(n));
    let mut col_t = time.map(|_| Vec::with_capacity(n));
    let mut skipped = 0;
    let big = cloud.is_bigendian;
    let overrun = || invalid("data", "point outside the data".into());
    for row in 0..h {
        for c in 0..w {
            let base = row * cloud.row_step as usize + c * cloud.point_step as usize;
            let value = |col: Column| {
                read_value(&cloud.data, base + col.offset, col.datatype, big).ok_or_else(overrun)
            };
            #[expect(
                clippy::cast_possible_truncation,
                reason = "f64 → f32 on purpose: the scan's points are f32"
            )]
            let p = [value(x)?.0 as f32, value(y)?.0 as f32, value(z)?.0 as f32];
            #[expect(
                clippy::cast_possible_truncation,
                reason = "f64 → f32 on purpose: the scan's intensities are f32"
            )]
            let i = intensity.map(value).transpose()?.map(|v| v.0 as f32);
            #[expect(
                clippy::cast_possible_truncation,
                reason = "f64 → f32 on purpose: the scan's time offsets are f32"
            )]
            let t = match time.map(value).transpose()? {
                Some((_, Some(ns))) => Some((ns as f64 * 1e-9) as f32),
                Some((s, None)) => Some(s as f32),
                None => None,
            };
            if !p.iter().all(|v| v.is_finite())
                || i.is_some_and(|v| !v.is_finite())
                || t.is_some_and(|v| !v.is_finite())
            {
                skipped += 1;
                continue;
            }
            if let Some(rc) = ring {
                let index = row * w + c;
                let (f, exact) = value(rc)?;
                #[expect(
                    clippy::cast_possible_truncation,
                    reason = "a whole number; `as` saturates, and u16::try_from rejects what is out of range"
                )]
                let r = exact
                    .or_else(|| (f.fract() == 0.0).then_some(f as i64))
                    .and_then(|v| u16::try_from(v).ok())
                    .ok_or_else(|| {
                        invalid("data", format!("ring value {f} of point {index} is not a uint16"))
                    })?;
                if let Some(col) = col_r.as_mut() {
                    col.push(r);
                }
            }
            points.push(p);
            if let (Some(col), Some(v)) = (col_i.as_mut(), i) {
                col.push(v);
            }
            if let (Some(col), Some(v)) = (col_t.as_mut(), t) {
                col.push(v);
            }
        }
    }
    let stamp: Timestamp = cloud.header.stamp.to_timestamp();
    let scan_error = |e: dataset::ScanError| invalid("data", e.to_string());
    let mut scan = LidarScan::new(Some(stamp), points, axes).map_err(scan_error)?;
    if let Some(col) = col_i {
        scan = scan.with_intensity(col).map_err(scan_error)?;
    }
    if let Some(col) = col_r {
        scan = scan.with_ring(col).map_err(scan_error)?;
    }
    if let Some(col) = col_t {
        scan = scan.with_time_offset_s(col).map_err(scan_error)?;
    }
    Ok(DecodedCloud {
        scan,
        skipped_non_finite: skipped,
    })
}
