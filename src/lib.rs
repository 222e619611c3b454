//! The `rig` launcher's library, in rooms:
//!
//! * [`cli`] and [`commands`]: the command line and what each command does;
//! * [`launch`]: one launch description for every multi-process run (the controller
//!   against plant-sim or against can-bridge and drives), with [`procs`] (binaries,
//!   ports, children and their logs) and [`observer`] (the launcher's Zenoh session);
//! * [`run`]: the same scenario in one process, the cores stepped directly;
//! * [`sample`]: the one ingest path, a message decoded once for the [`trace`]
//!   recorder and the MCAP writer ([`record`]), which also feeds the Foxglove live
//!   view ([`live`]);
//! * [`run_dir`]: the run directory (run.mcap, trace.csv, summary.json, [`summary`]);
//! * [`verdict`]: how a run ended (tracked, diverged, incomplete) and the exit status;
//! * [`sweep`]: `rig sweep-delay`, tracking against actuation delay;
//! * [`matrix`] and [`heatmap`]: `rig sweep`, the robustness matrix on every core;
//! * [`replay`] and [`report`]: reading recorded runs back.

pub mod cli;
pub mod commands;
pub mod controller_proc;
pub mod float_text;
pub mod heatmap;
pub mod judge;
pub mod launch;
pub mod live;
pub mod matrix;
pub mod observer;
pub mod procs;
pub mod progress;
pub mod record;
pub mod replay;
pub mod report;
pub mod run;
pub mod run_dir;
pub mod sample;
pub mod signals;
pub mod summary;
pub mod sweep;
pub mod trace;
pub mod verdict;
