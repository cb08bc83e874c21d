//! Loading a project file: parse, validate, resolve.
//!
//! The order matters for the quality of messages:
//! 1. TOML syntax (toml_edit keeps spans);
//! 2. validation against the JSON Schema generated from [`model`] — unknown keys, wrong
//!    types and out-of-range numbers, each with its key path;
//! 3. typed deserialisation (serde);
//! 4. cross-references and rules a schema cannot say (a tile's target must exist, …).
//!
//! Each failure becomes a [`Diagnostic`] naming file, line, column and key.

mod convert;
pub mod diagnostics;
pub mod files;
pub mod model;
pub mod panel;
pub mod schema;
mod validate;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

pub use diagnostics::{Diagnostic, KeyPath};
use model::*;

use crate::design::target_spec::TargetSpec;

/// Largest number of raster points (tool positions per pass) a tile may need.
pub const MAX_RASTER_POINTS: f64 = 5.0e8;

/// A project file that failed to load: one or more diagnostics.
#[derive(Debug, thiserror::Error)]
#[error("{}", render(.0))]
pub struct ProjectError(pub Vec<Diagnostic>);

fn render(d: &[Diagnostic]) -> String {
    d.iter().map(|d| d.to_string()).collect::<Vec<_>>().join("")
}

/// A value together with the project-file key it came from.
///
/// It serialises as the one-entry map `{key: value}`, so a stage's parameters — a struct of
/// `#[serde(flatten)]` `Sourced` fields — serialise to `{project key: value, …}`: the form
/// the cache key hashes and `--explain` compares ("machine.feed: 9 → 12").
#[derive(Clone, Debug, PartialEq)]
pub struct Sourced<T> {
    pub value: T,
    pub key: String,
}

impl<T> Sourced<T> {
    pub fn new(key: impl Into<String>, value: T) -> Self {
        Sourced {
            value,
            key: key.into(),
        }
    }
}

impl<T> std::ops::Deref for Sourced<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.value
    }
}

impl<T: serde::Serialize> serde::Serialize for Sourced<T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(1))?;
        m.serialize_entry(&self.key, &self.value)?;
        m.end()
    }
}

/// One tile with every setting resolved (defaults applied, lengths in mm).
#[derive(Clone, Debug)]
pub struct Tile {
    pub index: usize,
    pub name: String,
    pub target_name: String,
    /// Where the tile names its target (`tile[i].target` or `defaults.target`).
    pub target_key: String,
    pub target: TargetSpec,
    /// Absolute path of the target's image / measured file, if it has one.
    pub target_file: Option<PathBuf>,
    pub material_name: String,
    pub material: MaterialDef,
    pub facets: Sourced<[usize; 2]>,
    pub facet_size_mm: Sourced<f64>,
    pub seed: Sourced<u64>,
    pub sampling_method: Sourced<SampleMethodDef>,
    pub sampling_iterations: Sourced<Option<u32>>,
    pub arrangement: Sourced<ArrangementDef>,
    pub repeat: Sourced<[usize; 2]>,
    pub preview_tiling: Sourced<[usize; 2]>,
}

/// A loaded, validated project.
#[derive(Clone, Debug)]
pub struct Project {
    /// The project file as given.
    pub path: PathBuf,
    /// Folder of the project file: relative paths in it resolve from here.
    pub dir: PathBuf,
    pub source: String,
    pub file: ProjectFile,
    pub tiles: Vec<Tile>,
    /// Millimetres per project unit.
    pub mm: f64,
    /// The machine's tool, looked up in `[tools]` when `machine.tool` names one.
    pub tool: Sourced<ToolDef>,
    /// `[panel]`, resolved: where each tile is milled on the one stock.
    pub panel: Option<panel::Panel>,
}

impl Project {
    /// The settings that produced tile `index` — its `[[tile]]`, target, material and the
    /// machine — as canonical TOML (no comments or layout, so editing those changes nothing).
    pub fn tile_excerpt(&self, index: usize) -> String {
        let Some(tile) = self.tiles.iter().find(|t| t.index == index) else {
            return String::new();
        };
        #[derive(serde::Serialize)]
        struct Excerpt<'a> {
            tile: [&'a TileSettings; 1],
            targets: BTreeMap<&'a str, &'a TargetSpec>,
            materials: BTreeMap<&'a str, &'a MaterialDef>,
            machine: &'a MachineSection,
        }
        let e = Excerpt {
            tile: [&self.file.tile[index]],
            targets: [(tile.target_name.as_str(), &tile.target)].into(),
            materials: [(tile.material_name.as_str(), &tile.material)].into(),
            machine: &self.file.machine,
        };
        toml::to_string(&e).unwrap_or_default()
    }

