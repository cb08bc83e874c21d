//! What a tile's stages are built from: the resolved project, one tile, the bytes of the
//! files it references and the version of glint — and the one way from there to a stage's
//! parameters ([`FromTile`]).
//!
//! A stage's parameters are a struct of [`Sourced`] values, each named by the project key
//! it comes from and flattened into one map (`#[serde(flatten)]`): that map is the stage's
//! key and its `--explain` record, and the struct is all its `run` receives. A stage
//! therefore cannot read a setting it does not key.

use std::sync::Arc;

use serde::Serialize;

use crate::engine::{Digest, StageError};
use crate::project::model::{DesignSection, MachineSection, ToolDef, Units};
use crate::project::{Project, Sourced, Tile};

/// The key under which stages whose output prints glint's version key it.
pub const GLINT_VERSION_KEY: &str = "(glint version)";

/// Everything a tile's stages are configured from, resolved once.
pub struct TileContext<'a> {
    pub project: &'a Project,
    pub tile: &'a Tile,
    /// Contents of the target's file, if it has one.
    pub target_file: Option<FileContents>,
    /// The glint version stages print into their outputs (G-code header, glTF generator,
    /// report): [`crate::VERSION`] in a build. Stages read it from here, through their
    /// parameters, so every output that prints it keys it.
    pub glint_version: String,
}

/// The bytes of a referenced file. It serialises as its blake3 digest: the key holds the
/// contents, not the path or the modification time.
#[derive(Clone, Debug)]
pub struct FileContents {
    pub bytes: Arc<Vec<u8>>,
    pub digest: Digest,
}

impl Serialize for FileContents {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.digest.to_hex())
    }
}

/// Stage parameters built from a tile's context.
pub trait FromTile: Sized {
    fn from_tile(cx: &TileContext) -> Self;
}

/// Stages without settings.
impl FromTile for () {
    fn from_tile(_: &TileContext) -> Self {}
}

impl<'a> TileContext<'a> {
    /// Resolve a tile; reads the target's file (the only file a stage reads).
    pub fn new(project: &'a Project, tile: &'a Tile) -> Result<Self, StageError> {
        let target_file = match &tile.target_file {
            Some(path) => {
                let bytes = crate::project::files::read_bounded(path).map_err(|e| {
                    StageError::Failed(format!(
                        "target `{}`: cannot read {}: {e}",
                        tile.target_name,
                        path.display()
                    ))
                })?;
                let digest = blake3::hash(&bytes);
                Some(FileContents {
                    bytes: Arc::new(bytes),
                    digest,
                })
            }
            None => None,
        };
        Ok(TileContext {
            target_file,
            ..Self::settings_only(project, tile)
        })
    }

    /// The tile's settings without its target's file: enough for the parameters of stages
    /// that do not read the target (the panel's program takes the machine's from here).
    pub fn settings_only(project: &'a Project, tile: &'a Tile) -> Self {
        TileContext {
            project,
            tile,
            target_file: None,
            glint_version: crate::VERSION.to_string(),
        }
    }

    pub fn design(&self) -> &DesignSection {
        &self.project.file.design
    }

    pub fn machine(&self) -> &MachineSection {
        &self.project.file.machine
    }

    /// A `[design]` setting.
    pub fn design_key<T: Clone>(
        &self,
        key: &str,
        pick: impl Fn(&DesignSection) -> &T,
    ) -> Sourced<T> {
        Sourced::new(format!("design.{key}"), pick(self.design()).clone())
    }

    /// A `[machine]` setting.
    pub fn machine_key<T: Clone>(
        &self,
        key: &str,
        pick: impl Fn(&MachineSection) -> &T,
    ) -> Sourced<T> {
        Sourced::new(format!("machine.{key}"), pick(self.machine()).clone())
    }

    /// A setting of the tile's material (`materials.<name>.<key>`).
    pub fn material_key<T: Clone>(
        &self,
        key: &str,
        pick: impl Fn(&crate::project::model::MaterialDef) -> &T,
    ) -> Sourced<T> {
        Sourced::new(
            format!("materials.{}.{key}", self.tile.material_name),
            pick(&self.tile.material).clone(),
        )
    }

    /// The project's length unit: every length in the file is in it.
    pub fn units(&self) -> Sourced<Units> {
        Sourced::new("project.units", self.project.file.project.units)
    }

    pub fn tool(&self) -> Sourced<ToolDef> {
        self.project.tool.clone()
    }

    pub fn glint_version(&self) -> Sourced<String> {
        Sourced::new(GLINT_VERSION_KEY, self.glint_version.clone())
    }

    pub fn project_name(&self) -> Sourced<String> {
        Sourced::new("project.name", self.project.file.project.name.clone())
    }

    /// The tile's name, keyed by where it is written.
    pub fn tile_name(&self) -> Sourced<String> {
        Sourced::new(
            format!("tile[{}].name", self.tile.index),
            self.tile.name.clone(),
        )
    }
}

/// The as-milled raster's spacing and the settings it comes from (the `milled` stage's
/// raster, and the ramp width tool-aware integration designs its walls for).
#[derive(Clone, Serialize)]
pub struct MilledRaster {
    #[serde(flatten)]
    pub units: Sourced<Units>,
    /// Raster step; 0 takes the coarser of the machine's two steps.
    #[serde(flatten)]
    pub milled_step: Sourced<f64>,
    #[serde(flatten)]
    pub step_along: Sourced<f64>,
    #[serde(flatten)]
    pub step_across: Sourced<f64>,
}

impl MilledRaster {
    /// The raster step, mm.
    pub fn step_mm(&self) -> f64 {
        let step = if *self.milled_step > 0.0 {
            *self.milled_step
        } else {
            self.step_along.max(*self.step_across)
        };
        step * self.units.mm()
    }
}

impl FromTile for MilledRaster {
    fn from_tile(cx: &TileContext) -> Self {
        MilledRaster {
            units: cx.units(),
            milled_step: cx.design_key("simulation.milled_step", |d| &d.simulation.milled_step),
            step_along: cx.machine_key("step_along", |m| &m.step_along),
            step_across: cx.machine_key("step_across", |m| &m.step_across),
        }
    }
}
