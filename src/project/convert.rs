//! From the project file's words to the core's types.
//!
//! The project file's types (`model`) carry serde and schemars: they are the file format.
//! The core's types carry neither (unless an artifact stores them) and know nothing of the
//! file. The conversions between the two live here, once, so no stage maps one enum onto
//! another by hand. Lengths in the file are project units; the core works in millimetres,
//! so conversions of lengths take the project's `mm` per unit.

use super::model::*;
use crate::design::{arrange, deconvolve, integrate, sample};
use crate::machining;
use crate::types::{Lobe, Tool, ToolShape};

impl From<DialectDef> for machining::Dialect {
    fn from(d: DialectDef) -> Self {
        match d {
            DialectDef::Linuxcnc => machining::Dialect::Linuxcnc,
            DialectDef::Grbl => machining::Dialect::Grbl,
            DialectDef::Mach3 => machining::Dialect::Mach3,
        }
    }
}

impl From<Units> for machining::GcodeUnits {
    fn from(u: Units) -> Self {
        match u {
            Units::Mm => machining::GcodeUnits::Mm,
            Units::Inch => machining::GcodeUnits::Inch,
        }
    }
}

impl From<PassesDef> for machining::PassSet {
    fn from(p: PassesDef) -> Self {
        match p {
            PassesDef::X => machining::PassSet::X,
            PassesDef::Y => machining::PassSet::Y,
            PassesDef::Both => machining::PassSet::Both,
        }
    }
}

impl From<DirectionDef> for machining::Direction {
    fn from(d: DirectionDef) -> Self {
        match d {
            DirectionDef::ZigZag => machining::Direction::ZigZag,
            DirectionDef::OneWay => machining::Direction::OneWay,
        }
    }
}

impl From<MillingDef> for machining::Milling {
    fn from(m: MillingDef) -> Self {
        match m {
            MillingDef::Climb => machining::Milling::Climb,
            MillingDef::Conventional => machining::Milling::Conventional,
        }
    }
}

impl From<IntegrateMethodDef> for integrate::IntegrateMethod {
    fn from(m: IntegrateMethodDef) -> Self {
        match m {
            IntegrateMethodDef::LeastSquares => integrate::IntegrateMethod::LeastSquares,
            IntegrateMethodDef::Poisson => integrate::IntegrateMethod::Poisson,
            IntegrateMethodDef::L1 => integrate::IntegrateMethod::L1,
        }
    }
}

impl From<SampleMethodDef> for sample::SampleMethod {
    fn from(m: SampleMethodDef) -> Self {
        match m {
            SampleMethodDef::Ccvt => sample::SampleMethod::Ccvt,
            SampleMethodDef::Importance => sample::SampleMethod::Importance,
            SampleMethodDef::Lloyd => sample::SampleMethod::Lloyd,
        }
    }
}

impl From<&DeconvolutionDef> for deconvolve::DeconvParams {
    fn from(d: &DeconvolutionDef) -> Self {
        deconvolve::DeconvParams {
            iterations: d.iterations,
            tolerance: d.tolerance,
        }
    }
}

impl MaterialDef {
    /// The base BRDF's half-angle lobe (paper §3.1).
    pub fn lobe(&self) -> Lobe {
        Lobe {
            width_deg: self.lobe_width_deg,
        }
    }
}

/// Default weight of the tool term (issue 12). First measured on the spiral at the schedule
/// of arrange version 8 (1/0.7× as hot as today's): 0.01 barely moved the as-milled
/// figures, 0.3 gave A_v 0.042 with V 269, 1.0 A_v 0.033 with V 365. At arrange version
/// 10, as-milled W1 of the spiral built at tile seeds 2009, 10 and 3:
///
/// | w_tool | 2009 | 10 | 3 | mean | A_v | V |
/// |---|---|---|---|---|---|---|
/// | 0.15 | 1.313° | 1.364° | 1.347° | 1.341° | 0.053–0.055 | 230–267 |
/// | 0.3 | 1.071° | 1.074° | 1.116° | 1.087° | 0.039–0.045 | 230–263 |
/// | 0.45 | 1.054° | 1.054° | 1.053° | 1.054° | 0.035–0.040 | 235–264 |
/// | 0.5 | 1.058° | 0.997° | 1.030° | 1.028° | 0.034–0.038 | 245–258 |
/// | 0.6 | 0.999° | 1.010° | 1.139° | 1.049° | 0.033–0.036 | 233–282 |
/// | 1.0 | 1.174° | 1.084° | 1.233° | 1.164° | 0.037–0.042 | 296–385 |
///
/// 0.5 is 5 % better on average, but it stays at 0.3: it lowers the 30×30 spiral's A_v to
/// 0.0342 and not the 300×300 tile's (0.0381), which `glint bench scale` then puts 11.4 %
/// above it, outside issue 14's 10 %. (With `max_depth = 2.0`, seed 2009, 0.5 against 0.3:
/// W1 1.345° against 1.337°, central excess 0.00257 against 0.00314.)
pub const DEFAULT_W_TOOL: f64 = 0.3;