    /// A diagnostic at the project key `key` (dotted, as [`Sourced`] names it), for a
    /// setting the build found it cannot meet.
    pub fn diagnostic_at(&self, key: &str, message: String) -> Diagnostic {
        let path = KeyPath::parse(key);
        let span = toml_edit::ImDocument::parse(self.source.clone())
            .ok()
            .and_then(|doc| diagnostics::span_of(&doc, &path, None));
        Diagnostic::at(self.path.clone(), &self.source, span, path, message)
    }

    /// Every file the project reads besides itself (target images, measured data).
    pub fn referenced_files(&self) -> Vec<PathBuf> {
        let set: BTreeSet<PathBuf> = self
            .tiles
            .iter()
            .filter_map(|t| t.target_file.clone())
            .collect();
        set.into_iter().collect()
    }
}

/// Read and load a project file.
pub fn load(path: &Path) -> Result<Project, ProjectError> {
    let source = std::fs::read_to_string(path).map_err(|e| {
        ProjectError(vec![Diagnostic::at(
            path.to_path_buf(),
            "",
            None,
            KeyPath::root(),
            format!("cannot read the project file: {e}"),
        )])
    })?;
    load_str(path, source)
}

/// Load a project from its text; `path` names it in diagnostics and anchors relative paths.
pub fn load_str(path: &Path, source: String) -> Result<Project, ProjectError> {
    let file = path.to_path_buf();
    let diag =
        |span, key: KeyPath, msg: String| Diagnostic::at(file.clone(), &source, span, key, msg);

    // 1. Syntax.
    let doc = match toml_edit::ImDocument::parse(source.clone()) {
        Ok(d) => d,
        Err(e) => {
            let msg = e.message().trim().to_string();
            return Err(ProjectError(vec![diag(
                e.span(),
                KeyPath::root(),
                format!("TOML syntax error: {msg}"),
            )]));
        }
    };

    // 2a. Numbers a schema cannot check: NaN and ±inf (see `validate`).
    let non_finite = validate::non_finite_floats(&doc);
    if !non_finite.is_empty() {
        return Err(ProjectError(
            non_finite
                .into_iter()
                .map(|(key, span)| {
                    diag(span, key, "the number is not finite".into()).with_help(
                        "every number must be finite: `nan`, `inf` and `-inf` are not allowed",
                    )
                })
                .collect(),
        ));
    }

    // 2b. Schema: unknown keys, types, ranges.
    let value: toml::Value = match toml::from_str(&source) {
        Ok(v) => v,
        Err(e) => {
            return Err(ProjectError(vec![diag(
                e.span(),
                KeyPath::root(),
                e.message().to_string(),
            )]))
        }
    };
    let json = serde_json::to_value(&value).unwrap_or(serde_json::Value::Null);
    let problems = schema::validate(&json);
    if !problems.is_empty() {
        let diags = problems
            .into_iter()
            .map(|p| {
                let key = KeyPath::from_pointer(&p.pointer);
                let span = diagnostics::span_of(&doc, &key, p.unknown_key.as_deref());
                let key = match &p.unknown_key {
                    Some(k) => key.child(k),
                    None => key,
                };
                let d = diag(span, key, p.message);
                match p.help {
                    Some(h) => d.with_help(h),
                    None => d,
                }
            })
            .collect();
        return Err(ProjectError(diags));
    }

    // 3. Typed.
    let pf: ProjectFile = match toml::from_str(&source) {
        Ok(pf) => pf,
        Err(e) => {
            // An integer that does not fit its type (`facets = [5000000000, 3]`) passes
            // the schema's type check; name the key whose value holds the error's span.
            let key = e
                .span()
                .map(|s| validate::key_at(&doc, s.start))
                .unwrap_or_else(KeyPath::root);
            return Err(ProjectError(vec![diag(
                e.span(),
                key,
                e.message().trim().to_string(),
            )]));
        }
    };

    // 4. Cross-references and resolution.
    let dir = path
        .parent()
        .map(|p| {
            if p.as_os_str().is_empty() {
                Path::new(".")
            } else {
                p
            }
        })
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let mut errs = Vec::new();
    let at = |key: &str| {
        let k = KeyPath::parse(key);
        let span = diagnostics::span_of(&doc, &k, None);
        (span, k)
    };
    let mm = pf.project.units.mm();

    if pf.defaults.name.is_some() {
        let (s, k) = at("defaults.name");
        errs.push(diag(s, k, "`[defaults]` cannot set a tile name".into()));
    }
    let tool = match &pf.machine.tool {
        ToolRef::Named(n) => match pf.tools.get(n) {
            Some(t) => Some(Sourced::new(format!("tools.{n}"), t.clone())),
            None => {
                let (s, k) = at("machine.tool");
                errs.push(
                    diag(s, k, format!("no tool named `{n}` in `[tools]`"))
                        .with_help(known("tools", pf.tools.keys())),
                );
                None
            }
        },
        ToolRef::Inline(t) => Some(Sourced::new("machine.tool", t.clone())),
    };
    for (i, v) in pf.machine.envelope.iter().enumerate() {
        if !(*v > 0.0 && *v <= 100_000.0) {
            let (s, k) = at(&format!("machine.envelope[{i}]"));
            errs.push(
                diag(s, k, format!("envelope size {v} is out of range"))
                    .with_help("each of x, y, z travel must be > 0 (and at most 100000)"),
            );
        }
    }

    if let Some(o) = &pf.project.output {
        if let Err(e) = files::check_write_folder("output", &dir.join(o), &dir) {
            let (s, k) = at("project.output");
            errs.push(diag(s, k, e.to_string()).with_help(
                "the output folder is replaced on every build and deleted by `glint clean`",
            ));
        }
    }

    let mut tiles = Vec::new();
    let mut names = BTreeSet::new();
    // Target files checked so far (by target name): the resolved path, or None if refused.
    let mut checked_files: BTreeMap<String, Option<PathBuf>> = BTreeMap::new();
    for (index, t) in pf.tile.iter().enumerate() {
        let d = &pf.defaults;
        let tk = |k: &str| format!("tile[{index}].{k}");
        let pick = |own: bool, k: &str| {
            if own {
                tk(k)
            } else {
                format!("defaults.{k}")
            }
        };
        let Some(name) = t.name.clone() else {
            let (s, k) = at(&format!("tile[{index}]"));
            errs.push(diag(
                s,
                k.child("name"),
                "every `[[tile]]` needs a `name`".into(),
            ));
            continue;
        };
        if !names.insert(name.clone()) {
            let (s, k) = at(&tk("name"));
            errs.push(
                diag(s, k, format!("two tiles are named `{name}`"))
                    .with_help("tile names must be unique"),
            );
        }
        let target_name = t.target.clone().or(d.target.clone());
        let Some(target_name) = target_name else {
            let (s, k) = at(&format!("tile[{index}]"));
            errs.push(
                diag(
                    s,
                    k.child("target"),
                    format!("tile `{name}` has no `target`"),
                )
                .with_help(known("targets", pf.targets.keys())),
            );
            continue;
        };
        let target_key = pick(t.target.is_some(), "target");
        let Some(target) = pf.targets.get(&target_name).cloned() else {
            let (s, k) = at(&target_key);
            errs.push(
                diag(s, k, format!("no target named `{target_name}`"))
                    .with_help(known("targets", pf.targets.keys())),
            );
            continue;
        };
        let target_file = match (target.file(), checked_files.get(&target_name)) {
            (None, _) => None,
            (Some(_), Some(resolved)) => resolved.clone(),
            (Some(rel), None) => {
                let resolved = match check_target_file(&dir, rel, &target) {
                    Ok(p) => Some(p),
                    Err(problem) => {
                        let (s, k) = at(&format!("targets.{target_name}.path"));
                        errs.push(
                            diag(s, k, format!("target `{target_name}`: {problem}")).with_help(
                                "paths are relative to the project file and must stay inside its folder",
                            ),
                        );
                        None
                    }
                };
                checked_files.insert(target_name.clone(), resolved.clone());
                if resolved.is_none() {
                    continue;
                }
                resolved
            }
        };
        let material_name = t
            .material
            .clone()
            .or(d.material.clone())
            .unwrap_or_else(|| "aluminium".to_string());
        let material = match pf.materials.get(&material_name) {
            Some(m) => m.clone(),
            None if material_name == "aluminium" => MaterialDef::default(),
            None => {
                let (s, k) = at(&pick(t.material.is_some(), "material"));
                errs.push(
                    diag(s, k, format!("no material named `{material_name}`"))
                        .with_help(known("materials", pf.materials.keys())),
                );
                continue;
            }
        };
        let facets_own = t.facets.is_some();
        let facets = t.facets.or(d.facets).unwrap_or([30, 30]);
        let facets_key = pick(facets_own, "facets");
        for (i, f) in facets.iter().enumerate() {
            if !(2..=1000).contains(f) {
                let (s, k) = at(&format!("{facets_key}[{i}]"));
                errs.push(
                    diag(s, k, format!("{f} facets is out of range"))
                        .with_help("facets = [w, h] with 2 ≤ w, h ≤ 1000"),
                );
            }
        }
        let facet_size = match (t.facet_size.or(d.facet_size), t.tile_size.or(d.tile_size)) {
            (Some(_), Some(_)) => {
                let (s, k) = at(&pick(t.tile_size.is_some(), "tile_size"));
                errs.push(diag(
                    s,
                    k,
                    "give `facet_size` or `tile_size`, not both".into(),
                ));
                continue;
            }
            (Some(f), None) => Sourced {
                value: f * mm,
                key: pick(t.facet_size.is_some(), "facet_size"),
            },
            (None, Some(ts)) => Sourced {
                value: ts * mm / facets[0] as f64,
                key: pick(t.tile_size.is_some(), "tile_size"),
            },
            (None, None) => Sourced {
                value: 1.016,
                key: "(default) facet_size".into(),
            },
        };
        let arr3 = |own: Option<[u32; 2]>,
                    def: Option<[u32; 2]>,
                    k: &str,
                    fallback: [u32; 2],
                    max: u32| {
            let v = own.or(def).unwrap_or(fallback);
            (v, pick(own.is_some(), k), max)
        };
        let mut pairs = Vec::new();
        for (v, key, max) in [
            arr3(t.repeat, d.repeat, "repeat", [1, 1], 100),
            arr3(
                t.preview_tiling,
                d.preview_tiling,
                "preview_tiling",
                [3, 3],
                32,
            ),
        ] {
            for (i, x) in v.iter().enumerate() {
                if !(1..=max).contains(x) {
                    let (s, k) = at(&format!("{key}[{i}]"));
                    errs.push(
                        diag(s, k, format!("{x} is out of range"))
                            .with_help(format!("each count must be between 1 and {max}")),
                    );
                }
            }
            pairs.push(Sourced {
                value: [v[0] as usize, v[1] as usize],
                key,
            });
        }
        let mut arrangement = d.arrangement.clone().unwrap_or_default();
        if let Some(a) = &t.arrangement {
            merge_arrangement(&mut arrangement, a);
        }
        let sampling_own = t.sampling.clone().unwrap_or_default();
        let sampling_def = d.sampling.clone().unwrap_or_default();
        let preview_tiling = pairs.pop().expect("two pairs");
        let repeat = pairs.pop().expect("two pairs");
        tiles.push(Tile {
            index,
            name,
            target_name,
            target_key,
            target,
            target_file,
            material_name,
            material,
            facets: Sourced {
                value: [facets[0] as usize, facets[1] as usize],
                key: facets_key,
            },
            facet_size_mm: facet_size,
            seed: Sourced {
                value: t.seed.or(d.seed).unwrap_or(1),
                key: pick(t.seed.is_some(), "seed"),
            },
            sampling_method: Sourced {
                value: sampling_own
                    .method
                    .or(sampling_def.method)
                    .unwrap_or_default(),
                key: pick(sampling_own.method.is_some(), "sampling.method"),
            },
            sampling_iterations: Sourced {
                value: sampling_own.iterations.or(sampling_def.iterations),
                key: pick(sampling_own.iterations.is_some(), "sampling.iterations"),
            },
            arrangement: Sourced {
                value: arrangement,
                key: pick(t.arrangement.is_some(), "arrangement"),
            },
            repeat,
            preview_tiling,
        });
    }
    // Rasters at the machine step must fit in memory: refuse settings that would need more
    // than MAX_RASTER_POINTS samples per tile (a 300×300-facet tile at 0.001 in is 1.4e8).
    let (sa, sx) = (pf.machine.step_along * mm, pf.machine.step_across * mm);
    for t in &tiles {
        let [w, h] = t.facets.value;
        let [rx, ry] = t.repeat.value;
        let s = t.facet_size_mm.value;
        let points = (w * rx) as f64 * s / sa * ((h * ry) as f64 * s / sx);
        if points > MAX_RASTER_POINTS {
            let (sp, k) = at("machine.step_along");
            errs.push(
                diag(sp, k, format!("tile `{}` would need {points:.3e} tool positions per pass at this step", t.name))
                    .with_help(format!("at most {MAX_RASTER_POINTS:.0e}: use a coarser step, fewer facets or a smaller repeat")),
            );
        }
    }
    let mut panel = None;
    if let (Some(def), true) = (&pf.panel, errs.is_empty()) {
        match panel::resolve(&pf, def, &tiles, mm) {
            Ok(p) => panel = Some(p),
            Err(problems) => {
                for (key, message, help) in problems {
                    let (s, k) = at(&key);
                    errs.push(diag(s, k, message).with_help(help));
                }
            }
        }
    }
    let Some(tool) = tool.filter(|_| errs.is_empty()) else {
        return Err(ProjectError(errs));
    };
    Ok(Project {
        path: path.to_path_buf(),
        dir,
        source,
        file: pf,
        tiles,
        mm,
        tool,
        panel,
    })
}

