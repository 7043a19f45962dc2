//! UV atlas for an extracted mesh: charts by box projection, packed into one square texture.
//!
//! Marching-tetrahedra meshes are closed, smooth and dense, so the simple, robust scheme suffices:
//! every face joins the axis direction (of six) its normal is closest to, labels are smoothed so charts
//! are not shredded by staircase normals, connected faces of one label form a chart, and each chart is
//! projected orthographically onto its axis plane. All faces of a chart face its axis (cosine >
//! `MIN_COSINE`), so the projection never flips a triangle and stretches by at most 1 / `MIN_COSINE`;
//! a chart whose projection still overlaps itself (a surface that is not a height field over the
//! plane) is split until it does not. Charts are packed on shelves at one texel density, with
//! `padding` free texels around each so that baked colours can be dilated into them.

use super::TriMesh;
use nalgebra::{Point3, Vector3};
use std::collections::HashMap;
use thiserror::Error;

/// Faces whose normal is further than this from every allowed axis keep their first label.
const MIN_COSINE: f64 = 0.35;
/// Label smoothing passes (each a majority vote over the edge neighbours).
const SMOOTHING_PASSES: usize = 4;
/// Charts of fewer faces than this join a neighbouring chart where the normals allow it.
const SMALL_CHART: usize = 40;
/// The least cosine between a merged face's normal and its new chart's axis (stretch <= 1 / this).
const MERGE_COSINE: f64 = 0.15;
const MERGE_ROUNDS: usize = 4;
/// Charts are packed at a density that would fill this share of the texture, shrunk until they fit.
const TARGET_FILL: f64 = 0.9;
/// The overlap check rasterises a chart at up to this many texels along its longer side.
const OVERLAP_CHECK_TEXELS: f64 = 512.0;

#[derive(Debug, Error)]
pub enum AtlasError {
    #[error("the mesh has no triangles to unwrap")]
    Empty,
    #[error("texture size {0} is too small for an atlas (use at least 64)")]
    TooSmall(u32),
    #[error("the mesh's {charts} charts do not fit a {size} x {size} texture; use a larger texture size")]
    DoesNotFit { charts: usize, size: u32 },
}

/// One chart's triangles in texel coordinates (x right, y down), for baking.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Triangle indices into the atlas mesh.
    pub triangles: Vec<usize>,
}

/// A mesh with per-vertex texture coordinates (vertices split along chart seams) and its charts.
#[derive(Debug, Clone)]
pub struct Atlas {
    /// `uvs` in glTF convention (origin top-left, v down), in [0, 1]; colours and texture are not set.
    pub mesh: TriMesh,
    /// For each atlas vertex, the vertex of the input mesh it copies (to carry vertex attributes over).
    pub source_vertex: Vec<u32>,
    pub charts: Vec<Chart>,
    pub size: u32,
    /// Texels per mesh unit.
    pub texel_density: f64,
}

/// Unwraps `mesh` into a `size` x `size` atlas with `padding` texels around every chart.
pub fn unwrap(mesh: &TriMesh, size: u32, padding: u32) -> Result<Atlas, AtlasError> {
    if mesh.triangles.is_empty() {
        return Err(AtlasError::Empty);
    }
    if size < 64 {
        return Err(AtlasError::TooSmall(size));
    }
    let normals: Vec<Vector3<f64>> = (0..mesh.triangles.len())
        .map(|t| {
            let [a, b, c] = mesh.triangle(t);
            (b - a).cross(&(c - a)).try_normalize(1e-300).unwrap_or_else(Vector3::z)
        })
        .collect();
    let neighbours = face_neighbours(mesh);
    let mut labels = smoothed_labels(&normals, &neighbours);
    merge_small_charts(&normals, &neighbours, &mut labels);
    let mut charts = Vec::new();
    for component in components(&labels, &neighbours, (0..mesh.triangles.len()).collect()) {
        split_until_injective(mesh, &labels, &neighbours, component, &mut charts);
    }
    let projected: Vec<Projected> = charts.iter().map(|c| project(mesh, &labels, c)).collect();
    let (placements, density) = pack(&projected, size, padding)?;

    // Vertices are split per chart: a seam vertex gets one copy in each chart it belongs to.
    let mut out = TriMesh::default();
    let mut source_vertex = Vec::new();
    let mut uvs = Vec::new();
    let mut out_charts = Vec::with_capacity(charts.len());
    let inv = 1.0 / f64::from(size);
    for ((faces, proj), origin) in charts.iter().zip(&projected).zip(&placements) {
        let mut local: HashMap<u32, u32> = HashMap::new();
        let mut chart = Chart { triangles: Vec::with_capacity(faces.len()) };
        for &f in faces {
            let tri = mesh.triangles[f].map(|v| {
                *local.entry(v).or_insert_with(|| {
                    let p = mesh.positions[v as usize];
                    let (u, w) = proj.coordinates(&p);
                    let x = origin.0 + f64::from(padding) + (u - proj.min.0) * density;
                    let y = origin.1 + f64::from(padding) + (w - proj.min.1) * density;
                    out.positions.push(p);
                    source_vertex.push(v);
                    uvs.push([(x * inv) as f32, (y * inv) as f32]);
                    (out.positions.len() - 1) as u32
                })
            });
            chart.triangles.push(out.triangles.len());
            out.triangles.push(tri);
        }
        out_charts.push(chart);
    }
    out.uvs = Some(uvs);
    Ok(Atlas { mesh: out, source_vertex, charts: out_charts, size, texel_density: density })
}

