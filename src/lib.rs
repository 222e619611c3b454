//! The `rig` launcher's library: running a scenario in process or as separate
//! processes over Zenoh ([`run`]), assembling the trace ([`trace`]) and the summary
//! ([`summary`]). The `rig` binary is a thin CLI over it; the integration tests in
//! `tests/` use it directly.

pub mod record;
pub mod replay;
pub mod report;
pub mod run;
pub mod summary;
pub mod trace;
