//! Reading configuration files for the libraries, which take text: the file is read
//! here, at the I/O edge, and checked by the library's loader (errors name the file,
//! the key and the allowed range).

use can_bridge::config::BridgeConfig;
use controller::ControllerConfig;
use params::LoadError;
use plant_sim::PlantConfig;
use proto::ControllerKind;
use std::path::{Path, PathBuf};

/// The project's `deploy/` files, embedded in every binary: what a default file resolves
/// to outside a checkout (docs/src/reference.md, "Configuration").
pub const EMBEDDED: [(&str, &str); 32] = [
    ("scenarios/paper.toml", include_str!("../../deploy/scenarios/paper.toml")),
    ("scenarios/paper-hil.toml", include_str!("../../deploy/scenarios/paper-hil.toml")),
    ("scenarios/figure-eight.toml", include_str!("../../deploy/scenarios/figure-eight.toml")),
    ("scenarios/teleop.toml", include_str!("../../deploy/scenarios/teleop.toml")),
    ("fuzzy/table1.toml", include_str!("../../deploy/fuzzy/table1.toml")),
    ("can/bench.toml", include_str!("../../deploy/can/bench.toml")),
    ("can/bench-lockstep.toml", include_str!("../../deploy/can/bench-lockstep.toml")),
    ("can/bench-vm.toml", include_str!("../../deploy/can/bench-vm.toml")),
    ("can/robot-odrive.toml", include_str!("../../deploy/can/robot-odrive.toml")),
    ("can/bench-cia402.toml", include_str!("../../deploy/can/bench-cia402.toml")),
    ("can/bench-zlac8015d.toml", include_str!("../../deploy/can/bench-zlac8015d.toml")),
    ("can/robot-cia402.toml", include_str!("../../deploy/can/robot-cia402.toml")),
    ("can/robot-zlac8015d.toml", include_str!("../../deploy/can/robot-zlac8015d.toml")),
    ("can/eds/virtual-cia402.eds", include_str!("../../deploy/can/eds/virtual-cia402.eds")),
    ("can/eds/virtual-zlac8015d.eds", include_str!("../../deploy/can/eds/virtual-zlac8015d.eds")),
    ("zenoh/peer-loopback.json5", include_str!("../../deploy/zenoh/peer-loopback.json5")),
    ("zenoh/router.json5", include_str!("../../deploy/zenoh/router.json5")),
    ("zenoh/robot.json5", include_str!("../../deploy/zenoh/robot.json5")),
    ("zenoh/bench.json5", include_str!("../../deploy/zenoh/bench.json5")),
    ("systemd/rig-router.service", include_str!("../../deploy/systemd/rig-router.service")),
    ("systemd/rig-can-bridge.service", include_str!("../../deploy/systemd/rig-can-bridge.service")),
    ("systemd/rig-controller.service", include_str!("../../deploy/systemd/rig-controller.service")),
    ("systemd/rig.env", include_str!("../../deploy/systemd/rig.env")),
    ("systemd/rig.sysusers", include_str!("../../deploy/systemd/rig.sysusers")),
    ("network/80-can0.network", include_str!("../../deploy/network/80-can0.network")),
    ("sweeps/robustness.toml", include_str!("../../deploy/sweeps/robustness.toml")),
    ("sweeps/profiles.toml", include_str!("../../deploy/sweeps/profiles.toml")),
    ("sweeps/limits.toml", include_str!("../../deploy/sweeps/limits.toml")),
    ("sweeps/dynamics.toml", include_str!("../../deploy/sweeps/dynamics.toml")),
    ("sweeps/slurm.sbatch", include_str!("../../deploy/sweeps/slurm.sbatch")),
    ("sweeps/k8s-job.yaml", include_str!("../../deploy/sweeps/k8s-job.yaml")),
    ("README", "The rig's default configuration files, written by the binaries that embed them.\n"),
];

/// Where a default configuration file `rel` (e.g. `scenarios/paper.toml`) is read from,
/// the first that has it: `$RIG_CONFIG_DIR/rel`, `/etc/rig/rel`, `./deploy/rel` (a
/// checkout of the project), else the embedded copy, written once to a directory of
/// this build's defaults (under `$XDG_CACHE_HOME` or `~/.cache`, else the temp
/// directory) so that the files it names beside it resolve too. A `--scenario` (or
/// similar) given on the command line comes before all of these.
pub fn default_path(rel: &str) -> PathBuf {
    let dirs = std::env::var_os("RIG_CONFIG_DIR")
        .map(PathBuf::from)
        .into_iter()
        .chain([PathBuf::from("/etc/rig"), PathBuf::from("deploy")]);
    for dir in dirs {
        let candidate = dir.join(rel);
        if candidate.is_file() {
            return candidate;
        }
    }
    let dir = embedded_dir();
    // Written when missing; a failure shows when the file is read (naming it).
    let _ = write_embedded(&dir);
    dir.join(rel)
}

