//! Config in two stages (raw serde struct from TOML, then a checked parameter struct):
//! the loading and the range checks shared by every crate of the rig.
//!
//! A [`ParamError`] names the key (a dotted path such as `controller.gamma`) and the
//! allowed range; [`parse_toml`] adds the file. Errors of a whole section are collected
//! with [`Checker`], so a user sees every bad value of a file at once.
//!
//! Like every library of the rig, this one reads no file: loaders take the text and
//! the name of the file it came from; the binaries (`rig-node`) read the files.

pub mod scenario;

use serde::de::DeserializeOwned;
use std::fmt;
use std::path::{Path, PathBuf};

/// One rejected configuration value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{key}` = {value}: must be {allowed}")]
pub struct ParamError {
    pub key: String,
    pub value: String,
    pub allowed: String,
}

/// Every rejected value of one configuration, with the file it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamErrors {
    pub file: Option<PathBuf>,
    pub errors: Vec<ParamError>,
}

impl fmt::Display for ParamErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.file {
            Some(file) => write!(f, "invalid configuration in {}:", file.display())?,
            None => write!(f, "invalid configuration:")?,
        }
        for e in &self.errors {
            write!(f, "\n  {e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for ParamErrors {}

impl ParamErrors {
    /// Attaches the file the values came from.
    pub fn in_file(mut self, file: &Path) -> Self {
        self.file = Some(file.to_owned());
        self
    }
}

/// A float as text that a program reads back, or a person reads in a message: the
/// shortest text that reads back to the same bits, in exponent form when the plain one
/// would be long (`1e300`, not 301 digits; `3e13`); `inf`, `-inf` and `NaN` as Rust
/// reads them.
pub fn shortest(v: f64) -> String {
    let plain = format!("{v}");
    if plain.len() <= 24 {
        plain
    } else {
        format!("{v:e}")
    }
}

/// Why a TOML file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    // The causes are fields, not `source`s: their text is in the message already, and
    // a chain printer (anyhow's `{:#}`) would print it a second time.
    #[error("cannot read {}: {error}", file.display())]
    Read { file: PathBuf, error: std::io::Error },
    #[error("{} is not a valid configuration: {error}", file.display())]
    Parse { file: PathBuf, error: toml::de::Error },
    #[error("{}: unknown key `{key}` (allowed: {allowed})", file.display())]
    UnknownKey { file: PathBuf, key: String, allowed: String },
    #[error(transparent)]
    Invalid(#[from] ParamErrors),
}

/// Parses the TOML text of `file` into its raw struct (stage one); `file` names the
/// text in errors.
pub fn parse_toml<T: DeserializeOwned>(file: &Path, text: &str) -> Result<T, LoadError> {
    toml::from_str(text).map_err(|error| LoadError::Parse { file: file.to_owned(), error })
}

/// Stage one and two of a configuration text: parse into the raw struct, then `check`
/// it into typed parameters; errors name `file`.
pub fn load_text<R: DeserializeOwned, T>(
    file: &Path,
    text: &str,
    check: impl FnOnce(&R) -> Result<T, ParamErrors>,
) -> Result<T, LoadError> {
    let raw: R = parse_toml(file, text)?;
    check(&raw).map_err(|e| LoadError::Invalid(e.in_file(file)))
}

/// Collects range violations while a raw struct is checked (stage two).
#[derive(Debug, Default)]
pub struct Checker {
    errors: Vec<ParamError>,
}

impl Checker {
    pub fn new() -> Self {
        Self::default()
    }

    fn reject(&mut self, key: &str, value: impl fmt::Display, allowed: impl Into<String>) {
        self.errors.push(ParamError { key: key.to_owned(), value: value.to_string(), allowed: allowed.into() });
    }

    /// `lo <= value <= hi`, and finite.
    pub fn range(&mut self, key: &str, value: f64, lo: f64, hi: f64) -> f64 {
        if !(value.is_finite() && value >= lo && value <= hi) {
            self.reject(key, shortest(value), format!("in [{}, {}]", shortest(lo), shortest(hi)));
        }
        value
    }

    /// `value > 0`, and finite.
    pub fn positive(&mut self, key: &str, value: f64) -> f64 {
        if !(value.is_finite() && value > 0.0) {
            self.reject(key, shortest(value), "finite and > 0");
        }
        value
    }

    /// `value >= 0`, and finite.
    pub fn non_negative(&mut self, key: &str, value: f64) -> f64 {
        if !(value.is_finite() && value >= 0.0) {
            self.reject(key, value, "finite and >= 0");
        }
        value
    }

    /// `lo < value < hi` (open interval).
    pub fn open_range(&mut self, key: &str, value: f64, lo: f64, hi: f64) -> f64 {
        if !(value.is_finite() && value > lo && value < hi) {
            self.reject(key, shortest(value), format!("in ({}, {})", shortest(lo), shortest(hi)));
        }
        value
    }

    /// Any finite number.
    pub fn finite(&mut self, key: &str, value: f64) -> f64 {
        if !value.is_finite() {
            self.reject(key, value, "a finite number");
        }
        value
    }

    /// `value > 0`; `inf` is allowed and means "no limit".
    pub fn limit(&mut self, key: &str, value: f64) -> f64 {
        if value.is_nan() || value <= 0.0 {
            self.reject(key, value, "> 0 (inf for no limit)");
        }
        value
    }

    /// An integer in `lo..=hi`.
    pub fn int_range(&mut self, key: &str, value: u64, lo: u64, hi: u64) -> u64 {
        if value < lo || value > hi {
            self.reject(key, value, format!("an integer in [{lo}, {hi}]"));
        }
        value
    }

    /// A rule that is not a plain range, with its own wording.
    pub fn require(&mut self, ok: bool, key: &str, value: impl fmt::Display, allowed: &str) {
        if !ok {
            self.reject(key, value, allowed);
        }
    }

    /// Absorbs the errors of a nested check (e.g. a sub-file) under a key prefix.
    pub fn nested(&mut self, prefix: &str, errors: ParamErrors) {
        for mut e in errors.errors {
            e.key = format!("{prefix}.{}", e.key);
            self.errors.push(e);
        }
    }

    /// `Ok(value)` if nothing was rejected.
    pub fn finish<T>(self, value: T) -> Result<T, ParamErrors> {
        if self.errors.is_empty() {
            Ok(value)
        } else {
            Err(ParamErrors { file: None, errors: self.errors })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_rejection_names_key_value_and_range() {
        let mut c = Checker::new();
        c.range("controller.lambda", 7.0, 0.0, 5.0);
        c.positive("timing.control_period_s", 0.0);
        c.limit("plant.wheel_speed_limit_rad_s", f64::INFINITY);
        c.finite("plant.start.x_m", f64::NAN);
        let err = c.finish(()).unwrap_err().in_file(Path::new("deploy/scenarios/paper.toml"));
        let text = err.to_string();
        assert_eq!(err.errors.len(), 3, "{text}");
        assert!(text.starts_with("invalid configuration in deploy/scenarios/paper.toml:"), "{text}");
        assert!(text.contains("`controller.lambda` = 7: must be in [0, 5]"), "{text}");
        assert!(text.contains("`timing.control_period_s` = 0: must be finite and > 0"), "{text}");
        assert!(text.contains("`plant.start.x_m` = NaN: must be a finite number"), "{text}");
    }

    #[test]
    fn good_values_pass_through() {
        let mut c = Checker::new();
        let v = c.range("a", 1.0, 0.0, 2.0);
        assert_eq!(c.finish(v), Ok(1.0));
    }
}
