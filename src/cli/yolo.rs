//! `twinchange detect` and `twinchange bench yolo`.

use std::path::{Path, PathBuf};
use twinchange::nn::rng::SplitMix64;
use twinchange::nn::{Tensor, Weights};
use twinchange::yolo::{self, DetectOptions, Detector, NmsOptions, RgbImage};
use twinchange::{Error, Result};

#[derive(clap::Args)]
#[command(group(
    clap::ArgGroup::new("save").multiple(true).args(["save_dir", "project", "name"])
))]
pub struct DetectArgs {
    /// Converted weights (`tools/export_weights.py yolov5 IN.pt OUT.safetensors`).
    #[arg(long)]
    pub weights: PathBuf,
    /// Images (JPEG, PNG, BMP, WebP, TIFF), videos (Motion JPEG `.avi`, `.mjpeg` / `.mjpg`,
    /// `.y4m`, animated `.gif` as detect.py reads it; `-` reads y4m, MJPEG, AVI or GIF from stdin: `ffmpeg -i in.mp4 -f yuv4mpegpipe -`),
    /// or folders: every file of a folder with one of those extensions, in name order (as
    /// detect.py takes a folder; not recursive). Each video frame is one result, numbered
    /// from 1 as detect.py counts them.
    pub images: Vec<PathBuf>,
    /// More inputs, as detect.py's --source names them (taken after IMAGES).
    #[arg(long, num_args = 1.., value_name = "SOURCE")]
    pub source: Vec<PathBuf>,
    /// Inference size: one value (square) or two (h w), rounded up to the model stride.
    #[arg(long, visible_aliases = ["img", "img-size"], num_args = 1..=2, default_values_t = [640])]
    pub imgsz: Vec<usize>,
    /// Confidence threshold.
    #[arg(long, visible_alias = "conf-thres", default_value_t = 0.25)]
    pub conf: f32,
    /// NMS IoU threshold.
    #[arg(long, visible_alias = "iou-thres", default_value_t = 0.45)]
    pub iou: f32,
    /// Maximum detections per image.
    #[arg(long, default_value_t = 1000)]
    pub max_det: usize,
    /// Keep only these class ids.
    #[arg(long, num_args = 1..)]
    pub classes: Option<Vec<usize>>,
    /// Class-agnostic NMS.
    #[arg(long, visible_alias = "agnostic-nms")]
    pub agnostic: bool,
    /// Videos: detect on every N-th frame only (frames N, 2N, ...), numbered 1, 2, ... in
    /// the results, copies and label names, as detect.py's --vid-stride counts them.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub vid_stride: u64,
    /// detect.py's --device: `cpu` (or empty) is what runs here; a CUDA or MPS device is
    /// refused, naming --device cpu.
    #[arg(long, value_name = "cpu")]
    pub device: Option<String>,
    /// detect.py's --view-img (a window per image): refused, there is no window here; save
    /// the copies with --save-dir (or --project / --name) instead.
    #[arg(long)]
    pub view_img: bool,
    /// detect.py's --half (FP16): refused, twinchange computes in FP32.
    #[arg(long)]
    pub half: bool,
    /// detect.py's --dnn (ONNX weights through OpenCV DNN): refused, twinchange runs the
    /// converted weights on its own engine.
    #[arg(long)]
    pub dnn: bool,
    /// detect.py's --data (a dataset yaml, read by detect.py only for weights without class
    /// names): not read, the converted weights carry the checkpoint's names (a note says so).
    #[arg(long, value_name = "YAML")]
    pub data: Option<PathBuf>,
    /// Augmented inference, as detect.py's --augment: the network at scales 1, 0.83 (flipped
    /// left to right) and 0.67 of the letterboxed input, the outputs merged for NMS (three
    /// passes over 1 + 0.69 + 0.45 times the pixels).
    #[arg(long)]
    pub augment: bool,
    /// Minimum-rectangle letterbox (the default, as detect.py for PyTorch weights).
    #[arg(long, conflicts_with = "square")]
    pub rect: bool,
    /// Pad to the full square (or --imgsz h w) input instead.
    #[arg(long)]
    pub square: bool,
    /// One JSON line per image or video frame: {image, [frame,] width, height, detections:
    /// [{class_id, class, conf, xyxy}]}.
    #[arg(long)]
    pub json: bool,
    /// Write a copy of each image with labelled boxes into this folder, under the image's
    /// name (`.jpg` for JPEGs, `.png` otherwise), and of each video as one Motion JPEG AVI
    /// (`clip.y4m` as `clip.avi`, as detect.py writes one video per video; at the source's
    /// frame rate, 30 fps for a raw MJPEG stream, divided by --vid-stride, so it plays in
    /// real time). A name that would overwrite one of the input files or a copy written
    /// earlier in the same run gets `_2`, `_3`, ... instead.
    #[arg(long)]
    pub save_dir: Option<PathBuf>,
    /// Videos: save each frame's copy as an image instead of one video: frame N of
    /// `clip.avi` as `clip_N.jpg`, of a y4m or GIF as `clip_N.png`.
    #[arg(long, requires = "save")]
    pub save_frames: bool,
    /// Save as detect.py does, into PROJECT/NAME (default `runs/detect`), a new folder per
    /// run: NAME, then NAME2, NAME3, ... where it exists (unless --exist-ok). The folder is
    /// printed (to stderr) at the end.
    #[arg(long, conflicts_with = "save_dir")]
    pub project: Option<PathBuf>,
    /// With --project, or alone under `runs/detect`: the run's folder name (default `exp`).
    #[arg(long, conflicts_with = "save_dir")]
    pub name: Option<String>,
    /// Save into PROJECT/NAME even where it exists, instead of a new NAME2, NAME3, ...
    #[arg(long)]
    pub exist_ok: bool,
    /// No annotated copies (labels and crops are still written), as detect.py's --nosave;
    /// without --save-dir, --project or --name nothing is saved anyway.
    #[arg(long)]
    pub nosave: bool,
    /// Also write YOLO label files, as detect.py's --save-txt: `SAVE_DIR/labels/NAME.txt`
    /// (NAME the annotated copy's stem, `_N` added for a video's frame N), a line `class
    /// x_center y_center width height` per box, normalised by the image size, lowest
    /// confidence first; none for an image without detections. Needs --save-dir (or
    /// --project / --name).
    #[arg(long, requires = "save")]
    pub save_txt: bool,
    /// With --save-txt: the confidence at the end of each line.
    #[arg(long, requires = "save_txt")]
    pub save_conf: bool,
    /// Also cut each box out of the image, as detect.py's --save-crop:
    /// `SAVE_DIR/crops/CLASS/STEM.jpg` (then `STEM2.jpg`, `STEM3.jpg`, ... in detect.py's
    /// order, lowest confidence first; a video's frames under the video's name), the box
    /// grown by 2% and 10 pixels, JPEG quality 95. Needs --save-dir (or --project / --name).
    #[arg(long, requires = "save")]
    pub save_crop: bool,
    /// Box lines of the copies in pixels, 3 as detect.py's default; 0: from the image size,
    /// `max(round((h + w + 3) / 2 * 0.003), 2)`, as ultralytics' Annotator without one.
    #[arg(long, default_value_t = 3, requires = "save")]
    pub line_thickness: u32,
    /// Save each layer's feature maps, as detect.py's --visualize: for image or video frame
    /// `STEM`, into `SAVE_DIR/STEM/` (then `STEM2/`, ... as detect.py numbers them), per
    /// layer but Detect with outputs of at least 2x2: `stage{i}_{Module}_features.npy` (the
    /// whole output, float32 `[c, h, w]`) and `.png` (its first 32 channels, 8 to a row, each
    /// through viridis from its minimum to its maximum). Runs the network without its graph
    /// rewrites (every layer's output materialised), so slower. With --augment nothing is
    /// saved, as detect.py saves nothing then. Needs --save-dir (or --project / --name).
    #[arg(long, requires = "save")]
    pub visualize: bool,
    /// Boxes of the copies without their labels.
    #[arg(long, requires = "save")]
    pub hide_labels: bool,
    /// Labels of the copies without the confidence.
    #[arg(long, requires = "save")]
    pub hide_conf: bool,
}

