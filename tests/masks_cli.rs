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
    // The same command again (as after a Ctrl-C) keeps the keyframe's mask and says so.
    let keyframe = std::fs::read(scan.join("masks/000000.png")).expect("mask");
    let out = fmov(&["masks", path_str(&scan), "--frame", "0", "--click", &click]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("the same clicks as its keyframe's"), "{}", stdout(&out));
    assert_eq!(std::fs::read(scan.join("masks/000000.png")).expect("mask"), keyframe);
}

/// `--undo` puts back the masks from before the last run (here the rendered ones), keeps the
/// undone ones, and says when nothing is left to undo.
#[test]
fn undo_puts_back_the_masks_from_before_the_run_and_redo_takes_it_back() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = dir.path().join("scan");
    synth_mustard(&scan, &["--frames", "3", "--width", "320", "--height", "240", "--focal", "307"]);
    let rendered: Vec<Vec<u8>> =
        (0..3).map(|i| std::fs::read(scan.join(format!("masks/{i:06}.png"))).expect("mask")).collect();
    // A click on the background beside the object: masks a user would want to undo.
    let out = fmov(&["masks", path_str(&scan), "--click", "5,5"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let made: Vec<Vec<u8>> =
        (0..3).map(|i| std::fs::read(scan.join(format!("masks/{i:06}.png"))).expect("mask")).collect();
    assert_ne!(made, rendered, "the click changed nothing: this tests nothing");

    let out = fmov(&["masks", path_str(&scan), "--undo"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("3 masks put back"), "{}", stdout(&out));
    for (i, r) in rendered.iter().enumerate() {
        assert_eq!(&std::fs::read(scan.join(format!("masks/{i:06}.png"))).expect("mask"), r, "frame {i}");
    }
    assert!(!scan.join("keyframes.json").exists(), "no keyframes before the click");
    let undone = std::fs::read_dir(&scan)
        .expect("list")
        .filter_map(Result::ok)
        .find(|e| e.file_name().to_string_lossy().starts_with("masks.undone-"))
        .expect("the undone masks are kept");
    assert_eq!(std::fs::read(undone.path().join("000001.png")).expect("kept"), made[1]);
    assert!(fmov(&["check", path_str(&scan)]).status.success());

    let msg = assert_clean_failure(&fmov(&["masks", path_str(&scan), "--undo"]));
    assert!(msg.contains("nothing to undo"), "{msg}");
    let out = fmov(&["masks", path_str(&scan), "--undo", "--click", "5,5"]);
    assert!(!out.status.success() && stderr(&out).contains("cannot be used with"), "{}", stderr(&out));

    // --redo takes the undo back: the click's masks and keyframe again, then nothing left to redo.
    let out = fmov(&["masks", path_str(&scan), "--redo"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("redone: 3 masks"), "{}", stdout(&out));
    for (i, m) in made.iter().enumerate() {
        assert_eq!(&std::fs::read(scan.join(format!("masks/{i:06}.png"))).expect("mask"), m, "frame {i}");
    }
    assert!(scan.join("keyframes.json").is_file());
    let msg = assert_clean_failure(&fmov(&["masks", path_str(&scan), "--redo"]));
    assert!(msg.contains("nothing to redo"), "{msg}");
    let out = fmov(&["masks", path_str(&scan), "--undo"]);
    assert!(out.status.success() && stdout(&out).contains("3 masks put back"), "{}", stdout(&out));
    assert_eq!(std::fs::read(scan.join("masks/000001.png")).expect("mask"), rendered[1]);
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
