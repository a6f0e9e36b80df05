//! `sensor_msgs/msg/CompressedImage` (PNG / JPEG through the `image` crate) and
//! `sensor_msgs/msg/Image` (raw pixels: `rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`, `mono16`),
//! converted from and to the project's 8-bit RGB [`RgbImage`].

use std::io::Cursor;

use image::{ImageFormat, ImageReader, Limits, RgbImage};

use crate::cdr::{CdrReader, CdrWriter, RosMessage};
use crate::error::CdrError;
use crate::header::Header;

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CompressedImage {
    /// Exposure time and camera (optical) frame.
    pub header: Header,
    /// `jpeg`, `png`, or image_transport's `"bgr8; jpeg compressed bgr8"` form.
    pub format: String,
    /// The encoded file.
    pub data: Vec<u8>,
}

impl RosMessage for CompressedImage {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/CompressedImage";

    fn encode(&self, w: &mut CdrWriter) {
        self.header.encode(w);
        w.string("format", &self.format);
        w.bytes("data", &self.data);
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::decode(r)?,
            format: r.string("format")?,
            data: r.bytes("data")?.to_vec(),
        })
    }
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Exposure time and camera (optical) frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `bgr8`, `mono8`, ...; image_encodings.hpp).
    pub encoding: String,
    /// Whether multi-byte channels are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// The pixels, `step · height` bytes.
    pub data: Vec<u8>,
}

impl RosMessage for Image {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/Image";

    fn encode(&self, w: &mut CdrWriter) {
        self.header.encode(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string("encoding", &self.encoding);
        w.u8(self.is_bigendian);
        w.u32(self.step);
        w.bytes("data", &self.data);
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::decode(r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.u8("is_bigendian")?,
            step: r.u32("step")?,
            data: r.bytes("data")?.to_vec(),
        })
    }
}

/// How the writer stores camera images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ImageCompression {
    /// Lossless PNG in a `CompressedImage` (the default: a round trip is exact).
    #[default]
    Png,
    /// JPEG in a `CompressedImage`, quality 1..=100.
    Jpeg {
        /// JPEG quality.
        quality: u8,
    },
}

fn invalid(field: &'static str, reason: String) -> CdrError {
    CdrError::InvalidValue { field, reason }
}

/// Compresses an RGB image into a `CompressedImage` with format `png` or `jpeg`.
///
/// # Errors
/// [`CdrError::InvalidValue`] when the encoder fails (e.g. a zero-sized image for JPEG).
pub fn compress_rgb(
    header: Header,
    image: &RgbImage,
    compression: ImageCompression,
) -> Result<CompressedImage, CdrError> {
    let mut data = Vec::new();
    let (format, result) = match compression {
        ImageCompression::Png => (
            "png",
            image.write_to(&mut Cursor::new(&mut data), ImageFormat::Png),
        ),
        ImageCompression::Jpeg { quality } => {
            let encoder =
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut data, quality.clamp(1, 100));
            ("jpeg", image.write_with_encoder(encoder))
        }
    };
    result.map_err(|e| invalid("data", format!("cannot encode {format}: {e}")))?;
    Ok(CompressedImage {
        header,
        format: format.to_owned(),
        data,
    })
}

/// Decodes a `CompressedImage` (PNG or JPEG, recognised from the bytes, the `format` string as
/// a fallback) into RGB. Decoding runs under the `image` crate's default memory limits.
///
/// # Errors
/// [`CdrError::InvalidValue`] for an unknown format or undecodable data.
pub fn rgb_from_compressed(msg: &CompressedImage) -> Result<RgbImage, CdrError> {
    let format = image::guess_format(&msg.data).ok().or_else(|| {
        let f = msg.format.to_ascii_lowercase();
        if f.contains("png") {
            Some(ImageFormat::Png)
        } else if f.contains("jpeg") || f.contains("jpg") {
            Some(ImageFormat::Jpeg)
        } else {
            None
        }
    });
    let Some(format) = format.filter(|f| matches!(f, ImageFormat::Png | ImageFormat::Jpeg)) else {
        return Err(invalid(
            "format",
            format!("{:?}: not PNG or JPEG data", msg.format),
        ));
    };
    let mut reader = ImageReader::with_format(Cursor::new(&msg.data), format);
    reader.limits(Limits::default());
    let img = reader
        .decode()
        .map_err(|e| invalid("data", format!("cannot decode {:?}: {e}", msg.format)))?;
    Ok(img.to_rgb8())
}

/// An `rgb8` `Image` of `image`.
#[must_use]
pub fn image_from_rgb(header: Header, image: &RgbImage) -> Image {
    Image {
        header,
        height: image.height(),
        width: image.width(),
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: image.width().saturating_mul(3),
        data: image.as_raw().clone(),
    }
}

