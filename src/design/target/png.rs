//! Painted targets: PNG decoding into a square luminance × alpha image.

use super::TargetError;

/// A decoded, square (centre-cropped) image: `v[row * n + col]`, row 0 at the top.
pub(crate) struct Image {
    pub n: usize,
    pub v: Vec<f64>,
}

impl Image {
    /// Value at pixel coordinates (u, v) ∈ [−1, 1]², y up; 0 outside.
    pub(crate) fn at(&self, u: f64, v: f64) -> f64 {
        let n = self.n as f64;
        let fc = (u + 1.0) * 0.5 * n;
        let fr = (1.0 - v) * 0.5 * n;
        if !(fc >= 0.0 && fr >= 0.0 && fc < n && fr < n) {
            return 0.0;
        }
        self.v[fr as usize * self.n + fc as usize]
    }
}

/// Largest side of a target image, pixels.
pub const MAX_PNG_SIDE: u32 = 8192;
/// Largest decoded target image, bytes (8192² RGBA at 16 bits is 512 MiB; we stop at 256).
pub const MAX_PNG_DECODED_BYTES: usize = 256 << 20;

/// Decode a PNG into luminance × alpha (Rec. 709 weights on the stored values, treated as
/// linear densities; transparent pixels carry no mass). Non-square images are centre-cropped
/// to their shorter side, so pixel (u, v) ∈ [−1, 1]² always spans a square.
pub(crate) fn decode_png(bytes: &[u8], invert: bool) -> Result<Image, TargetError> {
    const SIG: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    if bytes.len() < 8 || bytes[..8] != SIG {
        return Err(TargetError::NotPng(
            "the file does not start with the PNG signature".into(),
        ));
    }
    // Bounded decoding: a 4×4 file may declare 100000×100000 pixels. The header is checked
    // before any pixel buffer is allocated, and the decoder's own allocations are capped.
    let mut dec = png::Decoder::new_with_limits(
        bytes,
        png::Limits {
            bytes: MAX_PNG_DECODED_BYTES,
        },
    );
    dec.set_transformations(png::Transformations::EXPAND);
    let mut reader = dec
        .read_info()
        .map_err(|e| TargetError::NotPng(e.to_string()))?;
    let (hw, hh) = (reader.info().width, reader.info().height);
    if hw > MAX_PNG_SIDE || hh > MAX_PNG_SIDE {
        return Err(TargetError::UnsupportedPng(format!(
            "the image is {hw}×{hh} pixels; at most {MAX_PNG_SIDE}×{MAX_PNG_SIDE} are accepted"
        )));
    }
    let size = reader.output_buffer_size();
    if size as u64 > MAX_PNG_DECODED_BYTES as u64 {
        return Err(TargetError::UnsupportedPng(format!(
            "the image decodes to {size} bytes; at most {MAX_PNG_DECODED_BYTES} are accepted"
        )));
    }
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| TargetError::NotPng(e.to_string()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    if w == 0 || h == 0 {
        return Err(TargetError::ZeroMass);
    }
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => {
            return Err(TargetError::UnsupportedPng(
                "palette image was not expanded".into(),
            ))
        }
    };
    let bytes_per = match info.bit_depth {
        png::BitDepth::Eight => 1,
        png::BitDepth::Sixteen => 2,
        d => {
            return Err(TargetError::UnsupportedPng(format!(
                "bit depth {d:?} after expansion"
            )))
        }
    };
    let sample = |row: usize, col: usize, ch: usize| -> f64 {
        let off = row * info.line_size + (col * channels + ch) * bytes_per;
        if bytes_per == 1 {
            buf[off] as f64 / 255.0
        } else {
            u16::from_be_bytes([buf[off], buf[off + 1]]) as f64 / 65535.0
        }
    };
    let n = w.min(h);
    let (c0, r0) = ((w - n) / 2, (h - n) / 2);
    let mut v = Vec::with_capacity(n * n);
    for row in r0..r0 + n {
        for col in c0..c0 + n {
            let (lum, alpha) = match channels {
                1 => (sample(row, col, 0), 1.0),
                2 => (sample(row, col, 0), sample(row, col, 1)),
                _ => {
                    let l = 0.2126 * sample(row, col, 0)
                        + 0.7152 * sample(row, col, 1)
                        + 0.0722 * sample(row, col, 2);
                    let a = if channels == 4 {
                        sample(row, col, 3)
                    } else {
                        1.0
                    };
                    (l, a)
                }
            };
            let lum = if invert { 1.0 - lum } else { lum };
            v.push((lum * alpha).max(0.0));
        }
    }
    Ok(Image { n, v })
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::super::{build_target, BeyondLimit, Mapping};

    #[test]
    fn png_formats_agree() {
        let n = 16usize;
        let gray: Vec<u8> = (0..n * n).map(|k| ((k * 7) % 256) as u8).collect();
        let spec = image_spec(Mapping::ParabolicHalf, 60.0);
        let g = grid(32, 65.0);
        let base = build_target(
            &spec,
            Some(&png_bytes(
                16,
                16,
                png::ColorType::Grayscale,
                png::BitDepth::Eight,
                &gray,
            )),
            &g,
            BeyondLimit::Clip,
        )
        .unwrap();
        let g16: Vec<u8> = gray.iter().flat_map(|&v| [v, v]).collect();
        let rgb: Vec<u8> = gray.iter().flat_map(|&v| [v, v, v]).collect();
        let ga: Vec<u8> = gray.iter().flat_map(|&v| [v, 255]).collect();
        let rgba: Vec<u8> = gray.iter().flat_map(|&v| [v, v, v, 255]).collect();
        let variants = [
            png_bytes(
                16,
                16,
                png::ColorType::Grayscale,
                png::BitDepth::Sixteen,
                &g16,
            ),
            png_bytes(16, 16, png::ColorType::Rgb, png::BitDepth::Eight, &rgb),
            png_bytes(
                16,
                16,
                png::ColorType::GrayscaleAlpha,
                png::BitDepth::Eight,
                &ga,
            ),
            png_bytes(16, 16, png::ColorType::Rgba, png::BitDepth::Eight, &rgba),
        ];
        for bytes in variants {
            let t = build_target(&spec, Some(&bytes), &g, BeyondLimit::Clip).unwrap();
            let d: f64 = t
                .grid
                .mass
                .iter()
                .zip(&base.grid.mass)
                .map(|(a, b)| (a - b).abs())
                .sum();
            assert!(d < 1e-9, "{d}");
        }
        // Palette (1 bit: black / white) equals the same 8-bit gray image.
        let bits: Vec<u8> = [0b1010_1010u8, 0b0101_0101].repeat(16);
        let pal = png_bytes(16, 16, png::ColorType::Indexed, png::BitDepth::One, &bits);
        let gray2: Vec<u8> = (0..n * n)
            .map(|k| {
                if (k % 2 == 0) ^ ((k / 8) % 2 == 1) {
                    255
                } else {
                    0
                }
            })
            .collect();
        let a = build_target(&spec, Some(&pal), &g, BeyondLimit::Clip).unwrap();
        let b = build_target(
            &spec,
            Some(&png_bytes(
                16,
                16,
                png::ColorType::Grayscale,
                png::BitDepth::Eight,
                &gray2,
            )),
            &g,
            BeyondLimit::Clip,
        )
        .unwrap();
        assert_eq!(a.grid, b.grid);
    }

    #[test]
    fn non_square_images_are_centre_cropped() {
        let sq: Vec<u8> = (0..16 * 16).map(|k| ((k * 13) % 251) as u8).collect();
        let mut wide = vec![0u8; 32 * 16];
        for r in 0..16 {
            for c in 0..16 {
                wide[r * 32 + 8 + c] = sq[r * 16 + c];
            }
        }
        let spec = image_spec(Mapping::LitSphere, 60.0);
        let g = grid(32, 65.0);
        let a = build_target(
            &spec,
            Some(&png_bytes(
                16,
                16,
                png::ColorType::Grayscale,
                png::BitDepth::Eight,
                &sq,
            )),
            &g,
            BeyondLimit::Clip,
        )
        .unwrap();
        let b = build_target(
            &spec,
            Some(&png_bytes(
                32,
                16,
                png::ColorType::Grayscale,
                png::BitDepth::Eight,
                &wide,
            )),
            &g,
            BeyondLimit::Clip,
        )
        .unwrap();
        assert_eq!(a.grid, b.grid);
    }
}
