//! The stages of DESIGN.md §2 as [`Stage`](crate::engine::Stage) impls, by group. Each is a
//! unit struct whose associated items say everything the engine and the graph need: name,
//! version, parameters (built from the project by [`FromTile`](super::context::FromTile)),
//! input stages and the one pure function of the core it calls.

mod captions;
pub mod compensate;
pub mod design;
pub mod machining;
pub mod outputs;
pub mod report;
pub mod tool_blind;
pub mod verify;
pub mod w1_to_target;

pub use compensate::*;
pub use design::*;
pub use machining::*;
pub use outputs::*;
pub use report::*;
pub use tool_blind::*;
pub use verify::*;
pub use w1_to_target::*;

use crate::engine::StageError;

fn failed(e: impl std::fmt::Display) -> StageError {
    StageError::Failed(e.to_string())
}