/// Converts a raw `Image` to RGB. Supported encodings: `rgb8`, `bgr8`, `rgba8`, `bgra8`,
/// `mono8` / `8UC1`, `mono16` / `16UC1` (the high byte), `8UC3` (read as `bgr8`, OpenCV's order).
///
/// # Errors
/// [`CdrError::InvalidValue`] for another encoding, a `step` below `width × bytes per pixel`, or
/// data shorter than `step · height`.
pub fn rgb_from_image(msg: &Image) -> Result<RgbImage, CdrError> {
    // Bytes per pixel, and how to get R, G, B from one pixel's bytes.
    type Pick = fn(&[u8], bool) -> [u8; 3];
    let (bpp, pick): (usize, Pick) = match msg.encoding.as_str() {
        "rgb8" => (3, |p, _| [p[0], p[1], p[2]]),
        "bgr8" | "8UC3" => (3, |p, _| [p[2], p[1], p[0]]),
        "rgba8" => (4, |p, _| [p[0], p[1], p[2]]),
        "bgra8" => (4, |p, _| [p[2], p[1], p[0]]),
        "mono8" | "8UC1" => (1, |p, _| [p[0]; 3]),
        "mono16" | "16UC1" => (2, |p, big| {
            let v = if big { p[0] } else { p[1] };
            [v; 3]
        }),
        other => {
            return Err(invalid(
                "encoding",
                format!("unsupported image encoding {other:?}"),
            ));
        }
    };
    let (w, h, step) = (msg.width as usize, msg.height as usize, msg.step as usize);
    let row_bytes = w * bpp;
    if step < row_bytes {
        return Err(invalid(
            "step",
            format!("step {step} is less than width {w} × {bpp} bytes"),
        ));
    }
    if (step as u64) * (h as u64) > msg.data.len() as u64 {
        return Err(invalid(
            "data",
            format!("{} bytes, but {h} rows of step {step} need more", msg.data.len()),
        ));
    }
    let big = msg.is_bigendian != 0;
    let mut out = Vec::with_capacity(w * h * 3);
    for row in msg.data.chunks(step.max(1)).take(h) {
        for px in row[..row_bytes].chunks_exact(bpp) {
            out.extend_from_slice(&pick(px, big));
        }
    }
    RgbImage::from_raw(msg.width, msg.height, out)
        .ok_or_else(|| invalid("data", "pixel count does not match width × height".into()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use spatial::Timestamp;

    fn header() -> Header {
        Header::new(Timestamp(1_000_000_000), "camera_front_optical").expect("in range")
    }

    fn sample() -> RgbImage {
        #[expect(
            clippy::cast_possible_truncation,
            reason = "pixel coordinates of a 4 × 3 image"
        )]
        RgbImage::from_fn(4, 3, |x, y| image::Rgb([x as u8 * 60, y as u8 * 80, 7]))
    }

    #[test]
    fn golden_sizes_match_datasets_md() {
        // §5.6: a 1×2 rgb8 Image is 54 bytes; a CompressedImage "jpeg" with 4 data bytes is 40.
        let img = Image {
            header: Header {
                stamp: Default::default(),
                frame_id: "cam".into(),
            },
            height: 1,
            width: 2,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 6,
            data: vec![1, 2, 3, 4, 5, 6],
        };
        let bytes = img.to_cdr().expect("fits");
        assert_eq!(bytes.len(), 54);
        assert_eq!(bytes[20..24], 1u32.to_le_bytes());
        assert_eq!(bytes[24..28], 2u32.to_le_bytes());
        assert_eq!(bytes[37], 0);
        assert_eq!(bytes[40..44], 6u32.to_le_bytes());
        assert_eq!(bytes[48..54], [1, 2, 3, 4, 5, 6]);
        let c = CompressedImage {
            header: img.header.clone(),
            format: "jpeg".into(),
            data: vec![9, 8, 7, 6],
        };
        let bytes = c.to_cdr().expect("fits");
        assert_eq!(bytes.len(), 40);
        assert_eq!(bytes[32..36], 4u32.to_le_bytes());
        assert_eq!(bytes[36..40], [9, 8, 7, 6]);
    }

    #[test]
    fn png_round_trip_is_exact_and_jpeg_is_close() {
        let img = sample();
        let png = compress_rgb(header(), &img, ImageCompression::Png).expect("png");
        assert_eq!(png.format, "png");
        assert_eq!(rgb_from_compressed(&png).expect("decodes"), img);
        let jpeg = compress_rgb(header(), &img, ImageCompression::Jpeg { quality: 95 }).expect("jpeg");
        let back = rgb_from_compressed(&jpeg).expect("decodes");
        assert_eq!(back.dimensions(), img.dimensions());
        let max_err = back
            .as_raw()
            .iter()
            .zip(img.as_raw())
            .map(|(a, b)| a.abs_diff(*b))
            .max();
        assert!(max_err.is_some_and(|e| e < 40), "{max_err:?}");
        let junk = CompressedImage {
            header: header(),
            format: "tiff".into(),
            data: vec![1, 2, 3],
        };
        assert!(rgb_from_compressed(&junk).is_err());
    }

    #[test]
    fn raw_encodings_convert_to_rgb() {
        let img = sample();
        let raw = image_from_rgb(header(), &img);
        assert_eq!(rgb_from_image(&raw).expect("rgb8"), img);
        // bgr8 with a padded step.
        let mut bgr = raw.clone();
        bgr.encoding = "bgr8".into();
        bgr.step = 4 * 3 + 2;
        bgr.data = img
            .rows()
            .flat_map(|row| {
                row.flat_map(|p| [p[2], p[1], p[0]])
                    .chain([0xAA, 0xBB])
                    .collect::<Vec<_>>()
            })
            .collect();
        assert_eq!(rgb_from_image(&bgr).expect("bgr8"), img);
        let mono = Image {
            encoding: "mono8".into(),
            step: 2,
            width: 2,
            height: 1,
            data: vec![10, 200],
            ..raw.clone()
        };
        assert_eq!(
            rgb_from_image(&mono).expect("mono8").as_raw(),
            &vec![10, 10, 10, 200, 200, 200]
        );
        let short = Image {
            data: vec![0; 5],
            ..raw.clone()
        };
        assert!(matches!(
            rgb_from_image(&short),
            Err(CdrError::InvalidValue { field: "data", .. })
        ));
        let yuv = Image {
            encoding: "yuv422".into(),
            ..raw
        };
        assert!(matches!(
            rgb_from_image(&yuv),
            Err(CdrError::InvalidValue {
                field: "encoding",
                ..
            })
        ));
    }
}
