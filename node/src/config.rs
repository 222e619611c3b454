//! Reading configuration files for the libraries, which take text: the file is read
//! here, at the I/O edge, and checked by the library's loader (errors name the file,
//! the key and the allowed range).

use can_bridge::config::BridgeConfig;
use controller::ControllerConfig;
use params::LoadError;
use plant_sim::PlantConfig;
use proto::ControllerKind;
use std::path::{Path, PathBuf};

/// The text of `file`.
pub fn read(file: &Path) -> Result<String, LoadError> {
    std::fs::read_to_string(file).map_err(|source| LoadError::Read { file: file.to_owned(), source })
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
