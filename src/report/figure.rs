//! A report figure with its numbers: the image framed by numbered axes and a colour bar
//! with ticks, values and units, drawn as inline SVG around the PNG (the PNG stays the
//! pure picture the images stage made; the numbers come from the same stage's ranges).

use super::esc;
use crate::preview::colormap::{diverging, inferno};
use crate::preview::images::{nice_ticks, tick_label};

/// One axis along an image edge: what it measures (with its unit) and the values at the
/// image's left and right (x) or bottom and top (y) edges.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Axis {
    pub label: String,
    pub from: f64,
    pub to: f64,
}

/// The colour ramp a figure used.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize, PartialEq, Eq)]
pub enum Ramp {
    /// `inferno(t)`, t = (v − min)/(max − min), or t = √ of that when `sqrt`.
    Inferno,
    /// `diverging(v / max)` for v in [−max, max].
    Diverging,
}

/// A colour bar: label with unit, the value range and the ramp.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct ColourBar {
    pub label: String,
    pub min: f64,
    pub max: f64,
    pub ramp: Ramp,
    pub sqrt: bool,
}

/// What the figure's numbers are.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Scale {
    pub x: Option<Axis>,
    pub y: Option<Axis>,
    pub bar: Option<ColourBar>,
}

fn colour_at(bar: &ColourBar, t: f64) -> [u8; 3] {
    match bar.ramp {
        Ramp::Inferno => inferno(if bar.sqrt { t.sqrt() } else { t }),
        Ramp::Diverging => diverging(2.0 * t - 1.0),
    }
}

/// The framed image: `file` drawn at `size`×`size` inside axes, colour bar below.
pub fn framed(file: &str, alt: &str, scale: &Scale) -> String {
    let (ml, mt, size) = (46.0, 6.0, 300.0);
    let mb = if scale.x.is_some() { 34.0 } else { 6.0 };
    let bar_h = if scale.bar.is_some() { 52.0 } else { 0.0 };
    let w = ml + size + 12.0;
    let h = mt + size + mb + bar_h;
    let mut s = format!(
        "<svg class=\"fig\" viewBox=\"0 0 {w:.0} {h:.0}\" role=\"img\" aria-label=\"{}\" font-family=\"sans-serif\" font-size=\"11\">",
        esc(alt)
    );
    s += &format!(
        "<image href=\"{}\" x=\"{ml:.0}\" y=\"{mt:.0}\" width=\"{size:.0}\" height=\"{size:.0}\" preserveAspectRatio=\"none\" style=\"image-rendering:pixelated\"/>",
        esc(file)
    );
    s += &format!("<rect x=\"{ml:.0}\" y=\"{mt:.0}\" width=\"{size:.0}\" height=\"{size:.0}\" fill=\"none\" stroke=\"#000\"/>");
    let y_bottom = mt + size;
    if let Some(a) = &scale.x {
        for v in ticks(a.from, a.to) {
            let x = ml + (v - a.from) / (a.to - a.from) * size;
            s += &format!("<line x1=\"{x:.1}\" y1=\"{y_bottom:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#000\"/><text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>", y_bottom + 4.0, y_bottom + 15.0, tick_label(v));
        }
        s += &format!(
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            ml + size / 2.0,
            y_bottom + 29.0,
            esc(&a.label)
        );
    }
    if let Some(a) = &scale.y {
        for v in ticks(a.from, a.to) {
            let y = y_bottom - (v - a.from) / (a.to - a.from) * size;
            s += &format!("<line x1=\"{:.1}\" y1=\"{y:.1}\" x2=\"{ml:.1}\" y2=\"{y:.1}\" stroke=\"#000\"/><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>", ml - 4.0, ml - 6.0, y + 4.0, tick_label(v));
        }
        s += &format!(
            "<text transform=\"translate(10 {:.1}) rotate(-90)\" text-anchor=\"middle\">{}</text>",
            mt + size / 2.0,
            esc(&a.label)
        );
    }
    if let Some(b) = &scale.bar {
        let top = y_bottom + mb + 4.0;
        let id = format!(
            "g-{}",
            file.replace(|c: char| !c.is_ascii_alphanumeric(), "-")
        );
        s += &format!("<defs><linearGradient id=\"{id}\">");
        for k in 0..=16 {
            let t = k as f64 / 16.0;
            let [r, g, bl] = colour_at(b, t);
            s += &format!("<stop offset=\"{t:.4}\" stop-color=\"#{r:02x}{g:02x}{bl:02x}\"/>");
        }
        s += "</linearGradient></defs>";
        s += &format!("<rect x=\"{ml:.0}\" y=\"{top:.1}\" width=\"{size:.0}\" height=\"12\" fill=\"url(#{id})\" stroke=\"#000\"/>");
        for v in ticks(b.min, b.max) {
            let x = ml + (v - b.min) / (b.max - b.min) * size;
            s += &format!("<line x1=\"{x:.1}\" y1=\"{:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#000\"/><text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>", top + 12.0, top + 16.0, top + 27.0, tick_label(v));
        }
        s += &format!(
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            ml + size / 2.0,
            top + 42.0,
            esc(&b.label)
        );
    }
    s += "</svg>";
    s
}

/// Ticks inside [min(a, b), max(a, b)] (an axis may run either way); the ends when the
/// range is empty.
fn ticks(a: f64, b: f64) -> Vec<f64> {
    let (lo, hi) = (a.min(b), a.max(b));
    if lo.is_nan() || hi.is_nan() || hi <= lo {
        return vec![lo];
    }
    nice_ticks(lo, hi, 4)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_framed_map_numbers_both_axes_and_its_colour_bar() {
        let s = Scale {
            x: Some(Axis {
                label: "u (parabolic map)".into(),
                from: -0.5,
                to: 0.5,
            }),
            y: Some(Axis {
                label: "v".into(),
                from: -0.5,
                to: 0.5,
            }),
            bar: Some(ColourBar {
                label: "height (mm)".into(),
                min: -0.02,
                max: 0.06,
                ramp: Ramp::Inferno,
                sqrt: false,
            }),
        };
        let svg = framed("t.png", "T", &s);
        for label in [
            ">-0.5<",
            ">0<",
            ">0.5<",
            ">-0.02<",
            ">0.06<",
            "height (mm)",
            "u (parabolic map)",
        ] {
            assert!(svg.contains(label), "missing {label}");
        }
        assert!(svg.contains("href=\"t.png\""));
        // First and last gradient stops are the ramp's ends.
        let [r, g, b] = inferno(0.0);
        assert!(svg.contains(&format!(
            "offset=\"0.0000\" stop-color=\"#{r:02x}{g:02x}{b:02x}\""
        )));
    }
}
