//! `fmov masks` end to end: clicks in, a mask per frame out, earlier masks backed up, the keyframe
//! recorded; malformed clicks refused with the expected form.

mod common;

use common::*;

#[test]
fn masks_from_a_click_writes_every_frame_and_backs_up_the_old_ones() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = dir.path().join("scan");
    synth_mustard(&scan, &["--frames", "4", "--width", "320", "--height", "240", "--focal", "307"]);
    // The rendered masks are there: a run must back them up, not lose them.
    let before = std::fs::read(scan.join("masks/000002.png")).expect("mask");
    // A click in the middle of the first frame's object.
    let m = image::open(scan.join("masks/000000.png")).expect("mask").to_luma8();
    let (mut sx, mut sy, mut n) = (0u64, 0u64, 0u64);
    for (x, y, p) in m.enumerate_pixels() {
        if p.0[0] > 127 {
            (sx, sy, n) = (sx + u64::from(x), sy + u64::from(y), n + 1);
        }
    }
    let click = format!("{},{}", sx / n, sy / n);
    let out = fmov(&["masks", path_str(&scan), "--frame", "0", "--click", &click]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("4 masks written"), "{}", stdout(&out));
    for i in 0..4 {
        assert!(scan.join(format!("masks/{i:06}.png")).exists());
    }
    let backup = std::fs::read_dir(&scan)
        .expect("list")
        .filter_map(Result::ok)
        .find(|e| e.file_name().to_string_lossy().starts_with("masks.backup-"))
        .expect("a backup folder");
    assert_eq!(std::fs::read(backup.path().join("000002.png")).expect("backed up"), before);
    let keys = read_json(&scan.join("keyframes.json"));
    assert_eq!(keys["keyframes"][0]["frame"], 0);
    // The scan is still valid with the new masks.
    assert!(fmov(&["check", path_str(&scan)]).status.success());
}

#[test]
fn malformed_clicks_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = dir.path().join("scan");
    synth_mustard(&scan, &["--frames", "2", "--width", "160", "--height", "120", "--focal", "150"]);
    for bad in ["12", "a,b", "1,2,maybe"] {
        let out = fmov(&["masks", path_str(&scan), "--click", bad]);
        let msg = assert_clean_failure(&out);
        assert!(msg.contains("expected X,Y or X,Y,neg"), "{bad}: {msg}");
    }
    let out = fmov(&["masks", path_str(&scan), "--frame", "9", "--click", "10,10"]);
    let msg = assert_clean_failure(&out);
    assert!(msg.contains("frame 9 does not exist"), "{msg}");
}
