//! `rig`: the launcher of the wheel-robot HIL rig.
//!
//! `rig sim` runs plant-sim and a controller as separate processes talking over
//! Zenoh (peer mode on loopback), records the run and writes DIR/trace.csv and
//! DIR/summary.json; `rig compare` does it for the conventional and the fuzzy
//! controller and prints them side by side. Each command is one function of
//! `rig::commands`.

use clap::Parser;
use rig::cli::{Cli, Cmd};
use rig::commands;

fn main() -> std::process::ExitCode {
    // The launcher's own Zenoh session reports benign teardown races of the nodes it
    // stops at error level; its real failures come back as errors of the calls.
    rig_node::init_tracing_with("info,zenoh=off");
    let cli = Cli::parse();
    let cmd = match (cli.completions, cli.cmd) {
        (Some(shell), _) => Cmd::Completions { shell },
        (None, Some(cmd)) => cmd,
        // Unreachable: clap prints the help when no argument is given.
        (None, None) => return std::process::ExitCode::from(2),
    };
    if matches!(cmd, Cmd::Sim(_) | Cmd::Hil(_) | Cmd::Compare(_) | Cmd::Record(_)) {
        one_malloc_arena();
    }
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().expect("starting the tokio runtime");
    let result = runtime.block_on(async {
        // A run ends early on a signal, written as incomplete; `rig record` stops on
        // Ctrl-C by design and handles it itself.
        if matches!(cmd, Cmd::Sim(_) | Cmd::Hil(_) | Cmd::Compare(_)) {
            rig::run::signals::install()?;
        }
        dispatch(cmd).await
    });
    // A session whose open was given up on may leave Zenoh's tasks waiting on a link:
    // they must not hold the exit.
    runtime.shutdown_timeout(std::time::Duration::from_millis(500));
    if let Some(signal) = rig::run::signals::received() {
        if let Err(e) = &result {
            eprintln!("rig: {e:#}");
        }
        eprintln!("rig: stopped by signal {signal}");
        return std::process::ExitCode::from(rig::run::signals::exit_status(signal));
    }
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => match e.downcast_ref::<rig::run::verdict::NotTracked>() {
            // The run's files are written; its verdict is the exit status.
            Some(n) => {
                eprintln!("rig: {n}");
                std::process::ExitCode::from(n.exit_code())
            }
            None => {
                eprintln!("rig: error: {e:#}");
                std::process::ExitCode::FAILURE
            }
        },
    }
}

/// A run's launcher has some forty threads (Zenoh's, the runtime's, the recorder's),
/// and glibc would give most of them an arena of their own, each holding freed memory
/// resident: one arena keeps the launcher's footprint down (about 1 MB of a 30 MB
/// one at 1 kHz), and none of its threads is on the control path. Batch commands
/// (`rig sweep`), whose workers allocate in parallel, keep glibc's default.
fn one_malloc_arena() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets a malloc parameter; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}

async fn dispatch(cmd: Cmd) -> anyhow::Result<()> {
    match cmd {
        Cmd::Sim(a) => commands::sim(a).await,
        Cmd::Hil(a) => commands::hil(a).await,
        Cmd::Estop(a) => commands::estop(a).await,
        Cmd::Record(a) => commands::record(a).await,
        Cmd::Replay(a) => commands::replay(a).await,
        Cmd::Report(a) => commands::report(a),
        Cmd::Compare(a) => commands::compare(a).await,
        Cmd::SweepDelay(a) => commands::sweep_delay(a),
        Cmd::Sweep(a) => commands::sweep(a),
        Cmd::Certs(a) => commands::certs(a),
        Cmd::Recover(a) => commands::recover(a),
        Cmd::Start(a) => commands::run_control(a, proto::RunCommand::Start).await,
        Cmd::Stop(a) => commands::run_control(a, proto::RunCommand::Stop).await,
        Cmd::Router(a) => commands::router(a).await,
        Cmd::Completions { shell } => {
            commands::quiet_on_closed_stdout();
            clap_complete::generate(
                shell,
                &mut <Cli as clap::CommandFactory>::command(),
                "rig",
                &mut std::io::stdout(),
            );
            Ok(())
        }
        Cmd::Man { out } => commands::man(&out),
    }
}
