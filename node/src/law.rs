//! Any [`ControlLaw`] as the rig's controller: [`run`] is the whole node, so a law of
//! the user's own is one small binary (docs/src/controller.md; the example is
//! `examples/pure-pursuit`). It takes the run from the environment the rig gives a
//! controller program (RIG_ZENOH_CONFIG, RIG_ROBOT, RIG_SCENARIO,
//! RIG_CONTROL_PERIOD_S, RIG_LOCKSTEP), answers every robot state with a wheel
//! command (and the reference sample it used) on the sans-IO
//! [`controller::LawLoop`], and exits on the plant's final status or a signal.

use crate::{shutdown_signal, CallbackSub, Pub, Sub, ZenohArgs};
use anyhow::{anyhow, bail, Context};
use controller::{ControlLaw, LawLoop};
use proto::keys::Keys;
use proto::{Reference, RobotState, Role, SenderId, SimPhase, SimStatus, WheelCommand};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// What the rig tells a controller program.
#[derive(Debug, Clone)]
pub struct LawEnv {
    pub zenoh_config: PathBuf,
    pub robot: String,
    /// The checked scenario file.
    pub scenario: PathBuf,
    pub control_period_s: f64,
    pub lockstep: bool,
}

impl LawEnv {
    /// From the process environment; names the variable that is missing or bad.
    pub fn from_env() -> anyhow::Result<Self> {
        let var = |k: &str| {
            std::env::var(k)
                .map_err(|_| anyhow!("{k} is not set: start this controller with `rig sim --controller-cmd`"))
        };
        let period = var("RIG_CONTROL_PERIOD_S")?;
        let control_period_s: f64 =
            period.parse().map_err(|_| anyhow!("RIG_CONTROL_PERIOD_S = {period:?}: not a number"))?;
        let lockstep = match var("RIG_LOCKSTEP")?.as_str() {
            "1" => true,
            "0" => false,
            other => bail!("RIG_LOCKSTEP = {other:?}: must be 0 or 1"),
        };
        Ok(Self {
            zenoh_config: var("RIG_ZENOH_CONFIG")?.into(),
            robot: var("RIG_ROBOT")?,
            scenario: var("RIG_SCENARIO")?.into(),
            control_period_s,
            lockstep,
        })
    }

    /// The scenario's text (for a law's own parameters).
    pub fn scenario_text(&self) -> anyhow::Result<String> {
        Ok(crate::config::read(&self.scenario)?)
    }
}

/// Runs `law` as the controller of the run the environment describes, until the
/// plant's run ends or SIGTERM/SIGINT.
pub async fn run<L: ControlLaw + 'static>(env: &LawEnv, law: L) -> anyhow::Result<()> {
    // The scenario's reference (its [reference] and controller.p_offset_m, with the
    // Kanayama section that needs no other file).
    let config = crate::config::controller(&env.scenario, proto::ControllerKind::Kanayama)?;
    let keys = Keys::new(&env.robot).context("RIG_ROBOT")?;
    let id = SenderId { role: Role::Controller, instance: std::process::id() };
    let period_ns = config.timing.control_period_ns;
    let looped = Arc::new(Mutex::new(
        LawLoop::new(law, config.reference(), period_ns, env.lockstep, id).with_limits(config.limits),
    ));
    let zenoh = ZenohArgs {
        zenoh_config: Some(env.zenoh_config.clone()),
        listen: vec![],
        connect: vec![],
        insecure: false,
        connect_timeout_s: None,
        private_key_pem: None,
    };
    let session = crate::open_robot_session(&zenoh, crate::Insecure::Refuse, &keys).await?;
    let commands: Pub<WheelCommand> = Pub::declare(&session, keys.wheel_cmd()).await?;
    let reference: Pub<Reference> = Pub::declare(&session, keys.reference()).await?;
    let status: Sub<SimStatus> = Sub::declare(&session, keys.sim_status()).await?;
    let answer = looped.clone();
    let states = CallbackSub::declare(&session, keys.state(), move |state: RobotState| {
        if !matches!(state.header.sender.role, Role::PlantSim | Role::CanBridge) {
            return;
        }
        let got = answer
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .handle_state(&state, crate::monotonic_ns());
        if let Some((c, r)) = got {
            // The command first: it is what the plant waits for.
            for result in [commands.put_now(&c), reference.put_now(&r)] {
                if let Err(e) = result {
                    tracing::debug!("{e:#}");
                }
            }
        }
    })
    .await?;
    let _alive = crate::declare_alive(&session, &keys, "controller").await?;
    tracing::info!(robot = %env.robot, lockstep = env.lockstep, "controller ready");
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            s = status.recv() => {
                let Some(s) = s else { break };
                if s.header.sender.role == Role::PlantSim && s.phase != SimPhase::Running {
                    tracing::info!(phase = ?s.phase, steps = s.steps_done, "the plant's run ended");
                    break;
                }
            }
        }
    }
    tracing::info!(malformed = states.malformed(), "controller stopped");
    drop(states);
    crate::close_session(session).await
}