pub(crate) fn imgsz_of(v: &[usize]) -> Result<[usize; 2]> {
    match v {
        [s] => Ok([*s, *s]),
        [h, w] => Ok([*h, *w]),
        _ => Err(Error::invalid("--imgsz takes one or two values")),
    }
}

#[derive(serde::Serialize)]
struct ImageResult<'a> {
    image: String,
    /// The frame of a video (1-based).
    #[serde(skip_serializing_if = "Option::is_none")]
    frame: Option<usize>,
    width: usize,
    height: usize,
    detections: &'a [yolo::Detection],
}

/// The detector of `weights` with the options checked against it: `--conf` / `--iou` in
/// [0, 1], `--imgsz` a size the model takes (one error, not one per image), `--classes`
/// within its class count.
/// With `as_written`, the model is built without its graph rewrites, every layer's output
/// materialised ([`yolo::YoloModel::from_weights_as_written`], for `--visualize`).
pub(crate) fn open_detector(
    weights: &Path,
    opt: &DetectOptions,
    as_written: bool,
) -> Result<Detector> {
    let (conf, iou) = (opt.nms.conf, opt.nms.iou);
    if !(0.0..=1.0).contains(&conf) || !(0.0..=1.0).contains(&iou) {
        return Err(Error::invalid("--conf and --iou must be between 0 and 1"));
    }
    let mut det = if as_written {
        let w = twinchange::nn::Weights::open(weights)?;
        Detector::from_model(yolo::YoloModel::from_weights_as_written(&w)?)
    } else {
        Detector::open(weights)?
    };
    yolo::letterbox::check_img_size(opt.imgsz, det.model().max_stride())?;
    if let Some(cl) = &opt.nms.classes {
        let nc = det.names().len();
        if let Some(bad) = cl.iter().find(|&&c| c >= nc) {
            return Err(Error::invalid(format!(
                "--classes {bad} is out of range: the model has {nc} classes"
            )));
        }
    }
    Ok(det)
}

/// detect.py's `select_device` spelling rules (`CPU`, ` cpu `, `none` and empty are the CPU).
fn check_device(device: Option<&str>) -> Result<()> {
    let Some(d) = device else { return Ok(()) };
    let d = d
        .trim()
        .to_lowercase()
        .replace("cuda:", "")
        .replace("none", "");
    if d.is_empty() || d == "cpu" {
        return Ok(());
    }
    Err(Error::Unsupported(format!(
        "--device {d}: twinchange runs on the CPU only (its own SIMD kernels); use --device cpu or leave it out"
    )))
}