/// The directory of this build's embedded defaults, named by a hash of their texts.
pub fn embedded_dir() -> PathBuf {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325; // FNV-1a
    for (name, text) in EMBEDDED {
        for b in name.bytes().chain(text.bytes()) {
            hash = (hash ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(std::env::temp_dir);
    base.join("rig").join(format!("defaults-{}-{hash:016x}", env!("CARGO_PKG_VERSION")))
}

/// Writes the embedded files into `dir` unless they are there (into a fresh directory
/// renamed into place, so a reader never sees half of them).
fn write_embedded(dir: &Path) -> std::io::Result<()> {
    if EMBEDDED.iter().all(|(rel, _)| dir.join(rel).is_file()) {
        return Ok(());
    }
    let parent = dir.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent)?;
    let tmp = parent.join(format!(".{}-{}", dir.file_name().unwrap_or_default().to_string_lossy(), std::process::id()));
    for (rel, text) in EMBEDDED {
        let path = tmp.join(rel);
        std::fs::create_dir_all(path.parent().unwrap_or(&tmp))?;
        std::fs::write(path, text)?;
    }
    match std::fs::rename(&tmp, dir) {
        Ok(()) => Ok(()),
        // Another process put them there first.
        Err(_) if dir.is_dir() => std::fs::remove_dir_all(&tmp),
        Err(e) => Err(e),
    }
}

/// The text of `file`.
pub fn read(file: &Path) -> Result<String, LoadError> {
    std::fs::read_to_string(file).map_err(|error| LoadError::Read { file: file.to_owned(), error })
}

/// The plant part of the scenario `file`; a histogram file it names is relative to it.
pub fn plant(file: &Path) -> Result<PlantConfig, LoadError> {
    PlantConfig::from_texts(file, &read(file)?, &beside(file))
}

/// Reads the files a scenario names, relative to the scenario file.
fn beside(file: &Path) -> impl Fn(&Path) -> Result<(PathBuf, String), LoadError> {
    let base = file.parent().unwrap_or(Path::new(".")).to_owned();
    move |rel: &Path| {
        let path = base.join(rel);
        let text = read(&path)?;
        Ok((path, text))
    }
}

/// The controller of `kind` from the scenario `file`; fuzzy system paths are relative
/// to the scenario file.
pub fn controller(file: &Path, kind: ControllerKind) -> Result<ControllerConfig, LoadError> {
    ControllerConfig::from_texts(file, &read(file)?, kind, &beside(file))
}

/// The can-bridge configuration `file`.
pub fn bridge(file: &Path) -> Result<BridgeConfig, LoadError> {
    BridgeConfig::from_text(file, &read(file)?)
}

/// The `[safety]` bounds of the scenario `file` (defaults when it has none).
pub fn safety(file: &Path) -> Result<params::scenario::Safety, LoadError> {
    params::scenario::Safety::from_text(file, &read(file)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_defaults_are_the_deploy_files() {
        let deploy = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy");
        for (rel, text) in EMBEDDED.iter().filter(|(rel, _)| *rel != "README") {
            assert_eq!(std::fs::read_to_string(deploy.join(rel)).unwrap(), *text, "{rel}");
        }
        // Every file under deploy/ that a binary names by default is embedded.
        for dir in ["scenarios", "fuzzy", "can", "can/eds", "sweeps", "zenoh"] {
            for e in std::fs::read_dir(deploy.join(dir)).unwrap().flatten().filter(|e| e.path().is_file()) {
                let rel = format!("{dir}/{}", e.file_name().to_string_lossy());
                assert!(EMBEDDED.iter().any(|(r, _)| *r == rel), "{rel} is not embedded");
            }
        }
    }

    #[test]
    fn outside_a_checkout_the_default_scenario_is_the_embedded_one_and_loads() {
        let dir = std::env::temp_dir().join(format!("rig-defaults-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        write_embedded(&dir).unwrap();
        let scenario = dir.join("scenarios/paper.toml");
        plant(&scenario).unwrap();
        controller(&scenario, ControllerKind::Fuzzy).unwrap();
        // Written once: a second call leaves the files as they are.
        write_embedded(&dir).unwrap();
        assert_eq!(read(&scenario).unwrap(), EMBEDDED[0].1);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
