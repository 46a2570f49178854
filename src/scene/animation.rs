//! Synthetic videos: keyframed object poses rendered to frames, with exact ground truth.
//!
//! ```json
//! {
//!   "camera": { ...as in a scene file... },
//!   "frames": 90, "fps": 30,
//!   "objects": [{"path": "mug/mug.obj", "name": "mug", "scale": 5,
//!                "keyframes": [{"frame": 0,  "translation": [0, 0, 0], "quaternion": [1, 0, 0, 0]},
//!                              {"frame": 30, "translation": [0, 0, 0]},
//!                              {"frame": 60, "translation": [0.3, 0, 0], "rotation": [[...]]}]}],
//!   "lights": [...], "ambient": 0.2, "background": [0.25, 0.25, 0.25], "ssaa": 1
//! }
//! ```
//! Between keyframes the translation is interpolated linearly and the rotation by slerp;
//! before the first and after the last keyframe the pose is held. A keyframe without
//! `translation`/`quaternion`/`rotation` repeats the previous keyframe's value (identity /
//! origin for the first), so two equal keyframes make a still interval.
//!
//! Motion intervals: a pair of consecutive keyframes `a < b` with different poses makes the
//! object move between frames `a` and `b`: it rests at frame `a`, is in motion in frames
//! `a+1 .. b-1` and arrives at frame `b`. Adjacent intervals are merged; intervals are
//! clipped to the frame range. Reported as `{"start": a, "end": b}`.

use super::camera::Camera;
use super::mesh::Mesh;
use super::raster::RenderOptions;
use super::raster::{Frame, Instance, Renderer};
use super::scene_file::{
    BackgroundDesc, CameraDesc, LightDesc, MeshCache, SettingsDesc, finite3, rotation_of, scale_of,
};
use crate::{Error, Result};
use glam::{Affine3A, Quat, Vec3};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyframeDesc {
    pub frame: u32,
    #[serde(default)]
    pub translation: Option<[f32; 3]>,
    #[serde(default)]
    pub quaternion: Option<[f32; 4]>,
    #[serde(default)]
    pub rotation: Option<[[f32; 3]; 3]>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnimObjectDesc {
    pub path: String,
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub scale: Option<f32>,
    #[serde(default)]
    pub up: Option<String>,
    #[serde(default)]
    pub normalize: Option<bool>,
    pub keyframes: Vec<KeyframeDesc>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnimationDesc {
    pub camera: CameraDesc,
    pub frames: u32,
    #[serde(default)]
    pub fps: Option<f32>,
    pub objects: Vec<AnimObjectDesc>,
    #[serde(default)]
    pub lights: Option<Vec<LightDesc>>,
    #[serde(default)]
    pub ambient: Option<f32>,
    #[serde(default)]
    pub background: Option<BackgroundDesc>,
    #[serde(default)]
    pub ssaa: Option<u32>,
    #[serde(default)]
    pub cull_backfaces: Option<bool>,
}

/// A keyframe with resolved pose.
#[derive(Clone, Copy, Debug)]
pub struct Keyframe {
    pub frame: u32,
    pub translation: Vec3,
    pub rotation: Quat,
}

#[derive(Clone, Debug)]
pub struct AnimObject {
    pub name: String,
    /// Mesh path as given in the file.
    pub source: String,
    pub mesh: Arc<Mesh>,
    pub scale: f32,
    pub keyframes: Vec<Keyframe>,
}

/// Motion interval: at rest at `start`, moving in between, arrived at `end`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Interval {
    pub start: u32,
    pub end: u32,
}

impl AnimObject {
    /// Pose (rotation, translation) at `frame`.
    pub fn pose(&self, frame: f32) -> (Quat, Vec3) {
        let k = &self.keyframes;
        if frame <= k[0].frame as f32 {
            return (k[0].rotation, k[0].translation);
        }
        for w in k.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            if frame <= b.frame as f32 {
                let t = (frame - a.frame as f32) / (b.frame - a.frame) as f32;
                return (
                    a.rotation.slerp(b.rotation, t).normalize(),
                    a.translation.lerp(b.translation, t),
                );
            }
        }
        let l = k[k.len() - 1];
        (l.rotation, l.translation)
    }

    /// Model to world at `frame`.
    pub fn model(&self, frame: u32) -> Affine3A {
        let (r, t) = self.pose(frame as f32);
        Affine3A::from_scale_rotation_translation(Vec3::splat(self.scale), r, t)
    }

    /// Motion intervals within `0..frames`.
    pub fn motion_intervals(&self, frames: u32) -> Vec<Interval> {
        let mut out: Vec<Interval> = Vec::new();
        if frames == 0 {
            return out;
        }
        for w in self.keyframes.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            let moved = (a.translation - b.translation).length() > 1e-7
                || a.rotation.angle_between(b.rotation) > 1e-6;
            if !moved || a.frame >= frames - 1 {
                continue;
            }
            let iv = Interval {
                start: a.frame,
                end: b.frame.min(frames - 1),
            };
            match out.last_mut() {
                Some(last) if last.end == iv.start => last.end = iv.end,
                _ => out.push(iv),
            }
        }
        out
    }
}

