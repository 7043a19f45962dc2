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
