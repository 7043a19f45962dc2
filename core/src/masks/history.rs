//! The masks' history, for undo. Before a run of [`super::propagate::masks_from_clicks`] changes
//! anything, the scan's masks and its `keyframes.json` are copied to
//! `SCAN/masks.backup-<unix time>[-n]/` (a full snapshot: every mask there was). [`undo_last_run`]
//! puts the newest snapshot back, and moves what it replaces to `SCAN/masks.undone-<unix time>[-n]/`
//! in the same form, so an undo loses nothing either. Undoing again goes one run further back; the
//! first run on a scan without masks has no snapshot (there was nothing), and undoing it leaves the
//! scan without masks or keyframes. [`redo_last_undo`] takes the newest `masks.undone-*` back, making
//! what it replaces the newest snapshot again, so undo and redo walk the same chain. A new run ends
//! the chain, as in any editor: its undone folders become `SCAN/masks.dropped-*/` (kept, not redone).

use super::propagate::{KEYFRAMES_FILE, Keyframes, PropagateError};
use crate::scan::Scan;
use std::path::{Path, PathBuf};

pub const BACKUP_PREFIX: &str = "masks.backup-";
pub const UNDONE_PREFIX: &str = "masks.undone-";
pub const DROPPED_PREFIX: &str = "masks.dropped-";

/// What an undo did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Undone {
    /// The snapshot whose masks are now the scan's (it is consumed); None: the run undone was the
    /// first, and the scan has no masks now.
    pub restored: Option<PathBuf>,
    /// How many masks the scan has now.
    pub masks: usize,
    /// Where the masks and keyframes that were replaced went.
    pub kept_in: PathBuf,
    /// The snapshot was made before snapshots held the keyframes: `keyframes.json` was left as it
    /// was, and may still name the undone run's frame.
    pub keyframes_left: bool,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PropagateError + '_ {
    move |source| PropagateError::Io { path: path.to_path_buf(), source }
}

/// A new folder `SCAN/<prefix><unix time>`, with `-1`, `-2`, ... added while the name is taken.
fn fresh_folder(root: &Path, prefix: &str) -> PathBuf {
    let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let mut dst = root.join(format!("{prefix}{stamp}"));
    let mut n = 1;
    while dst.exists() {
        dst = root.join(format!("{prefix}{stamp}-{n}"));
        n += 1;
    }
    dst
}

/// Copies the scan's masks and `keyframes` (the state before a run) into a new snapshot; none when
/// there is neither. A run ends the redo chain: the undone folders are renamed `masks.dropped-*`.
pub(super) fn back_up(scan: &Scan, keyframes: &Keyframes) -> Result<Option<PathBuf>, PropagateError> {
    while let Some(undone) = newest(&scan.root, UNDONE_PREFIX)? {
        let dropped = fresh_folder(&scan.root, DROPPED_PREFIX);
        std::fs::rename(&undone, &dropped).map_err(io(&undone))?;
    }
    if scan.mask_count() == 0 && keyframes.keyframes.is_empty() {
        return Ok(None);
    }
    let dst = fresh_folder(&scan.root, BACKUP_PREFIX);
    std::fs::create_dir_all(&dst).map_err(io(&dst))?;
    for f in scan.frames.iter().filter_map(|f| f.mask.as_ref()) {
        let name = f.file_name().map(PathBuf::from).unwrap_or_default();
        std::fs::copy(f, dst.join(name)).map_err(io(f))?;
    }
    keyframes.write(&dst)?;
    Ok(Some(dst))
}

/// The order folders of one kind were made in, from a folder name `<prefix><unix time>[-n]`: (unix
/// time, n).
fn folder_order(name: &str, prefix: &str) -> Option<(u64, u64)> {
    let rest = name.strip_prefix(prefix)?;
    let (stamp, n) = rest.split_once('-').unwrap_or((rest, "0"));
    Some((stamp.parse().ok()?, n.parse().ok()?))
}

/// The newest `<prefix>*` folder in `root`, if any.
fn newest(root: &Path, prefix: &str) -> Result<Option<PathBuf>, PropagateError> {
    let mut newest: Option<((u64, u64), PathBuf)> = None;
    for entry in std::fs::read_dir(root).map_err(io(root))? {
        let entry = entry.map_err(io(root))?;
        let Some(order) = entry.file_name().to_str().and_then(|n| folder_order(n, prefix)) else { continue };
        if entry.path().is_dir() && newest.as_ref().is_none_or(|(o, _)| order > *o) {
            newest = Some((order, entry.path()));
        }
    }
    Ok(newest.map(|(_, p)| p))
}

/// The newest snapshot in `root`, if any.
pub fn newest_backup(root: &Path) -> Result<Option<PathBuf>, PropagateError> {
    newest(root, BACKUP_PREFIX)
}

/// What a redo did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Redone {
    /// The undone folder whose masks are the scan's again (it is consumed).
    pub restored: PathBuf,
    /// How many masks the scan has now.
    pub masks: usize,
    /// The snapshot the replaced masks and keyframes went to (the next undo puts them back); None
    /// when the scan had neither.
    pub kept_in: Option<PathBuf>,
}

