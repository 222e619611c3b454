//! Batch work over many runs or recorded ones: `rig sweep-delay` ([`sweep`]), the
//! robustness matrix of `rig sweep` ([`matrix`]: sweep files, cells, their in-process
//! runs on every core, results, shards and their merge) and its figures ([`heatmap`],
//! from plain data), replay of recordings through the controller ([`replay`]), the
//! paper's figures ([`report`]), and the progress line of a long batch ([`progress`]).

pub mod heatmap;
pub mod matrix;
pub mod progress;
pub mod replay;
pub mod report;
pub mod sweep;