/// detect.py's options that do not apply here: an error naming the way to go, or a note.
fn check_detect_py_options(args: &DetectArgs) -> Result<()> {
    if args.view_img {
        return Err(Error::Unsupported(
            "--view-img: twinchange opens no window; save the labelled copies with --save-dir \
             (or --project / --name)"
                .into(),
        ));
    }
    if args.half {
        return Err(Error::Unsupported(
            "--half: twinchange computes in FP32 (its kernels have no FP16 path); leave it out"
                .into(),
        ));
    }
    if args.dnn {
        return Err(Error::Unsupported(
            "--dnn: twinchange runs converted weights on its own engine, not ONNX through OpenCV; \
             convert the .pt with tools/export_weights.py yolov5 and leave --dnn out"
                .into(),
        ));
    }
    if let Some(d) = &args.data {
        eprintln!(
            "note: --data {}: not read; the class names are the weights' own (detect.py reads \
             --data only for weights without names)",
            d.display()
        );
    }
    Ok(())
}

pub fn detect(args: DetectArgs) -> Result<()> {
    check_device(args.device.as_deref())?;
    check_detect_py_options(&args)?;
    let opt = DetectOptions {
        imgsz: imgsz_of(&args.imgsz)?,
        rect: !args.square,
        nms: NmsOptions {
            conf: args.conf,
            iou: args.iou,
            max_det: args.max_det,
            classes: args.classes.clone(),
            agnostic: args.agnostic,
        },
        augment: args.augment,
    };
    let mut det = open_detector(&args.weights, &opt, args.visualize)?;
    let given: Vec<PathBuf> = args.images.iter().chain(&args.source).cloned().collect();
    if given.is_empty() {
        return Err(Error::invalid(
            "no input: name images, videos or folders (or --source, as detect.py takes them)",
        ));
    }
    let images = super::sources::expand(&given)?;
    let save_dir = match (&args.save_dir, &args.project, &args.name) {
        (Some(d), _, _) => Some(d.clone()),
        (None, None, None) => None,
        (None, project, name) => {
            let project = project
                .clone()
                .unwrap_or_else(|| PathBuf::from("runs/detect"));
            let name = name.as_deref().unwrap_or("exp");
            Some(increment_path(&project.join(name), args.exist_ok)?)
        }
    };
    let mut names = match &save_dir {
        Some(d) => {
            std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
            if args.save_txt {
                let l = d.join("labels");
                std::fs::create_dir_all(&l).map_err(|e| Error::io(&l, e))?;
            }
            Some(SaveNames::new(d, &images)?)
        }
        None => None,
    };
    let mut failed = 0usize;
    for path in &images {
        let run = if let Some(why) = super::sources::stream_source(path) {
            Err(Error::invalid(format!("{}: {why}", path.display())))
        } else if is_video(path) {
            detect_video(&mut det, path, &opt, &args, names.as_mut())
        } else {
            RgbImage::open(path).and_then(|img| {
                let label = path.display().to_string();
                let stem = path.file_stem().unwrap_or_default().to_string_lossy();
                detect_one(
                    &mut det,
                    &label,
                    None,
                    img,
                    CopyTo::Image(path.clone()),
                    &stem,
                    &opt,
                    &args,
                    names.as_mut(),
                )
            })
        };
        if let Err(e) = run {
            failed += 1;
            eprintln!("error: {e}");
        }
    }
    if let (None, Some(d)) = (&args.save_dir, &save_dir) {
        eprintln!("results saved to {}", d.display());
    }
    if failed > 0 {
        return Err(Error::invalid(format!(
            "{failed} of {} inputs could not be processed",
            images.len()
        )));
    }
    Ok(())
}

/// Extensions of the videos [`twinchange::video`] reads in colour (case-insensitive).
const VIDEO_EXTS: [&str; 5] = ["avi", "mjpeg", "mjpg", "y4m", "gif"];

/// Whether `path` is read as a video: ours, and detect.py's other video formats (`.mp4`,
/// `.mkv`, ...), which the video opener recognises by content or refuses with the way in.
fn is_video(path: &Path) -> bool {
    use super::sources::{MORE_VIDEO_FORMATS, VID_FORMATS, ext_lower};
    path.as_os_str() == "-"
        || ext_lower(path).is_some_and(|e| {
            VID_FORMATS.contains(&e.as_str()) || MORE_VIDEO_FORMATS.contains(&e.as_str())
        })
}

/// The error for a file of detect.py's video formats that is none of ours (by content).
fn undecoded_video(path: &Path, e: Error) -> Error {
    let ext = super::sources::ext_lower(path).unwrap_or_default();
    if VIDEO_EXTS.contains(&ext.as_str()) || !matches!(e, Error::Format { .. }) {
        return e;
    }
    let p = path.display();
    Error::format(
        p.to_string(),
        format!(
            "a .{ext} video is not decoded here (Motion JPEG AVI, MJPEG, y4m and GIF are); \
             pipe it in as y4m: ffmpeg -i {p} -f yuv4mpegpipe - | twinchange detect --weights W -"
        ),
    )
}

