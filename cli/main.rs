//! `fmov`: the engine's command line. Every command but `studio` is headless; the studio comes in
//! through the `studio` feature (default), and `--no-default-features` builds a binary with no GUI crates.

/// `println!` for the commands' output. A reader that has gone away (`fmov eval ... | head`) ends the
/// program quietly (status 0), as Unix tools do, instead of the panic `println!` gives.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout().lock(), $($arg)*) {
            $crate::stdout_failed(&e);
        }
    }};
}

mod bench;
mod check;
mod demo;
mod eval;
mod export;
mod import;
mod masks;
mod matches;
mod outputs;
mod plugins;
mod pose_free;
mod reconstruct;
mod studio;
mod synth;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(
    name = "fmov",
    version,
    about = "Free-moving object reconstruction and pose estimation from monocular RGB video"
)]
struct Cli {
    /// With no command: the studio on the bundled demo scan (the headless demo where there is no display).
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Open the desktop studio on a scan folder (default: the bundled demo scan).
    Studio(studio::Args),
    /// Reconstruct the bundled demo scan and print its metrics.
    Demo(demo::Args),
    /// Validate a scan folder and print its summary; exits non-zero with the reason when invalid.
    Check(check::Args),
    /// Render a textured mesh (OBJ+MTL+texture, glTF/GLB) into a synthetic scan with ground truth.
    Synth(synth::Args),
    /// Reconstruct the object (mesh + poses) of a scan.
    Reconstruct(reconstruct::Args),
    /// Segment a frame from clicks and propagate the mask through the scan; writes SCAN/masks/.
    Masks(masks::Args),
    /// 2D matches between frames up to --interval apart, inside the masks; writes SCAN/matches.json.
    Matches(matches::Args),
    /// Run the paper's ablations (and the known-pose row) on scans and print the table.
    Bench(bench::Args),
    /// Write a result's poses (and points) for other tools: nerfstudio / instant-ngp or COLMAP.
    Export(export::Args),
    /// Make a scan folder from a transforms.json dataset, a COLMAP model, an image folder or a video.
    Import(import::Args),
    /// Score a result folder (poses.json + mesh) against a scan's ground truth; writes metrics.json.
    Eval(eval::Args),
}

/// Standard output cannot be written: a closed pipe is the reader's choice, anything else an error.
fn stdout_failed(e: &std::io::Error) -> ! {
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        std::process::exit(0);
    }
    eprintln!("error: writing to standard output: {e}");
    std::process::exit(1)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let Some(command) = cli.command else {
        return finish(studio::run_default());
    };
    let result = match command {
        Command::Studio(args) => studio::run(&args),
        Command::Check(args) => check::run(&args),
        Command::Demo(args) => demo::run(&args),
        Command::Synth(args) => synth::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Matches(args) => matches::run(&args),
        Command::Masks(args) => masks::run(&args),
        Command::Reconstruct(args) => reconstruct::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Export(args) => export::run(&args),
        Command::Import(args) => import::run(&args),
    };
    finish(result)
}

fn finish(result: anyhow::Result<ExitCode>) -> ExitCode {
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
