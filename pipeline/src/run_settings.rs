//! `run.toml`: the stages' settings of a print in one file, `[slice]`, `[plan]` and `[track]`
//! (each section's keys those of [`SliceConfig`], [`PlanConfig`] and [`TrackConfig`]; a
//! section or key not given keeps its default, an unknown one is an error naming it), read
//! by `waam print --config` and recorded with the run (the `run.toml` attachment of its
//! session.mcap) as the print used them.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::plan::PlanConfig;
use crate::slice::SliceConfig;
use crate::track::TrackConfig;
use crate::{Error, Result};

/// The settings of a print's stages.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunSettings {
    pub slice: SliceConfig,
    pub plan: PlanConfig,
    pub track: TrackConfig,
}

impl RunSettings {
    /// Parses `text` (from `origin`, a file name for the error).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self> {
        let s: RunSettings = toml::from_str(text).map_err(|e| Error::Config {
            field: origin.to_string(),
            message: e.to_string().trim_end().replace('\n', " "),
        })?;
        s.plan.validate().map_err(|e| Error::Config {
            field: format!("{origin}: [plan]"),
            message: e.to_string(),
        })?;
        Ok(s)
    }

    /// Reads a `run.toml` file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::Io { path: path.to_path_buf(), message: e.to_string() })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// As `run.toml` has it (every key, defaults included).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# not representable in TOML: {e}\n"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The example in `config/run.toml` (the README points at it) reads.
    #[test]
    fn the_example_run_file_reads() {
        let s =
            RunSettings::from_toml_str(include_str!("../../config/run.toml"), "run.toml").unwrap();
        assert_eq!(s.plan.travel_speed_mm_per_s, Some(8.0));
        assert_eq!(s.plan.lead_in_mm, 5.0);
        assert!(!s.track.flame_speed);
    }

    #[test]
    fn settings_round_trip_and_unknown_keys_are_named() {
        let mut s = RunSettings::default();
        s.plan.travel_speed_mm_per_s = Some(9.0);
        s.plan.max_layers = Some(4);
        s.slice.h_mm = 0.2;
        s.track.flame_speed = true;
        let text = s.to_toml_string();
        assert_eq!(RunSettings::from_toml_str(&text, "run.toml").unwrap(), s, "{text}");
        assert_eq!(RunSettings::from_toml_str("", "run.toml").unwrap(), RunSettings::default());
        let partial = RunSettings::from_toml_str("[plan]\nlead_in_mm = 3.0\n", "run.toml").unwrap();
        assert_eq!(partial.plan.lead_in_mm, 3.0);
        assert_eq!(partial.slice, SliceConfig::default());
        let e = RunSettings::from_toml_str("[plan]\nleadin_mm = 3.0\n", "my.toml").unwrap_err();
        let e = e.to_string();
        assert!(e.contains("my.toml") && e.contains("leadin_mm"), "{e}");
        let e = RunSettings::from_toml_str("[welding]\nx = 1\n", "my.toml").unwrap_err();
        assert!(e.to_string().contains("welding"), "{e}");
        let e = RunSettings::from_toml_str("[plan]\nwaypoint_spacing_mm = -1.0\n", "my.toml")
            .unwrap_err();
        assert!(e.to_string().contains("my.toml: [plan]"), "{e}");
    }
}
