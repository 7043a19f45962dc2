//! The studio's settings for one scan, `SCAN/studio/settings.json`: the reconstruction mode and the
//! frame the user was on, so that a reopened project is where it was left (clicks, masks and results
//! are kept by the scan and the result folder themselves).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Settings {
    pub pose_free: bool,
    pub frame: usize,
}

fn path(studio_folder: &Path) -> PathBuf {
    studio_folder.join("settings.json")
}

/// The saved settings; None when there are none or they cannot be read (the defaults then apply).
pub fn load(studio_folder: &Path) -> Option<Settings> {
    serde_json::from_slice(&std::fs::read(path(studio_folder)).ok()?).ok()
}

/// Writes them through a temporary file, so that a kill mid-write leaves the old ones.
pub fn save(studio_folder: &Path, settings: &Settings) -> Result<(), String> {
    let target = path(studio_folder);
    let error = |e: &dyn std::fmt::Display| format!("{}: {e}", target.display());
    std::fs::create_dir_all(studio_folder).map_err(|e| error(&e))?;
    let json = serde_json::to_vec_pretty(settings).map_err(|e| error(&e))?;
    fmov_core::atomic_file::write(&target, &json).map_err(|e| error(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_round_trip_and_unreadable_ones_are_none() {
        let dir = tempfile::tempdir().expect("tempdir");
        let folder = dir.path().join("studio");
        assert_eq!(load(&folder), None);
        let s = Settings { pose_free: true, frame: 17 };
        save(&folder, &s).expect("save");
        assert_eq!(load(&folder), Some(s));
        std::fs::write(folder.join("settings.json"), b"{not json").expect("write");
        assert_eq!(load(&folder), None);
    }
}
