//! What a `[targets.NAME]` table in the project file says: the desired highlight.
//!
//! Angles of analytic shapes are *reflection* angles under light from straight above,
//! laid out on the azimuthal-equidistant "angle plane": a point (a_x, a_y) in degrees is
//! the reflected direction with polar angle θ_r = |a| and azimuth atan2(a_y, a_x). A mirror
//! facet sends vertical light there when its slopes are
//! (p, q) = −tan(θ_r / 2)·(cos φ, sin φ) (DESIGN.md §1).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// How the pixels of a painted target image map to directions (paper §3.2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Mapping {
    /// Parabolic map of half vectors (the paper's): the unit disk covers the hemisphere of
    /// reflected directions.
    #[default]
    ParabolicHalf,
    /// Parabolic map of reflected directions.
    ParabolicReflect,
    /// Pixels are mirror-facet slopes directly: pixel (u, v) ↔ (p, q) = −(u, v)·extent.
    Slope,
    /// A picture of a sphere of the finished material with the light at the camera
    /// (orthographic); pixel radius ρ = sin θ_h. Unlike the parabolic maps, a spot at +u
    /// means facets tilted toward −u (the sphere's own normal is already tilted to +u).
    /// Pixel values are the picture's brightness: the facet density is value × cos θ_h.
    LitSphere,
}

/// What to do with target mass the tool cannot cut (beyond the slope limit).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum BeyondLimit {
    /// Drop it, renormalise and report the lost fraction.
    #[default]
    Clip,
    /// Refuse the target.
    Error,
}

/// The desired highlight of one target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum TargetSpec {
    /// A grayscale PNG (8 or 16 bit; colour is converted to luminance) painted on a mapping.
    Image {
        /// Path of the PNG, relative to the project file.
        path: String,
        #[serde(default)]
        mapping: Mapping,
        /// Reflection angle (degrees) at the middle of the image's right edge: the image's
        /// half-width. For `slope` it is the reflection angle of the extent slope.
        #[serde(default = "default_image_extent")]
        #[schemars(range(min = 1.0, max = 180.0))]
        extent_deg: f64,
        /// Use 1 − value (for images painted dark-on-light).
        #[serde(default)]
        invert: bool,
    },
    /// A Gaussian highlight; anisotropic when `sigma_y_deg` is given.
    Gaussian {
        #[schemars(range(min = 0.01, max = 90.0))]
        sigma_deg: f64,
        #[serde(default)]
        #[schemars(range(min = 0.01, max = 90.0))]
        sigma_y_deg: Option<f64>,
        /// Rotation of the x axis of the ellipse, degrees counter-clockwise.
        #[serde(default)]
        #[schemars(range(min = -360.0, max = 360.0))]
        rotation_deg: f64,
        /// Centre on the angle plane, degrees.
        #[serde(default)]
        center_deg: [f64; 2],
    },
    /// A ring of reflection angle `radius_deg`, Gaussian cross-section `width_deg`.
    Ring {
        #[schemars(range(min = 0.0, max = 90.0))]
        radius_deg: f64,
        #[schemars(range(min = 0.01, max = 45.0))]
        width_deg: f64,
    },
    /// An n-point star: `points` spokes from the centre out to `radius_deg`, each a line
    /// with Gaussian cross-section `width_deg`.
    Star {
        #[schemars(range(min = 2, max = 64))]
        points: u32,
        #[schemars(range(min = 0.1, max = 90.0))]
        radius_deg: f64,
        #[schemars(range(min = 0.01, max = 45.0))]
        width_deg: f64,
        #[serde(default)]
        #[schemars(range(min = -360.0, max = 360.0))]
        rotation_deg: f64,
    },
    /// An Archimedean spiral from `inner_radius_deg` to `radius_deg` over `turns` turns,
    /// uniform along its length, with Gaussian cross-section `width_deg`.
    Spiral {
        #[schemars(range(min = 0.1, max = 10.0))]
        turns: f64,
        #[schemars(range(min = 0.1, max = 90.0))]
        radius_deg: f64,
        #[serde(default)]
        #[schemars(range(min = 0.0, max = 90.0))]
        inner_radius_deg: f64,
        #[schemars(range(min = 0.01, max = 45.0))]
        width_deg: f64,
    },
    /// A measured isotropic or anisotropic BRDF in MERL `.binary` format; the specular part
    /// of the half-angle slice near θ_d = 0 is the target (the diffuse floor, the median
    /// over θ_h ≥ 45°, and the tail below 1e-3 of the peak are dropped; report.json
    /// `target.measured` says how much).
    Measured {
        /// Path of the `.binary` file, relative to the project file.
        path: String,
        /// Average the slices θ_d ∈ [0, theta_d_max_deg].
        #[serde(default = "default_theta_d")]
        #[schemars(range(min = 0.5, max = 30.0))]
        theta_d_max_deg: f64,
    },
}

fn default_image_extent() -> f64 {
    60.0
}

fn default_theta_d() -> f64 {
    3.0
}

impl TargetSpec {
    /// The file this target reads, if any (its bytes are part of the stage key).
    pub fn file(&self) -> Option<&str> {
        match self {
            TargetSpec::Image { path, .. } | TargetSpec::Measured { path, .. } => Some(path),
            _ => None,
        }
    }
}
