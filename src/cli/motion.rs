//! `twinchange motion`, `twinchange motion-eval` and `twinchange bench dmd`.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use twinchange::dmd::eval::{evaluate_dirs, read_roi};
use twinchange::dmd::exact::{DmdOptions, Method, Rank};
use twinchange::dmd::{
    EventConfig, MotionConfig, MotionDetector, MotionEvent, Polarity, StreamConfig, Threshold,
};
use twinchange::video::synthetic::{Illumination, SyntheticClip};
use twinchange::video::{self, FrameSource, InputOptions, RawFormat, SyntheticSource};
use twinchange::{Error, Result};

#[derive(clap::Args)]
pub struct MotionArgs {
    /// Input: a folder of images, a .y4m file, an MJPEG file, a Motion JPEG .avi, an animated
    /// GIF, a raw file (with --format), or `-` for stdin (y4m, MJPEG, AVI or GIF recognised by
    /// content; raw with --format). Without an
    /// input: the built-in synthetic clip (an object enters, moves and stops, twice).
    pub input: Option<String>,
    /// Events (and a final summary) as JSON lines on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write a 0/255 mask per frame, at the input's resolution, named after the frame.
    #[arg(long, value_name = "DIR")]
    pub save_masks: Option<PathBuf>,
    /// With --save-masks: write the residual magnitude |x - background| (0..255) instead of
    /// 0/255 (for best-threshold evaluation).
    #[arg(long)]
    pub soft_masks: bool,
    /// Write the DMD background of every frame as a PNG named after the frame.
    #[arg(long, value_name = "DIR")]
    pub save_background: Option<PathBuf>,
    /// Write each end-of-motion frame (the still frame showing the final state) in colour as
    /// the input had it, named after the frame: the frame's own file for image folders, MJPEG
    /// and AVI (`.jpg`, `.png`, ...; as it came), an RGB PNG for YUV input (raw I420, NV12,
    /// YUYV: BT.601 as OpenCV's COLOR_YUV2RGB_*; y4m as cv2.VideoCapture reads it), a gray
    /// PNG for gray input.
    #[arg(long, value_name = "DIR")]
    pub save_events: Option<PathBuf>,
    /// Run YOLOv5 on each kept frame with these weights (converted by `tools/export_weights.py
    /// yolov5`): the motion_end event lists the detections `twinchange detect` finds in the
    /// kept file (rect letterbox, class-aware NMS, at most 1000 boxes).
    #[arg(long, value_name = "WEIGHTS")]
    pub detect: Option<PathBuf>,
    /// With --detect: keep only these class ids.
    #[arg(long, num_args = 1.., requires = "detect")]
    pub classes: Option<Vec<usize>>,
    /// With --detect: inference size, one value (square) or two (h w).
    #[arg(long, num_args = 1..=2, default_values_t = [640], requires = "detect")]
    pub imgsz: Vec<usize>,
    /// With --detect: confidence threshold.
    #[arg(long, default_value_t = 0.25, requires = "detect")]
    pub conf: f32,
    /// With --detect: NMS IoU threshold.
    #[arg(long, default_value_t = 0.45, requires = "detect")]
    pub iou: f32,
    /// With --detect: test-time augmentation, as `twinchange detect --augment`.
    #[arg(long, requires = "detect")]
    pub augment: bool,
    /// Write the built-in synthetic clip in the CDnet layout (DIR/input/in000001.png,
    /// DIR/groundtruth/gt000001.png, DIR/temporalROI.txt) and exit.
    #[arg(long, value_name = "DIR")]
    pub export_synthetic: Option<PathBuf>,
    /// Size of the built-in clip, WxH (default 320x240).
    #[arg(long, value_name = "WxH")]
    pub synthetic_size: Option<String>,
    /// Frames of the built-in clip (default 300).
    #[arg(long, value_name = "N")]
    pub synthetic_frames: Option<usize>,
    /// Raw input layout (i420 = libcamera-vid --codec yuv420; nv12; yuyv = a USB webcam's
    /// YUYV / YUY2; gray); needs --width/--height.
    #[arg(long, value_name = "i420|nv12|yuyv|gray")]
    pub format: Option<RawFormat>,
    #[arg(long)]
    pub width: Option<usize>,
    #[arg(long)]
    pub height: Option<usize>,
    /// Frame rate for timestamps of folders, raw and MJPEG input (default 30; y4m and AVI have
    /// their own).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Stop after this many frames.
    #[arg(long, value_name = "N")]
    pub max_frames: Option<usize>,
    /// Downscale factor before DMD (area averaging).
    #[arg(long, default_value_t = 0.25)]
    pub downscale: f64,
    /// Sliding window length m (frames).
    #[arg(long, default_value_t = 30)]
    pub window: usize,
    /// Refit the DMD every K frames.
    #[arg(long, default_value_t = 5, value_name = "K")]
    pub refit_every: usize,
    /// SVD rank: an integer, an energy fraction in (0, 1] (e.g. 0.99), or `optimal`
    /// (Gavish-Donoho hard threshold).
    #[arg(long, default_value = "optimal")]
    pub rank: Rank,
    /// Foreground threshold in gray levels: a number (fixed), `adaptive` (= 4x,16), or
    /// `Kx,MIN` = max(MIN, K * robust sigma of the residual).
    #[arg(long, default_value = "adaptive")]
    pub threshold: Threshold,
    /// `both` (|residual|) or `brighter` (the paper's positive foreground only).
    #[arg(long, default_value = "both")]
    pub polarity: Polarity,
    /// Minimum blob area, in downscaled pixels.
    #[arg(long, default_value_t = 4)]
    pub min_area: usize,
    /// Skip the 3x3 morphological opening.
    #[arg(long)]
    pub no_opening: bool,
    /// Do not normalise each frame's gain against the background.
    #[arg(long)]
    pub no_gain: bool,
    /// Foreground fraction above which a frame counts as a global change (ignored, window reset).
    #[arg(long, default_value_t = 0.5)]
    pub global_fraction: f32,
    /// Let every pixel into the DMD window as it is (no selective update of foreground).
    #[arg(long)]
    pub no_selective_update: bool,
    /// Frames a foreground pixel must stay still before it enters the window (selective update).
    #[arg(long, default_value_t = 10)]
    pub absorb_frames: usize,
    /// Moving fraction at which a frame counts as moving.
    #[arg(long, default_value_t = 0.002)]
    pub start_fraction: f32,
    /// Moving fraction below which a frame counts as still.
    #[arg(long, default_value_t = 0.001)]
    pub end_fraction: f32,
    /// Moving frames in a row that start motion (N).
    #[arg(long, default_value_t = 3, value_name = "N")]
    pub start_frames: usize,
    /// Still frames in a row that end motion (M).
    #[arg(long, default_value_t = 10, value_name = "M")]
    pub end_frames: usize,
    /// Frames at the start that never count (camera start-up).
    #[arg(long, default_value_t = 15)]
    pub warmup: usize,
    /// Per-frame report (gain, threshold, foreground and moving fractions) as JSON lines on stderr.
    #[arg(long)]
    pub trace: bool,
    /// No progress line on stderr.
    #[arg(long, short)]
    pub quiet: bool,
}