/// Every frame of the video at `path` (`-`: stdin), in colour as detect.py's
/// `cv2.VideoCapture` gives it ([`twinchange::video::Frame::video_rgb`]).
/// Frames before a break in the stream are reported (and their video copy completed); the
/// break is the error.
fn detect_video(
    det: &mut Detector,
    path: &Path,
    opt: &DetectOptions,
    args: &DetectArgs,
    mut names: Option<&mut SaveNames>,
) -> Result<()> {
    let label = if path.as_os_str() == "-" {
        "stdin".to_string()
    } else {
        path.display().to_string()
    };
    let what = path.to_string_lossy();
    let mut source =
        twinchange::video::open(Some(&what), &twinchange::video::InputOptions::default())
            .map_err(|e| undecoded_video(path, e))?;
    let stem = match path.file_stem() {
        Some(s) if path.as_os_str() != "-" => s.to_string_lossy().into_owned(),
        _ => "stdin".to_string(),
    };
    let stride = args.vid_stride as usize;
    let mut video = match names.as_deref_mut() {
        Some(n) if !args.nosave && !args.save_frames => Some(VideoCopy::new(n, &stem)),
        _ => None,
    };
    let mut run = || -> Result<()> {
        while let Some(frame) = source.next_frame()? {
            // detect.py grabs `vid_stride` frames and keeps the last, counting kept frames.
            if (frame.index + 1) % stride != 0 {
                continue;
            }
            let n = (frame.index + 1) / stride;
            let img = frame.video_rgb()?;
            let copy = match video.as_mut() {
                Some(v) => {
                    // The copy plays in real time: one kept frame per `stride` of the source's.
                    v.fps = source.fps().unwrap_or(DEFAULT_FPS) / stride as f64;
                    CopyTo::Video(v, n)
                }
                None => {
                    let ext = match &frame.original {
                        Some(twinchange::video::Original::Encoded { ext, .. }) => ext.as_str(),
                        _ => "png",
                    };
                    CopyTo::Image(PathBuf::from(format!("{stem}_{n}.{ext}")))
                }
            };
            detect_one(
                det,
                &label,
                Some(n),
                img,
                copy,
                &stem,
                opt,
                args,
                names.as_deref_mut(),
            )?;
        }
        Ok(())
    };
    let run = run();
    // What was written of the copy is completed even when the stream broke.
    let done = video.map_or(Ok(()), VideoCopy::finish);
    run.and(done)
}

/// Frames per second of a video copy whose source states no rate (raw MJPEG): detect.py's
/// for streams.
const DEFAULT_FPS: f64 = 30.0;
/// JPEG quality of the crops and of the frames of video copies.
const JPEG_QUALITY: u8 = 95;

/// `w x h` RGB `px` as a JPEG of [`JPEG_QUALITY`] into `out`; errors name `path`.
fn encode_jpeg(out: impl std::io::Write, px: &[u8], w: usize, h: usize, path: &Path) -> Result<()> {
    image::codecs::jpeg::JpegEncoder::new_with_quality(out, JPEG_QUALITY)
        .encode(px, w as u32, h as u32, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::invalid(format!("{}: {e}", path.display())))
}

/// One video's annotated copy, a Motion JPEG AVI opened at its first frame.
struct VideoCopy {
    /// The file's stem: the frames' label files are `labels/STEM_N.txt`.
    label_stem: String,
    path: PathBuf,
    /// The rate a file opened next is written at.
    fps: f64,
    /// The frame being written, encoded (reused from frame to frame).
    jpeg: Vec<u8>,
    out: Option<(
        twinchange::video::AviWriter<std::io::BufWriter<std::fs::File>>,
        usize,
        usize,
    )>,
}

impl VideoCopy {
    fn new(names: &mut SaveNames, stem: &str) -> VideoCopy {
        let path = names.next_named(stem, "avi");
        VideoCopy {
            label_stem: file_stem(&path, stem),
            path,
            fps: DEFAULT_FPS,
            jpeg: Vec::new(),
            out: None,
        }
    }

    /// Append the annotated frame `img`.
    fn write(&mut self, img: &RgbImage) -> Result<()> {
        let size = (img.width, img.height);
        if let Some((_, w, h)) = &self.out
            && (*w, *h) != size
        {
            // The video sources refuse such a frame first; an AVI's frames share one size.
            return Err(Error::invalid(format!(
                "{}: a {}x{} frame in a {w}x{h} video",
                self.path.display(),
                size.0,
                size.1
            )));
        }
        if self.out.is_none() {
            let file = std::fs::File::create(&self.path).map_err(|e| Error::io(&self.path, e))?;
            let w = twinchange::video::AviWriter::new(
                std::io::BufWriter::new(file),
                self.path.display().to_string(),
                size.0,
                size.1,
                self.fps,
            )?;
            self.out = Some((w, size.0, size.1));
        }
        self.jpeg.clear();
        encode_jpeg(&mut self.jpeg, &img.data, size.0, size.1, &self.path)?;
        let (w, ..) = self.out.as_mut().expect("opened above");
        w.write_frame(&self.jpeg)
    }

    fn finish(self) -> Result<()> {
        match self.out {
            Some((w, ..)) => w.finish().map(drop),
            None => Ok(()),
        }
    }
}

/// Where [`detect_one`] puts an annotated copy.
enum CopyTo<'a> {
    /// An image file, named after this path by [`SaveNames::next`].
    Image(PathBuf),
    /// Frame `N` of a video's copy.
    Video(&'a mut VideoCopy, usize),
}

/// detect.py's `increment_path(path, exist_ok)`: `path` where it does not exist yet (or
/// `exist_ok`), else the first of `path2`, `path3`, ... that does not (for a file
/// `p.ext`: `p2.ext`, ...).
fn increment_path(path: &Path, exist_ok: bool) -> Result<PathBuf> {
    if exist_ok || std::fs::symlink_metadata(path).is_err() {
        return Ok(path.to_path_buf());
    }
    let (base, suffix) = match (path.is_file(), path.extension()) {
        (true, Some(e)) => (path.with_extension(""), format!(".{}", e.to_string_lossy())),
        _ => (path.to_path_buf(), String::new()),
    };
    for n in 2..9999 {
        let mut p = base.clone().into_os_string();
        p.push(format!("{n}{suffix}"));
        let p = PathBuf::from(p);
        if std::fs::symlink_metadata(&p).is_err() {
            return Ok(p);
        }
    }
    Err(Error::invalid(format!(
        "{}: every name up to {}9998 is taken",
        path.display(),
        path.display()
    )))
}