/// Confine, size-check, read and decode a target's file (see [`files`]).
fn check_target_file(dir: &Path, rel: &str, target: &TargetSpec) -> Result<PathBuf, String> {
    let path = files::confine(dir, rel).map_err(|e| e.to_string())?;
    let bytes = files::read_bounded(&path).map_err(|e| format!("cannot read `{rel}`: {e}"))?;
    crate::design::target::check_file(target, &bytes)
        .map_err(|e| format!("`{rel}` cannot be used: {e}"))?;
    Ok(path)
}

fn merge_arrangement(base: &mut ArrangementDef, over: &ArrangementDef) {
    macro_rules! take {
        ($($f:ident),*) => { $( if over.$f.is_some() { base.$f = over.$f; } )* };
    }
    take!(
        w_v,
        w_tool,
        w_wall,
        sweeps,
        t_start,
        t_end,
        restarts,
        polish,
        neighbour_bias
    );
}

fn known<'a>(what: &str, names: impl Iterator<Item = &'a String>) -> String {
    let list: Vec<_> = names.map(|n| format!("`{n}`")).collect();
    if list.is_empty() {
        format!("the project defines no {what}")
    } else {
        format!("known {what}: {}", list.join(", "))
    }
}

/// The repository root a project belongs to: the nearest ancestor of its folder that holds
/// `.git`, or the project's folder itself. Default `out/` and `cache/` live there
/// (DESIGN.md §4).
pub fn repository_root(project_dir: &Path) -> PathBuf {
    let abs = std::path::absolute(project_dir).unwrap_or_else(|_| project_dir.to_path_buf());
    let mut cur = Some(abs.as_path());
    while let Some(d) = cur {
        if d.join(".git").exists() {
            return d.to_path_buf();
        }
        cur = d.parent();
    }
    abs
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Omitted sections must take the same values as written-out defaults.
    #[test]
    fn omitted_sections_equal_their_serde_defaults() {
        let d: model::DesignSection = toml::from_str("").unwrap();
        assert_eq!(d, model::DesignSection::default());
        let m: model::MaterialDef = toml::from_str("").unwrap();
        assert_eq!(m, model::MaterialDef::default());
        let s: model::SimulationDef = toml::from_str("").unwrap();
        assert_eq!(s, model::SimulationDef::default());
        let c: model::DeconvolutionDef = toml::from_str("").unwrap();
        assert_eq!(c, model::DeconvolutionDef::default());
    }
}
