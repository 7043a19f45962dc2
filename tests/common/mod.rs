//! Helpers for the end-to-end tests: run the real `fmov` binary, find bundled assets.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Output;

pub fn assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets")
}

pub fn mustard_obj() -> PathBuf {
    assets().join("ycb/006_mustard_bottle/mesh.obj")
}

/// Runs `fmov args...` and returns its output; never panics on a non-zero exit.
pub fn fmov(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_fmov")).args(args).output().expect("the fmov binary runs")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts that a command failed cleanly: a non-zero exit with an `error:` line, and no panic.
pub fn assert_clean_failure(o: &Output) -> String {
    let err = stderr(o);
    assert!(!o.status.success(), "expected failure, got success; stdout: {}", stdout(o));
    assert!(!err.contains("panicked"), "panicked: {err}");
    assert_eq!(o.status.code(), Some(1), "exit code; stderr: {err}");
    assert!(err.starts_with("error:") || err.contains("\nerror:"), "{err}");
    err
}

pub fn path_str(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// `fmov synth <bundled mustard> --out OUT args...`, which must succeed.
pub fn synth_mustard(out: &Path, args: &[&str]) {
    let mesh = mustard_obj();
    let mut all = vec!["synth", path_str(&mesh), "--out", path_str(out)];
    all.extend_from_slice(args);
    let o = fmov(&all);
    assert!(o.status.success(), "fmov synth failed: {}", stderr(&o));
}

/// Reads a JSON file the commands wrote.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The Python with trimesh and pycolmap that `.ci/run` sets up (`FMOV_PYTHON`). Outside CI a missing
/// one skips the check with a message; in CI (`CI` set) it is an error, so the check always runs there.
pub fn reference_python() -> Option<PathBuf> {
    match std::env::var_os("FMOV_PYTHON") {
        Some(p) => Some(PathBuf::from(p)),
        None if std::env::var_os("CI").is_some() => panic!("FMOV_PYTHON is not set in CI (see .ci/run)"),
        None => {
            eprintln!("FMOV_PYTHON is not set: skipping the trimesh / pycolmap check (see .ci/run to set it up)");
            None
        }
    }
}

/// Runs `python tests/tools/SCRIPT args...`, which must succeed; returns its stdout.
pub fn run_python_check(python: &Path, script: &str, args: &[&str]) -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/tools").join(script);
    let o = std::process::Command::new(python).arg(&path).args(args).output().expect("python runs");
    let out = stdout(&o);
    assert!(o.status.success(), "{script} failed: {out} {}", stderr(&o));
    out
}

/// Whether the `ffmpeg` program runs; in CI it must.
pub fn ffmpeg_available() -> bool {
    let ok = std::process::Command::new("ffmpeg").arg("-version").output().is_ok_and(|o| o.status.success());
    if !ok {
        assert!(std::env::var_os("CI").is_none(), "ffmpeg is not installed in CI (see .ci/run)");
        eprintln!("ffmpeg is not installed: skipping the video checks (apt-get install ffmpeg)");
    }
    ok
}
