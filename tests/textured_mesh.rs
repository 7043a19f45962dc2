//! The textured mesh (`mesh_textured.glb` / `.obj`): rendered from the ground-truth poses of frames
//! the reconstruction did not see, it matches them better than the vertex-coloured mesh does, and it
//! loads back (here and in trimesh) with its texture.

mod common;
use common::*;
use fmov_core::mesh::TriMesh;
use fmov_core::scan::Scan;
use fmov_core::synth::raster::{lit, rasterise};
use fmov_core::synth::texture::sample_bilinear;
use std::path::Path;

/// `mesh` rendered from `pose` with the synthetic scan's own headlight shading (the colour field is
/// baked as seen head-on, so the same shading applies to both meshes); PSNR in dB against the frame
/// over the pixels inside its mask.
fn masked_psnr(mesh: &TriMesh, scan: &Scan, frame: usize, pose: &nalgebra::Isometry3<f64>) -> f64 {
    let k = scan.camera.intrinsics;
    let normals = mesh.vertex_normals();
    let image = scan.load_frame(frame).expect("frame");
    let mask = scan.load_mask(frame).expect("mask").expect("mask present");
    let g = rasterise(mesh, pose, &k);
    let mut pairs: Vec<([f32; 3], [f32; 3])> = Vec::new();
    for y in 0..k.height {
        for x in 0..k.width {
            let i = (y * k.width + x) as usize;
            if mask.get_pixel(x, y).0[0] <= 127 {
                continue;
            }
            let t = g.triangle[i];
            let rendered = if t == u32::MAX {
                [0.0; 3]
            } else {
                let tri = mesh.triangles[t as usize];
                let b = g.bary[i];
                let mut n = nalgebra::Vector3::zeros();
                for (v, w) in tri.iter().zip([1.0 - b[0] - b[1], b[0], b[1]]) {
                    n += normals[*v as usize] * f64::from(w);
                }
                let n = pose.rotation * n.normalize();
                let view =
                    nalgebra::Vector3::new((f64::from(x) - k.cx) / k.fx, (f64::from(y) - k.cy) / k.fy, 1.0).normalize();
                lit(colour(mesh, t, b), &n, &view)
            };
            pairs.push((rendered, image.get_pixel(x, y).0.map(|c| f32::from(c) / 255.0)));
        }
    }
    // Exposure-normalised: each channel gets its least-squares gain first, so a mesh is not scored on
    // how its colours were baked relative to the shading (head-on or averaged) but on their detail.
    let mut sq = 0.0f64;
    for c in 0..3 {
        let (rt, rr) = pairs.iter().fold((0.0f64, 0.0f64), |(rt, rr), (r, t)| {
            (rt + f64::from(r[c]) * f64::from(t[c]), rr + f64::from(r[c]) * f64::from(r[c]))
        });
        let gain = if rr > 0.0 { rt / rr } else { 1.0 };
        sq += pairs.iter().map(|(r, t)| (gain * f64::from(r[c]) - f64::from(t[c])).powi(2)).sum::<f64>();
    }
    10.0 * (1.0 / (sq / (3 * pairs.len()).max(1) as f64)).log10()
}

fn colour(mesh: &TriMesh, t: u32, b: [f32; 2]) -> [f32; 3] {
    let tri = mesh.triangles[t as usize];
    let w = [1.0 - b[0] - b[1], b[0], b[1]];
    match (&mesh.texture, &mesh.uvs, &mesh.colors) {
        (Some(tex), Some(uvs), _) => {
            let (mut u, mut v) = (0.0, 0.0);
            for (i, wi) in tri.iter().zip(w) {
                u += uvs[*i as usize][0] * wi;
                v += uvs[*i as usize][1] * wi;
            }
            sample_bilinear(tex, u, v)
        }
        (_, _, Some(colors)) => {
            let mut c = [0.0; 3];
            for (i, wi) in tri.iter().zip(w) {
                for k in 0..3 {
                    c[k] += f32::from(colors[*i as usize][k]) / 255.0 * wi;
                }
            }
            c
        }
        _ => panic!("the mesh has neither a texture nor vertex colours"),
    }
}

