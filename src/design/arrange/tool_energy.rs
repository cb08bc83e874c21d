//! What the tool leaves at an edge (issue 12): the arrangement energy's tool term.
//!
//! The paper's valley count (§3.3, eq. 3) stands in for the two artefacts the bit really
//! makes (§4, Fig. 7): the flat strip its tip leaves in every "V" (a falling facet next to a
//! rising one: the tip rests on both and cannot reach the bottom), which reflects into the
//! centre, and the uncut foot of every vertical wall (the flank cannot enter the corner),
//! which reflects sideways into the cross. Both are closed forms of a tool section in a 2-D
//! cross-section through the edge: a round tool pressed into a y-invariant surface touches
//! it in the plane through its axis, so the section is exact for the drop cutter.
//!
//! All lengths are in facet units (facet size 1, heights in facet widths), like the rest of
//! the energy; the cost of one edge is the *mis-cut width* across it (per unit of edge
//! length, so it is also an area fraction of one facet): strip width plus wall foot width.

use crate::types::{Tool, ToolShape};

/// The tool's section, in facet units.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum ToolSection {
    /// Flat tip of half-width `tip_radius` with straight flanks of slope `flank_slope`
    /// (dz/dr = cot(half included angle); infinite for a flat end mill).
    Cone { tip_radius: f64, flank_slope: f64 },
    /// Ball end of radius `radius`.
    Ball { radius: f64 },
}

/// The tool term of the arrangement energy: E gains `weight · Σ_edges (V strip width +
/// wall_weight · wall foot width)`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ToolTerm {
    pub weight: f64,
    /// What a unit of wall foot costs against a unit of V strip. The strip is flat and
    /// sends its light to the centre, the foot is as steep as the flank and, with the
    /// ramp one raster sample wide that the as-milled surface renders at every wall, sends
    /// it far outside the target, so it weighs more in the as-milled W1 (1: the area alone).
    pub wall_weight: f64,
    pub section: ToolSection,
}

impl ToolSection {
    /// The section of `tool` for facets of `facet_size_mm` (lengths divided by the facet).
    pub fn of(tool: &Tool, facet_size_mm: f64) -> ToolSection {
        let s = facet_size_mm.max(1e-12);
        match tool.shape {
            ToolShape::Cone {
                included_angle_deg,
                tip_diameter_mm,
            } => ToolSection::Cone {
                tip_radius: tip_diameter_mm / 2.0 / s,
                flank_slope: 1.0 / (included_angle_deg / 2.0).to_radians().tan(),
            },
            ToolShape::Flat { diameter_mm } => ToolSection::Cone {
                tip_radius: diameter_mm / 2.0 / s,
                flank_slope: f64::INFINITY,
            },
            ToolShape::Ball { diameter_mm } => ToolSection::Ball {
                radius: diameter_mm / 2.0 / s,
            },
        }
    }

    /// Width of the strip the tool cannot cut in a V whose facets have slopes `s_lo`
    /// (before the edge) and `s_hi` (after it), across the edge; 0 unless `s_lo < 0 < s_hi`.
    ///
    /// Cone: the flat tip (width 2r) comes to rest on both walls, touching them at
    /// −2r·b/(a+b) and +2r·a/(a+b) from the edge (a = −s_lo, b = s_hi, each at most the flank
    /// slope, since a steeper wall is followed by the flank anyway): the strip is the tip's
    /// width, whatever the slopes. Ball: the tangent points are R·a/√(1+a²) and R·b/√(1+b²).
    /// Each side is clipped to the facet (width 1), where the section stops being a V.
    pub fn v_strip_width(&self, s_lo: f64, s_hi: f64) -> f64 {
        if !(s_lo < 0.0 && s_hi > 0.0) {
            return 0.0;
        }
        let (a, b) = (-s_lo, s_hi);
        let (left, right) = match *self {
            ToolSection::Cone {
                tip_radius,
                flank_slope,
            } => {
                let (a, b) = (a.min(flank_slope), b.min(flank_slope));
                let d = 2.0 * tip_radius;
                (d * b / (a + b), d * a / (a + b))
            }
            ToolSection::Ball { radius } => (
                radius * a / (1.0 + a * a).sqrt(),
                radius * b / (1.0 + b * b).sqrt(),
            ),
        };
        left.min(1.0) + right.min(1.0)
    }

