//! `builtin_interfaces/msg/Time` and `std_msgs/msg/Header`, the start of every stamped message.

use spatial::Timestamp;

use crate::cdr::{CdrReader, CdrWriter, RosMessage};
use crate::error::CdrError;

const NANOS_PER_SEC: i64 = 1_000_000_000;

/// `builtin_interfaces/msg/Time`: `int32 sec`, `uint32 nanosec`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct RosTime {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds, `0 ..= 999_999_999` when normalised.
    pub nanosec: u32,
}

impl RosTime {
    /// The ROS time of a [`Timestamp`]; `None` when its seconds do not fit `int32`
    /// (before 1901 or after 2038 for Unix times).
    #[must_use]
    pub fn from_timestamp(t: Timestamp) -> Option<Self> {
        let ns = t.as_nanos();
        let sec = i32::try_from(ns.div_euclid(NANOS_PER_SEC)).ok()?;
        let nanosec = u32::try_from(ns.rem_euclid(NANOS_PER_SEC)).ok()?;
        Some(Self { sec, nanosec })
    }

    /// The time as a [`Timestamp`], exactly (`sec · 10⁹ + nanosec` always fits `i64`, even for
    /// an un-normalised `nanosec`).
    #[must_use]
    pub fn to_timestamp(self) -> Timestamp {
        Timestamp(i64::from(self.sec) * NANOS_PER_SEC + i64::from(self.nanosec))
    }

    pub(crate) fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            sec: r.i32("header.stamp.sec")?,
            nanosec: r.u32("header.stamp.nanosec")?,
        })
    }

    pub(crate) fn encode(self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
}

/// `std_msgs/msg/Header`: the sensor time and the coordinate frame of the data.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    /// When the data was taken (sensor time, not the bag's receive time).
    pub stamp: RosTime,
    /// The frame the data is expressed in (`lidar`, `base_link`, `map`, ...).
    pub frame_id: String,
}

impl Header {
    /// A header with a frame id; `None` when `stamp` is outside the `int32` seconds of ROS time.
    #[must_use]
    pub fn new(stamp: Timestamp, frame_id: &str) -> Option<Self> {
        Some(Self {
            stamp: RosTime::from_timestamp(stamp)?,
            frame_id: frame_id.to_owned(),
        })
    }
}

impl RosMessage for Header {
    const TYPE_NAME: &'static str = "std_msgs/msg/Header";

    fn encode(&self, w: &mut CdrWriter) {
        self.stamp.encode(w);
        w.string("header.frame_id", &self.frame_id);
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            stamp: RosTime::decode(r)?,
            frame_id: r.string("header.frame_id")?,
        })
    }
}

/// The header stamp of any message that starts with a `std_msgs/Header`, reading only its first
/// 12 bytes.
///
/// # Errors
/// A message shorter than that, or an unsupported encapsulation.
pub fn peek_header_stamp(message: &[u8]) -> Result<Timestamp, CdrError> {
    let mut r = CdrReader::new(message)?;
    Ok(RosTime::decode(&mut r)?.to_timestamp())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_conversion_is_exact_and_euclidean() {
        let t = Timestamp(1_700_000_000_123_456_789);
        let ros = RosTime::from_timestamp(t).expect("in range");
        assert_eq!(
            ros,
            RosTime {
                sec: 1_700_000_000,
                nanosec: 123_456_789
            }
        );
        assert_eq!(ros.to_timestamp(), t);
        // -1.7 s is {sec: -2, nanosec: 3e8} (builtin_interfaces/Time comment).
        let neg = RosTime::from_timestamp(Timestamp(-1_700_000_000)).expect("in range");
        assert_eq!(
            neg,
            RosTime {
                sec: -2,
                nanosec: 300_000_000
            }
        );
        assert_eq!(neg.to_timestamp(), Timestamp(-1_700_000_000));
        assert_eq!(RosTime::from_timestamp(Timestamp(i64::MAX)), None);
    }

    #[test]
    fn header_round_trips_and_peeks() {
        let h = Header::new(Timestamp(5_000_000_007), "lidar").expect("in range");
        let bytes = h.to_cdr().expect("fits");
        assert_eq!(Header::from_cdr(&bytes), Ok(h));
        assert_eq!(peek_header_stamp(&bytes), Ok(Timestamp(5_000_000_007)));
        assert!(peek_header_stamp(&bytes[..10]).is_err());
    }
}
