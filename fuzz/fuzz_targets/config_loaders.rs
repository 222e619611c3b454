//! The scenario (plant and controller sides), fuzzy-system, bridge-config and
//! delay-histogram loaders take any text without panicking: a bad text is an error.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::{Path, PathBuf};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let file = Path::new("fuzz.toml");
    let _ = plant_sim::PlantConfig::from_text(file, text);
    let _ = params::scenario::check_sections(file, text);
    let _ = controller::config::fuzzy_from_text(file, text);
    let _ = can_bridge::config::BridgeConfig::from_text(file, text);
    let _ = plant_sim::parse_histogram(text);
    // The fuzzy system of a fuzzy controller is the same text.
    let same = |_: &Path| -> Result<(PathBuf, String), params::LoadError> { Ok((file.to_owned(), text.to_owned())) };
    for kind in proto::ControllerKind::ALL {
        let _ = controller::config::ControllerConfig::from_texts(file, text, kind, &same);
    }
});
