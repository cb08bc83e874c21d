//! Helpers shared by the target tests.

use super::GridSpec;
use crate::design::target_spec::{Mapping, TargetSpec};

pub(crate) fn png_bytes(
    w: u32,
    h: u32,
    ct: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, w, h);
        e.set_color(ct);
        e.set_depth(depth);
        if ct == png::ColorType::Indexed {
            e.set_palette(vec![0, 0, 0, 255, 255, 255]);
        }
        let mut wr = e.write_header().unwrap();
        wr.write_image_data(data).unwrap();
    }
    out
}

pub(crate) fn image_spec(mapping: Mapping, extent_deg: f64) -> TargetSpec {
    TargetSpec::Image {
        path: "t.png".into(),
        mapping,
        extent_deg,
        invert: false,
    }
}

pub(crate) fn gauss(sigma: f64, c: [f64; 2]) -> TargetSpec {
    TargetSpec::Gaussian {
        sigma_deg: sigma,
        sigma_y_deg: None,
        rotation_deg: 0.0,
        center_deg: c,
    }
}

pub(crate) fn grid(n: usize, lim: f64) -> GridSpec {
    GridSpec {
        n,
        slope_limit_deg: lim,
    }
}
