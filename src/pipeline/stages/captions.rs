//! The titles and captions of the report's figures. A caption states the figures of the
//! stage it shows; `{range}` is replaced by the image's colour-bar range.

use crate::design::{arrange, deconvolve, integrate, sample, target};
use crate::verify::{fidelity::Fidelity, raytrace::SimResult};

/// A figure's file, title and caption.
pub struct Caption {
    pub file: String,
    pub title: String,
    pub text: String,
}

fn caption(file: &str, title: &str, text: String) -> Caption {
    Caption {
        file: file.to_string(),
        title: title.to_string(),
        text,
    }
}

pub fn target(t: &target::TargetGrid) -> Caption {
    caption(
        "target.png",
        "Target",
        format!(
            "Desired aggregate half-angle distribution on the parabolic map of reflected directions; circles every 10° of reflection angle. {:.2} % of the mass lay beyond the slope limit and was clipped.",
            t.clipped_fraction * 100.0
        ),
    )
}

pub fn mfd(d: &deconvolve::Deconvolved) -> Caption {
    caption(
        "mfd.png",
        "Deconvolved microfacet distribution",
        format!(
            "After Lucy–Richardson with the base lobe ({} iterations{}); residual L1 {:.4}.",
            d.iterations_run,
            if d.identity {
                ", identity: lobe narrower than a cell"
            } else {
                ""
            },
            d.residual_l1
        ),
    )
}

pub fn samples(s: &sample::SampleOutput) -> Caption {
    caption(
        "samples.png",
        "Samples over the recentred MFD",
        format!(
            "{} slope samples (dots); mean-slope correction ({:.2e}, {:.2e}); sliced W1 to the MFD {:.5} (slope units).",
            s.samples.slopes.len(),
            s.mean_correction[0],
            s.mean_correction[1],
            s.w1_to_mfd
        ),
    )
}

pub fn arrangement(e: &arrange::Energies) -> Caption {
    caption(
        "arrangement.png",
        "Annealed arrangement",
        format!(
            "Slope per facet as colour (hue = direction, brightness = magnitude). C {:.4}, I {:.3e}, valleys {}.",
            e.c, e.i, e.v_count
        ),
    )
}

pub fn random_arrangement(e: &arrange::Energies) -> Caption {
    caption(
        "random-arrangement.png",
        "Random arrangement (reference)",
        format!("The same samples in random order: valleys {}.", e.v_count),
    )
}

pub fn heights(m: &integrate::SurfaceMetrics) -> Caption {
    caption(
        "heights.png",
        "Designed height field",
        format!(
            "Shaded relief, colour = height (colour bar {{range}} mm); A_v {:.4}, max step {:.4} mm, depth {:.4} mm.",
            m.a_v, m.max_step_mm, m.depth_mm
        ),
    )
}

pub fn milled() -> Caption {
    caption(
        "milled.png",
        "As-milled height field",
        "The lower envelope of the swept tool over the toolpath (colour bar {range} mm): flat strips where the tip cannot enter valleys.".to_string(),
    )
}

pub fn energy(a: &arrange::Annealed) -> Caption {
    caption(
        "energy.svg",
        "Annealing energy",
        format!(
            "E (solid, left log axis) and the schedule's temperature T (dashed, right log axis) against proposals: {} proposals, {} accepted.",
            a.proposals, a.accepted
        ),
    )
}

/// `which` is "designed" or "milled".
pub fn simulated(which: &str, r: &SimResult, f: &Fidelity) -> Caption {
    caption(
        &format!("sim-{which}.png"),
        &format!("Simulated reflection, {which} surface"),
        format!(
            "{} rays, up to {} bounces; exact W1 to the reference {:.3}° (sliced {:.3}°), L1 {:.3} (noise floor {}), central highlight {:.4} ({:+.4} over the reference), {:.2} % left the grid.",
            r.rays,
            r.bounce_counts.len().saturating_sub(2),
            f.w1_exact_deg,
            f.w1_deg,
            f.l1,
            f.l1_noise_floor
                .map_or("n/a".to_string(), |x| format!("{x:.3}")),
            f.central_energy,
            f.central_excess,
            100.0 * f.outside_fraction
        ),
    )
}

pub fn difference(which: &str) -> Caption {
    caption(
        &format!("diff-{which}.png"),
        &format!("Simulated minus target, {which} surface"),
        "Signed difference of the normalised distributions (red: too much light, blue: too little).".to_string(),
    )
}

pub fn wall(which: &str) -> Caption {
    caption(
        &format!("wall-{which}.png"),
        &format!("Wall image, {which} surface"),
        "The reflection on a wall parallel to the sample (paper Fig. 5–6).".to_string(),
    )
}
