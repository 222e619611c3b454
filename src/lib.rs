//! The `rig` launcher's library, in three rooms and the command line:
//!
//! * [`cli`] and [`commands`]: the command line and what each command does;
//! * [`run`]: running a run. One launch description for every multi-process run
//!   ([`run::launch`]: the controller against plant-sim or against can-bridge and
//!   drives) with its processes, observer session, judgment, trace, verdict, summary
//!   and run directory; and the same scenario in one process ([`run::in_process`]);
//! * [`record`]: recording it. The one ingest path ([`record::sample`]: a message
//!   decoded once for the trace recorder and the MCAP writer), the MCAP writer, and the
//!   Foxglove live view it feeds ([`record::live`]);
//! * [`batch`]: batch work. `rig sweep-delay`, `rig sweep` (the robustness matrix and
//!   its heatmaps), `rig replay` and `rig report`.
//!
//! The rooms import down, never in a circle: `commands` uses all three; `batch` runs
//! scenarios through `run` and reads recordings through `record`; `run` records
//! through `record`; `record` uses none of them.

pub mod batch;
pub mod cli;
pub mod commands;
pub mod record;
pub mod run;
