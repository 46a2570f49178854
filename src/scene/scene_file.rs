//! Scene files (JSON): meshes with poses, a camera, lights. The schema is documented in the
//! README ("Meshes and rendering"); unknown fields are errors, so typos do not pass silently.
//!
//! ```json
//! {
//!   "camera": {"width": 640, "height": 480, "fx": 600, "fy": 600, "cx": 319.5, "cy": 239.5,
//!              "look_at": {"eye": [0, -3, 1.5], "target": [0, 0, 0], "up": [0, 0, 1]}},
//!   "meshes": [{"path": "duck/duck.obj", "quaternion": [1, 0, 0, 0], "translation": [0, 0, 0]}],
//!   "lights": [{"position": [0, -3, 5], "energy": 1.0}],
//!   "ambient": 0.2, "background": [0.25, 0.25, 0.25], "ssaa": 2, "cull_backfaces": false
//! }
//! ```
//! Camera: `fov_deg` (across the larger side) instead of `fx, fy, cx, cy`; `rotation` (3x3
//! world-to-camera, row-major) plus `translation` (`x_cam = R x_world + t`) instead of
//! `look_at`. Mesh rotation: `quaternion` `[w, x, y, z]` or `rotation` 3x3 row-major; also
//! `scale` (uniform), `up` (`"z"` default or `"y"`), `normalize` (centre + largest
//! dimension 1, default false), `name`. Model to world: `T * R * S`. Paths are relative to
//! the scene file.

