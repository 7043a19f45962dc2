//! The exported GLB passes the Khronos glTF validator (npm package `gltf-validator`).
//!
//! `.ci/run` installs the validator and sets `GLTF_VALIDATOR_DIR` (the folder holding its
//! `node_modules`); without that variable the test says so and checks nothing else.

mod common;
use common::*;

#[test]
fn reconstructed_glb_passes_the_khronos_validator() {
    let Some(dir) = std::env::var_os("GLTF_VALIDATOR_DIR") else {
        eprintln!("GLTF_VALIDATOR_DIR is not set: install gltf-validator with npm (see .ci/run) to run this check");
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan = tmp.path().join("scan");
    synth_mustard(&scan, &["--frames", "12", "--width", "160", "--height", "120", "--focal", "154"]);
    let out = tmp.path().join("out");
    let o = fmov(&[
        "reconstruct",
        path_str(&scan),
        "--out",
        path_str(&out),
        "--poses",
        "gt",
        "--steps",
        "150",
        "--texture-size",
        "256",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tools/validate_gltf.mjs");
    // The vertex-coloured mesh and the textured one (TEXCOORD_0 + an embedded PNG).
    for name in ["mesh.glb", "mesh_textured.glb"] {
        let run = std::process::Command::new("node")
            .arg(&script)
            .arg(out.join(name))
            .env("GLTF_VALIDATOR_DIR", &dir)
            .current_dir(&dir)
            .output()
            .expect("node runs");
        let report = String::from_utf8_lossy(&run.stdout);
        println!("{name}: {report}");
        assert!(
            run.status.success(),
            "{name}: validator found errors: {report} {}",
            String::from_utf8_lossy(&run.stderr)
        );
        assert!(report.contains("\"errors\": 0"), "{name}: {report}");
    }
}