/// Mean PSNR over the odd frames: the reconstruction saw only the even ones.
fn held_out_psnr(mesh_path: &Path, scan: &Scan, poses: &[nalgebra::Isometry3<f64>]) -> f64 {
    let mesh = TriMesh::load(mesh_path).expect("mesh loads");
    let frames: Vec<usize> = (1..poses.len()).step_by(2).collect();
    frames.iter().map(|&f| masked_psnr(&mesh, scan, f, &poses[f])).sum::<f64>() / frames.len() as f64
}

/// Copies the even frames of `scan` (frames, masks, camera, their ground-truth poses) to `out`.
fn even_frames(scan: &Scan, out: &Path) {
    for sub in ["frames", "masks", "gt"] {
        std::fs::create_dir_all(out.join(sub)).expect("mkdir");
    }
    std::fs::copy(scan.root.join("camera.json"), out.join("camera.json")).expect("camera");
    let poses = scan.gt_poses().expect("gt").expect("gt present");
    let mut kept = Vec::new();
    for (i, entry) in scan.frames.iter().enumerate().step_by(2) {
        let name = entry.image.file_name().expect("name");
        std::fs::copy(&entry.image, out.join("frames").join(name)).expect("frame");
        let mask = entry.mask.as_ref().expect("mask");
        std::fs::copy(mask, out.join("masks").join(mask.file_name().expect("name"))).expect("mask");
        kept.push(Some(poses[i]));
    }
    fmov_core::scan::write_poses(&out.join("gt/poses.json"), &kept).expect("poses");
}

#[test]
fn the_textured_mesh_renders_closer_to_the_frames_than_the_vertex_colours() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan_dir = tmp.path().join("scan");
    // A hand-free synthetic scan: every masked pixel shows the object, so PSNR measures colour alone.
    synth_mustard(&scan_dir, &["--frames", "24", "--width", "640", "--height", "480", "--focal", "900", "--seed", "2"]);
    let scan = Scan::open(&scan_dir).expect("scan");
    let train_dir = tmp.path().join("even");
    even_frames(&scan, &train_dir);
    let out = tmp.path().join("out");
    let o = fmov(&[
        "reconstruct",
        path_str(&train_dir),
        "--out",
        path_str(&out),
        "--poses",
        "gt",
        "--preset",
        "fast",
        "--texture-size",
        "1024",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report = read_json(&out.join("report.json"));
    assert_eq!(report["unit"], "metre");
    assert_eq!(report["textured_mesh"]["texture_size"], 1024);
    let poses = scan.gt_poses().expect("gt poses").expect("gt present");

    let vertex = held_out_psnr(&out.join("mesh.glb"), &scan, &poses);
    let textured = held_out_psnr(&out.join("mesh_textured.glb"), &scan, &poses);
    let textured_obj = held_out_psnr(&out.join("mesh_textured.obj"), &scan, &poses);
    let gt = held_out_psnr(&mustard_obj(), &scan, &poses);
    println!("gt textured mesh: {gt:.2} dB");
    println!(
        "held-out PSNR inside the masks: vertex colours {vertex:.2} dB, texture {textured:.2} dB (obj {textured_obj:.2})"
    );
    assert!(vertex > 15.0, "the vertex-coloured mesh itself is plausible: {vertex:.2} dB");
    assert!(textured > vertex + 0.3, "texture {textured:.2} dB vs vertex colours {vertex:.2} dB");
    assert!((textured_obj - textured).abs() < 0.05, "OBJ + MTL + PNG and GLB carry the same texture");
    if let Some(python) = reference_python() {
        for name in ["mesh_textured.glb", "mesh_textured.obj"] {
            let summary = run_python_check(&python, "check_trimesh.py", &[path_str(&out.join(name))]);
            println!("trimesh {name}: {summary}");
            assert!(summary.contains("[1024, 1024]"), "{summary}");
        }
    }
}