use super::camera::Camera;
use super::mesh::{LoadOptions, Mesh, Up};
use super::raster::{Background, Faces, Frame, Instance, Light, RenderOptions, Renderer};
use crate::{Error, Result};
use glam::{Affine3A, Mat3, Quat, Vec3};
use serde::Deserialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LookAtDesc {
    pub eye: [f32; 3],
    pub target: [f32; 3],
    #[serde(default)]
    pub up: Option<[f32; 3]>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDesc {
    pub width: u32,
    pub height: u32,
    #[serde(default)]
    pub fx: Option<f32>,
    #[serde(default)]
    pub fy: Option<f32>,
    #[serde(default)]
    pub cx: Option<f32>,
    #[serde(default)]
    pub cy: Option<f32>,
    #[serde(default)]
    pub fov_deg: Option<f32>,
    #[serde(default)]
    pub look_at: Option<LookAtDesc>,
    #[serde(default)]
    pub rotation: Option<[[f32; 3]; 3]>,
    #[serde(default)]
    pub translation: Option<[f32; 3]>,
    #[serde(default)]
    pub near: Option<f32>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightDesc {
    pub position: [f32; 3],
    #[serde(default = "one")]
    pub energy: f32,
    #[serde(default)]
    pub falloff_distance: Option<f32>,
}

fn one() -> f32 {
    1.0
}

/// `"transparent"` or `[r, g, b]` in `[0, 1]`.
#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
pub enum BackgroundDesc {
    Name(String),
    Rgb([f32; 3]),
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshDesc {
    pub path: String,
    #[serde(default)]
    pub name: Option<String>,
    /// `[w, x, y, z]`.
    #[serde(default)]
    pub quaternion: Option<[f32; 4]>,
    /// Row-major 3x3.
    #[serde(default)]
    pub rotation: Option<[[f32; 3]; 3]>,
    #[serde(default)]
    pub translation: Option<[f32; 3]>,
    #[serde(default)]
    pub scale: Option<f32>,
    #[serde(default)]
    pub up: Option<String>,
    #[serde(default)]
    pub normalize: Option<bool>,
}

/// Render settings shared by scene and animation files.
#[derive(Clone, Debug, Default, Deserialize)]
pub struct SettingsDesc {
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

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneDesc {
    pub camera: CameraDesc,
    pub meshes: Vec<MeshDesc>,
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

pub fn finite3(what: &str, v: [f32; 3]) -> Result<Vec3> {
    let v = Vec3::from_array(v);
    if v.is_finite() {
        Ok(v)
    } else {
        Err(Error::invalid(format!("{what} must be finite, got {v:?}")))
    }
}

/// Rotation from a 3x3 row-major matrix; must be orthonormal with determinant +1.
pub fn rotation_from_rows(what: &str, m: [[f32; 3]; 3]) -> Result<Quat> {
    let r = Mat3::from_cols_array_2d(&m).transpose();
    let err = (r.transpose() * r - Mat3::IDENTITY)
        .to_cols_array()
        .iter()
        .fold(0f32, |a, x| a.max(x.abs()));
    if !(err < 1e-3) || !(r.determinant() > 0.0) {
        return Err(Error::invalid(format!(
            "{what}: rotation must be a proper orthonormal 3x3 matrix (R^T R = I within 1e-3, det +1)"
        )));
    }
    Ok(Quat::from_mat3(&r).normalize())
}

/// Rotation from `[w, x, y, z]` (normalised; zero or non-finite is an error).
pub fn rotation_from_wxyz(what: &str, q: [f32; 4]) -> Result<Quat> {
    let q = Quat::from_xyzw(q[1], q[2], q[3], q[0]);
    let len = q.length();
    if !(len.is_finite() && len > 1e-6) {
        return Err(Error::invalid(format!(
            "{what}: quaternion must be finite and non-zero"
        )));
    }
    Ok(q / len)
}

/// Rotation from optional quaternion/matrix fields (at most one; identity when none).
pub fn rotation_of(
    what: &str,
    quaternion: Option<[f32; 4]>,
    rotation: Option<[[f32; 3]; 3]>,
) -> Result<Quat> {
    match (quaternion, rotation) {
        (Some(_), Some(_)) => Err(Error::invalid(format!(
            "{what}: give either 'quaternion' or 'rotation', not both"
        ))),
        (Some(q), None) => rotation_from_wxyz(what, q),
        (None, Some(m)) => rotation_from_rows(what, m),
        (None, None) => Ok(Quat::IDENTITY),
    }
}

impl CameraDesc {
    pub fn build(&self) -> Result<Camera> {
        let intr = [self.fx, self.fy, self.cx, self.cy];
        let mut cam = match (self.fov_deg, intr) {
            (Some(_), [None, None, None, None]) => {
                Camera::from_fov(self.width, self.height, self.fov_deg.unwrap_or(0.0))?
            }
            (None, [Some(fx), Some(fy), Some(cx), Some(cy)]) => {
                Camera::new(self.width, self.height, fx, fy, cx, cy)?
            }
            (None, [Some(fx), Some(fy), None, None]) => Camera::new(
                self.width,
                self.height,
                fx,
                fy,
                (self.width as f32 - 1.0) * 0.5,
                (self.height as f32 - 1.0) * 0.5,
            )?,
            (None, [None, None, None, None]) => {
                return Err(Error::invalid(
                    "camera needs intrinsics: 'fx', 'fy' (and optionally 'cx', 'cy'), or 'fov_deg'",
                ));
            }
            _ => {
                return Err(Error::invalid(
                    "camera: give either 'fov_deg' or 'fx', 'fy' (optionally 'cx', 'cy'), not a mix",
                ));
            }
        };
        if let Some(n) = self.near {
            if !(n > 0.0 && n.is_finite()) {
                return Err(Error::invalid(format!(
                    "camera near must be positive, got {n}"
                )));
            }
            cam.near = n;
        }
        match (&self.look_at, self.rotation, self.translation) {
            (Some(la), None, None) => {
                let up = la.up.unwrap_or([0.0, 0.0, 1.0]);
                cam.look_at(
                    finite3("look_at.eye", la.eye)?,
                    finite3("look_at.target", la.target)?,
                    finite3("look_at.up", up)?,
                )
            }
            (None, Some(r), t) => {
                let q = rotation_from_rows("camera", r)?;
                let t = finite3("camera translation", t.unwrap_or([0.0; 3]))?;
                cam.with_extrinsics(Mat3::from_quat(q), t)
            }
            (None, None, _) => Err(Error::invalid(
                "camera needs extrinsics: 'look_at' {eye, target, up} or 'rotation' + 'translation'",
            )),
            _ => Err(Error::invalid(
                "camera: give either 'look_at' or 'rotation'/'translation', not both",
            )),
        }
    }
}

impl SettingsDesc {
    /// Render options; `camera` places the default headlight.
    pub fn build(&self, camera: &Camera) -> Result<RenderOptions> {
        let lights = match &self.lights {
            Some(ls) => ls
                .iter()
                .enumerate()
                .map(|(i, l)| {
                    if !l.energy.is_finite() || l.energy < 0.0 {
                        return Err(Error::invalid(format!("light {i}: energy must be >= 0")));
                    }
                    if let Some(d) = l.falloff_distance
                        && !(d > 0.0 && d.is_finite())
                    {
                        return Err(Error::invalid(format!(
                            "light {i}: falloff_distance must be positive"
                        )));
                    }
                    Ok(Light {
                        position: finite3(&format!("light {i} position"), l.position)?,
                        energy: l.energy,
                        falloff_distance: l.falloff_distance,
                    })
                })
                .collect::<Result<Vec<_>>>()?,
            None => vec![Light {
                position: camera.position(),
                energy: 0.8,
                falloff_distance: None,
            }],
        };
        let ambient = self.ambient.unwrap_or(0.2);
        if !(ambient.is_finite() && ambient >= 0.0) {
            return Err(Error::invalid(format!(
                "ambient must be >= 0, got {ambient}"
            )));
        }
        let background = match &self.background {
            None => Background::Color(Vec3::splat(0.25)),
            Some(BackgroundDesc::Name(n)) if n == "transparent" => Background::Transparent,
            Some(BackgroundDesc::Name(n)) => {
                return Err(Error::invalid(format!(
                    "background must be \"transparent\" or [r, g, b], got {n:?}"
                )));
            }
            Some(BackgroundDesc::Rgb(c)) => {
                let c = Vec3::from_array(*c);
                if !(c.is_finite() && c.min_element() >= 0.0 && c.max_element() <= 1.0) {
                    return Err(Error::invalid(
                        "background colour components must be in [0, 1]",
                    ));
                }
                Background::Color(c)
            }
        };
        let ssaa = self.ssaa.unwrap_or(1);
        if !(1..=8).contains(&ssaa) {
            return Err(Error::invalid(format!("ssaa must be 1..=8, got {ssaa}")));
        }
        Ok(RenderOptions {
            lights,
            ambient,
            background,
            ssaa,
            faces: if self.cull_backfaces.unwrap_or(false) {
                Faces::CullBack
            } else {
                Faces::TwoSided
            },
            srgb: true,
            per_vertex_lighting: false,
        })
    }
}

/// Loads meshes once per (path, up, normalize).
#[derive(Default)]
pub struct MeshCache {
    meshes: HashMap<(PathBuf, bool, bool), Arc<Mesh>>,
}

impl MeshCache {
    pub fn get(
        &mut self,
        base: &Path,
        path: &str,
        up: Option<&str>,
        normalize: bool,
    ) -> Result<Arc<Mesh>> {
        let up: Up = match up {
            Some(u) => u.parse()?,
            None => Up::Z,
        };
        let p = base.join(path);
        let key = (p.clone(), up == Up::Y, normalize);
        if let Some(m) = self.meshes.get(&key) {
            return Ok(m.clone());
        }
        let mut mesh = Mesh::load(&p, &LoadOptions { up })?;
        if normalize {
            mesh.normalize();
        }
        let m = Arc::new(mesh);
        self.meshes.insert(key, m.clone());
        Ok(m)
    }
}

/// Uniform scale check.
pub fn scale_of(what: &str, s: Option<f32>) -> Result<f32> {
    let s = s.unwrap_or(1.0);
    if s.is_finite() && s > 0.0 {
        Ok(s)
    } else {
        Err(Error::invalid(format!(
            "{what}: scale must be positive, got {s}"
        )))
    }
}

/// One placed object of a scene.
#[derive(Clone, Debug)]
pub struct SceneObject {
    pub name: String,
    pub mesh: Arc<Mesh>,
    pub rotation: Quat,
    pub translation: Vec3,
    pub scale: f32,
}

impl SceneObject {
    /// Model to world: `T * R * S`.
    pub fn model(&self) -> Affine3A {
        Affine3A::from_scale_rotation_translation(
            Vec3::splat(self.scale),
            self.rotation,
            self.translation,
        )
    }
}

/// A loaded scene.
#[derive(Clone, Debug)]
pub struct Scene {
    pub camera: Camera,
    pub objects: Vec<SceneObject>,
    pub options: RenderOptions,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::format(path.display(), e))
}

impl Scene {
    /// Load a scene file (mesh paths relative to it).
    pub fn load(path: impl AsRef<Path>) -> Result<Scene> {
        let path = path.as_ref();
        let desc: SceneDesc = read_json(path)?;
        let base = path.parent().unwrap_or(Path::new("."));
        Scene::from_desc(&desc, base).map_err(|e| match e {
            Error::InvalidInput(m) => Error::format(path.display(), m),
            e => e,
        })
    }

    /// Build from a parsed description, resolving mesh paths against `base`.
    pub fn from_desc(desc: &SceneDesc, base: &Path) -> Result<Scene> {
        let camera = desc.camera.build()?;
        let settings = SettingsDesc {
            lights: desc.lights.clone(),
            ambient: desc.ambient,
            background: desc.background.clone(),
            ssaa: desc.ssaa,
            cull_backfaces: desc.cull_backfaces,
        };
        let options = settings.build(&camera)?;
        if desc.meshes.is_empty() {
            return Err(Error::invalid("scene has no meshes"));
        }
        if desc.meshes.len() > u16::MAX as usize {
            return Err(Error::invalid("too many meshes (at most 65535)"));
        }
        let mut cache = MeshCache::default();
        let mut objects = Vec::new();
        for (i, m) in desc.meshes.iter().enumerate() {
            let what = format!("mesh {i} ({})", m.path);
            objects.push(SceneObject {
                name: m.name.clone().unwrap_or_else(|| format!("mesh{i}")),
                mesh: cache.get(base, &m.path, m.up.as_deref(), m.normalize.unwrap_or(false))?,
                rotation: rotation_of(&what, m.quaternion, m.rotation)?,
                translation: finite3(
                    &format!("{what} translation"),
                    m.translation.unwrap_or([0.0; 3]),
                )?,
                scale: scale_of(&what, m.scale)?,
            });
        }
        Ok(Scene {
            camera,
            objects,
            options,
        })
    }

    /// Render; object `i` gets mask id `i + 1`.
    pub fn render(&self, renderer: &mut Renderer) -> Result<Frame> {
        let inst: Vec<Instance> = self
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| Instance {
                mesh: &o.mesh,
                model: o.model(),
                id: (i + 1) as u16,
            })
            .collect();
        renderer.render(&inst, &self.camera, &self.options)
    }
}
