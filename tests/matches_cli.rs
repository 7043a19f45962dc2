//! `fmov matches` end to end: it writes a matches.json that names its frames and pairs, and refuses a
//! scan without masks with a message that says what to do.

mod common;

use common::*;

#[test]
fn matches_writes_the_documented_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = dir.path().join("scan");
    // A full-length scan (about 4 degrees a frame) of the textured can, cut to its first 8 frames.
    let can = assets().join("ycb/005_tomato_soup_can/mesh.obj");
    let o = fmov(&["synth", path_str(&can), "--out", path_str(&scan), "--frames", "100", "--occluder"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for i in 8..100 {
        std::fs::remove_file(scan.join(format!("frames/{i:06}.png"))).expect("remove frame");
        std::fs::remove_file(scan.join(format!("masks/{i:06}.png"))).expect("remove mask");
    }
    std::fs::remove_dir_all(scan.join("gt")).expect("remove gt");
    let out = fmov(&["matches", path_str(&scan), "--interval", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let m = read_json(&scan.join("matches.json"));
    assert_eq!(m["format"], "fmov-matches");
    assert_eq!(m["interval"], 2);
    assert_eq!(m["frames"].as_array().map(Vec::len), Some(8));
    let pairs = m["pairs"].as_array().expect("pairs");
    assert!(!pairs.is_empty(), "no pair matched");
    for p in pairs {
        let (a, b) = (p["a"].as_u64().expect("a"), p["b"].as_u64().expect("b"));
        // Farther pairs only as flagged loop closures (frames that see the same side again).
        let loop_closure = p.get("loop_closure").and_then(|v| v.as_bool()).unwrap_or(false);
        assert!(a < b && (b - a <= 2) != loop_closure, "pair ({a}, {b}), loop closure {loop_closure}");
        for m in p["matches"].as_array().expect("matches") {
            assert_eq!(m.as_array().map(Vec::len), Some(5), "[xa, ya, xb, yb, confidence]");
        }
    }
    // Eight frames 4 degrees apart see the same side: frames 5-7 apart (20-28 degrees) close loops.
    assert!(pairs.iter().any(|p| p.get("loop_closure").is_some()), "no loop closure among {} pairs", pairs.len());
    let out = fmov(&["matches", path_str(&scan), "--interval", "2", "--no-loop-closures"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let m = read_json(&scan.join("matches.json"));
    let pairs = m["pairs"].as_array().expect("pairs");
    assert!(pairs.iter().all(|p| p.get("loop_closure").is_none() && p["b"].as_u64() <= p["a"].as_u64().map(|a| a + 2)));
}

#[test]
fn matches_without_masks_fails_cleanly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = dir.path().join("scan");
    synth_mustard(&scan, &["--frames", "3"]);
    std::fs::remove_dir_all(scan.join("masks")).expect("remove masks");
    let out = fmov(&["matches", path_str(&scan)]);
    let msg = assert_clean_failure(&out);
    assert!(msg.contains("fmov masks"), "{msg}");
    assert!(!scan.join("matches.json").exists());
}
