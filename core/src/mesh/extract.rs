//! Surface extraction from a voxel SDF: marching tetrahedra (each cell split into six tetrahedra around
//! its main diagonal, the same way in every cell, so the surface is watertight without case tables),
//! vertices shared through an edge-keyed cache; then removal of small disconnected floaters.

use super::TriMesh;
use crate::field::grid::Grid;
use nalgebra::{Point3, Vector3};
use std::collections::HashMap;

/// The six tetrahedra of a cell, as corner numbers (corner c = i + 2 j + 4 k).
const TETS: [[usize; 4]; 6] = [[0, 1, 3, 7], [0, 3, 2, 7], [0, 2, 6, 7], [0, 6, 4, 7], [0, 4, 5, 7], [0, 5, 1, 7]];

/// Zero level set of channel 0 of `sdf`, in the grid's [-1, 1]^3 coordinates, outward-facing.
pub fn extract_surface(sdf: &Grid) -> TriMesh {
    let r = sdf.res;
    let value = |i: usize, j: usize, k: usize| sdf.data[(i + r * (j + r * k)) * sdf.channels];
    let pos = |id: u32| {
        let p = sdf.voxel_position(id as usize);
        Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
    };
    let mut mesh = TriMesh::default();
    let mut cache: HashMap<(u32, u32), u32> = HashMap::new();
    let mut vertex = |a: u32, b: u32, va: f32, vb: f32, mesh: &mut TriMesh| -> u32 {
        let key = if a < b { (a, b) } else { (b, a) };
        *cache.entry(key).or_insert_with(|| {
            let t = f64::from(va / (va - vb));
            let p = pos(a) + (pos(b) - pos(a)) * t;
            mesh.positions.push(p);
            (mesh.positions.len() - 1) as u32
        })
    };
    for k in 0..r - 1 {
        for j in 0..r - 1 {
            for i in 0..r - 1 {
                let mut ids = [0u32; 8];
                let mut vals = [0f32; 8];
                let (mut neg, mut pos_count) = (0, 0);
                for c in 0..8 {
                    let (ci, cj, ck) = (i + (c & 1), j + ((c >> 1) & 1), k + ((c >> 2) & 1));
                    ids[c] = (ci + r * (cj + r * ck)) as u32;
                    vals[c] = value(ci, cj, ck);
                    if vals[c] < 0.0 { neg += 1 } else { pos_count += 1 }
                }
                if neg == 0 || pos_count == 0 {
                    continue;
                }
                for tet in TETS {
                    let inside: Vec<usize> = tet.iter().copied().filter(|&c| vals[c] < 0.0).collect();
                    let outside: Vec<usize> = tet.iter().copied().filter(|&c| vals[c] >= 0.0).collect();
                    let mut edge =
                        |a: usize, b: usize, mesh: &mut TriMesh| vertex(ids[a], ids[b], vals[a], vals[b], mesh);
                    let tris: Vec<[u32; 3]> = match (inside.len(), outside.len()) {
                        (1, 3) => {
                            let a = inside[0];
                            vec![[
                                edge(a, outside[0], &mut mesh),
                                edge(a, outside[1], &mut mesh),
                                edge(a, outside[2], &mut mesh),
                            ]]
                        }
                        (3, 1) => {
                            let a = outside[0];
                            vec![[
                                edge(inside[0], a, &mut mesh),
                                edge(inside[1], a, &mut mesh),
                                edge(inside[2], a, &mut mesh),
                            ]]
                        }
                        (2, 2) => {
                            let (a, b, c, d) = (inside[0], inside[1], outside[0], outside[1]);
                            let (ac, ad, bd, bc) = (
                                edge(a, c, &mut mesh),
                                edge(a, d, &mut mesh),
                                edge(b, d, &mut mesh),
                                edge(b, c, &mut mesh),
                            );
                            vec![[ac, ad, bd], [ac, bd, bc]]
                        }
                        _ => Vec::new(),
                    };
                    // Orient each triangle so that its normal points from the inside corners outwards.
                    let centroid =
                        |cs: &[usize]| cs.iter().map(|&c| pos(ids[c]).coords).sum::<Vector3<f64>>() / cs.len() as f64;
                    let outward = centroid(&outside) - centroid(&inside);
                    for mut t in tris {
                        let [p0, p1, p2] = t.map(|v| mesh.positions[v as usize]);
                        if (p1 - p0).cross(&(p2 - p0)).dot(&outward) < 0.0 {
                            t.swap(1, 2);
                        }
                        if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                            mesh.triangles.push(t);
                        }
                    }
                }
            }
        }
    }
    mesh
}

/// Keeps the connected components with at least `min_fraction` of the largest one's triangles.
pub fn remove_floaters(mesh: &TriMesh, min_fraction: f64) -> TriMesh {
    let n = mesh.positions.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    for t in &mesh.triangles {
        for e in [(t[0], t[1]), (t[1], t[2])] {
            let (a, b) = (find(&mut parent, e.0), find(&mut parent, e.1));
            if a != b {
                parent[a as usize] = b;
            }
        }
    }
    let mut sizes: HashMap<u32, usize> = HashMap::new();
    let roots: Vec<u32> = mesh.triangles.iter().map(|t| find(&mut parent, t[0])).collect();
    for r in &roots {
        *sizes.entry(*r).or_default() += 1;
    }
    let largest = sizes.values().copied().max().unwrap_or(0);
    let keep = |r: &u32| sizes[r] as f64 >= min_fraction * largest as f64;
    let mut remap = vec![u32::MAX; n];
    let mut out = TriMesh::default();
    for (t, r) in mesh.triangles.iter().zip(&roots) {
        if !keep(r) {
            continue;
        }
        let tri = t.map(|v| {
            if remap[v as usize] == u32::MAX {
                remap[v as usize] = out.positions.len() as u32;
                out.positions.push(mesh.positions[v as usize]);
            }
            remap[v as usize]
        });
        out.triangles.push(tri);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_is_extracted_closed_and_accurate() {
        let grid = Grid::new(40, 1, |p| vec![(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.6]);
        let mesh = extract_surface(&grid);
        assert!(mesh.triangles.len() > 1000);
        for p in &mesh.positions {
            assert!((p.coords.norm() - 0.6).abs() < 0.01, "{}", p.coords.norm());
        }
        // Closed: every edge is shared by exactly two triangles, with opposite directions.
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for t in &mesh.triangles {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *edges.entry((a, b)).or_default() += 1;
                assert!(edges[&(a, b)] == 1, "edge used twice in one direction");
            }
        }
        for &(a, b) in edges.keys() {
            assert!(edges.contains_key(&(b, a)), "open edge");
        }
        // Outward: the enclosed volume (divergence theorem) is positive and close to the sphere's.
        let volume: f64 = mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| mesh.positions[v as usize].coords);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum();
        let expected = 4.0 / 3.0 * std::f64::consts::PI * 0.6_f64.powi(3);
        assert!((volume - expected).abs() / expected < 0.02, "{volume} vs {expected}");
    }

    #[test]
    fn floaters_are_removed() {
        let grid = Grid::new(40, 1, |p| {
            let big = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.5;
            let small = ((p[0] - 0.85).powi(2) + (p[1] - 0.85).powi(2) + p[2] * p[2]).sqrt() - 0.08;
            vec![big.min(small)]
        });
        let mesh = extract_surface(&grid);
        let clean = remove_floaters(&mesh, 0.05);
        assert!(clean.triangles.len() < mesh.triangles.len());
        assert!(clean.positions.iter().all(|p| p.coords.norm() < 0.6));
    }
}