    /// Depth of the uncut wedge at the bottom of that V (how far above the designed edge the
    /// milled valley floor stays); 0 unless `s_lo < 0 < s_hi`.
    pub fn v_wedge_depth(&self, s_lo: f64, s_hi: f64) -> f64 {
        if !(s_lo < 0.0 && s_hi > 0.0) {
            return 0.0;
        }
        let (a, b) = (-s_lo, s_hi);
        match *self {
            ToolSection::Cone {
                tip_radius,
                flank_slope,
            } => {
                let (a, b) = (a.min(flank_slope), b.min(flank_slope));
                2.0 * tip_radius * a * b / (a + b)
            }
            // The ball's centre (x, zc) is R from both walls: zc = R·√(1+a²) − a·x =
            // R·√(1+b²) + b·x; the milled floor above the edge is zc − √(R² − x²).
            ToolSection::Ball { radius } => {
                let (x, zc) = self.ball_centre(a, b, radius);
                zc - (radius * radius - x * x).max(0.0).sqrt()
            }
        }
    }

    /// Centre of a ball of `radius` resting in a V of wall slopes −a, b (edge at the origin).
    fn ball_centre(&self, a: f64, b: f64, radius: f64) -> (f64, f64) {
        let (ca, cb) = ((1.0 + a * a).sqrt(), (1.0 + b * b).sqrt());
        let x = radius * (ca - cb) / (a + b);
        (x, radius * ca - a * x)
    }

    /// Width of material left at the foot of a vertical step of height `step` (the corner
    /// the tool cannot enter): step / flank slope for a cone (a flat end mill enters it),
    /// √(2Rh − h²) for a ball (R once the step is taller than the radius).
    pub fn wall_foot_width(&self, step: f64) -> f64 {
        let h = step.abs();
        match *self {
            ToolSection::Cone { flank_slope, .. } => h / flank_slope,
            ToolSection::Ball { radius } => {
                let h = h.min(radius);
                (2.0 * radius * h - h * h).max(0.0).sqrt()
            }
        }
    }

    /// Mis-cut width of one edge (see the module text): the V strip across it, plus the wall
    /// foot along it. Where the two facets' slopes along the edge differ by `t_hi − t_lo`,
    /// the step between them runs linearly along the edge; with its offset at best zero
    /// (what the integration aims for) it is |t_hi − t_lo|·|u| at u ∈ [−½, ½], of mean
    /// |t_hi − t_lo|/4 — the lower bound the arrangement can know. For a cone the foot is
    /// linear in the step, so that mean is exact; for a ball it is the foot of the mean step.
    #[inline]
    pub fn edge_width(&self, s_lo: f64, s_hi: f64, t_lo: f64, t_hi: f64) -> f64 {
        let (strip, foot) = self.edge_parts(s_lo, s_hi, t_lo, t_hi);
        strip + foot
    }

    /// The two parts of [`ToolSection::edge_width`]: (V strip, wall foot).
    #[inline]
    pub fn edge_parts(&self, s_lo: f64, s_hi: f64, t_lo: f64, t_hi: f64) -> (f64, f64) {
        (
            self.v_strip_width(s_lo, s_hi),
            self.wall_foot_width(0.25 * (t_hi - t_lo)),
        )
    }
}

impl ToolTerm {
    /// `weight ·` [`ToolTerm::weighted_width`].
    #[inline]
    pub fn edge(&self, s_lo: f64, s_hi: f64, t_lo: f64, t_hi: f64) -> f64 {
        self.weight * self.weighted_width(s_lo, s_hi, t_lo, t_hi)
    }