/// Names of the annotated copies in `--save-dir`: never one of the run's input files (a
/// save dir that is also the images' folder must not overwrite the originals) and never a
/// copy this run already wrote (two inputs with the same name from different folders).
struct SaveNames {
    dir: PathBuf,
    inputs: std::collections::HashSet<PathBuf>,
    written: std::collections::HashSet<PathBuf>,
    /// Crops written per `crops/CLASS/STEM`, for the next one's number.
    crops: std::collections::HashMap<PathBuf, usize>,
}

impl SaveNames {
    fn new(dir: &Path, images: &[PathBuf]) -> Result<SaveNames> {
        Ok(SaveNames {
            dir: std::fs::canonicalize(dir).map_err(|e| Error::io(dir, e))?,
            inputs: images
                .iter()
                .filter_map(|p| std::fs::canonicalize(p).ok())
                .collect(),
            written: Default::default(),
            crops: Default::default(),
        })
    }

    /// The path of the next crop of class `class` from the input named `stem`: detect.py's
    /// `increment_path` numbering (`STEM.jpg`, `STEM2.jpg`, ...) within this run. A class name
    /// is one folder: path separators in it become `_`.
    fn crop(&mut self, class: &str, stem: &str) -> PathBuf {
        let folder: String = class
            .chars()
            .map(|c| {
                if matches!(c, '/' | '\\' | '\0') {
                    '_'
                } else {
                    c
                }
            })
            .collect();
        let folder = match folder.as_str() {
            "" | "." | ".." => "_".to_string(),
            _ => folder,
        };
        let base = self.dir.join("crops").join(folder).join(stem);
        let n = self.crops.entry(base.clone()).or_insert(0);
        *n += 1;
        let name = if *n == 1 {
            format!("{stem}.jpg")
        } else {
            format!("{stem}{n}.jpg")
        };
        base.with_file_name(name)
    }

    /// The path for the copy of `input` (reserved: later calls get other names).
    fn next(&mut self, input: &Path) -> PathBuf {
        let name = input
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "image".into());
        let stem = Path::new(&name)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or(name.clone());
        let ext = match Path::new(&name).extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg") => "jpg",
            _ => "png",
        };
        self.next_named(&stem, ext)
    }

    /// The path `STEM.EXT`, else `STEM_2.EXT`, ...: the first that is neither an input nor
    /// reserved (and reserve it).
    fn next_named(&mut self, stem: &str, ext: &str) -> PathBuf {
        let mut k = 1;
        loop {
            let file = if k == 1 {
                format!("{stem}.{ext}")
            } else {
                format!("{stem}_{k}.{ext}")
            };
            let p = self.dir.join(file);
            let is_input = std::fs::canonicalize(&p).is_ok_and(|c| self.inputs.contains(&c));
            if !is_input && !self.written.contains(&p) {
                self.written.insert(p.clone());
                return p;
            }
            k += 1;
        }
    }
}

/// Detect in `img` (named `label`, frame `frame` of a video) and report: a line (JSON or
/// text), and with `--save-dir` the annotated copy where `copy` says (and with
/// `--save-crop` the boxes' crops under `crop_stem`, the input's name).
#[allow(clippy::too_many_arguments)]
fn detect_one(
    det: &mut Detector,
    label: &str,
    frame: Option<usize>,
    img: RgbImage,
    copy: CopyTo<'_>,
    crop_stem: &str,
    opt: &DetectOptions,
    args: &DetectArgs,
    names: Option<&mut SaveNames>,
) -> Result<()> {
    let (img_w, img_h) = (img.width, img.height);
    let dets = match names.as_deref() {
        Some(names) if args.visualize => {
            // detect.py's `increment_path(save_dir / Path(path).stem, mkdir=True)`.
            let dir = increment_path(&names.dir.join(crop_stem), false)?;
            std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
            det.detect_layers(&img, opt, &mut |l| {
                yolo::features::save_layer(&dir, &l).map(drop)
            })?
        }
        _ => det.detect(&img, opt)?,
    };
    if args.json {
        let r = ImageResult {
            image: label.to_string(),
            frame,
            width: img.width,
            height: img.height,
            detections: &dets,
        };
        println!(
            "{}",
            serde_json::to_string(&r).map_err(|e| Error::invalid(format!("JSON: {e}")))?
        );
    } else {
        let at = frame.map(|n| format!(" frame {n}")).unwrap_or_default();
        println!(
            "{label}{at} {}x{}: {} detections",
            img.width,
            img.height,
            dets.len()
        );
        for d in &dets {
            println!(
                "  {:>3} {:<16} {:.3}  [{}, {}, {}, {}]",
                d.class_id, d.class, d.conf, d.xyxy[0], d.xyxy[1], d.xyxy[2], d.xyxy[3]
            );
        }
    }
    if let Some(names) = names {
        if args.save_crop {
            // From the image as read (before any box is drawn), lowest confidence first.
            for d in dets.iter().rev() {
                let Some([x0, y0, x1, y1]) = yolo::crop_rect(d.xyxy, img.width, img.height) else {
                    continue;
                };
                let (cw, ch) = (x1 - x0, y1 - y0);
                let mut px = Vec::with_capacity(cw * ch * 3);
                for y in y0..y1 {
                    px.extend_from_slice(
                        &img.data[(y * img.width + x0) * 3..(y * img.width + x1) * 3],
                    );
                }
                let path = names.crop(&d.class, crop_stem);
                if let Some(dir) = path.parent() {
                    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
                }
                let file = std::fs::File::create(&path).map_err(|e| Error::io(&path, e))?;
                encode_jpeg(std::io::BufWriter::new(file), &px, cw, ch, &path)?;
            }
        }
        // An image's copy gets its name now: its label file is named after it.
        let copy = match copy {
            CopyTo::Image(p) => CopyTo::Image(names.next(&p)),
            video => video,
        };
        let labels_stem = match &copy {
            CopyTo::Image(p) => file_stem(p, "image"),
            CopyTo::Video(v, n) => format!("{}_{n}", v.label_stem),
        };
        if args.save_txt && !dets.is_empty() {
            let txt = names.dir.join("labels").join(labels_stem + ".txt");
            let text = yolo_labels(&dets, img_w, img_h, args.save_conf);
            std::fs::write(&txt, text).map_err(|e| Error::io(&txt, e))?;
        }
        if args.nosave {
            return Ok(());
        }
        let mut out = img;
        // Lowest confidence first, as detect.py draws them (the best box on top).
        for d in dets.iter().rev() {
            let label = match (args.hide_labels, args.hide_conf) {
                (true, _) => String::new(),
                (false, true) => d.class.clone(),
                (false, false) => format!("{} {:.2}", d.class, d.conf),
            };
            yolo::draw::draw_box(
                &mut out,
                d.xyxy,
                &label,
                yolo::draw::class_color(d.class_id),
                args.line_thickness,
            );
        }
        match copy {
            CopyTo::Image(p) => out.save(p)?,
            CopyTo::Video(v, _) => v.write(&out)?,
        }
    }
    Ok(())
}

