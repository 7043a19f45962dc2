//! The textured mesh (`mesh_textured.glb` / `.obj`): rendered from the ground-truth poses it matches
//! the input frames better than the vertex-coloured mesh, and it loads back with its texture.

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
    let (mut sq, mut n) = (0.0f64, 0usize);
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
                let view = nalgebra::Vector3::new((f64::from(x) - k.cx) / k.fx, (f64::from(y) - k.cy) / k.fy, 1.0).normalize();
                lit(colour(mesh, t, b), &n, &view)
            };
            let truth = image.get_pixel(x, y).0;
            for c in 0..3 {
                let d = f64::from(rendered[c]) - f64::from(truth[c]) / 255.0;
                sq += d * d;
            }
            n += 3;
        }
    }
    10.0 * (1.0 / (sq / n.max(1) as f64)).log10()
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

fn mean_psnr(mesh_path: &Path, scan: &Scan, poses: &[nalgebra::Isometry3<f64>]) -> f64 {
    let mesh = TriMesh::load(mesh_path).expect("mesh loads");
    let frames: Vec<usize> = (0..poses.len()).step_by(3).collect();
    frames.iter().map(|&f| masked_psnr(&mesh, scan, f, &poses[f])).sum::<f64>() / frames.len() as f64
}

#[test]
fn the_textured_mesh_renders_closer_to_the_frames_than_the_vertex_colours() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scan_dir = tmp.path().join("scan");
    // A hand-free synthetic scan: every masked pixel shows the object, so PSNR measures colour alone.
    synth_mustard(&scan_dir, &["--frames", "24", "--width", "640", "--height", "480", "--focal", "900", "--seed", "2"]);
    let out = tmp.path().join("out");
    let o = fmov(&[
        "reconstruct",
        path_str(&scan_dir),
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
    let scan = Scan::open(&scan_dir).expect("scan");
    let poses = scan.gt_poses().expect("gt poses").expect("gt present");

    let vertex = mean_psnr(&out.join("mesh.glb"), &scan, &poses);
    let textured = mean_psnr(&out.join("mesh_textured.glb"), &scan, &poses);
    let textured_obj = mean_psnr(&out.join("mesh_textured.obj"), &scan, &poses);
    let gt = mean_psnr(&mustard_obj(), &scan, &poses);
    println!("gt textured mesh: {gt:.2} dB");
    println!("PSNR inside the masks: vertex colours {vertex:.2} dB, texture {textured:.2} dB (obj {textured_obj:.2})");
    assert!(vertex > 15.0, "the vertex-coloured mesh itself is plausible: {vertex:.2} dB");
    assert!(textured > vertex + 0.3, "texture {textured:.2} dB vs vertex colours {vertex:.2} dB");
    assert!((textured_obj - textured).abs() < 0.05, "OBJ + MTL + PNG and GLB carry the same texture");
}