/// The tool term's wall weight (`w_wall`, issue 12), measured as `w_tool` was: as-milled
/// W1 of the spiral, the iteration the compensation loop keeps, at tile seeds 2009, 10, 3:
///
/// | w_wall | 2009 | 10 | 3 | mean | A_v | V |
/// |---|---|---|---|---|---|---|
/// | 1 | 1.071° | 1.074° | 1.116° | 1.087° | 0.039–0.045 | 230–263 |
/// | 1.5 | 0.975° | 1.062° | 1.142° | 1.060° | 0.032–0.037 | 234–240 |
/// | 2 | 0.897° | 1.035° | 1.082° | 1.005° | 0.035–0.036 | 209–246 |
/// | 3 | 1.000° | 1.029° | 1.093° | 1.041° | 0.030–0.036 | 247–288 |
/// | 5 | 1.013° | 1.034° | 1.125° | 1.057° | 0.034–0.035 | 300–355 |
/// | 10 | 1.160° | 1.100° | 1.174° | 1.145° | 0.037–0.039 | 370–405 |
///
/// At seeds 7, 42 and 100, 1 against 1.5: 1.093°, 1.050°, 1.150° against 0.970°, 1.012°,
/// 1.261°; with `max_depth = 2.0`, over all six seeds, a mean of 1.323° against 1.285°.
/// So 1.5 is 2–3 % better on average, about the spread between seeds. 2 is better still
/// on the 30×30 tile, but raises the 300×300 tile's valleys per edge to 0.134, 15 % above
/// the 30×30 spiral's 0.116, outside issue 14's 10 % (`glint bench scale`; 1.5: −8.0 %).
pub const DEFAULT_W_WALL: f64 = 1.5;

impl ArrangementDef {
    /// Annealing weights: glint's defaults where the file sets nothing.
    pub fn weights(&self) -> arrange::Weights {
        let mut w = arrange::Weights::default();
        if let Some(v) = self.w_v {
            w.w_v = v;
        }
        w
    }

    /// The weights with the tool term of `tool` on facets of `facet_size_mm` (issue 12).
    pub fn tool_aware_weights(&self, tool: &Tool, facet_size_mm: f64) -> arrange::Weights {
        arrange::Weights {
            tool: Some(arrange::ToolTerm {
                weight: self.w_tool.unwrap_or(DEFAULT_W_TOOL),
                wall_weight: self.w_wall.unwrap_or(DEFAULT_W_WALL),
                section: arrange::ToolSection::of(tool, facet_size_mm),
            }),
            ..self.weights()
        }
    }

    /// The schedule for [`Self::tool_aware_weights`]: its temperatures probed with the same
    /// tool on the facets they were tuned on (`arrange::Schedule::temperature_tool`).
    pub fn tool_aware_schedule(&self, tool: &Tool) -> arrange::Schedule {
        let tuned = self.tool_aware_weights(tool, arrange::TEMPERATURE_FACET_MM);
        arrange::Schedule {
            temperature_tool: tuned.tool,
            ..self.schedule()
        }
    }

    /// Annealing schedule: glint's defaults where the file sets nothing. The drift check
    /// costs milliseconds and puts a measured figure in report.json, so it is always on.
    pub fn schedule(&self) -> arrange::Schedule {
        let mut s = arrange::Schedule {
            check_drift: true,
            ..Default::default()
        };
        if let Some(v) = self.sweeps {
            s.sweeps = v;
        }
        if let Some(v) = self.t_start {
            s.t_start = v;
        }
        if let Some(v) = self.t_end {
            s.t_end = v;
        }
        if let Some(v) = self.restarts {
            s.restarts = v;
        }
        if let Some(v) = self.polish {
            s.polish = v;
        }
        if let Some(v) = self.neighbour_bias {
            s.neighbour_bias = v;
        }
        s
    }
}