impl MotionArgs {
    fn config(&self) -> MotionConfig {
        MotionConfig {
            downscale: self.downscale,
            stream: StreamConfig {
                window: self.window,
                refit_every: self.refit_every,
                rank: self.rank.clone(),
                ..StreamConfig::default()
            },
            threshold: self.threshold.clone(),
            polarity: self.polarity,
            normalise_gain: !self.no_gain,
            open: !self.no_opening,
            min_area: self.min_area,
            global_fraction: self.global_fraction,
            selective_update: !self.no_selective_update,
            absorb_frames: self.absorb_frames,
            events: EventConfig {
                start_fraction: self.start_fraction,
                end_fraction: self.end_fraction,
                start_frames: self.start_frames,
                end_frames: self.end_frames,
                warmup: self.warmup,
            },
        }
    }

    fn synthetic_clip(&self) -> Result<SyntheticClip> {
        let (w, h) = match &self.synthetic_size {
            None => (320, 240),
            Some(s) => parse_size(s)?,
        };
        let frames = self.synthetic_frames.unwrap_or(300);
        if frames == 0 {
            return Err(Error::invalid("--synthetic-frames must be at least 1"));
        }
        Ok(SyntheticClip::scaled(
            w,
            h,
            frames,
            Illumination::Ramp {
                start: 0,
                end: 15,
                from: 0.75,
                to: 1.0,
            },
        ))
    }
}

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let err = || Error::invalid(format!("size {s:?}: expected WxH, e.g. 320x240"));
    let (a, b) = s.split_once(['x', 'X']).ok_or_else(err)?;
    let (w, h) = (
        a.parse::<usize>().map_err(|_| err())?,
        b.parse::<usize>().map_err(|_| err())?,
    );
    if w < 4 || h < 4 || w > 8192 || h > 8192 {
        return Err(Error::invalid(format!(
            "size {s:?}: each side must be 4..=8192"
        )));
    }
    Ok((w, h))
}