/// The three edge-adjacent faces of each face (fewer on open borders or non-manifold edges).
fn face_neighbours(mesh: &TriMesh) -> Vec<Vec<usize>> {
    let mut edges: HashMap<(u32, u32), Vec<usize>> = HashMap::with_capacity(mesh.triangles.len() * 3 / 2);
    for (t, tri) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            edges.entry((a.min(b), a.max(b))).or_default().push(t);
        }
    }
    let mut neighbours = vec![Vec::with_capacity(3); mesh.triangles.len()];
    for faces in edges.values() {
        for &f in faces {
            neighbours[f].extend(faces.iter().copied().filter(|&g| g != f));
        }
    }
    neighbours
}

const AXES: [[f64; 3]; 6] =
    [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]];

fn axis(label: u8) -> Vector3<f64> {
    Vector3::from(AXES[label as usize])
}

/// Closest axis per face, then majority votes among neighbours restricted to axes the face still faces.
fn smoothed_labels(normals: &[Vector3<f64>], neighbours: &[Vec<usize>]) -> Vec<u8> {
    let mut labels: Vec<u8> = normals
        .iter()
        .map(|n| (0..6u8).max_by(|&a, &b| axis(a).dot(n).total_cmp(&axis(b).dot(n))).unwrap_or(0))
        .collect();
    for _ in 0..SMOOTHING_PASSES {
        let previous = labels.clone();
        for (f, n) in normals.iter().enumerate() {
            let mut votes = [0usize; 6];
            votes[previous[f] as usize] += 1;
            for &g in &neighbours[f] {
                votes[previous[g] as usize] += 1;
            }
            let best = (0..6u8)
                .filter(|&l| axis(l).dot(n) > MIN_COSINE)
                .max_by_key(|&l| (votes[l as usize], l == previous[f]));
            if let Some(best) = best {
                labels[f] = best;
            }
        }
    }
    labels
}

/// Relabels charts of fewer than `SMALL_CHART` faces to the label most of their border neighbours have,
/// where every face of the chart still faces that axis (cosine > `MERGE_COSINE`): slivers left between
/// large charts would each cost a padded rectangle.
fn merge_small_charts(normals: &[Vector3<f64>], neighbours: &[Vec<usize>], labels: &mut [u8]) {
    for _ in 0..MERGE_ROUNDS {
        let mut changed = false;
        for chart in components(labels, neighbours, (0..labels.len()).collect()) {
            if chart.len() >= SMALL_CHART {
                continue;
            }
            let own = labels[chart[0]];
            let mut votes = [0usize; 6];
            for &f in &chart {
                for &g in &neighbours[f] {
                    if labels[g] != own {
                        votes[labels[g] as usize] += 1;
                    }
                }
            }
            let best = (0..6u8)
                .filter(|&l| votes[l as usize] > 0)
                .filter(|&l| chart.iter().all(|&f| axis(l).dot(&normals[f]) > MERGE_COSINE))
                .max_by_key(|&l| votes[l as usize]);
            if let Some(best) = best {
                for &f in &chart {
                    labels[f] = best;
                }
                changed = true;
            }
        }
        if !changed {
            return;
        }
    }
}