/// detect.py's `--save-txt` lines for `dets` on a `w x h` image: in reverse order (its
/// `reversed(det)`), `xyxy2xywh` in f32 divided by `(w, h, w, h)`, each value as Python's
/// `'%g'`; the class id as a float (`0`), the confidence last with `save_conf`.
fn yolo_labels(dets: &[yolo::Detection], w: usize, h: usize, save_conf: bool) -> String {
    let mut out = String::new();
    for d in dets.iter().rev() {
        let [x1, y1, x2, y2] = d.xyxy;
        let xywh = [
            (x1 + x2) / 2.0 / w as f32,
            (y1 + y2) / 2.0 / h as f32,
            (x2 - x1) / w as f32,
            (y2 - y1) / h as f32,
        ];
        let mut line = vec![py_g(d.class_id as f64)];
        line.extend(xywh.iter().map(|&v| py_g(v as f64)));
        if save_conf {
            line.push(py_g(d.conf as f64));
        }
        out.push_str(&line.join(" "));
        out.push('\n');
    }
    out
}

/// Python's `'%g' % v`: six significant digits, trailing zeros dropped, exponent form
/// below 1e-4 and from 1e6 on (`1e-05`, `1.5e+06`).
fn py_g(v: f64) -> String {
    if !v.is_finite() {
        return if v.is_nan() {
            "nan".into()
        } else if v > 0.0 {
            "inf".into()
        } else {
            "-inf".into()
        };
    }
    if v == 0.0 {
        return if v.is_sign_negative() { "-0" } else { "0" }.into();
    }
    let trim = |s: &str| -> String {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s.to_string()
        }
    };
    // The exponent after rounding to six digits decides the form.
    let e = format!("{v:.5e}");
    let (mant, exp) = e.split_once('e').expect("exponent form");
    let x: i32 = exp.parse().expect("exponent");
    if (-4..6).contains(&x) {
        let prec = (5 - x) as usize;
        trim(&format!("{v:.prec$}"))
    } else {
        let sign = if x < 0 { '-' } else { '+' };
        format!("{}e{sign}{:02}", trim(mant), x.abs())
    }
}

#[cfg(test)]
mod tests {
    use super::py_g;

