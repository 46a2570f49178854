//! `twinchange render-views`, `twinchange render-scene`, `twinchange bench render`.

use std::path::{Path, PathBuf};
use std::time::Instant;
use twinchange::scene::animation::{Animation, save};
use twinchange::scene::grid::{self, GridOptions};
use twinchange::scene::scene_file::Scene;
use twinchange::scene::{
    Background, Camera, Faces, Instance, Light, LoadOptions, Mesh, RenderOptions, Renderer, Up,
    procedural,
};
use twinchange::{Error, Result};

#[derive(clap::Args)]
pub struct ViewsArgs {
    /// Mesh file (OBJ with MTL/textures, STL, or PLY).
    #[arg(long, visible_alias = "mesh")]
    obj: PathBuf,
    /// Output folder (created); files are rendering_EEE_AAA.png (RGBA).
    #[arg(long)]
    out: PathBuf,
    /// Render size in pixels (square).
    #[arg(long, default_value_t = 512)]
    size: u32,
    /// Camera distance from the origin.
    #[arg(long, default_value_t = 1.5)]
    distance: f32,
    /// Up axis of the file: z (as is) or y (converted to +Z up).
    #[arg(long, default_value = "z")]
    up: Up,
    /// Keep the file's coordinates (default: centre on the bounding box, largest side 1).
    #[arg(long)]
    no_normalize: bool,
    /// Side of the cropped and padded output; 0 writes the full renders.
    #[arg(long, default_value_t = 224)]
    crop_size: u32,
    /// Supersampling factor (1 = off).
    #[arg(long, default_value_t = 2)]
    ssaa: u32,
    /// Render only the 12 views the pose network uses.
    #[arg(long)]
    pose_views: bool,
}

fn load_mesh(path: &Path, up: Up, normalize: bool) -> Result<Mesh> {
    let mut mesh = Mesh::load(path, &LoadOptions { up })?;
    if normalize {
        mesh.normalize();
    }
    Ok(mesh)
}

pub fn views(args: ViewsArgs) -> Result<()> {
    let mesh = load_mesh(&args.obj, args.up, !args.no_normalize)?;
    let opts = GridOptions {
        size: args.size,
        distance: args.distance,
        crop_size: args.crop_size,
        ssaa: args.ssaa,
        ..GridOptions::default()
    };
    let t = Instant::now();
    let views = if args.pose_views {
        grid::render_pose_views(&mesh, &opts)?
    } else {
        grid::render_view_grid(&mesh, &opts)?
    };
    let render_s = t.elapsed().as_secs_f64();
    std::fs::create_dir_all(&args.out).map_err(|e| Error::io(&args.out, e))?;
    for v in &views {
        let p = args.out.join(v.file_name());
        save(&p, || v.rgba().save(&p))?;
    }
    let empty = views
        .iter()
        .filter(|v| v.alpha.iter().all(|&a| a == 0))
        .count();
    if empty > 0 {
        eprintln!("warning: {empty} view(s) show nothing (is the mesh inside the camera's view?)");
    }
    println!(
        "{} views of {} ({} triangles) -> {} in {:.3} s (rendering {:.3} s)",
        views.len(),
        args.obj.display(),
        mesh.triangle_count(),
        args.out.display(),
        t.elapsed().as_secs_f64(),
        render_s
    );
    Ok(())
}

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["scene", "animation"])))]
pub struct SceneArgs {
    /// Scene file (JSON; schema in the README).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Animation file (JSON): renders frames and ground_truth.json into --out.
    #[arg(long)]
    animation: Option<PathBuf>,
    /// Output image (scene) or folder (animation).
    #[arg(long)]
    out: PathBuf,
    /// Scene mode: write a 16-bit depth PNG (camera z times --depth-scale).
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Scene mode: write a 16-bit instance mask PNG (mesh i has value i + 1).
    #[arg(long)]
    masks: Option<PathBuf>,
    /// Depth PNG units per scene unit (1000: millimetres for a scene in metres).
    #[arg(long, default_value_t = 1000.0)]
    depth_scale: f32,
    /// Animation mode: also write mask000000.png ... (16-bit instance ids).
    #[arg(long)]
    with_masks: bool,
    /// Animation mode: also write depth000000.png ... (16-bit, --depth-scale).
    #[arg(long)]
    with_depth: bool,
}

