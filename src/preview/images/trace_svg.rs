//! The annealing trace as an SVG plot with numbered axes: energy E against proposals on a
//! log axis (left), and the temperature T of the schedule on a second log axis (right)
//! (paper §3.3: simulated annealing of the arrangement energy).
//!
//! Text is written with fixed decimals so the file is byte-identical from build to build.

use crate::preview::{check_finite, PreviewError};
use crate::types::TracePoint;

/// Round tick positions covering [lo, hi]: steps of 1, 2 or 5 × 10^k, about `n` of them.
pub fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if !lo.is_finite() || !hi.is_finite() || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// A tick label: integers as such (with k/M for thousands and millions), others in
/// three significant digits.
pub fn tick_label(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        "0".into()
    } else if a >= 1e6 && (v / 1e6).fract() == 0.0 {
        format!("{}M", v / 1e6)
    } else if a >= 1e6 {
        format!("{:.1}M", v / 1e6)
    } else if a >= 1e4 && (v / 1e3).fract() == 0.0 {
        format!("{}k", v / 1e3)
    } else if v.fract() == 0.0 && a < 1e6 {
        format!("{v:.0}")
    } else if (1e-2..1e4).contains(&a) {
        format!("{}", (v * 1000.0).round() / 1000.0)
    } else {
        format!("{v:.1e}")
    }
}

/// Whole decades [lo, hi] spanning the positive values, at least one decade wide.
fn decades(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mn, mx) = values
        .filter(|v| *v > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !mn.is_finite() {
        return (0.0, 1.0);
    }
    let (lo, hi) = (mn.log10().floor(), mx.log10().ceil());
    (lo, if hi > lo { hi } else { lo + 1.0 })
}