    /// [`ToolSection::edge_width`] with the wall foot counted `wall_weight` times.
    #[inline]
    pub fn weighted_width(&self, s_lo: f64, s_hi: f64, t_lo: f64, t_hi: f64) -> f64 {
        let (strip, foot) = self.section.edge_parts(s_lo, s_hi, t_lo, t_hi);
        strip + self.wall_weight * foot
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::machining::dropcutter::Dropper;
    use crate::types::FacetField;

    fn cone(angle: f64, tip: f64) -> Tool {
        Tool {
            shape: ToolShape::Cone {
                included_angle_deg: angle,
                tip_diameter_mm: tip,
            },
            flute_length_mm: 10.0,
            max_radius_mm: 4.0,
        }
    }

    const STEP: f64 = 0.0005;

    /// The as-milled section of a y-invariant facet row at `x`: the lower envelope of the
    /// tool dropped by the real drop cutter at every `STEP` along x.
    fn milled_at(d: &Dropper, tool: &Tool, x: f64, y: f64) -> f64 {
        let n = (0.4 / STEP).ceil() as i64;
        let c0 = (x / STEP).round() as i64;
        (c0 - n..=c0 + n)
            .map(|k| {
                let cx = k as f64 * STEP;
                d.drop_at(cx, y) + tool.profile((x - cx).abs())
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Largest |brute-force milled − predicted| over `xs`.
    fn worst(f: &FacetField, tool: &Tool, xs: &[f64], pred: impl Fn(f64) -> f64) -> f64 {
        let d = Dropper::new(f, tool).unwrap();
        let y = 0.5 * f.facet_size_mm;
        xs.iter()
            .map(|&x| (milled_at(&d, tool, x, y) - pred(x)).abs())
            .fold(0.0, f64::max)
    }

    fn window(x0: f64, half: f64) -> Vec<f64> {
        (0..=200)
            .map(|i| x0 - half + i as f64 * half / 100.0)
            .collect()
    }

    /// Three facets in a row with slopes (−a, a + c, −c) along x (so the row closes), no
    /// slope in y, continuous heights: a V at x = s, a ridge at 2s, a kink at 0.
    fn v_row(a: f64, c: f64, s: f64) -> FacetField {
        let p = vec![-a, a + c, -c];
        let mut z = vec![2.0; 3];
        z[1] = z[0] - a * s / 2.0 + (a + c) * s / 2.0;
        z[2] = z[1] + (a + c) * s / 2.0 - c * s / 2.0;
        FacetField {
            w: 3,
            h: 1,
            facet_size_mm: s,
            p,
            q: vec![0.0; 3],
            z_mm: z,
        }
    }

    #[test]
    fn cone_in_a_v_matches_the_drop_cutter() {
        let s = 1.016;
        // Asymmetric V's, shallow and steep, tips narrow and wide.
        for (angle, tip, a, c) in [
            (38.0, 0.1, 0.3, 0.05),
            (38.0, 0.1, 0.05, 0.4),
            (60.0, 0.2, 0.2, 0.1),
            (90.0, 0.06, 0.6, 0.25),
        ] {
            let tool = cone(angle, tip);
            let f = v_row(a, c, s);
            let sec = ToolSection::of(&tool, s);
            let b = a + c;
            // The closed form in facet units, back to mm: a flat floor over the strip.
            let width = sec.v_strip_width(-a, b) * s;
            let floor = sec.v_wedge_depth(-a, b) * s;
            let (l, r) = (width * b / (a + b), width * a / (a + b));
            assert!((width - tip).abs() < 1e-12, "the strip is the tip");
            let edge_z = f.height_at(s - 1e-9, 0.5);
            let pred = |x: f64| {
                let design = f.height_at(x, 0.5 * s);
                if x > s - l && x < s + r {
                    edge_z + floor
                } else {
                    design
                }
            };
            let e = worst(&f, &tool, &window(s, 0.25), pred);
            // Scallops of the discrete drop positions are at most slope · STEP.
            assert!(
                e < 1.2 * b.max(a) * STEP + 1e-6,
                "{angle} {tip} {a} {c}: {e}"
            );
            let exact_floor = worst(&f, &tool, &[s], |_| edge_z + floor);
            assert!(exact_floor < b.max(a) * STEP, "floor off by {exact_floor}");
            // The kink at x = 0 (no V) and the ridge at 2s are cut exactly.
            assert_eq!(sec.v_strip_width(-c, -a), 0.0);
            assert_eq!(sec.v_strip_width(b, -c), 0.0);
            let design = |x: f64| f.height_at(x, 0.5 * s);
            let e0 = worst(&f, &tool, &window(0.0, 0.15), design);
            let e2 = worst(&f, &tool, &window(2.0 * s, 0.15), design);
            assert!(e0.max(e2) < 1.2 * b * STEP + 1e-6, "kink {e0} ridge {e2}");
        }
    }

    #[test]
    fn ball_in_a_v_matches_the_drop_cutter() {
        let s = 1.0;
        let radius = 0.15;
        let tool = Tool {
            shape: ToolShape::Ball {
                diameter_mm: 2.0 * radius,
            },
            flute_length_mm: 10.0,
            max_radius_mm: radius,
        };
        let (a, c) = (0.35, 0.1);
        let b = a + c;
        let f = v_row(a, c, s);
        let sec = ToolSection::of(&tool, s);
        let (xc, zc) = sec.ball_centre(a, b, radius);
        let width = sec.v_strip_width(-a, b);
        let (l, r) = (
            radius * a / (1.0 + a * a).sqrt(),
            radius * b / (1.0 + b * b).sqrt(),
        );
        assert!((width - (l + r)).abs() < 1e-12);
        let edge_z = f.height_at(s - 1e-9, 0.5);
        let pred = |x: f64| {
            let u = x - s;
            if u > xc - l && u < xc + r {
                edge_z + zc - (radius * radius - (u - xc).powi(2)).sqrt()
            } else {
                f.height_at(x, 0.5 * s)
            }
        };
        let e = worst(&f, &tool, &window(s, 0.25), pred);
        assert!(e < 2e-4, "ball section off by {e}");
        let floor = worst(&f, &tool, &[s], |_| edge_z + sec.v_wedge_depth(-a, b));
        assert!(floor < b * STEP, "floor off by {floor}");
    }

    #[test]
    fn wall_foot_matches_the_drop_cutter() {
        let s = 1.0;
        for (angle, tip, step) in [(38.0, 0.1, 0.12), (60.0, 0.05, 0.3), (90.0, 0.2, 0.05)] {
            let tool = cone(angle, tip);
            // Two flat facets, the second `step` higher: a wall up at x = s (and down at 0).
            let f = FacetField {
                w: 2,
                h: 1,
                facet_size_mm: s,
                p: vec![0.0; 2],
                q: vec![0.0; 2],
                z_mm: vec![1.0, 1.0 + step],
            };
            let foot = ToolSection::of(&tool, s).wall_foot_width(step);
            let k = step / foot;
            // Left of the wall: the floor, then the flank line up to the wall's top.
            let pred = |x: f64| 1.0f64.max(1.0 + step - k * (s - x));
            let xs: Vec<f64> = window(s - 0.2, 0.2)
                .into_iter()
                .filter(|&x| x < s - 1e-6)
                .collect();
            let e = worst(&f, &tool, &xs, pred);
            assert!(e < 1.2 * k * STEP + 1e-6, "{angle} {step}: {e}");
        }
    }

    #[test]
    fn edge_width_is_strip_plus_mean_foot() {
        let sec = ToolSection::Cone {
            tip_radius: 0.05,
            flank_slope: 3.0,
        };
        // A linear step c·u along the edge: mean |step| = |c|/4, foot = that / k.
        let c = 0.4;
        let n = 100_000;
        let mean_foot: f64 = (0..n)
            .map(|i| sec.wall_foot_width(c * ((i as f64 + 0.5) / n as f64 - 0.5)))
            .sum::<f64>()
            / n as f64;
        let got = sec.edge_width(-0.2, 0.1, 0.1, 0.1 + c);
        assert!((got - (0.1 + mean_foot)).abs() < 1e-6, "{got} {mean_foot}");
        assert_eq!(sec.edge_width(0.1, 0.2, 0.3, 0.3), 0.0);
    }
}