impl ToolDef {
    /// The tool in millimetres (`mm` per project unit).
    pub fn to_tool(&self, mm: f64) -> Tool {
        match *self {
            ToolDef::Cone {
                included_angle_deg,
                tip_diameter,
                flute_length,
                diameter,
            } => {
                let half = (included_angle_deg / 2.0).to_radians();
                let r = diameter
                    .map(|d| d * mm / 2.0)
                    .unwrap_or(tip_diameter * mm / 2.0 + flute_length * mm * half.tan());
                Tool {
                    shape: ToolShape::Cone {
                        included_angle_deg,
                        tip_diameter_mm: tip_diameter * mm,
                    },
                    flute_length_mm: flute_length * mm,
                    max_radius_mm: r,
                }
            }
            ToolDef::Ball {
                diameter,
                flute_length,
            } => Tool {
                shape: ToolShape::Ball {
                    diameter_mm: diameter * mm,
                },
                flute_length_mm: flute_length * mm,
                max_radius_mm: diameter * mm / 2.0,
            },
            ToolDef::Flat {
                diameter,
                flute_length,
            } => Tool {
                shape: ToolShape::Flat {
                    diameter_mm: diameter * mm,
                },
                flute_length_mm: flute_length * mm,
                max_radius_mm: diameter * mm / 2.0,
            },
        }
    }
}

impl RoughingDef {
    /// Roughing in millimetres (`mm` per project unit).
    pub fn to_roughing(&self, mm: f64) -> machining::Roughing {
        machining::Roughing {
            stepdown_mm: self.stepdown * mm,
            stock_to_leave_mm: self.stock_to_leave * mm,
            stepover_mm: self.stepover * mm,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each file word maps to the core variant of the same name (the two are matched by
    /// their Debug names, which is what a hand-written mapping could get wrong).
    #[test]
    fn enum_conversions_keep_the_variant() {
        fn same<A: std::fmt::Debug, B: std::fmt::Debug>(pairs: &[(A, B)]) {
            for (a, b) in pairs {
                assert_eq!(format!("{a:?}"), format!("{b:?}"));
            }
        }
        let d = [DialectDef::Linuxcnc, DialectDef::Grbl, DialectDef::Mach3];
        same(&d.map(|x| (x, machining::Dialect::from(x))));
        let p = [PassesDef::X, PassesDef::Y, PassesDef::Both];
        same(&p.map(|x| (x, machining::PassSet::from(x))));
        let dir = [DirectionDef::ZigZag, DirectionDef::OneWay];
        same(&dir.map(|x| (x, machining::Direction::from(x))));
        let m = [MillingDef::Climb, MillingDef::Conventional];
        same(&m.map(|x| (x, machining::Milling::from(x))));
        let u = [Units::Mm, Units::Inch];
        same(&u.map(|x| (x, machining::GcodeUnits::from(x))));
        let i = [
            IntegrateMethodDef::LeastSquares,
            IntegrateMethodDef::Poisson,
            IntegrateMethodDef::L1,
        ];
        same(&i.map(|x| (x, integrate::IntegrateMethod::from(x))));
        let s = [
            SampleMethodDef::Ccvt,
            SampleMethodDef::Importance,
            SampleMethodDef::Lloyd,
        ];
        same(&s.map(|x| (x, sample::SampleMethod::from(x))));
    }

    /// Defaults of the file and of the core agree: an omitted setting means the core's
    /// default.
    #[test]
    fn file_defaults_are_the_core_defaults() {
        assert_eq!(
            integrate::IntegrateMethod::from(IntegrateMethodDef::default()),
            integrate::IntegrateMethod::default()
        );
        assert_eq!(
            sample::SampleMethod::from(SampleMethodDef::default()),
            sample::SampleMethod::default()
        );
        assert_eq!(
            machining::PassSet::from(PassesDef::default()),
            machining::PassSet::default()
        );
        assert_eq!(
            deconvolve::DeconvParams::from(&DeconvolutionDef::default()),
            deconvolve::DeconvParams::default()
        );
        let a = ArrangementDef::default();
        assert_eq!(a.weights(), arrange::Weights::default());
        // The tool-aware schedule probes its temperatures with the tool on 1.016 mm facets:
        // the energy's own tool there, the same tool at 4× the tip width on 0.254 mm.
        let tool = crate::machining::bench::spiral_tool();
        let probe = a.tool_aware_schedule(&tool).temperature_tool;
        assert_eq!(probe, a.tool_aware_weights(&tool, 1.016).tool);
        assert_ne!(probe, a.tool_aware_weights(&tool, 0.254).tool);
        let s = a.schedule();
        assert_eq!(
            arrange::Schedule {
                check_drift: false,
                ..s
            },
            arrange::Schedule::default()
        );
    }

    #[test]
    fn a_cone_without_a_diameter_is_as_wide_as_its_flutes() {
        let t = ToolDef::Cone {
            included_angle_deg: 90.0,
            tip_diameter: 0.0,
            flute_length: 0.5,
            diameter: None,
        }
        .to_tool(25.4);
        assert!((t.max_radius_mm - 12.7).abs() < 1e-9, "{}", t.max_radius_mm);
        assert!((t.flute_length_mm - 12.7).abs() < 1e-12);
    }
}