/// The trace plot, `w`×`h` user units. Points with non-positive energy (or temperature)
/// cannot sit on a log axis and break their line. Returns the SVG text and the energy
/// axis range `[10^lo, 10^hi]`.
pub fn trace_svg(trace: &[TracePoint], w: f64, h: f64) -> Result<(String, [f64; 2]), PreviewError> {
    for t in trace {
        check_finite("trace energy", t.energy)?;
        check_finite("trace temperature", t.temperature)?;
    }
    let (ml, mr, mt, mb) = (62.0, 62.0, 14.0, 42.0);
    let (x0, x1, y0, y1) = (ml, w - mr, mt, h - mb);
    let pmin = trace.iter().map(|t| t.proposals).min().unwrap_or(0) as f64;
    let mut pmax = trace.iter().map(|t| t.proposals).max().unwrap_or(1) as f64;
    if pmax <= pmin {
        pmax = pmin + 1.0;
    }
    let (elo, ehi) = decades(trace.iter().map(|t| t.energy));
    let (tlo, thi) = decades(trace.iter().map(|t| t.temperature));
    let px = |p: f64| x0 + (p - pmin) / (pmax - pmin) * (x1 - x0);
    let py = |v: f64, lo: f64, hi: f64| y1 - (v.log10() - lo) / (hi - lo) * (y1 - y0);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" viewBox=\"0 0 {w:.0} {h:.0}\" width=\"{w:.0}\" height=\"{h:.0}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"#fff\"/>\n"
    );
    let energy = "#ba3655";
    let temp = "#2b6cb0";
    // Decade grid and labels, energy on the left, temperature on the right.
    for d in (elo as i64)..=(ehi as i64) {
        let y = py(10f64.powi(d as i32), elo, ehi);
        s += &format!("<line x1=\"{x0:.1}\" y1=\"{y:.1}\" x2=\"{x1:.1}\" y2=\"{y:.1}\" stroke=\"#ddd\"/><line x1=\"{:.1}\" y1=\"{y:.1}\" x2=\"{x0:.1}\" y2=\"{y:.1}\" stroke=\"#000\"/><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" fill=\"{energy}\">1e{d}</text>\n", x0 - 4.0, x0 - 6.0, y + 4.0);
    }
    for d in (tlo as i64)..=(thi as i64) {
        let y = py(10f64.powi(d as i32), tlo, thi);
        s += &format!("<line x1=\"{x1:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#000\"/><text x=\"{:.1}\" y=\"{:.1}\" fill=\"{temp}\">1e{d}</text>\n", x1 + 4.0, x1 + 6.0, y + 4.0);
    }
    for p in nice_ticks(pmin, pmax, 5) {
        let x = px(p);
        s += &format!("<line x1=\"{x:.1}\" y1=\"{y1:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#000\"/><text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>\n", y1 + 4.0, y1 + 16.0, tick_label(p));
    }
    s += &format!(
        "<path d=\"M{x0:.1} {y0:.1}V{y1:.1}H{x1:.1}V{y0:.1}\" fill=\"none\" stroke=\"#000\"/>\n"
    );
    let line = |f: &dyn Fn(&TracePoint) -> f64, lo: f64, hi: f64| {
        let mut d = String::new();
        let mut pen_down = false;
        for t in trace {
            let v = f(t);
            if v > 0.0 {
                let cmd = if pen_down { 'L' } else { 'M' };
                d += &format!("{cmd}{:.1} {:.1}", px(t.proposals as f64), py(v, lo, hi));
                pen_down = true;
            } else {
                pen_down = false;
            }
        }
        d
    };
    s += &format!(
        "<path d=\"{}\" fill=\"none\" stroke=\"{temp}\" stroke-dasharray=\"4 3\"/>\n<path d=\"{}\" fill=\"none\" stroke=\"{energy}\" stroke-width=\"1.5\"/>\n",
        line(&|t| t.temperature, tlo, thi),
        line(&|t| t.energy, elo, ehi)
    );
    let ym = (y0 + y1) / 2.0;
    s += &format!(
        "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">proposals (count)</text>\n<text transform=\"translate(14 {ym:.1}) rotate(-90)\" text-anchor=\"middle\" fill=\"{energy}\">energy E (dimensionless)</text>\n<text transform=\"translate({:.1} {ym:.1}) rotate(90)\" text-anchor=\"middle\" fill=\"{temp}\">temperature T (units of E), dashed</text>\n</svg>\n",
        (x0 + x1) / 2.0,
        h - 8.0,
        w - 12.0
    );
    Ok((s, [10f64.powf(elo), 10f64.powf(ehi)]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside() {
        assert_eq!(
            nice_ticks(0.0, 10.0, 5),
            vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
        );
        let t = nice_ticks(3.0, 47_000.0, 5);
        assert_eq!(t, vec![10_000.0, 20_000.0, 30_000.0, 40_000.0]);
        assert_eq!(tick_label(20_000.0), "20k");
        assert_eq!(tick_label(1_500_000.0), "1.5M");
        assert_eq!(tick_label(0.25), "0.25");
    }

    #[test]
    fn trace_plot_numbers_both_axes_and_draws_both_curves() {
        let trace: Vec<TracePoint> = (0..=10)
            .map(|k| TracePoint {
                proposals: k * 1000,
                temperature: 1e-2 * 0.5f64.powi(k as i32),
                energy: 1e-1 / (1.0 + k as f64),
            })
            .collect();
        let (svg, range) = trace_svg(&trace, 480.0, 260.0).unwrap();
        assert!((range[0] - 1e-3).abs() < 1e-15 && (range[1] - 1e-1).abs() < 1e-15);
        for label in [
            "1e-3",
            "1e-1",
            "1e-6",
            "1e-2",
            "0",
            "4000",
            "10k",
            "proposals (count)",
            "temperature T",
        ] {
            assert!(svg.contains(&format!(">{label}")), "missing {label}");
        }
        assert_eq!(svg.matches("<path d=\"M").count(), 3, "frame, T and E");
        // Deterministic.
        assert_eq!(svg, trace_svg(&trace, 480.0, 260.0).unwrap().0);
    }
}
