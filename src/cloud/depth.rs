//! Depth images as 3D cameras and ROS export them, back-projected through the pinhole model:
//! a 16-bit grey PNG of depth counts (`16UC1`, usually millimetres) or raw little-endian
//! float32 depths. A zero, NaN or negative depth is a missing pixel.

use std::io::Cursor;

use nalgebra::Point3;

use super::{CloudError, PointCloud};

/// Pinhole intrinsics in pixels (OpenCV convention: `u = fx x / z + cx`, pixel centres on
/// integer coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// `fx, fy, cx, cy`: finite, focal lengths positive.
    pub fn from_slice(v: &[f64]) -> Result<Self, CloudError> {
        let bad = |m: String| CloudError::DepthImage(format!("intrinsics: {m}"));
        let [fx, fy, cx, cy] =
            <[f64; 4]>::try_from(v).map_err(|_| bad(format!("4 numbers (fx,fy,cx,cy), got {}", v.len())))?;
        if !v.iter().all(|x| x.is_finite()) || fx <= 0.0 || fy <= 0.0 {
            return Err(bad(format!("finite, with positive focal lengths; got {v:?}")));
        }
        Ok(Self { fx, fy, cx, cy })
    }

    /// The intrinsics of a row-major 3x3 camera matrix `K`.
    pub fn from_k(k: &[f64; 9]) -> Result<Self, CloudError> {
        Self::from_slice(&[k[0], k[4], k[2], k[5]])
    }
}

/// How a depth image's bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthEncoding {
    /// A PNG of one 16-bit grey channel.
    Png16,
    /// `width x height` little-endian float32, row-major.
    F32 { width: u32, height: u32 },
}

/// Everything needed to turn a depth image into points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthCamera {
    pub intrinsics: Intrinsics,
    /// Depth per count (per float for `F32`), in the units the points are wanted in.
    pub depth_scale: f64,
}

/// A decoded depth image: the points of its valid pixels (camera frame) and how many pixels
/// had no depth.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthPoints {
    pub cloud: PointCloud,
    pub missing: usize,
    pub width: u32,
    pub height: u32,
}

fn bad(m: impl Into<String>) -> CloudError {
    CloudError::DepthImage(m.into())
}

/// Decodes `bytes` and back-projects every pixel with a depth; at most `max_pixels` pixels.
pub fn depth_to_points(
    bytes: &[u8],
    encoding: DepthEncoding,
    camera: &DepthCamera,
    max_pixels: usize,
) -> Result<DepthPoints, CloudError> {
    if !(camera.depth_scale.is_finite() && camera.depth_scale > 0.0) {
        return Err(bad(format!("depth_scale must be positive, got {}", camera.depth_scale)));
    }
    let (width, height, depth) = match encoding {
        DepthEncoding::Png16 => decode_png16(bytes, max_pixels)?,
        DepthEncoding::F32 { width, height } => decode_f32(bytes, width, height, max_pixels)?,
    };
    let Intrinsics { fx, fy, cx, cy } = camera.intrinsics;
    let mut points = Vec::with_capacity(depth.len());
    for (i, d) in depth.iter().enumerate() {
        if !(d.is_finite() && *d > 0.0) {
            continue;
        }
        let z = d * camera.depth_scale;
        let (u, v) = ((i % width as usize) as f64, (i / width as usize) as f64);
        points.push(Point3::new(((u - cx) * z / fx) as f32, ((v - cy) * z / fy) as f32, z as f32));
    }
    let missing = depth.len() - points.len();
    if points.is_empty() {
        return Err(bad(format!("no pixel of the {width}x{height} image has a depth")));
    }
    Ok(DepthPoints { cloud: PointCloud::new(points), missing, width, height })
}

fn check_size(width: u32, height: u32, max_pixels: usize) -> Result<usize, CloudError> {
    let n = width as u64 * height as u64;
    if n == 0 {
        return Err(bad(format!("an image of {width}x{height} pixels has none")));
    }
    if n > max_pixels as u64 {
        return Err(CloudError::TooLarge { what: "depth pixels", count: n, limit: max_pixels });
    }
    Ok(n as usize)
}

