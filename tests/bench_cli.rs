//! `fmov bench` end to end on a tiny scan: one ablation row run, scored and diagnosed, in the table
//! and in bench.json.

mod common;
use common::*;

#[test]
fn bench_scores_and_diagnoses_each_row() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = dir.path().join("tiny");
    synth_mustard(&scan, &["--frames", "8", "--width", "160", "--height", "120", "--focal", "160", "--seed", "4"]);
    let out = dir.path().join("bench");
    // VC alone: the cheapest row (no refinement), enough to run the whole machinery.
    let o = fmov(&["bench", path_str(&scan), "--out", path_str(&out), "--rows", "vc", "--preset", "fast"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = stdout(&o);
    assert!(
        table.contains("| scan | method | AUC_ATE | RPE_t cm | RPE_r deg | HD_RMSE mm | wall s | diagnosis |"),
        "{table}"
    );
    let row = table.lines().find(|l| l.starts_with("| tiny | VC (no refinement) |")).expect("the VC row");
    assert!(row.trim_end().ends_with("lost |"), "{row}");

    let bench = read_json(&out.join("bench.json"));
    let rows = bench.as_array().expect("a list of rows");
    assert_eq!(rows.len(), 1, "only the row asked for");
    let vc = &rows[0];
    assert_eq!(vc["row"], "vc");
    for key in ["auc_ate", "rpe_t_cm", "rpe_r_deg", "hd_rmse_mm"] {
        assert!(vc["metrics"][key].as_f64().is_some_and(f64::is_finite), "{key}: {}", vc["metrics"]);
    }
    assert_eq!(vc["frames"].as_array().map(Vec::len), Some(8), "a diagnosis per frame");
    assert!(vc["lost_frames"].is_array() && vc["held_frames"].is_array());
    // No refinement, no sharpness verdict: progressive training ends soft after a reset.
    assert_eq!(vc["blurred_surface"], false);
    assert!(out.join("tiny/vc/mesh.ply").is_file());

    let err = assert_clean_failure(&fmov(&["bench", path_str(&scan), "--out", path_str(&out), "--rows", "nope"]));
    assert!(err.contains("unknown row") && err.contains("vc+rc"), "{err}");
}
