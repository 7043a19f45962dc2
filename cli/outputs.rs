//! Writing a result folder: meshes (vertex-coloured and textured), poses, and their unit.

use anyhow::{Context, Result, bail};
use fmov_core::mesh::{LengthUnit, TriMesh};
use fmov_core::metric_scale::{ObjectSize, apply_scale, scale_to_metres};
use fmov_core::scan::write_poses_in;
use nalgebra::{Isometry3, Point3};
use std::path::Path;

/// Output options shared by `reconstruct` and `export`.
#[derive(Debug, Clone, clap::Args)]
pub struct OutputArgs {
    /// Side in texels of the baked texture of mesh_textured.glb / .obj (0: no textured mesh).
    #[arg(long, default_value_t = 2048)]
    pub texture_size: u32,
    #[command(flatten)]
    pub scale: ScaleArgs,
}

impl Default for OutputArgs {
    fn default() -> Self {
        Self { texture_size: 2048, scale: ScaleArgs::default() }
    }
}

/// A known length that scales a monocular result to metres.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ScaleArgs {
    /// The object's real size in millimetres: the longest side of its bounding box, or with
    /// --size-between the distance between two points. Scales the mesh and the poses to metres;
    /// without it a pose-free result's unit is arbitrary (and its files say so).
    #[arg(long, value_name = "MM")]
    pub object_size: Option<f64>,
    /// Two points of the mesh, in its own coordinates (e.g. picked in a viewer), that are
    /// --object-size apart.
    #[arg(long, num_args = 2, value_names = ["X,Y,Z", "X,Y,Z"], requires = "object_size")]
    pub size_between: Option<Vec<String>>,
}

impl ScaleArgs {
    pub fn object_size(&self) -> Result<Option<ObjectSize>> {
        let Some(mm) = self.object_size else { return Ok(None) };
        Ok(Some(match &self.size_between {
            None => ObjectSize::LongestSide { mm },
            Some(points) => {
                let [a, b] = points.as_slice() else { bail!("--size-between takes two points X,Y,Z X,Y,Z") };
                ObjectSize::Between { a: parse_point(a)?, b: parse_point(b)?, mm }
            }
        }))
    }

    /// Scales `mesh` (and `others`, e.g. its textured twin) and `poses` to metres when a size is given;
    /// returns the factor applied (1 without a size).
    pub fn apply(
        &self,
        mesh: &mut TriMesh,
        others: &mut [&mut TriMesh],
        poses: &mut [Option<Isometry3<f64>>],
    ) -> Result<f64> {
        let Some(size) = self.object_size()? else { return Ok(1.0) };
        let s = scale_to_metres(mesh, &size).context("--object-size")?;
        apply_scale(s, mesh, poses);
        for other in others {
            apply_scale(s, other, &mut []);
        }
        Ok(s)
    }
}

fn parse_point(text: &str) -> Result<Point3<f64>> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--size-between: {text:?} is not X,Y,Z"))?;
    let [x, y, z] = values.as_slice() else { bail!("--size-between: {text:?} is not X,Y,Z (three numbers)") };
    Ok(Point3::new(*x, *y, *z))
}

/// What `write` did, for report.json.
#[derive(Debug, serde::Serialize)]
pub struct Written {
    pub unit: &'static str,
    /// The factor applied to the optimiser's coordinates to reach the written ones.
    pub scale: f64,
    pub textured: Option<TexturedInfo>,
    /// Why there is no textured mesh although one was asked for.
    pub texture_warning: Option<String>,
}

#[derive(Debug, serde::Serialize)]
pub struct TexturedInfo {
    pub texture_size: u32,
    pub vertices: usize,
    pub wall_s: f64,
}

/// Makes the textured twin of a mesh at a texture size (the fields and frames of one result).
pub type Baker<'a> = dyn Fn(&TriMesh, u32) -> Result<TriMesh> + 'a;

/// Writes OUT/mesh.{ply,obj,glb}, OUT/mesh_textured.{glb,obj,mtl,png} (when `bake` is given and the
/// texture size is not 0) and OUT/poses.json, scaled to metres when the user gave a size.
pub fn write(
    out: &Path,
    args: &OutputArgs,
    mut mesh: TriMesh,
    bake: Option<&Baker>,
    mut poses: Vec<Option<Isometry3<f64>>>,
) -> Result<Written> {
    let t0 = std::time::Instant::now();
    // Bake in the optimiser's units (the fields' frame), then scale both meshes alike.
    // A texture that cannot be made must not cost the result: warn and write the rest.
    let mut warning = None;
    let mut textured = match bake {
        Some(bake) if args.texture_size > 0 => match bake(&mesh, args.texture_size) {
            Ok(t) => Some(t),
            Err(e) => {
                let w = format!("no textured mesh: {e:#}");
                eprintln!("warning: {w}");
                warning = Some(w);
                None
            }
        },
        _ => None,
    };
    let bake_s = t0.elapsed().as_secs_f64();
    let scale = args.scale.apply(&mut mesh, &mut textured.iter_mut().collect::<Vec<_>>(), &mut poses)?;
    fmov_core::eval::Metrics::discard(out)?;
    for name in ["mesh.ply", "mesh.obj", "mesh.glb"] {
        mesh.save(&out.join(name))?;
    }
    if let Some(t) = &textured {
        t.save(&out.join("mesh_textured.glb"))?;
        t.save(&out.join("mesh_textured.obj"))?;
    }
    write_poses_in(&out.join("poses.json"), &poses, mesh.unit)?;
    Ok(Written {
        unit: mesh.unit.unwrap_or(LengthUnit::Arbitrary).as_str(),
        scale,
        textured: textured.as_ref().map(|t| TexturedInfo {
            texture_size: args.texture_size,
            vertices: t.positions.len(),
            wall_s: bake_s,
        }),
        texture_warning: warning,
    })
}
