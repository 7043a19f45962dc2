//! `fmov studio [SCAN]` and `fmov` with no command: the desktop studio, on the bundled demo scan unless
//! a scan is given. Built with the `studio` feature (on by default); a headless build
//! (`--no-default-features --features onnx`) has every other command and says how to get this one.

use crate::demo;
use anyhow::{Result, bail};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scan folder to open (default: the bundled `assets/demo_scan`).
    scan: Option<PathBuf>,
}

/// `fmov` with no command: the studio with the demo scan where there is a display to show it on;
/// on a machine without one (a server, CI, an SSH session) the headless demo instead, so that the
/// README's first command does the main job everywhere.
pub fn run_default() -> Result<ExitCode> {
    if cfg!(feature = "studio") && display_available() {
        return run(&Args { scan: None });
    }
    let why = if cfg!(feature = "studio") {
        "no display (DISPLAY and WAYLAND_DISPLAY are unset), so the studio cannot open"
    } else {
        "this fmov was built without the studio (--no-default-features)"
    };
    eprintln!("fmov: {why}; running the headless demo instead (`fmov demo`; `fmov --help` lists every command)");
    demo::run(&demo::Args::default())
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let scan = args.scan.clone().unwrap_or_else(demo::demo_scan);
    if !scan.is_dir() {
        bail!("{}: not a folder; pass a scan folder (`fmov check SCAN` explains what one holds)", scan.display());
    }
    open(scan)
}

#[cfg(feature = "studio")]
fn display_available() -> bool {
    fmov_studio::display_available()
}

#[cfg(not(feature = "studio"))]
fn display_available() -> bool {
    false
}

#[cfg(feature = "studio")]
fn open(scan: PathBuf) -> Result<ExitCode> {
    if !display_available() {
        bail!(
            "no display (DISPLAY and WAYLAND_DISPLAY are unset): the studio needs a desktop session; \
             the headless commands (`fmov demo`, `fmov reconstruct`, ...) work without one"
        );
    }
    match fmov_studio::run(scan) {
        Ok(()) => Ok(ExitCode::SUCCESS),
        Err(e) => bail!("the studio could not start: {e} (the headless commands, e.g. `fmov demo`, need no window)"),
    }
}

#[cfg(not(feature = "studio"))]
fn open(_scan: PathBuf) -> Result<ExitCode> {
    bail!(
        "this fmov was built without the studio (--no-default-features); build it with `--features studio`, \
         or run `cargo run --release -p fmov-studio`"
    )
}