/// Connected components of `faces` (edge adjacency, same label).
fn components(labels: &[u8], neighbours: &[Vec<usize>], faces: Vec<usize>) -> Vec<Vec<usize>> {
    let member: std::collections::HashSet<usize> = faces.iter().copied().collect();
    let mut seen = std::collections::HashSet::with_capacity(faces.len());
    let mut out = Vec::new();
    for &start in &faces {
        if !seen.insert(start) {
            continue;
        }
        let mut component = vec![start];
        let mut next = 0;
        while next < component.len() {
            let f = component[next];
            next += 1;
            for &g in &neighbours[f] {
                if labels[g] == labels[f] && member.contains(&g) && seen.insert(g) {
                    component.push(g);
                }
            }
        }
        out.push(component);
    }
    out
}

/// A chart's orthographic projection onto the plane of its axis.
#[derive(Debug)]
struct Projected {
    /// Indices of the two coordinates kept, ordered so the projection keeps the triangles' winding.
    keep: (usize, usize),
    min: (f64, f64),
    max: (f64, f64),
}

impl Projected {
    fn coordinates(&self, p: &Point3<f64>) -> (f64, f64) {
        (p[self.keep.0], p[self.keep.1])
    }
}

fn project(mesh: &TriMesh, labels: &[u8], faces: &[usize]) -> Projected {
    let label = labels[faces[0]];
    let dominant = (label / 2) as usize;
    let (a, b) = ((dominant + 1) % 3, (dominant + 2) % 3);
    // Viewed from the +axis side (a, b) is counter-clockwise; from the -axis side swap them.
    let keep = if label.is_multiple_of(2) { (a, b) } else { (b, a) };
    let mut proj = Projected { keep, min: (f64::INFINITY, f64::INFINITY), max: (f64::NEG_INFINITY, f64::NEG_INFINITY) };
    for &f in faces {
        for v in mesh.triangles[f] {
            let (u, w) = proj.coordinates(&mesh.positions[v as usize]);
            proj.min = (proj.min.0.min(u), proj.min.1.min(w));
            proj.max = (proj.max.0.max(u), proj.max.1.max(w));
        }
    }
    proj
}

/// Pushes `faces` (one connected chart) to `out`, halving it along its longer extent, and then into
/// connected pieces, for as long as its projection overlaps itself.
fn split_until_injective(
    mesh: &TriMesh,
    labels: &[u8],
    neighbours: &[Vec<usize>],
    faces: Vec<usize>,
    out: &mut Vec<Vec<usize>>,
) {
    let proj = project(mesh, labels, &faces);
    if faces.len() == 1 || !overlaps(mesh, &proj, &faces) {
        out.push(faces);
        return;
    }
    let horizontal = proj.max.0 - proj.min.0 >= proj.max.1 - proj.min.1;
    let centre = |f: usize| {
        let [a, b, c] = mesh.triangle(f);
        let (u, w) = proj.coordinates(&Point3::from((a.coords + b.coords + c.coords) / 3.0));
        if horizontal { u } else { w }
    };
    let mut keyed: Vec<(f64, usize)> = faces.iter().map(|&f| (centre(f), f)).collect();
    keyed.sort_by(|x, y| x.0.total_cmp(&y.0));
    let half = keyed.len() / 2;
    for part in [&keyed[..half], &keyed[half..]] {
        let part: Vec<usize> = part.iter().map(|&(_, f)| f).collect();
        for piece in components(labels, neighbours, part) {
            split_until_injective(mesh, labels, neighbours, piece, out);
        }
    }
}

/// Whether two triangles of the chart cover one texel centre (at a check resolution).
fn overlaps(mesh: &TriMesh, proj: &Projected, faces: &[usize]) -> bool {
    let extent = (proj.max.0 - proj.min.0).max(proj.max.1 - proj.min.1);
    if extent <= 0.0 {
        return false;
    }
    let scale = OVERLAP_CHECK_TEXELS / extent;
    let w = ((proj.max.0 - proj.min.0) * scale).ceil() as usize + 1;
    let h = ((proj.max.1 - proj.min.1) * scale).ceil() as usize + 1;
    let mut covered = vec![false; w * h];
    for &f in faces {
        let corners = mesh.triangles[f].map(|v| {
            let (u, t) = proj.coordinates(&mesh.positions[v as usize]);
            ((u - proj.min.0) * scale, (t - proj.min.1) * scale)
        });
        let mut clash = false;
        for_texels(&corners, w, h, 1e-9, |x, y, _| {
            let cell = &mut covered[y * w + x];
            clash |= *cell;
            *cell = true;
        });
        if clash {
            return true;
        }
    }
    false
}