/// A loaded animation.
#[derive(Clone, Debug)]
pub struct Animation {
    pub camera: Camera,
    pub options: RenderOptions,
    pub frames: u32,
    pub fps: f32,
    pub objects: Vec<AnimObject>,
}

/// Per-object ground truth of one frame.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ObjectTruth {
    /// Mask id (object index + 1).
    pub id: u16,
    pub name: String,
    pub translation: [f32; 3],
    /// `[w, x, y, z]`.
    pub quaternion: [f32; 4],
    /// Row-major model rotation.
    pub rotation: [[f32; 3]; 3],
    /// `[x0, y0, x1, y1]` of the object's mask pixels, max exclusive; null when not visible.
    pub bbox: Option<[u32; 4]>,
    /// Number of mask pixels.
    pub pixels: u64,
    /// True when the object is in motion at this frame (inside a motion interval,
    /// endpoints excluded).
    pub moving: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FrameTruth {
    pub frame: u32,
    pub file: String,
    pub objects: Vec<ObjectTruth>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ObjectInfo {
    pub id: u16,
    pub name: String,
    pub mesh: String,
    pub scale: f32,
    pub motion_intervals: Vec<Interval>,
}

/// `ground_truth.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GroundTruth {
    pub frames: u32,
    pub fps: f32,
    pub width: u32,
    pub height: u32,
    /// Camera intrinsics `[fx, fy, cx, cy]`.
    pub intrinsics: [f32; 4],
    /// World-to-camera rotation (row-major) and translation.
    pub camera_rotation: [[f32; 3]; 3],
    pub camera_translation: [f32; 3],
    pub objects: Vec<ObjectInfo>,
    pub per_frame: Vec<FrameTruth>,
}

/// Name of frame `i`: `frame000000.png`.
pub fn frame_name(i: u32) -> String {
    format!("frame{i:06}.png")
}

fn rows(m: glam::Mat3) -> [[f32; 3]; 3] {
    let t = m.transpose();
    [
        t.x_axis.to_array(),
        t.y_axis.to_array(),
        t.z_axis.to_array(),
    ]
}