/// A 16-bit grey PNG as depth counts.
fn decode_png16(bytes: &[u8], max_pixels: usize) -> Result<(u32, u32, Vec<f64>), CloudError> {
    // The decoder's own allocation cap, so that a PNG declaring a huge image fails before
    // allocating it: 2 bytes a pixel plus a row of slack.
    let limits = png::Limits { bytes: max_pixels.saturating_mul(2).saturating_add(1 << 20) };
    let mut decoder = png::Decoder::new_with_limits(Cursor::new(bytes), limits);
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info().map_err(|e| bad(format!("PNG: {e}")))?;
    let (width, height, depth, colour) = {
        let info = reader.info();
        (info.width, info.height, info.bit_depth, info.color_type)
    };
    check_size(width, height, max_pixels)?;
    if depth != png::BitDepth::Sixteen || colour != png::ColorType::Grayscale {
        return Err(bad(format!(
            "a depth PNG has one 16-bit grey channel; this one is {colour:?} at {depth:?} bits"
        )));
    }
    let size = reader.output_buffer_size().ok_or_else(|| bad("PNG: the image is too large"))?;
    let mut buf = vec![0u8; size];
    let frame = reader.next_frame(&mut buf).map_err(|e| bad(format!("PNG: {e}")))?;
    let rows = &buf[..frame.buffer_size()];
    let line = frame.line_size;
    let mut out = Vec::with_capacity(width as usize * height as usize);
    for row in rows.chunks_exact(line).take(height as usize) {
        out.extend(
            row[..2 * width as usize].chunks_exact(2).map(|b| u16::from_be_bytes([b[0], b[1]]) as f64),
        );
    }
    Ok((width, height, out))
}

/// Raw little-endian float32 depths.
fn decode_f32(
    bytes: &[u8],
    width: u32,
    height: u32,
    max_pixels: usize,
) -> Result<(u32, u32, Vec<f64>), CloudError> {
    let n = check_size(width, height, max_pixels)?;
    if bytes.len() != 4 * n {
        return Err(bad(format!(
            "a {width}x{height} float32 depth image has {} bytes, this one {}",
            4 * n,
            bytes.len()
        )));
    }
    let out = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64).collect();
    Ok((width, height, out))
}

/// Writes depth counts as a 16-bit grey PNG (what a camera driver or ROS writes).
pub fn encode_png16(width: u32, height: u32, counts: &[u16]) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        let mut w = enc.write_header().expect("writing to memory");
        let data: Vec<u8> = counts.iter().flat_map(|c| c.to_be_bytes()).collect();
        w.write_image_data(&data).expect("writing to memory");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> DepthCamera {
        DepthCamera { intrinsics: Intrinsics { fx: 100.0, fy: 100.0, cx: 1.0, cy: 0.5 }, depth_scale: 0.001 }
    }

    #[test]
    fn a_png_back_projects_through_the_pinhole_and_skips_missing_pixels() {
        let png = encode_png16(3, 2, &[1000, 0, 1000, 500, 500, 2000]);
        let d = depth_to_points(&png, DepthEncoding::Png16, &camera(), 100).unwrap();
        assert_eq!((d.cloud.len(), d.missing, d.width, d.height), (5, 1, 3, 2));
        // Pixel (0, 0) at 1 m: x = (0 - 1) * 1 / 100, y = (0 - 0.5) * 1 / 100.
        assert!((d.cloud.points[0] - Point3::new(-0.01, -0.005, 1.0)).norm() < 1e-7);
        // Pixel (2, 1) at 2 m.
        assert!((d.cloud.points[4] - Point3::new(0.02, 0.01, 2.0)).norm() < 1e-7);
    }

    #[test]
    fn raw_float_depths_and_bad_images_are_refused_with_a_reason() {
        let raw: Vec<u8> = [1.0f32, f32::NAN, 0.5, -1.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let cam = DepthCamera { depth_scale: 1.0, ..camera() };
        let d = depth_to_points(&raw, DepthEncoding::F32 { width: 2, height: 2 }, &cam, 100).unwrap();
        assert_eq!((d.cloud.len(), d.missing), (2, 2));
        let err = |r: Result<DepthPoints, CloudError>| r.unwrap_err().to_string();
        assert!(
            err(depth_to_points(&raw, DepthEncoding::F32 { width: 3, height: 2 }, &cam, 100))
                .contains("bytes")
        );
        assert!(err(depth_to_points(b"not a png", DepthEncoding::Png16, &cam, 100)).contains("PNG"));
        let big = encode_png16(20, 20, &[1; 400]);
        assert!(matches!(
            depth_to_points(&big, DepthEncoding::Png16, &cam, 100),
            Err(CloudError::TooLarge { .. })
        ));
        let none = encode_png16(2, 1, &[0, 0]);
        assert!(err(depth_to_points(&none, DepthEncoding::Png16, &cam, 100)).contains("no pixel"));
        assert!(Intrinsics::from_slice(&[1.0, 0.0, 0.0, 0.0]).is_err());
        assert!(Intrinsics::from_slice(&[1.0, 1.0, 0.0]).is_err());
        let zero_scale = DepthCamera { depth_scale: 0.0, ..cam };
        assert!(
            err(depth_to_points(&raw, DepthEncoding::F32 { width: 2, height: 2 }, &zero_scale, 100))
                .contains("depth_scale")
        );
    }

    #[test]
    fn an_eight_bit_or_colour_png_is_not_a_depth_image() {
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, 2, 1);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            enc.write_header().unwrap().write_image_data(&[0; 6]).unwrap();
        }
        let e = depth_to_points(&out, DepthEncoding::Png16, &camera(), 100).unwrap_err();
        assert!(e.to_string().contains("16-bit grey"), "{e}");
    }
}
