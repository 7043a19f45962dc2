//! Helpers shared by the core's integration tests: bundled meshes and small synthetic scans.
#![allow(dead_code)]

use fmov_core::mesh::TriMesh;
use fmov_core::scan::Scan;
use fmov_core::synth::{SynthOptions, synthesize};
use std::path::PathBuf;

/// A mesh of `assets/ycb/<name>/mesh.obj`, e.g. `006_mustard_bottle`.
pub fn bundled_mesh(name: &str) -> TriMesh {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/ycb").join(name).join("mesh.obj");
    TriMesh::load(&path).expect("bundled mesh")
}

/// A synthetic scan of a bundled mesh in a temporary folder (kept alive by the returned guard).
pub fn synthetic_scan(mesh: &str, options: &SynthOptions) -> (tempfile::TempDir, Scan) {
    let dir = tempfile::tempdir().expect("tempdir");
    synthesize(&bundled_mesh(mesh), options, dir.path(), false, &|_| {}).expect("synth");
    let scan = Scan::open(dir.path()).expect("open");
    (dir, scan)
}

/// Keeps the first `n` frames of a scan (frames, masks and ground-truth poses).
pub fn first_frames(scan: fmov_core::scan::Scan, n: usize) -> fmov_core::scan::Scan {
    for f in &scan.frames[n..] {
        std::fs::remove_file(&f.image).expect("remove frame");
        if let Some(m) = &f.mask {
            std::fs::remove_file(m).expect("remove mask");
        }
    }
    let poses: Vec<_> = scan.gt_poses().expect("gt").expect("gt poses").into_iter().take(n).map(Some).collect();
    fmov_core::scan::write_poses(&scan.root.join("gt/poses.json"), &poses).expect("poses");
    fmov_core::scan::Scan::open(&scan.root).expect("reopen")
}

/// Copies a file or a folder tree (a scan) to `to`.
pub fn copy_tree(from: &std::path::Path, to: &std::path::Path) {
    if from.is_dir() {
        std::fs::create_dir_all(to).expect("mkdir");
        for e in std::fs::read_dir(from).expect("list") {
            let e = e.expect("entry");
            copy_tree(&e.path(), &to.join(e.file_name()));
        }
    } else {
        std::fs::copy(from, to).expect("copy");
    }
}
