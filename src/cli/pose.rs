//! `twinchange pose` and `twinchange bench pose`.

use std::path::PathBuf;
use twinchange::bench::{BenchResult, measure};
use twinchange::nn::Tensor;
use twinchange::pose::decode::{AngleEstimate, Pose};
use twinchange::pose::pointcloud::prepare_points;
use twinchange::pose::preprocess::{image_tensor, parse_bbox};
use twinchange::pose::seeded::{seeded_posefromshape, seeded_resnet18, seeded_uniform};
use twinchange::pose::views::load_rgb;
use twinchange::pose::{
    PoseFromShape, PoseWorkspace, ResNet18, ResNetBuffers, ShapeCache, ShapeEncoderKind,
    ShapeFeatures,
};
use twinchange::{Error, Result};

#[derive(clap::Args)]
pub struct PoseArgs {
    /// PoseFromShape weights (.safetensors from `tools/export_weights.py posefromshape`).
    #[arg(long)]
    weights: PathBuf,
    /// Folder of the 216 reference renders `rendering_EEE_AAA.png` (or its parent holding
    /// `crop/`); the 12 reference views are picked from it. MultiView checkpoints.
    #[arg(long)]
    views: Option<PathBuf>,
    /// The object's CAD model (OBJ, STL or PLY). MultiView checkpoints without --views: its 12
    /// reference views are rendered with the built-in renderer (reference grid settings,
    /// model centred and scaled to size 1); PointCloud checkpoints: its vertices are the points (a PLY point cloud without faces too).
    #[arg(long)]
    mesh: Option<PathBuf>,
    /// Up axis of the mesh file (z: as is; y: converted as Blender imports it).
    #[arg(long, default_value = "z")]
    up: twinchange::scene::mesh::Up,
    /// Points sampled from the mesh (reference: 2500).
    #[arg(long, default_value_t = 2500)]
    points: usize,
    /// The camera image.
    #[arg(long)]
    image: PathBuf,
    /// Object box x1,y1,x2,y2 in pixels (default: the whole image).
    #[arg(long)]
    bbox: Option<String>,
    /// Bins reported per angle.
    #[arg(long, default_value_t = 3)]
    top: usize,
    /// Keep shape features in this folder across runs (keyed by views and weights).
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// One JSON line instead of text.
    #[arg(long)]
    json: bool,
}

fn angle_json(a: &AngleEstimate) -> serde_json::Value {
    serde_json::Value::Array(
        a.top
            .iter()
            .map(|b| serde_json::json!({"bin": b.bin, "prob": b.prob, "angle": b.angle}))
            .collect(),
    )
}

fn pose_json(p: &Pose) -> serde_json::Value {
    serde_json::json!({
        "azimuth": p.azimuth,
        "elevation": p.elevation,
        "inplane": p.inplane,
        "rotation": p.rotation,
        "bins": {"azimuth": angle_json(&p.azi), "elevation": angle_json(&p.ele), "inplane": angle_json(&p.inp)},
        "network_deg": p.network_deg(),
    })
}

fn load_mesh(
    path: &std::path::Path,
    up: twinchange::scene::mesh::Up,
) -> Result<twinchange::scene::mesh::Mesh> {
    twinchange::scene::mesh::Mesh::load(path, &twinchange::scene::mesh::LoadOptions { up })
}

fn load_mesh_vertices(
    path: &std::path::Path,
    up: twinchange::scene::mesh::Up,
) -> Result<Vec<[f32; 3]>> {
    let pts = twinchange::scene::mesh::Mesh::load_points(
        path,
        &twinchange::scene::mesh::LoadOptions { up },
    )?;
    if pts.is_empty() {
        return Err(Error::format(path.display(), "the mesh has no vertices"));
    }
    Ok(pts.iter().map(|q| q.to_array()).collect())
}

