//! The stages that make files for people: the glTF preview and the report's figures.

use serde::Serialize;

use super::captions::{self, Caption};
use super::failed;
use crate::engine::blob::BlobSink;
use crate::engine::{Blob, Stage, StageCtx, StageError};
use crate::inputs;
use crate::pipeline::artifacts::{milled_heights, Files};
use crate::pipeline::context::{FromTile, TileContext};
use crate::pipeline::stages::design::{
    ArrangeStage, DeconvolveStage, IntegrateStage, RecenterStage, ReferenceStage, SampleStage,
    TargetStage,
};
use crate::pipeline::stages::machining::MilledStage;
use crate::pipeline::stages::verify::{SimulateMilledStage, SimulateStage};
use crate::preview::glb::{self, Finish};
use crate::preview::images as im;
use crate::project::Sourced;
use crate::report::figure::{Axis, ColourBar, Ramp, Scale};

/// The glTF preview: the designed tile, tiled, with the as-milled surface beside it.
pub struct PreviewStage;

#[derive(Serialize)]
pub struct PreviewParams {
    #[serde(flatten)]
    pub base_color: Sourced<[f64; 3]>,
    #[serde(flatten)]
    pub roughness: Sourced<f64>,
    #[serde(flatten)]
    pub tiling: Sourced<[usize; 2]>,
    /// Written as the glTF asset's generator.
    #[serde(flatten)]
    pub glint_version: Sourced<String>,
}

impl FromTile for PreviewParams {
    fn from_tile(cx: &TileContext) -> Self {
        PreviewParams {
            base_color: cx.material_key("base_color", |m| &m.base_color),
            roughness: cx.material_key("roughness", |m| &m.roughness),
            tiling: cx.tile.preview_tiling.clone(),
            glint_version: cx.glint_version(),
        }
    }
}

inputs! {
    pub struct PreviewIn { integrate: IntegrateStage, milled: MilledStage }
}

impl Stage for PreviewStage {
    const NAME: &'static str = "preview";
    // 2: the .glb is a blob in the store (issue 14), same bytes.
    const VERSION: u32 = 2;
    type Params = PreviewParams;
    type Inputs<'a> = PreviewIn<'a>;
    type Output = Blob;
    fn run(p: &PreviewParams, i: &PreviewIn, ctx: &StageCtx) -> Result<Self::Output, StageError> {
        let f = &i.integrate.value()?.facets;
        let milled = milled_heights(i.milled)?;
        let finish = Finish {
            base_color: *p.base_color,
            roughness: *p.roughness,
        };
        let opts = glb::GlbOptions {
            tiling: *p.tiling,
            base_thickness_mm: Some(1.0),
            generator: format!("glint {}", *p.glint_version),
        };
        let (glb, ()) =
            ctx.blob(|w| glb::glb_to(f, &finish, Some(milled.view()), &opts, w).map_err(failed))?;
        Ok(glb)
    }
}

/// The report's PNG figures, each with its caption.
pub struct ImagesStage;

inputs! {
    pub struct ImagesIn {
        target: TargetStage,
        deconvolve: DeconvolveStage,
        recenter: RecenterStage,
        sample: SampleStage,
        arrange: ArrangeStage,
        integrate: IntegrateStage,
        milled: MilledStage,
        reference: ReferenceStage,
        simulate: SimulateStage,
        simulate_milled: SimulateMilledStage,
    }
}

/// The figures as they are drawn: each file goes into the store as soon as it is made.
struct Figures<'a> {
    files: Files,
    blobs: &'a BlobSink<'a>,
}

impl Figures<'_> {
    fn add(
        &mut self,
        c: Caption,
        png: Result<im::ScaledPng, crate::preview::PreviewError>,
        numbers: Numbers,
    ) -> Result<(), StageError> {
        let png = png.map_err(failed)?;
        let scale = numbers.scale(png.min, png.max);
        let caption = c
            .text
            .replace("{range}", &format!("{:.3} to {:.3}", png.min, png.max));
        self.files.ranges.insert(c.file.clone(), [png.min, png.max]);
        let blob = self.blobs.bytes(&png.png)?;
        self.files.files.push((c.file.clone(), blob));
        self.files.figures.push(crate::report::Figure {
            file: c.file,
            title: c.title,
            caption,
            scale: Some(scale),
        });
        Ok(())
    }

    /// A figure drawn as SVG text (a plot with its own numbered axes).
    fn add_svg(
        &mut self,
        c: Caption,
        svg: Result<(String, [f64; 2]), crate::preview::PreviewError>,
    ) -> Result<(), StageError> {
        let (svg, range) = svg.map_err(failed)?;
        self.files.ranges.insert(c.file.clone(), range);
        let blob = self.blobs.bytes(svg.as_bytes())?;
        self.files.files.push((c.file.clone(), blob));
        self.files.figures.push(crate::report::Figure {
            file: c.file,
            title: c.title,
            caption: c.text,
            scale: None,
        });
        Ok(())
    }
}

/// How a PNG figure is numbered: its axes, and its colour bar's label and ramp (the bar's
/// range is the one the image was scaled to).
struct Numbers {
    x: Option<Axis>,
    y: Option<Axis>,
    bar: Option<(&'static str, Ramp, bool)>,
}

impl Numbers {
    fn scale(self, min: f64, max: f64) -> Scale {
        let bar = self.bar.map(|(label, ramp, sqrt)| ColourBar {
            label: label.into(),
            min,
            max,
            ramp,
            sqrt,
        });
        Scale {
            x: self.x,
            y: self.y,
            bar,
        }
    }

