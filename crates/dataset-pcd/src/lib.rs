//! Reader for PCD v0.7 point clouds (the Point Cloud Library format) into
//! [`dataset::LidarScan`]s.
//!
//! What it does:
//! - [`parse_pcd`]: parses the header (`VERSION`, `FIELDS`, `SIZE`, `TYPE`, `COUNT`, `WIDTH`,
//!   `HEIGHT`, `VIEWPOINT`, `POINTS`, `DATA`) and the `ascii`, `binary` and
//!   `binary_compressed` (LZF, column-wise) encodings, with its own bounds-checked LZF
//!   decompressor. It reads `x y z` (required) and `intensity`, `ring` and per-point time
//!   (`t`, `time` or `timestamp`) in any order and of any numeric type, and skips other fields.
//!   Points with a non-finite value (NaN padding of organized clouds) are dropped and counted in
//!   [`PcdCloud::dropped_non_finite`];
//! - [`PcdDir`]: a folder of `N.pcd` files in numeric order.
//!
//! What it does not do: no writing, no PCD versions before 0.7, no big-endian data, no
//! transformation by `VIEWPOINT` (it is returned as read), no colour or normals, no axis
//! conversion (PCD does not say its axes: the caller names them), no logging.

mod decode;
mod dir;
mod error;
mod header;
mod lzf;

pub use decode::{ABSOLUTE_TIME_THRESHOLD_S, PcdCloud, parse_pcd};
pub use dir::PcdDir;
pub use error::{LzfProblem, PcdError};
