//! What every node binary's command line has besides its own options: `--completions
//! SHELL` prints its shell completion script and `--man` its man page (roff), each
//! then exiting 0 (docs/src/reference.md, "Commands"; `rig man --out DIR` collects the pages).

use clap::{value_parser, Arg, ArgAction, CommandFactory, FromArgMatches};
use clap_complete::Shell;
use std::io::Write;

/// The EXIT STATUS and ENVIRONMENT sections of every node binary's man page (roff).
const MAN_SECTIONS: &str = ".SH \"EXIT STATUS\"\n\
.TP\n0\nit ended as asked (a signal, the end of its run)\n\
.TP\n1\nan error: a bad config (named with its file, key and allowed range), a link that failed, a drive that refused\n\
.TP\n2\na usage error of the command line\n\
.SH ENVIRONMENT\n\
.TP\nRUST_LOG\nlog filter (tracing's env-filter syntax), e.g. info or can_bridge=debug\n\
.TP\nRIG_CONFIG_DIR\nsearched first for scenarios and configs, then /etc/rig, then ./deploy\n\
.TP\nRIG_ZENOH_KEY_FD\nthe file descriptor a launcher hands this node's private key on\n";

/// Parses the process's command line into `T`; answers `--completions SHELL` and
/// `--man` itself and exits. A bad command line exits 2 with clap's message.
pub fn parse<T: CommandFactory + FromArgMatches>() -> T {
    let cmd = command::<T>();
    let mut matches = cmd.clone().get_matches();
    let mut out = std::io::stdout().lock();
    if let Some(shell) = matches.get_one::<Shell>("completions").copied() {
        let mut cmd = cmd;
        let name = cmd.get_name().to_owned();
        // clap_complete panics on a write error: a reader that stops early (`| head`)
        // gets what it read, and this process ends quietly.
        let mut script = Vec::new();
        clap_complete::generate(shell, &mut cmd, name, &mut script);
        let _ = out.write_all(&script).and_then(|()| out.flush());
        std::process::exit(0);
    }
    if matches.get_flag("man") {
        let name = cmd.get_name().to_uppercase();
        let mut page = Vec::new();
        let rendered = clap_mangen::Man::new(cmd).title(name).render(&mut page);
        page.extend_from_slice(MAN_SECTIONS.as_bytes());
        let code = match rendered.and_then(|()| out.write_all(&page)).and_then(|()| out.flush()) {
            // A reader that stopped early (`--man | head`) is no error.
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => 0,
            Ok(()) => 0,
            Err(e) => {
                eprintln!("writing the man page: {e}");
                1
            }
        };
        std::process::exit(code);
    }
    T::from_arg_matches_mut(&mut matches).unwrap_or_else(|e| e.exit())
}

/// `T`'s command with the two options every node binary has.
pub fn command<T: CommandFactory>() -> clap::Command {
    T::command()
        .arg(
            Arg::new("completions")
                .long("completions")
                .value_name("SHELL")
                .value_parser(value_parser!(Shell))
                .exclusive(true)
                .help("Print the shell completion script for SHELL (bash, zsh, fish, elvish, powershell) and exit"),
        )
        .arg(
            Arg::new("man")
                .long("man")
                .action(ArgAction::SetTrue)
                .exclusive(true)
                .help("Print the man page (roff) and exit"),
        )
}

#[cfg(test)]
mod tests {
    #[derive(Debug, clap::Parser)]
    #[command(name = "example")]
    struct Args {
        #[arg(long)]
        can: String,
    }

    #[test]
    fn the_two_options_parse_without_the_required_ones_and_not_beside_them() {
        let cmd = super::command::<Args>();
        assert!(cmd.clone().try_get_matches_from(["example", "--man"]).is_ok());
        assert!(cmd.clone().try_get_matches_from(["example", "--completions", "bash"]).is_ok());
        assert!(cmd.clone().try_get_matches_from(["example", "--completions", "tcsh"]).is_err());
        assert!(cmd.clone().try_get_matches_from(["example", "--man", "--can", "vcan0"]).is_err());
        assert!(cmd.clone().try_get_matches_from(["example"]).is_err(), "--can is still required");
        let m = cmd.try_get_matches_from(["example", "--can", "vcan0"]).unwrap();
        assert!(!m.get_flag("man") && m.get_one::<clap_complete::Shell>("completions").is_none());
    }
}
