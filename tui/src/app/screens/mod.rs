//! One file per screen (and per piece shared by all of them), as gitui keeps one component per file.
//! Each draws from the [`UiModel`](super::model::UiModel) only; `view.rs` lays them out.

pub mod babble;
pub mod camera;
pub mod common;
pub mod footer;
pub mod header;
pub mod help;
pub mod log;
pub mod replay;
pub mod tactile;
pub mod task;
pub mod train;