fn create_dir(d: &Path) -> Result<()> {
    std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))
}

/// PNG-encode an 8-bit gray image.
fn png_bytes(data: &[u8], w: usize, h: usize) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(data, w as u32, h as u32, image::ExtendedColorType::L8)
        .map_err(|e| Error::format("png encoder", e))?;
    Ok(out)
}

fn write_png(path: &Path, data: &[u8], w: usize, h: usize) -> Result<usize> {
    let bytes = png_bytes(data, w, h)?;
    std::fs::write(path, &bytes).map_err(|e| Error::io(path, e))?;
    Ok(bytes.len())
}

fn export_synthetic(clip: &SyntheticClip, dir: &Path, quiet: bool) -> Result<()> {
    let (inp, gt) = (dir.join("input"), dir.join("groundtruth"));
    create_dir(&inp)?;
    create_dir(&gt)?;
    for t in 0..clip.frames {
        let name = SyntheticClip::frame_name(t);
        write_png(
            &inp.join(format!("{name}.png")),
            &clip.frame(t),
            clip.width,
            clip.height,
        )?;
        let gname = format!("gt{:06}.png", t + 1);
        write_png(
            &gt.join(gname),
            &clip.ground_truth(t),
            clip.width,
            clip.height,
        )?;
    }
    // Scored frames: after the default window (30) and warm-up, as CDnet skips its first frames.
    let roi = dir.join("temporalROI.txt");
    let first = 41.min(clip.frames);
    std::fs::write(&roi, format!("{first} {}\n", clip.frames)).map_err(|e| Error::io(&roi, e))?;
    if !quiet {
        eprintln!(
            "wrote {} frames {}x{} with ground truth to {} (motion in frames {:?})",
            clip.frames,
            clip.width,
            clip.height,
            dir.display(),
            clip.motion_intervals()
        );
    }
    Ok(())
}