fn mask_count(masks: &Path) -> usize {
    match std::fs::read_dir(masks) {
        Ok(entries) => {
            entries.filter_map(Result::ok).filter(|e| e.path().extension().is_some_and(|x| x == "png")).count()
        }
        Err(_) => 0,
    }
}

/// Redoes the last undo on the scan at `root`: the newest `masks.undone-*` folder becomes its masks
/// and keyframes again, and what they replace becomes the newest snapshot (so undo goes back to it).
/// Every step is a rename inside the scan folder.
pub fn redo_last_undo(root: &Path) -> Result<Redone, PropagateError> {
    let Some(undone) = newest(root, UNDONE_PREFIX)? else {
        return Err(PropagateError::NothingToRedo { root: root.to_path_buf() });
    };
    let masks = root.join("masks");
    let keyframes_path = root.join(KEYFRAMES_FILE);
    let kept_in = if masks.is_dir() || keyframes_path.exists() {
        let snapshot = fresh_folder(root, BACKUP_PREFIX);
        if masks.is_dir() {
            std::fs::rename(&masks, &snapshot).map_err(io(&masks))?;
        } else {
            std::fs::create_dir_all(&snapshot).map_err(io(&snapshot))?;
        }
        if keyframes_path.exists() {
            std::fs::rename(&keyframes_path, snapshot.join(KEYFRAMES_FILE)).map_err(io(&keyframes_path))?;
        } else {
            // A snapshot's empty keyframes mean "no keyframes.json" to the undo.
            Keyframes::default().write(&snapshot)?;
        }
        Some(snapshot)
    } else {
        None
    };
    let saved = undone.join(KEYFRAMES_FILE);
    if saved.exists() {
        std::fs::rename(&saved, &keyframes_path).map_err(io(&saved))?;
    }
    std::fs::rename(&undone, &masks).map_err(io(&undone))?;
    Ok(Redone { restored: undone, masks: mask_count(&masks), kept_in })
}

/// Undoes the last run of `fmov masks` (or a studio click) on the scan at `root`: its masks and
/// keyframes become those of the newest snapshot, or none when no snapshot is left but keyframes
/// are (the first run on a scan without masks). The replaced ones are kept in a `masks.undone-*`
/// folder. Every step is a rename inside the scan folder.
pub fn undo_last_run(root: &Path) -> Result<Undone, PropagateError> {
    let keyframes_path = root.join(KEYFRAMES_FILE);
    let backup = newest_backup(root)?;
    if backup.is_none() && !keyframes_path.exists() {
        return Err(PropagateError::NothingToUndo { root: root.to_path_buf() });
    }
    let kept_in = fresh_folder(root, UNDONE_PREFIX);
    let masks = root.join("masks");
    if masks.is_dir() {
        std::fs::rename(&masks, &kept_in).map_err(io(&masks))?;
    } else {
        std::fs::create_dir_all(&kept_in).map_err(io(&kept_in))?;
    }
    let kept_keyframes = kept_in.join(KEYFRAMES_FILE);
    if keyframes_path.exists() {
        std::fs::rename(&keyframes_path, &kept_keyframes).map_err(io(&keyframes_path))?;
    }
    let mut keyframes_left = false;
    if let Some(backup) = &backup {
        let saved = backup.join(KEYFRAMES_FILE);
        if saved.exists() {
            // No keyframes then: no keyframes.json either, as it was.
            let none = std::fs::read_to_string(&saved)
                .ok()
                .and_then(|t| serde_json::from_str::<Keyframes>(&t).ok())
                .is_some_and(|k| k.keyframes.is_empty());
            if none {
                std::fs::remove_file(&saved).map_err(io(&saved))?;
            } else {
                std::fs::rename(&saved, &keyframes_path).map_err(io(&saved))?;
            }
        } else if kept_keyframes.exists() {
            std::fs::copy(&kept_keyframes, &keyframes_path).map_err(io(&kept_keyframes))?;
            keyframes_left = true;
        }
        std::fs::rename(backup, &masks).map_err(io(backup))?;
    }
    Ok(Undone { restored: backup, masks: mask_count(&masks), kept_in, keyframes_left })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshots_are_ordered_by_time_then_by_suffix() {
        let order = |n| folder_order(n, BACKUP_PREFIX);
        assert_eq!(order("masks.backup-1700000000"), Some((1_700_000_000, 0)));
        assert_eq!(order("masks.backup-1700000000-2"), Some((1_700_000_000, 2)));
        assert!(order("masks.backup-1700000000-10") > order("masks.backup-1700000000-9"));
        assert!(order("masks.backup-1700000001") > order("masks.backup-1700000000-9"));
        assert_eq!(order("masks.undone-1700000000"), None);
        assert_eq!(order("masks.backup-x"), None);
        assert_eq!(folder_order("masks.undone-1700000000-1", UNDONE_PREFIX), Some((1_700_000_000, 1)));
    }
}