    /// Python 3.11's `'%g' % v` for each value.
    #[test]
    fn py_g_is_pythons() {
        let cases: &[(f64, &str)] = &[
            (0.0, "0"),
            (5.0, "5"),
            (0.5117283463478088, "0.511728"),
            (0.04444444552063942, "0.0444444"),
            (0.9666666388511658, "0.966667"),
            (0.0001, "0.0001"),
            (0.00009999, "9.999e-05"),
            (0.000012345678, "1.23457e-05"),
            (123456.4, "123456"),
            (999999.4, "999999"),
            (999999.5, "1e+06"),
            (1234567.0, "1.23457e+06"),
            (1e22, "1e+22"),
            (-0.25, "-0.25"),
            (0.1 + 0.2, "0.3"),
            (2.5, "2.5"),
            (0.125, "0.125"),
            (0.0000005, "5e-07"),
            (79.0, "79"),
            (0.8757601380348206, "0.87576"),
            (1.0, "1"),
            (100.0, "100"),
        ];
        for &(v, want) in cases {
            assert_eq!(py_g(v), want, "{v:e}");
        }
    }
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Converted weights; without it, seeded random weights of --config.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Configuration of the random weights: n, s, m, l, x (v6+), v5n, v5s (v5.0).
    #[arg(long, default_value = "n")]
    pub config: String,
    /// Input size, repeatable: 640 (square) or HxW such as 640x480; one case each.
    #[arg(long, default_values_t = ["640".to_string()])]
    pub imgsz: Vec<String>,
    /// Also time the whole detection of this image per input size, as `detect` runs it:
    /// letterbox (rect, as detect.py), forward with the head on the candidate cells only,
    /// NMS at the default thresholds, boxes scaled back (case `NAME_detect_STEM_HxW`, HxW
    /// the letterboxed size), then the same through the full head output (case
    /// `NAME_detect_fullhead_STEM_HxW`), taking turns over three rounds (each case's
    /// figures: all its rounds' runs).
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// Minimum timed runs per case.
    #[arg(long, default_value_t = 10)]
    pub iters: usize,
    /// Minimum seconds per case.
    #[arg(long, default_value_t = 2.0)]
    pub min_seconds: f64,
    /// One JSON line per case.
    #[arg(long)]
    pub json: bool,
    /// After the timed runs, print where the time goes, layer by layer (to stderr).
    #[arg(long)]
    pub profile: bool,
    /// A/B a tuning constant in one process: NAME=A,B[,...] (e.g.
    /// WINOGRAD_S2_MAX_TILES=128,400) runs the passes under each value in turn, the order
    /// reversing every round, with A repeated last as a control; one case per value, with
    /// the median of its per-round ratios to A (`paired`). At least --iters rounds and
    /// --min-seconds per value. Replaces the plain timing; not with --image or --profile.
    #[arg(long, value_name = "NAME=A,B")]
    pub alternate: Option<String>,
}

/// `--alternate`'s knob and values (at least two; the knob read on every call).
fn parse_alternate(spec: &str) -> Result<(&'static twinchange::tuning::Knob, Vec<usize>)> {
    let bad = || {
        Error::invalid(format!(
            "--alternate {spec:?}: expected NAME=A,B[,...] with sizes A, B (e.g. WINOGRAD_S2_MAX_TILES=128,400)"
        ))
    };
    let (name, values) = spec.split_once('=').ok_or_else(bad)?;
    let knob = twinchange::tuning::find(name)?;
    let values: Vec<usize> = values
        .split(',')
        .map(|v| v.trim().parse::<usize>().map_err(|_| bad()))
        .collect::<Result<_>>()?;
    if values.len() < 2 {
        return Err(bad());
    }
    if !knob.per_call {
        return Err(Error::invalid(format!(
            "--alternate: {} ({}) is read when a layer is built, not per pass; compare it \
             in separate processes with TWINCHANGE_{}",
            knob.name, knob.what, knob.name
        )));
    }
    Ok((knob, values))
}

fn parse_hw(s: &str) -> Result<[usize; 2]> {
    let bad = || {
        Error::invalid(format!(
            "--imgsz {s:?}: expected N or HxW (e.g. 640 or 640x480)"
        ))
    };
    let parts: Vec<&str> = s.split(['x', 'X']).collect();
    let nums: Vec<usize> = parts
        .iter()
        .map(|p| p.trim().parse::<usize>().map_err(|_| bad()))
        .collect::<Result<_>>()?;
    match nums[..] {
        [n] => Ok([n, n]),
        [h, w] => Ok([h, w]),
        _ => Err(bad()),
    }
}

/// `p`'s file name without its extension, or `default` (for bench case names).
fn file_stem(p: &Path, default: &str) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| default.into())
}

pub fn bench(args: BenchArgs, threads: usize) -> Result<()> {
    let alternate = match &args.alternate {
        Some(spec) => {
            if args.image.is_some() || args.profile {
                return Err(Error::invalid(
                    "--alternate times the forward pass alone: drop --image and --profile",
                ));
            }
            Some(parse_alternate(spec)?)
        }
        None => None,
    };
    let (w, name) = match &args.weights {
        Some(p) => (Weights::open(p)?, file_stem(p, "yolov5")),
        None => {
            let yaml = yolo::random::named_yaml(&args.config, 80)?;
            let n = args.config.trim_start_matches("yolov5");
            (
                yolo::random::random_weights(&yaml, 0)?,
                format!("yolov5{n}"),
            )
        }
    };
    let mut det = yolo::Detector::from_weights(&w)?;
    let rss_loaded = twinchange::bench::rss_bytes();
    drop(w);
    let image = match &args.image {
        Some(p) => Some((RgbImage::open(p)?, file_stem(p, "image"))),
        None => None,
    };
    let stride = det.model().max_stride();
    for s in &args.imgsz {
        let model = det.model();
        let [h, w] = yolo::letterbox::check_img_size(parse_hw(s)?, stride)?;
        let mut rng = SplitMix64::new(1);
        let x = Tensor::from_vec(&[1, 3, h, w], rng.fill(3 * h * w, 0.0, 1.0))?;
        let flops = model.flops(h, w);
        model.forward(&x)?; // plan + allocate once
        if let Some((knob, values)) = &alternate {
            bench_alternate(
                model,
                &x,
                &format!("{name}_{h}x{w}"),
                knob,
                values,
                flops,
                &args,
                threads,
            )?;
            continue;
        }
        let mut err = None;
        let r = twinchange::bench::measure(
            &format!("{name}_{h}x{w}"),
            threads,
            flops,
            2,
            args.iters,
            args.min_seconds,
            || {
                if let Err(e) = model.forward(&x) {
                    err = Some(e);
                }
            },
        );
        if let Some(e) = err {
            return Err(e);
        }
        let mut r = r;
        r.peak_rss_mb = twinchange::bench::rss_bytes().map(|(_, hwm)| hwm as f64 / 1e6);
        r.print(args.json);
        if args.profile {
            profile_passes(|| model.forward(&x).map(drop))?;
        }
        if !args.json {
            eprintln!(
                "  {}: {:.0} MFLOP, weights {:.1} MB (f32, BN folded; {:.1} MB held packed/transformed), activation buffers {:.1} MB",
                r.case,
                flops / 1e6,
                model.num_params() as f64 * 4.0 / 1e6,
                model.weight_bytes() as f64 / 1e6,
                model.activation_bytes() as f64 / 1e6
            );
            if let (Some((_, hwm_load)), Some((rss, hwm))) =
                (rss_loaded, twinchange::bench::rss_bytes())
            {
                eprintln!(
                    "  resident memory: peak {:.1} MB (peak while loading {:.1} MB), now {:.1} MB",
                    hwm as f64 / 1e6,
                    hwm_load as f64 / 1e6,
                    rss as f64 / 1e6
                );
            }
        }
        if let Some((img, stem)) = &image {
            bench_detect(&mut det, img, stem, &name, [h, w], &args, threads)?;
        }
    }
    Ok(())
}