pub fn motion(args: MotionArgs) -> Result<()> {
    if let Some(dir) = &args.export_synthetic {
        return export_synthetic(&args.synthetic_clip()?, dir, args.quiet);
    }
    let mut source: Box<dyn FrameSource> = match (
        &args.input,
        args.synthetic_size.is_some() || args.synthetic_frames.is_some(),
    ) {
        (None, true) => Box::new(SyntheticSource::new(args.synthetic_clip()?)),
        (input, _) => video::open(
            input.as_deref(),
            &InputOptions {
                format: args.format,
                width: args.width,
                height: args.height,
                fps: args.fps,
            },
        )?,
    };
    let det_opt = twinchange::yolo::DetectOptions {
        imgsz: super::yolo::imgsz_of(&args.imgsz)?,
        rect: true,
        nms: twinchange::yolo::NmsOptions {
            conf: args.conf,
            iou: args.iou,
            max_det: 1000,
            classes: args.classes.clone(),
            agnostic: false,
        },
        augment: args.augment,
    };
    let mut detector = match &args.detect {
        Some(w) => {
            let d = super::yolo::open_detector(w, &det_opt, false)?;
            // Loading's transient buffers back to the OS (this command keeps the C
            // allocator's default policy, see `main.rs`).
            twinchange::runtime::trim_freed_memory();
            Some(d)
        }
        None => None,
    };
    for d in [&args.save_masks, &args.save_background, &args.save_events]
        .into_iter()
        .flatten()
    {
        create_dir(d)?;
    }
    let cfg = args.config();
    let desc = source.describe();
    let total = source.len_hint();
    let progress = !args.quiet;
    let tty = std::io::stderr().is_terminal();
    if progress {
        eprintln!("motion: {desc}");
    }
    let mut det: Option<MotionDetector> = None;
    let mut buf = Vec::new();
    let (mut frames, mut stream_bytes, mut events) = (0usize, 0u64, 0usize);
    let mut last: Option<video::Frame> = None;
    let start = Instant::now();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut emit = |ev: &MotionEvent,
                    frame: &video::Frame,
                    det: &MotionDetector,
                    kept: &mut (u64, usize)|
     -> Result<()> {
        let mut saved = None;
        let mut found = None;
        if let MotionEvent::MotionEnd { .. } = ev {
            if let Some(d) = detector.as_mut() {
                // A frame the detector cannot read is reported in its event; the stream
                // goes on (motion found it readable as gray).
                found = Some(frame.to_rgb().and_then(|img| d.detect(&img, &det_opt)));
            }
            let (file, ext) = frame.kept_file()?;
            kept.0 += file.len() as u64;
            kept.1 += 1;
            if let Some(d) = &args.save_events {
                let p = d.join(format!("{}.{ext}", frame.name));
                std::fs::write(&p, &file).map_err(|e| Error::io(&p, e))?;
                saved = Some(p.display().to_string());
            }
        }
        let _ = det;
        if args.json {
            let mut v = serde_json::to_value(ev).map_err(|e| Error::format("event", e))?;
            v["frame_name"] = serde_json::Value::String(frame.name.clone());
            if let Some(s) = saved {
                v["saved"] = serde_json::Value::String(s);
            }
            match &found {
                Some(Ok(f)) => {
                    // Through the text, so the confidences print as `detect` prints them.
                    let text = serde_json::to_string(f).map_err(|e| Error::format("event", e))?;
                    v["detections"] =
                        serde_json::from_str(&text).map_err(|e| Error::format("event", e))?;
                }
                Some(Err(e)) => v["detect_error"] = serde_json::Value::String(e.to_string()),
                None => {}
            }
            writeln!(out, "{v}").map_err(|e| Error::io("stdout", e))?;
        } else {
            let line = match ev {
                MotionEvent::MotionStart {
                    t,
                    detected_at,
                    time_s,
                } => {
                    format!("motion start  t={t} ({time_s:.3} s, declared at frame {detected_at})")
                }
                MotionEvent::MotionEnd {
                    t,
                    still_since,
                    time_s,
                    at_stream_end,
                    ..
                } => format!(
                    "motion end    t={t} ({time_s:.3} s, still since frame {still_since}){} -> keep {}{}",
                    if *at_stream_end {
                        " at end of stream"
                    } else {
                        ""
                    },
                    frame.name,
                    saved.map(|s| format!(" saved to {s}")).unwrap_or_default()
                ),
            };
            let line = match &found {
                Some(Err(e)) => format!("{line}; detection failed: {e}"),
                Some(Ok(f)) => {
                    let list: Vec<String> = f
                        .iter()
                        .map(|d| format!("{} {:.2}", d.class, d.conf))
                        .collect();
                    match list.is_empty() {
                        true => format!("{line}; no detections"),
                        false => format!("{line}; {} detections: {}", f.len(), list.join(", ")),
                    }
                }
                None => line,
            };
            writeln!(out, "{line}").map_err(|e| Error::io("stdout", e))?;
        }
        Ok(())
    };
    let mut kept = (0u64, 0usize);
    let result: Result<()> = (|| {
        loop {
            if args.max_frames.is_some_and(|m| frames >= m) {
                break;
            }
            let Some(frame) = source.next_frame()? else {
                break;
            };
            if det.is_none() {
                det = Some(MotionDetector::new(frame.width, frame.height, cfg.clone())?);
            }
            let d = det.as_mut().expect("detector");
            if (frame.width, frame.height) != (d.width, d.height) {
                return Err(Error::format(
                    &desc,
                    format!(
                        "frame {} is {}x{} but the earlier frames are {}x{}",
                        frame.index, frame.width, frame.height, d.width, d.height
                    ),
                ));
            }
            let rep = d.process(&frame.data, frame.index, frame.timestamp)?;
            if args.trace {
                let line =
                    serde_json::to_string(rep).map_err(|e| Error::format("frame report", e))?;
                eprintln!("{line}");
            }
            let ev = rep.event.clone();
            frames += 1;
            stream_bytes += frame.input_bytes as u64;
            if let Some(dir) = &args.save_masks {
                if args.soft_masks {
                    d.soft_mask_full(&mut buf);
                } else {
                    d.mask_full(&mut buf);
                }
                write_png(
                    &dir.join(format!("{}.png", frame.name)),
                    &buf,
                    d.width,
                    d.height,
                )?;
            }
            if let Some(dir) = &args.save_background {
                d.background_full(&mut buf);
                write_png(
                    &dir.join(format!("{}.png", frame.name)),
                    &buf,
                    d.width,
                    d.height,
                )?;
            }
            if let Some(ev) = ev {
                events += 1;
                emit(&ev, &frame, d, &mut kept)?;
            }
            if progress && frames % if tty { 50 } else { 1000 } == 0 {
                let fps = frames as f64 / start.elapsed().as_secs_f64().max(1e-9);
                let of = total.map(|t| format!("/{t}")).unwrap_or_default();
                if tty {
                    eprint!("\rmotion: frame {frames}{of} ({fps:.0} frames/s)   ");
                } else {
                    eprintln!("motion: frame {frames}{of} ({fps:.0} frames/s)");
                }
            }
            last = Some(frame);
        }
        Ok(())
    })();
    // Close an open motion at the last frame, even after an input error: its final state is kept.
    if let (Some(d), Some(frame)) = (det.as_mut(), last.as_ref())
        && let Some(ev) = d.finish()
    {
        events += 1;
        emit(&ev, frame, d, &mut kept)?;
    }
    let (kept_bytes, kept_frames) = kept;
    if progress && tty && frames >= 50 {
        eprintln!();
    }
    let secs = start.elapsed().as_secs_f64();
    let pct = if stream_bytes > 0 {
        100.0 * kept_bytes as f64 / stream_bytes as f64
    } else {
        0.0
    };
    if args.json {
        let v = serde_json::json!({
            "event": "summary", "frames": frames, "events": events, "kept_frames": kept_frames,
            "kept_bytes": kept_bytes, "stream_bytes": stream_bytes, "kept_percent": pct,
            "seconds": secs, "complete": result.is_ok(),
        });
        writeln!(out, "{v}").map_err(|e| Error::io("stdout", e))?;
    } else {
        writeln!(
            out,
            "{frames} frames, {events} events; kept {kept_frames} frames = {kept_bytes} bytes of {stream_bytes} bytes of input ({pct:.3}%); {:.0} frames/s",
            frames as f64 / secs.max(1e-9)
        )
        .map_err(|e| Error::io("stdout", e))?;
    }
    if frames == 0 && result.is_ok() {
        return Err(Error::format(&desc, "no frames"));
    }
    result
}

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Folder of masks (`in000123.png` or `bin000123.png`; foreground = value above --threshold).
    #[arg(long)]
    pub masks: PathBuf,
    /// CDnet ground-truth folder (`gt000123.png`).
    #[arg(long)]
    pub gt: PathBuf,
    /// CDnet `temporalROI.txt` ("first last"); frames outside are skipped.
    #[arg(long)]
    pub roi: Option<PathBuf>,
    /// Mask value above which a pixel is foreground.
    #[arg(long, default_value_t = 127)]
    pub threshold: u8,
    /// One JSON line instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn eval(args: EvalArgs) -> Result<()> {
    let roi = args.roi.as_deref().map(read_roi).transpose()?;
    let r = evaluate_dirs(&args.masks, &args.gt, roi, args.threshold)?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&r).map_err(|e| Error::format("report", e))?
        );
        return Ok(());
    }
    println!(
        "frames scored: {} (ignored pixels {}, unexpected gt values {})",
        r.frames, r.ignored_pixels, r.unexpected_gt_pixels
    );
    for (label, s) in [
        ("at threshold", &r.at_threshold),
        ("best threshold", &r.best),
    ] {
        println!(
            "{label:<15} thr {:>3}: precision {:.4}  recall {:.4}  F {:.4}  specificity {:.4}  PWC {:.3}%  (TP {} FP {} FN {} TN {})",
            s.threshold,
            s.precision,
            s.recall,
            s.f_measure,
            s.specificity,
            s.pwc,
            s.tp,
            s.fp,
            s.fn_,
            s.tn
        );
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// One JSON line per case.
    #[arg(long)]
    pub json: bool,
    /// SVD rank of the window fits (the same rank is used for numpy and PyDMD).
    #[arg(long, default_value_t = 10)]
    pub rank: usize,
    /// Fewer iterations.
    #[arg(long)]
    pub quick: bool,
}