/// Calls `f(x, y, barycentrics)` for every texel whose centre lies inside the triangle `c` (texel
/// units); `inset` > 0 excludes centres on the edges (so neighbours never both claim one), < 0 widens.
pub(crate) fn for_texels(
    c: &[(f64, f64); 3],
    width: usize,
    height: usize,
    inset: f64,
    mut f: impl FnMut(usize, usize, [f64; 3]),
) {
    let area = edge(c[0], c[1], c[2]);
    if area.abs() < 1e-18 {
        return;
    }
    let lo_x = c.iter().map(|p| p.0).fold(f64::INFINITY, f64::min).floor().max(0.0) as usize;
    let hi_x = (c.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max).ceil() as usize).min(width);
    let lo_y = c.iter().map(|p| p.1).fold(f64::INFINITY, f64::min).floor().max(0.0) as usize;
    let hi_y = (c.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max).ceil() as usize).min(height);
    for y in lo_y..hi_y {
        for x in lo_x..hi_x {
            let p = (x as f64 + 0.5, y as f64 + 0.5);
            let w0 = edge(c[1], c[2], p) / area;
            let w1 = edge(c[2], c[0], p) / area;
            let w2 = 1.0 - w0 - w1;
            if w0 > inset && w1 > inset && w2 > inset {
                f(x, y, [w0, w1, w2]);
            }
        }
    }
}

fn edge(a: (f64, f64), b: (f64, f64), p: (f64, f64)) -> f64 {
    (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0)
}