/// `bench yolo --alternate`: the forward pass under each of `values` of `knob` in turn
/// ([`twinchange::bench::alternate`]), the first value repeated last as a control; the knob
/// is left as it was.
#[allow(clippy::too_many_arguments)]
fn bench_alternate(
    model: &mut yolo::YoloModel,
    x: &Tensor,
    case: &str,
    knob: &twinchange::tuning::Knob,
    values: &[usize],
    flops: f64,
    args: &BenchArgs,
    threads: usize,
) -> Result<()> {
    let before = knob.get();
    let settings: Vec<usize> = values.iter().chain(values.first()).copied().collect();
    let mut err = None;
    let times = twinchange::bench::alternate(
        settings.len(),
        args.iters,
        args.min_seconds,
        |i| knob.set(settings[i]),
        || {
            if let Err(e) = model.forward(x) {
                err.get_or_insert(e);
            }
        },
    );
    knob.set(before);
    if let Some(e) = err {
        return Err(e);
    }
    let paired = twinchange::bench::paired_medians(&times);
    let last = settings.len() - 1;
    for (i, (t, v)) in times.iter().zip(&settings).enumerate() {
        let control = if i == last { "(control)" } else { "" };
        let mut r = twinchange::bench::BenchResult::from_times(
            &format!("{case}@{}={v}{control}", knob.name),
            threads,
            flops,
            t,
        );
        r.paired = Some(paired[i]);
        r.peak_rss_mb = twinchange::bench::rss_bytes().map(|(_, hwm)| hwm as f64 / 1e6);
        r.print(args.json);
    }
    Ok(())
}

/// The `--image` case of `bench yolo`: [`yolo::Detector::detect`] on `img` at `imgsz`.
fn bench_detect(
    det: &mut yolo::Detector,
    img: &RgbImage,
    stem: &str,
    name: &str,
    imgsz: [usize; 2],
    args: &BenchArgs,
    threads: usize,
) -> Result<()> {
    let opt = yolo::DetectOptions {
        imgsz,
        ..Default::default()
    };
    det.preprocess(img, &opt)?;
    let (_, _, h, w) = det.input().dims4()?;
    let flops = det.model().flops(h, w);
    let found = det.detect(img, &opt)?;
    if det.detect_full_head(img, &opt)? != found {
        return Err(Error::invalid(
            "internal: the candidate head's detections differ from the full head's",
        ));
    }
    // The two forms take turns (this machine class drifts by tens of percent within
    // minutes); each case's statistics pool its rounds' runs.
    const ROUNDS: usize = 3;
    let mut runs: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for _ in 0..ROUNDS {
        for (full_head, times) in [false, true].into_iter().zip(runs.iter_mut()) {
            let mut err = None;
            let t = twinchange::bench::run_times(
                1,
                args.iters.div_ceil(ROUNDS),
                args.min_seconds / ROUNDS as f64,
                || {
                    let d = if full_head {
                        det.detect_full_head(img, &opt)
                    } else {
                        det.detect(img, &opt)
                    };
                    if let Err(e) = d {
                        err = Some(e);
                    }
                },
            );
            if let Some(e) = err {
                return Err(e);
            }
            times.extend(t);
        }
    }
    for (form, times) in ["detect", "detect_fullhead"].into_iter().zip(&runs) {
        let mut r = twinchange::bench::BenchResult::from_times(
            &format!("{name}_{form}_{stem}_{h}x{w}"),
            threads,
            flops,
            times,
        );
        r.peak_rss_mb = twinchange::bench::rss_bytes().map(|(_, hwm)| hwm as f64 / 1e6);
        r.print(args.json);
    }
    if args.profile {
        profile_passes(|| det.detect(img, &opt).map(drop))?;
    }
    if !args.json {
        eprintln!(
            "  {name}_detect_{stem}_{h}x{w}: {} detections (letterbox, forward with the head on candidate cells, NMS, scaling); the fullhead case: the same through the full head output",
            found.len()
        );
    }
    Ok(())
}

/// `--profile`: 20 passes of `pass` with the profiler on, then its report (to stderr).
fn profile_passes(mut pass: impl FnMut() -> Result<()>) -> Result<()> {
    twinchange::nn::profile::set_enabled(true);
    let run = (0..20).try_for_each(|_| {
        pass()?;
        twinchange::nn::profile::end_pass();
        Ok(())
    });
    twinchange::nn::profile::print();
    twinchange::nn::profile::set_enabled(false);
    run
}
