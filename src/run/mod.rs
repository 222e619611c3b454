//! Running a run: one launch description for every multi-process run ([`launch`], the
//! controller against plant-sim or against can-bridge and drives), with [`procs`]
//! (binaries, ports, children and their logs), [`observer`] (the launcher's Zenoh
//! session) and [`controller_proc`] (which program is the controller); the rig's own
//! judgment of each state ([`judge`]), the trace recorder ([`trace`]), the run's verdict
//! and exit status ([`verdict`]), its summary ([`summary`]) and directory ([`run_dir`]);
//! signals ([`signals`]). This module itself is the same scenario in one process:
//!
//! lockstep, the sans-IO cores of plant-sim and the controller stepped directly, no transport — the reference every multi-process run is compared with.

pub mod controller_proc;
pub mod judge;
pub mod launch;
pub mod observer;
pub mod procs;
pub mod run_dir;
pub mod signals;
pub mod summary;
pub mod trace;
pub mod verdict;

use crate::record::sample::Sample;
use crate::record::McapSink;
use crate::run::trace::Recorder;
use anyhow::bail;
use controller::{ControlLoop, Handled};
use plant_sim::Lockstep;
use proto::{keys::Keys, AnyMessage, ControllerKind, Role, SenderId};
use std::path::Path;

/// The ids the in-process run stamps its messages with: the same as the processes
/// get from `rig` (instance 0), so both runs produce the same messages.
pub const PLANT_ID: SenderId = SenderId { role: Role::PlantSim, instance: 0 };
pub const CONTROLLER_ID: SenderId = SenderId { role: Role::Controller, instance: 0 };

/// Where an in-process run records its messages: on the keys of `robot`, into `sink`.
pub struct Recording<'a> {
    pub keys: &'a Keys,
    pub sink: &'a mut McapSink,
}

/// Runs `scenario` with the controller of `kind` in this process; every message is
/// handed, typed, to the recorder and (if given) the recording.
pub fn in_process(
    scenario: &Path,
    kind: ControllerKind,
    mut recording: Option<Recording<'_>>,
) -> anyhow::Result<Recorder> {
    let plant_cfg = rig_node::config::plant(scenario)?;
    let ctrl_cfg = rig_node::config::controller(scenario, kind)?;
    let mut plant = Lockstep::new(&plant_cfg, PLANT_ID);
    let mut control = ControlLoop::new(&ctrl_cfg, CONTROLLER_ID);
    let mut rec = Recorder::plant_ordered();
    let mut emit = |m: AnyMessage, rec: &mut Recorder| -> anyhow::Result<()> {
        rec.ingest(&m);
        match recording.as_mut() {
            Some(r) => r.sink.write(Sample::from_message(r.keys, m)),
            None => Ok(()),
        }
    };
    while !plant.finished() {
        let state = plant.state();
        let out = match control.handle_state(&state, 0) {
            Handled::Fresh(out) => out,
            other => bail!("controller did not answer step {}: {other:?}", state.header.seq),
        };
        plant.handle_command(&out.command, None);
        emit(state.into(), &mut rec)?;
        emit(out.command.into(), &mut rec)?;
        emit(out.telemetry.into(), &mut rec)?;
        emit(out.reference.into(), &mut rec)?;
    }
    emit(plant.loop_delay().into(), &mut rec)?;
    emit(plant.status(false).into(), &mut rec)?;
    Ok(rec)
}