    /// A distribution on the parabolic map of reflected directions, [−e, e]², v up.
    fn map(extent: f64, bar: (&'static str, Ramp, bool)) -> Numbers {
        let axis = |l: &str| Axis {
            label: l.into(),
            from: -extent,
            to: extent,
        };
        Numbers {
            x: Some(axis(
                "u, parabolic map of the reflected direction (unitless)",
            )),
            y: Some(axis("v (unitless)")),
            bar: Some(bar),
        }
    }

    /// The wall image: the simulate stage's wall covers `[−D, D]²` at the wall distance D
    /// (`SimulateParams::sim_params`), so its axes are x/D and y/D, the tangent of the
    /// reflected direction's angle from the wall's normal, as in paper Fig. 5–6.
    fn wall(bar: (&'static str, Ramp, bool)) -> Numbers {
        let axis = |l: &str| Axis {
            label: l.into(),
            from: -1.0,
            to: 1.0,
        };
        Numbers {
            x: Some(axis("x on the wall / wall distance")),
            y: Some(axis("y / wall distance")),
            bar: Some(bar),
        }
    }

    /// A picture over the tile, x and y in mm from its corner.
    fn tile(w_mm: f64, h_mm: f64, bar: Option<(&'static str, Ramp, bool)>) -> Numbers {
        Numbers {
            x: Some(Axis {
                label: "x (mm)".into(),
                from: 0.0,
                to: w_mm,
            }),
            y: Some(Axis {
                label: "y (mm)".into(),
                from: 0.0,
                to: h_mm,
            }),
            bar,
        }
    }
}

const MASS: (&str, Ramp, bool) = (
    "mass per cell (fraction of the total)",
    Ramp::Inferno,
    false,
);

impl Stage for ImagesStage {
    const NAME: &'static str = "images";
    // 3: the simulation captions quote exact W1, noise floor, excess, outside (issue 11).
    // 4: the energy trace is energy.svg, numbered axes and the temperature (issue 17).
    // 5: the height reliefs lose their unnumbered colour strip; the page numbers their
    // axes in mm and their colour bar, and the wall image's axes (issue 17).
    // 6: the figures are blobs in the store (issue 14), same bytes.
    const VERSION: u32 = 6;
    type Params = ();
    type Inputs<'a> = ImagesIn<'a>;
    type Output = Files;
    fn run(_: &(), i: &ImagesIn, ctx: &StageCtx) -> Result<Self::Output, StageError> {
        let mut out = Figures {
            files: Files::default(),
            blobs: ctx.blobs,
        };
        let target = i.target.value()?;
        let deconv = i.deconvolve.value()?;
        let rec = i.recenter.value()?;
        let samples = i.sample.value()?;
        let arranged = i.arrange.value()?;
        let integrated = i.integrate.value()?;
        let milled_heights = milled_heights(i.milled)?;
        let milled = milled_heights.view();
        let px = 384;
        out.add(
            captions::target(&target),
            im::distribution_png(&target.grid, None, px),
            Numbers::map(target.grid.extent, MASS),
        )?;
        out.add(
            captions::mfd(&deconv),
            im::distribution_png(&deconv.mfd, None, px),
            Numbers::map(deconv.mfd.extent, MASS),
        )?;
        out.add(
            captions::samples(&samples),
            im::distribution_png(&rec.mfd, Some(&samples.samples.slopes), px),
            Numbers::map(rec.mfd.extent, MASS),
        )?;
        let f = &integrated.facets;
        let (tw, th) = (f.w as f64 * f.facet_size_mm, f.h as f64 * f.facet_size_mm);
        // Hue and saturation encode a direction and a size: a wheel, not a bar; the
        // caption says how to read them.
        let slope = None;
        out.add(
            captions::arrangement(&arranged.annealed.energies),
            im::arrangement_png(&arranged.annealed.field, 12),
            Numbers::tile(tw, th, slope),
        )?;
        out.add(
            captions::random_arrangement(&arranged.random_energies),
            im::arrangement_png(&arranged.random, 12),
            Numbers::tile(tw, th, slope),
        )?;
        let height = ("height (mm)", Ramp::Inferno, false);
        out.add(
            captions::heights(&integrated.metrics),
            im::heights_png(&integrated.facets, px),
            Numbers::tile(tw, th, Some(height)),
        )?;
        // The raster spans (n − 1)·d from the tile's corner (as `raster_png` draws it).
        let (mw, mh) = (
            (milled.nx.max(2) - 1) as f64 * milled.dx_mm,
            (milled.ny.max(2) - 1) as f64 * milled.dy_mm,
        );
        out.add(
            captions::milled(),
            im::raster_png(&milled, px),
            Numbers::tile(mw, mh, Some(height)),
        )?;
        out.add_svg(
            captions::energy(&arranged.annealed),
            im::trace_svg(&arranged.annealed.trace, 480.0, 260.0),
        )?;
        let reference = i.reference.value()?;
        for (which, art) in [
            ("designed", i.simulate.value()?),
            ("milled", i.simulate_milled.value()?),
        ] {
            if let (Some(r), Some(f)) = (&art.result, &art.fidelity) {
                out.add(
                    captions::simulated(which, r, f),
                    im::distribution_png(&r.exit, None, px),
                    Numbers::map(r.exit.extent, MASS),
                )?;
                out.add(
                    captions::difference(which),
                    im::difference_png(&r.exit, &reference, px),
                    Numbers::map(
                        r.exit.extent,
                        ("simulated − target mass per cell", Ramp::Diverging, false),
                    ),
                )?;
                out.add(
                    captions::wall(which),
                    im::wall_png(&r.wall, r.wall_pixels),
                    Numbers::wall((
                        "irradiance on the wall (relative; colour ∝ √)",
                        Ramp::Inferno,
                        true,
                    )),
                )?;
            }
        }
        Ok(out.files)
    }
}