/// Downscaled snapshot matrix (n x m) of the first `m` frames of the default clip at
/// `4w x 4h` (the same frames `--export-synthetic --synthetic-size` writes).
pub fn bench_window(w: usize, h: usize, m: usize) -> faer::Mat<f64> {
    let clip = SyntheticClip::scaled(
        4 * w,
        4 * h,
        m,
        Illumination::Ramp {
            start: 0,
            end: 15,
            from: 0.75,
            to: 1.0,
        },
    );
    let mut down =
        twinchange::dmd::downscale::Downscaler::new(4 * w, 4 * h, 0.25).expect("downscaler");
    let mut x = vec![0f32; w * h];
    let mut d = faer::Mat::<f64>::zeros(w * h, m);
    for t in 0..m {
        down.run(&clip.frame(t), &mut x);
        for (i, &v) in x.iter().enumerate() {
            d[(i, t)] = v as f64;
        }
    }
    d
}

pub fn bench(args: BenchArgs, threads: usize) -> Result<()> {
    faer::set_global_parallelism(if threads <= 1 {
        faer::Par::Seq
    } else {
        faer::Par::rayon(threads)
    });
    let (iters, secs) = if args.quick { (3, 0.2) } else { (10, 1.0) };
    for (w, h) in [(80, 60), (160, 120)] {
        for m in [30, 60, 120] {
            let d = bench_window(w, h, m);
            let n = (w * h) as f64;
            let mf = m as f64;
            for (method, tag) in [(Method::Gram, ""), (Method::Svd, "_svd")] {
                let opts = DmdOptions {
                    rank: Rank::Fixed(args.rank),
                    method,
                    ..Default::default()
                };
                twinchange::dmd::fit(d.as_ref(), &opts)?;
                // FLOPs of the dominant products: Gram 2 n m^2 + modes 2 n m r.
                let flops = 2.0 * n * mf * mf + 2.0 * n * mf * args.rank as f64;
                let r = twinchange::bench::measure(
                    &format!("dmd_fit_{w}x{h}_m{m}{tag}"),
                    threads,
                    flops,
                    1,
                    iters,
                    secs,
                    || {
                        std::hint::black_box(twinchange::dmd::fit(d.as_ref(), &opts).expect("fit"));
                    },
                );
                r.print(args.json);
            }
        }
    }
    // Compressed DMD of the large window.
    {
        let d = bench_window(160, 120, 60);
        let opts = DmdOptions {
            rank: Rank::Fixed(args.rank),
            compression: Some(twinchange::dmd::Compression {
                rows: 2000,
                seed: 1,
            }),
            ..Default::default()
        };
        let r = twinchange::bench::measure(
            "dmd_fit_160x120_m60_cdmd2000",
            threads,
            0.0,
            1,
            iters,
            secs,
            || {
                std::hint::black_box(twinchange::dmd::fit(d.as_ref(), &opts).expect("fit"));
            },
        );
        r.print(args.json);
    }
    // Streaming: per-frame cost (downscale, Gram update, amortised refit, mask, events) at
    // 320x240 input, default parameters, timed over chunks of 60 frames.
    let clip = SyntheticClip::default_clip();
    let frames: Vec<Vec<u8>> = (0..clip.frames).map(|t| clip.frame(t)).collect();
    let mut det = MotionDetector::new(320, 240, MotionConfig::default())?;
    let mut k = 0usize;
    let mut step = |det: &mut MotionDetector| {
        for _ in 0..60 {
            let f = &frames[k % frames.len()];
            det.process(f, k, k as f64 / 30.0).expect("process");
            k += 1;
        }
    };
    step(&mut det);
    let mut r =
        twinchange::bench::measure("dmd_stream_320x240", threads, 0.0, 2, iters, secs, || {
            step(&mut det)
        });
    for v in [&mut r.median_ms, &mut r.min_ms, &mut r.max_ms] {
        *v /= 60.0;
    }
    r.print(args.json);
    if !args.json {
        println!(
            "dmd_stream_320x240: {:.0} frames/s per core (median)",
            1000.0 / r.median_ms
        );
    }
    Ok(())
}
