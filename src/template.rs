//! The project `glint init` writes.

/// A small, complete project: one 12×12 tile of an analytic ring highlight.
pub fn project(name: &str) -> String {
    TEMPLATE.replace("{name}", name)
}

const TEMPLATE: &str = r#"# A glint project. Build it with `glint build {name}.toml`; see `glint --help`.
# Lengths are in the project's units; feeds in units per minute.

[project]
name = "{name}"
units = "mm"

[materials.aluminium]
lobe_width_deg = 0.24      # σ of the half vector (paper §4: 0.02 rad FWHM of the reflected spot)

[targets.ring]
kind = "ring"              # also: image, gaussian, star, spiral, measured
radius_deg = 15.0          # reflection angle of the ring
width_deg = 2.0

[machine]
dialect = "linuxcnc"       # linuxcnc | grbl | mach3
envelope = [200.0, 150.0, 100.0]
feed = 300.0
max_feed = 3000.0
stock = { thickness = 6.0 }
step_along = 0.05
step_across = 0.05
tool = "vbit"

[tools.vbit]
kind = "cone"
included_angle_deg = 38.0
tip_diameter = 0.1
flute_length = 6.0

[defaults]
material = "aluminium"
facet_size = 1.0

[[tile]]
name = "ring"
target = "ring"
facets = [12, 12]
seed = 1
"#;