pub fn pose(args: PoseArgs) -> Result<()> {
    let net = PoseFromShape::open(&args.weights)?;
    let bbox = args.bbox.as_deref().map(parse_bbox).transpose()?;
    let img = load_rgb(&args.image)?;
    let mut ws = PoseWorkspace::new();
    let shape: ShapeFeatures = match net.config().encoder {
        ShapeEncoderKind::MultiView => {
            let views = match (&args.views, &args.mesh) {
                (Some(dir), _) => twinchange::pose::views::load_views_dir(dir)?,
                (None, Some(mesh)) => {
                    use twinchange::scene::grid::{GridOptions, render_pose_views};
                    let mut m = load_mesh(mesh, args.up)?;
                    m.normalize();
                    let v: Vec<image::RgbImage> = render_pose_views(&m, &GridOptions::default())?
                        .into_iter()
                        .map(|v| v.image)
                        .collect();
                    v
                }
                (None, None) => {
                    return Err(Error::invalid(
                        "this MultiView checkpoint needs --views DIR (the rendered views of the object) or --mesh \
                         OBJ/STL/PLY (rendered here)",
                    ));
                }
            };
            let mut cache = match &args.cache_dir {
                Some(d) => ShapeCache::with_dir(d)?,
                None => ShapeCache::new(),
            };
            cache.get_or_compute(&net, &views, &mut ws)?.clone()
        }
        ShapeEncoderKind::PointCloud => {
            let mesh = args.mesh.as_ref().ok_or_else(|| {
                Error::invalid(
                    "this PointCloud checkpoint needs --mesh OBJ/STL/PLY (the object's CAD model or point cloud)",
                )
            })?;
            let pts = prepare_points(&load_mesh_vertices(mesh, args.up)?, args.points, 0)?;
            net.shape_features_from_points(&pts, &mut ws)?
        }
    };
    let p = net.estimate(&img, bbox, &shape, &mut ws, args.top)?;
    if args.json {
        println!("{}", pose_json(&p));
    } else {
        println!(
            "azimuth {:.2}  elevation {:.2}  in-plane {:.2} (degrees)",
            p.azimuth, p.elevation, p.inplane
        );
        for (name, a) in [
            ("azimuth", &p.azi),
            ("elevation", &p.ele),
            ("in-plane", &p.inp),
        ] {
            let bins: Vec<String> = a
                .top
                .iter()
                .map(|b| format!("bin {} p={:.3} ({:.1})", b.bin, b.prob, b.angle))
                .collect();
            println!("  {name:<9} {}", bins.join(", "));
        }
        for r in &p.rotation {
            println!("  [{:>9.5} {:>9.5} {:>9.5}]", r[0], r[1], r[2]);
        }
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// PoseFromShape weights; without it, seeded random weights of the reference sizes
    /// (MultiView, 1024 image features, 256 x 12 shape features).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Minimum timed runs per case.
    #[arg(long, default_value_t = 10)]
    iters: usize,
    /// Minimum seconds per case.
    #[arg(long, default_value_t = 2.0)]
    min_seconds: f64,
    /// One JSON line per case.
    #[arg(long)]
    json: bool,
    /// After the timed runs of resnet18_224, print where its time goes, layer by layer
    /// (to stderr).
    #[arg(long)]
    profile: bool,
}

pub fn bench(args: BenchArgs, threads: usize) -> Result<()> {
    let w = match &args.weights {
        Some(p) => twinchange::nn::Weights::open(p)?,
        None => seeded_posefromshape(ShapeEncoderKind::MultiView, 1024, 256, 12)?,
    };
    let net = PoseFromShape::load(&w)?;
    drop(w);
    let run = |r: BenchResult| r.print(args.json);
    let (iters, secs) = (args.iters.max(1), args.min_seconds.max(0.0));

    // resnet18_224: torchvision's ImageNet ResNet-18 (seeded) or the checkpoint's image encoder
    let classifier = match &args.weights {
        Some(_) => None,
        None => Some(ResNet18::load(
            &seeded_resnet18(3, 64, Some(1000))?.scope(""),
        )?),
    };
    let r18 = classifier.as_ref().unwrap_or(net.image_encoder());
    let x = Tensor::from_vec(
        &[1, 3, 224, 224],
        seeded_uniform("input.image", 3 * 224 * 224, -2.0, 2.0),
    )?;
    let mut bufs = ResNetBuffers::new();
    let mut out = Tensor::new();
    let mut err = Ok(());
    let flops = r18.flops(224, 224)?;
    run(measure(
        "resnet18_224",
        threads,
        flops,
        2,
        iters,
        secs,
        || {
            if let Err(e) = r18.forward(&x, &mut bufs, &mut out) {
                err = Err(e);
            }
        },
    ));
    err?;
    if args.profile {
        twinchange::nn::profile::set_enabled(true);
        for _ in 0..20 {
            r18.forward(&x, &mut bufs, &mut out)?;
            twinchange::nn::profile::end_pass();
        }
        twinchange::nn::profile::print();
        twinchange::nn::profile::set_enabled(false);
    }

    let mut ws = PoseWorkspace::new();
    let mut shape = None;
    if let Some(enc) = net.view_encoder() {
        let k = net.config().view_num;
        let views = Tensor::from_vec(
            &[k, 3, 224, 224],
            seeded_uniform("input.views", k * 3 * 224 * 224, 0.0, 1.0),
        )?;
        let f = enc.flops(224, 224)? * k as f64;
        let mut err = Ok(());
        run(measure(
            &format!("shape_{k}_views"),
            threads,
            f,
            1,
            iters,
            secs,
            || match net.shape_features_from_tensor(&views, &mut ws) {
                Ok(s) => shape = Some(s),
                Err(e) => err = Err(e),
            },
        ));
        err?;
        if args.profile {
            twinchange::nn::profile::set_enabled(true);
            for _ in 0..5 {
                net.shape_features_from_tensor(&views, &mut ws)?;
                twinchange::nn::profile::end_pass();
            }
            eprintln!("  shape_{k}_views:");
            twinchange::nn::profile::print();
            twinchange::nn::profile::set_enabled(false);
        }
    } else {
        let pts = Tensor::from_vec(
            &[1, 3, 2500],
            seeded_uniform("input.points", 3 * 2500, 0.0, 1.0),
        )?;
        let mut err = Ok(());
        run(measure(
            "shape_pointcloud_2500",
            threads,
            0.0,
            1,
            iters,
            secs,
            || match net.shape_features_from_points(&pts, &mut ws) {
                Ok(s) => shape = Some(s),
                Err(e) => err = Err(e),
            },
        ));
        err?;
    }
    let shape = shape.ok_or_else(|| Error::invalid("shape encoding did not run"))?;

    let img_flops = net.image_encoder().flops(224, 224)?;
    let mut err = Ok(());
    run(measure(
        "pose_query_cached",
        threads,
        img_flops,
        2,
        iters,
        secs,
        || {
            if let Err(e) = net.predict(&x, &shape, &mut ws, 3) {
                err = Err(e);
            }
        },
    ));
    err?;

    // the same query from a 640x480 camera frame: crop + resize + pad + normalize included
    let frame = image::RgbImage::from_fn(640, 480, |x, y| {
        image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x + y) % 239) as u8])
    });
    let mut err = Ok(());
    run(measure(
        "pose_query_cached_from_frame",
        threads,
        img_flops,
        2,
        iters,
        secs,
        || {
            if let Err(e) = net.estimate(
                &frame,
                Some([100.0, 80.0, 420.0, 330.0]),
                &shape,
                &mut ws,
                3,
            ) {
                err = Err(e);
            }
        },
    ));
    err?;
    // preprocessing alone, for reference
    let mut err = Ok(());
    run(measure(
        "pose_preprocess_640x480",
        threads,
        0.0,
        2,
        iters,
        secs.min(0.5),
        || {
            if let Err(e) = image_tensor(&frame, Some([100.0, 80.0, 420.0, 330.0])) {
                err = Err(e);
            }
        },
    ));
    err
}