pub fn scene(args: SceneArgs) -> Result<()> {
    if !(args.depth_scale.is_finite() && args.depth_scale > 0.0) {
        return Err(Error::invalid("--depth-scale must be positive"));
    }
    if let Some(a) = &args.animation {
        if args.depth.is_some() || args.masks.is_some() {
            return Err(Error::invalid(
                "--depth/--masks are for --scene; use --with-depth/--with-masks with --animation",
            ));
        }
        let anim = Animation::load(a)?;
        let t = Instant::now();
        let gt = anim.render_to_dir(
            &args.out,
            args.with_masks,
            args.with_depth.then_some(args.depth_scale),
        )?;
        println!(
            "{} frames ({}x{}) -> {} in {:.2} s; ground truth in {}",
            gt.frames,
            gt.width,
            gt.height,
            args.out.display(),
            t.elapsed().as_secs_f64(),
            args.out.join("ground_truth.json").display()
        );
        return Ok(());
    }
    if args.with_depth || args.with_masks {
        return Err(Error::invalid(
            "--with-depth/--with-masks are for --animation; use --depth/--masks with --scene",
        ));
    }
    let path = args
        .scene
        .as_ref()
        .ok_or_else(|| Error::invalid("--scene or --animation is required"))?;
    let scene = Scene::load(path)?;
    let frame = scene.render(&mut Renderer::new())?;
    let out = &args.out;
    match scene.options.background {
        Background::Transparent => save(out, || frame.rgba_image().save(out))?,
        Background::Color(_) => save(out, || frame.rgb_image().save(out))?,
    }
    if let Some(p) = &args.depth {
        save(p, || frame.depth_u16(args.depth_scale).save(p))?;
    }
    if let Some(p) = &args.masks {
        save(p, || frame.mask_u16().save(p))?;
    }
    println!(
        "{}x{} image of {} mesh(es) -> {}",
        frame.width,
        frame.height,
        scene.objects.len(),
        out.display()
    );
    Ok(())
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Mesh of the view-grid case (default ../shared/data/meshes/duck/duck.obj).
    #[arg(long, visible_alias = "mesh")]
    obj: Option<PathBuf>,
    /// One JSON line per case.
    #[arg(long)]
    json: bool,
    /// Minimum timed seconds per case.
    #[arg(long, default_value_t = 3.0)]
    min_seconds: f64,
}

/// Ten procedural meshes of ~5k triangles each (spheres and tori) on a 5 x 2 grid.
pub fn bench_scene_meshes() -> Vec<(Mesh, glam::Affine3A)> {
    (0..10)
        .map(|i| {
            let mesh = if i % 2 == 0 {
                procedural::uv_sphere(0.4, 51, 50) // 2*50*50 = 5000 triangles
            } else {
                procedural::torus(0.3, 0.12, 50, 50) // 5000 triangles
            };
            let x = (i % 5) as f32 - 2.0;
            let y = (i / 5) as f32 * 1.2 - 0.6;
            (
                mesh,
                glam::Affine3A::from_translation(glam::Vec3::new(x, y, 0.0)),
            )
        })
        .collect()
}

pub fn bench(args: BenchArgs, threads: usize) -> Result<()> {
    // ../shared/data relative to the working directory (the project root), else to the
    // source tree this binary was built from.
    let rel = Path::new("../shared/data/meshes/duck/duck.obj");
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join(rel);
    let default = if rel.exists() {
        rel.to_path_buf()
    } else {
        built
    };
    let obj = match &args.obj {
        Some(p) => p.clone(),
        None if default.exists() => default,
        None => {
            return Err(Error::invalid(format!(
                "the default mesh {} is missing; pass --obj MESH.obj",
                default.display()
            )));
        }
    };
    let mut mesh = Mesh::load(&obj, &LoadOptions::default())?;
    mesh.normalize();
    let opts = GridOptions::default();
    let mut err = None;
    let r = twinchange::bench::measure(
        "render/grid216_512_crop224",
        threads,
        0.0,
        1,
        3,
        args.min_seconds,
        || {
            if let Err(e) = grid::render_view_grid(&mesh, &opts) {
                err = Some(e);
            }
        },
    );
    if let Some(e) = err {
        return Err(e);
    }
    r.print(args.json);
    if !args.json {
        println!(
            "  216 views of {} ({} triangles), ssaa {}: {:.2} ms per view",
            obj.display(),
            mesh.triangle_count(),
            opts.ssaa,
            r.median_ms / 216.0
        );
    }

    let meshes = bench_scene_meshes();
    let inst: Vec<Instance> = meshes
        .iter()
        .enumerate()
        .map(|(i, (m, t))| Instance {
            mesh: m,
            model: *t,
            id: i as u16 + 1,
        })
        .collect();
    let cam = Camera::from_fov(640, 480, 60.0)?.look_at(
        glam::Vec3::new(0.0, -4.5, 2.0),
        glam::Vec3::ZERO,
        glam::Vec3::Z,
    )?;
    let ropts = RenderOptions {
        lights: vec![Light {
            position: glam::Vec3::new(2.0, -4.0, 5.0),
            energy: 0.9,
            falloff_distance: None,
        }],
        ambient: 0.15,
        background: Background::Color(glam::Vec3::splat(0.25)),
        ssaa: 1,
        faces: Faces::CullBack,
        srgb: true,
        per_vertex_lighting: false,
    };
    let mut renderer = Renderer::new();
    let mut frame = twinchange::scene::Frame::default();
    let tris: usize = meshes.iter().map(|(m, _)| m.triangle_count()).sum();
    let mut err = None;
    let r = twinchange::bench::measure(
        "render/scene10x5k_640x480",
        threads,
        0.0,
        3,
        20,
        args.min_seconds,
        || {
            if let Err(e) = renderer.render_into(&inst, &cam, &ropts, [0, 0, 640, 480], &mut frame)
            {
                err = Some(e);
            }
        },
    );
    if let Some(e) = err {
        return Err(e);
    }
    r.print(args.json);
    if !args.json {
        println!(
            "  {} meshes, {} triangles: {:.1} frames/s",
            meshes.len(),
            tris,
            1000.0 / r.median_ms
        );
    }
    Ok(())
}