impl Animation {
    pub fn load(path: impl AsRef<Path>) -> Result<Animation> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let desc: AnimationDesc =
            serde_json::from_str(&text).map_err(|e| Error::format(path.display(), e))?;
        let base = path.parent().unwrap_or(Path::new("."));
        Animation::from_desc(&desc, base).map_err(|e| match e {
            Error::InvalidInput(m) => Error::format(path.display(), m),
            e => e,
        })
    }

    pub fn from_desc(desc: &AnimationDesc, base: &Path) -> Result<Animation> {
        let camera = desc.camera.build()?;
        let options = SettingsDesc {
            lights: desc.lights.clone(),
            ambient: desc.ambient,
            background: desc.background.clone(),
            ssaa: desc.ssaa,
            cull_backfaces: desc.cull_backfaces,
        }
        .build(&camera)?;
        if desc.frames == 0 || desc.frames > 1_000_000 {
            return Err(Error::invalid(format!(
                "frames must be 1..=1000000, got {}",
                desc.frames
            )));
        }
        let fps = desc.fps.unwrap_or(30.0);
        if !(fps.is_finite() && fps > 0.0) {
            return Err(Error::invalid(format!("fps must be positive, got {fps}")));
        }
        if desc.objects.is_empty() || desc.objects.len() > u16::MAX as usize {
            return Err(Error::invalid("animation needs 1..=65535 objects"));
        }
        let mut cache = MeshCache::default();
        let mut objects = Vec::new();
        for (i, o) in desc.objects.iter().enumerate() {
            let what = format!("object {i} ({})", o.path);
            if o.keyframes.is_empty() {
                return Err(Error::invalid(format!(
                    "{what}: needs at least one keyframe"
                )));
            }
            let mut keys: Vec<Keyframe> = Vec::with_capacity(o.keyframes.len());
            for (k, kd) in o.keyframes.iter().enumerate() {
                let kw = format!("{what} keyframe {k}");
                if let Some(prev) = keys.last()
                    && kd.frame <= prev.frame
                {
                    return Err(Error::invalid(format!(
                        "{kw}: frames must increase strictly ({} after {})",
                        kd.frame, prev.frame
                    )));
                }
                let prev = keys.last().copied();
                let rotation = if kd.quaternion.is_none() && kd.rotation.is_none() {
                    prev.map(|p| p.rotation).unwrap_or(Quat::IDENTITY)
                } else {
                    rotation_of(&kw, kd.quaternion, kd.rotation)?
                };
                let translation = match kd.translation {
                    Some(t) => finite3(&format!("{kw} translation"), t)?,
                    None => prev.map(|p| p.translation).unwrap_or(Vec3::ZERO),
                };
                keys.push(Keyframe {
                    frame: kd.frame,
                    translation,
                    rotation,
                });
            }
            objects.push(AnimObject {
                name: o.name.clone().unwrap_or_else(|| format!("object{i}")),
                source: o.path.clone(),
                mesh: cache.get(base, &o.path, o.up.as_deref(), o.normalize.unwrap_or(false))?,
                scale: scale_of(&what, o.scale)?,
                keyframes: keys,
            });
        }
        Ok(Animation {
            camera,
            options,
            frames: desc.frames,
            fps,
            objects,
        })
    }

    /// Render frame `i` (object `k` gets mask id `k + 1`).
    pub fn render_frame(&self, renderer: &mut Renderer, i: u32) -> Result<Frame> {
        let inst: Vec<Instance> = self
            .objects
            .iter()
            .enumerate()
            .map(|(k, o)| Instance {
                mesh: &o.mesh,
                model: o.model(i),
                id: (k + 1) as u16,
            })
            .collect();
        renderer.render(&inst, &self.camera, &self.options)
    }

    /// Ground truth of frame `i` given its rendered frame.
    pub fn frame_truth(&self, i: u32, frame: &Frame, intervals: &[Vec<Interval>]) -> FrameTruth {
        let n = self.objects.len();
        let mut boxes = vec![[u32::MAX, u32::MAX, 0u32, 0u32]; n + 1];
        let mut counts = vec![0u64; n + 1];
        for y in 0..frame.height {
            for x in 0..frame.width {
                let id = frame.mask[(y * frame.width + x) as usize] as usize;
                if id == 0 || id > n {
                    continue;
                }
                let b = &mut boxes[id];
                b[0] = b[0].min(x);
                b[1] = b[1].min(y);
                b[2] = b[2].max(x + 1);
                b[3] = b[3].max(y + 1);
                counts[id] += 1;
            }
        }
        let objects = self
            .objects
            .iter()
            .enumerate()
            .map(|(k, o)| {
                let (r, t) = o.pose(i as f32);
                let id = k + 1;
                ObjectTruth {
                    id: id as u16,
                    name: o.name.clone(),
                    translation: t.to_array(),
                    quaternion: [r.w, r.x, r.y, r.z],
                    rotation: rows(glam::Mat3::from_quat(r)),
                    bbox: (counts[id] > 0).then_some(boxes[id]),
                    pixels: counts[id],
                    moving: intervals[k].iter().any(|iv| i > iv.start && i < iv.end),
                }
            })
            .collect();
        FrameTruth {
            frame: i,
            file: frame_name(i),
            objects,
        }
    }

    /// Render every frame into `dir` (`frame000000.png`, ... and optionally
    /// `mask000000.png` (16-bit ids) and `depth000000.png` (16-bit, `depth_scale` units per
    /// scene unit)), plus `ground_truth.json`. Returns the ground truth.
    pub fn render_to_dir(
        &self,
        dir: &Path,
        masks: bool,
        depth_scale: Option<f32>,
    ) -> Result<GroundTruth> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let intervals: Vec<Vec<Interval>> = self
            .objects
            .iter()
            .map(|o| o.motion_intervals(self.frames))
            .collect();
        let mut renderer = Renderer::new();
        let mut per_frame = Vec::with_capacity(self.frames as usize);
        for i in 0..self.frames {
            let frame = self.render_frame(&mut renderer, i)?;
            let p = dir.join(frame_name(i));
            save(&p, || frame.rgb_image().save(&p))?;
            if masks {
                let p = dir.join(format!("mask{i:06}.png"));
                save(&p, || frame.mask_u16().save(&p))?;
            }
            if let Some(s) = depth_scale {
                let p = dir.join(format!("depth{i:06}.png"));
                save(&p, || frame.depth_u16(s).save(&p))?;
            }
            per_frame.push(self.frame_truth(i, &frame, &intervals));
        }
        let r = self.camera.world_to_camera;
        let gt = GroundTruth {
            frames: self.frames,
            fps: self.fps,
            width: self.camera.width,
            height: self.camera.height,
            intrinsics: [
                self.camera.fx,
                self.camera.fy,
                self.camera.cx,
                self.camera.cy,
            ],
            camera_rotation: rows(glam::Mat3::from(r.matrix3)),
            camera_translation: Vec3::from(r.translation).to_array(),
            objects: self
                .objects
                .iter()
                .enumerate()
                .map(|(k, o)| ObjectInfo {
                    id: (k + 1) as u16,
                    name: o.name.clone(),
                    mesh: o.source.clone(),
                    scale: o.scale,
                    motion_intervals: intervals[k].clone(),
                })
                .collect(),
            per_frame,
        };
        let p = dir.join("ground_truth.json");
        let text =
            serde_json::to_string_pretty(&gt).map_err(|e| Error::format("ground truth", e))?;
        std::fs::write(&p, text).map_err(|e| Error::io(&p, e))?;
        Ok(gt)
    }
}

/// Save an image, mapping the error to one naming the file.
pub fn save(path: &Path, f: impl FnOnce() -> image::ImageResult<()>) -> Result<()> {
    f().map_err(|e| match e {
        image::ImageError::IoError(io) => Error::io(path, io),
        e => Error::format(path.display(), e),
    })
}