/// Top-left texel of every chart's padded rectangle, and the texel density that made them fit.
///
/// Next-fit decreasing height shelves (rows filled left to right, tallest charts first): for an
/// offline batch of rectangles it fills far better than an online allocator, and it is deterministic.
/// The density starts from a fill the shelves usually reach and shrinks until every chart fits.
fn pack(charts: &[Projected], size: u32, padding: u32) -> Result<(Vec<(f64, f64)>, f64), AtlasError> {
    let area: f64 = charts.iter().map(|c| (c.max.0 - c.min.0) * (c.max.1 - c.min.1)).sum();
    let texels = f64::from(size) * f64::from(size);
    let mut density = (TARGET_FILL * texels / area.max(1e-300)).sqrt();
    let mut order: Vec<usize> = (0..charts.len()).collect();
    order.sort_by(|&a, &b| (charts[b].max.1 - charts[b].min.1).total_cmp(&(charts[a].max.1 - charts[a].min.1)));
    let pad = 2 * u64::from(padding) + 1; // +1: the texel a chart's far edge falls in
    let size = u64::from(size);
    for _ in 0..200 {
        let mut placements = vec![(0.0, 0.0); charts.len()];
        let (mut x, mut y, mut row_height) = (0u64, 0u64, 0u64);
        let fitted = order.iter().all(|&i| {
            let c = &charts[i];
            let w = ((c.max.0 - c.min.0) * density).ceil() as u64 + pad;
            let h = ((c.max.1 - c.min.1) * density).ceil() as u64 + pad;
            if x + w > size {
                (x, y, row_height) = (0, y + row_height, 0);
            }
            if x + w > size || y + h > size {
                return false;
            }
            placements[i] = (x as f64, y as f64);
            x += w;
            row_height = row_height.max(h);
            true
        });
        if fitted {
            return Ok((placements, density));
        }
        density *= 0.97;
    }
    Err(AtlasError::DoesNotFit { charts: charts.len(), size: size as u32 })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::cube;

    /// A UV sphere (closed, smooth) of radius 1.
    fn sphere(rings: usize, segments: usize) -> TriMesh {
        let mut mesh = TriMesh::default();
        for r in 0..=rings {
            let theta = std::f64::consts::PI * r as f64 / rings as f64;
            for s in 0..segments {
                let phi = std::f64::consts::TAU * s as f64 / segments as f64;
                mesh.positions.push(Point3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()));
            }
        }
        let at = |r: usize, s: usize| (r * segments + s % segments) as u32;
        for r in 0..rings {
            for s in 0..segments {
                let (a, b, c, d) = (at(r, s), at(r, s + 1), at(r + 1, s), at(r + 1, s + 1));
                if r > 0 {
                    mesh.triangles.push([a, c, b]);
                }
                if r + 1 < rings {
                    mesh.triangles.push([b, c, d]);
                }
            }
        }
        mesh
    }

    /// Charts do not overlap each other or themselves, and every uv stays inside the texture.
    fn assert_injective(atlas: &Atlas) {
        let size = atlas.size as usize;
        let uvs = atlas.mesh.uvs.as_ref().expect("uvs");
        let mut owner = vec![usize::MAX; size * size];
        let mut clashes = 0;
        for (t, tri) in atlas.mesh.triangles.iter().enumerate() {
            let c = tri.map(|v| {
                let [u, w] = uvs[v as usize];
                assert!((0.0..=1.0).contains(&u) && (0.0..=1.0).contains(&w), "uv {u} {w}");
                (f64::from(u) * size as f64, f64::from(w) * size as f64)
            });
            for_texels(&c, size, size, 1e-6, |x, y, _| {
                if owner[y * size + x] != usize::MAX {
                    clashes += 1;
                }
                owner[y * size + x] = t;
            });
        }
        assert_eq!(clashes, 0, "texels claimed by two triangles");
    }

    #[test]
    fn a_cube_unwraps_into_six_square_charts() {
        let atlas = unwrap(&cube(), 256, 4).expect("atlas");
        assert_eq!(atlas.charts.len(), 6);
        assert_eq!(atlas.mesh.triangles.len(), 12);
        assert_eq!(atlas.mesh.positions.len(), 24, "each corner is copied into its three charts");
        assert_injective(&atlas);
        // One density for all charts: each face covers the same texel area, about the target fill.
        let face_texels = atlas.texel_density * atlas.texel_density;
        let fill = 6.0 * face_texels / (256.0 * 256.0);
        assert!((0.2..=TARGET_FILL + 1e-9).contains(&fill), "fill {fill}");
        for (v, &s) in atlas.source_vertex.iter().enumerate() {
            assert_eq!(atlas.mesh.positions[v], cube().positions[s as usize]);
        }
    }

    #[test]
    fn a_sphere_unwraps_without_overlaps_or_flips() {
        let mesh = sphere(40, 80);
        let atlas = unwrap(&mesh, 512, 2).expect("atlas");
        assert!(atlas.charts.len() < 60, "{} charts", atlas.charts.len());
        assert_injective(&atlas);
        // Every triangle keeps its orientation in uv (no mirrored chart).
        let uvs = atlas.mesh.uvs.as_ref().expect("uvs");
        let normals = atlas.mesh.vertex_normals();
        for tri in &atlas.mesh.triangles {
            let [a, b, c] = tri.map(|v| uvs[v as usize]);
            let signed = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
            assert!(normals[tri[0] as usize].norm() > 0.5);
            assert!(signed > 0.0, "triangle {tri:?} flipped in uv ({signed})");
        }
    }

    #[test]
    fn a_spiral_ramp_is_split_until_it_is_injective() {
        // One and a quarter turns of a gently rising ramp: every face points up (one label, one
        // component), but the projections of its first and last quarter turns coincide.
        let (turns, steps) = (1.25, 100);
        let mut mesh = TriMesh::default();
        for i in 0..=steps {
            let theta = std::f64::consts::TAU * turns * i as f64 / steps as f64;
            for r in [1.0, 2.0] {
                mesh.positions.push(Point3::new(r * theta.cos(), r * theta.sin(), 0.05 * theta));
            }
        }
        for i in 0..steps as u32 {
            let (a, b, c, d) = (2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3);
            mesh.triangles.extend([[a, b, c], [b, d, c]]);
        }
        let atlas = unwrap(&mesh, 256, 2).expect("atlas");
        assert!(atlas.charts.len() >= 2, "{} charts", atlas.charts.len());
        assert_injective(&atlas);
    }

    #[test]
    fn bad_requests_are_refused() {
        assert!(matches!(unwrap(&TriMesh::default(), 256, 2), Err(AtlasError::Empty)));
        assert!(matches!(unwrap(&cube(), 16, 2), Err(AtlasError::TooSmall(16))));
    }
}
