//! The rendered views the MultiView shape encoder reads.
//!
//! The reference renders 216 views per CAD model (`data/render_utils.py render_obj_grid`:
//! azimuth every 5 degrees, elevations 0, 30, 60), named `rendering_EEE_AAA.png` (elevation,
//! azimuth, 3 digits) in a `crop/` folder, each cropped to the object and padded to 224x224 on
//! a black (transparent) background. `read_multiviwes(view_num=12, tour=2)` takes, from the
//! sorted names, every 12th of the lowest two elevation rings: elevation 0 then 30, azimuths
//! 0, 60, ..., 300. `convert('RGB')` drops the alpha channel; `ToTensor` divides by 255.

use super::preprocess::to_tensor_into;
use crate::nn::Tensor;
use crate::{Error, Result};
use image::RgbImage;
use std::path::{Path, PathBuf};

/// Views per object in the reference configuration.
pub const VIEW_NUM: usize = 12;
/// Views in the full reference grid (3 elevation rings of 72 azimuths).
pub const GRID_VIEWS: usize = 216;

/// `(elevation, azimuth)` in degrees of the 12 reference views, in the order the network reads
/// them (the renderer's list: elevation 0 then 30, azimuths 0, 60, ..., 300).
pub const REFERENCE_VIEWS: [(u32, u32); VIEW_NUM] = crate::scene::grid::POSE_VIEWS;

/// File name of a view of the reference grid (`rendering_EEE_AAA.png`), as the renderer writes it.
pub use crate::scene::grid::view_file_name;

/// Index of a view in the 216-view grid in render (= sorted name) order:
/// `(elevation / 30) * 72 + azimuth / 5`.
pub fn grid_index(elevation: u32, azimuth: u32) -> Result<usize> {
    if !elevation.is_multiple_of(30)
        || elevation > 60
        || !azimuth.is_multiple_of(5)
        || azimuth >= 360
    {
        return Err(Error::invalid(format!(
            "view (elevation {elevation}, azimuth {azimuth}) is not on the 216-view grid"
        )));
    }
    Ok((elevation / 30) as usize * 72 + (azimuth / 5) as usize)
}

/// Grid indices of the 12 reference views: 0, 12, ..., 60, 72, ..., 132.
pub fn reference_grid_indices() -> [usize; VIEW_NUM] {
    let mut out = [0; VIEW_NUM];
    for (i, &(e, a)) in REFERENCE_VIEWS.iter().enumerate() {
        out[i] = grid_index(e, a).expect("reference views are on the grid");
    }
    out
}

/// Pick the 12 reference views out of the full 216-view grid (render order), e.g. the
/// renderer's output.
pub fn pick_reference_views<T: Clone>(grid: &[T]) -> Result<Vec<T>> {
    if grid.len() != GRID_VIEWS {
        return Err(Error::invalid(format!(
            "expected the {GRID_VIEWS} views of the reference grid, got {}",
            grid.len()
        )));
    }
    Ok(reference_grid_indices()
        .iter()
        .map(|&i| grid[i].clone())
        .collect())
}

/// Where the views of `dir` are: `dir` itself, or its `crop/` subfolder (the reference layout).
fn views_folder(dir: &Path) -> Result<PathBuf> {
    if !dir.is_dir() {
        return Err(Error::invalid(format!(
            "views folder {} does not exist",
            dir.display()
        )));
    }
    let first = view_file_name(0, 0);
    if dir.join(&first).is_file() {
        return Ok(dir.to_path_buf());
    }
    let crop = dir.join("crop");
    if crop.join(&first).is_file() {
        return Ok(crop);
    }
    Ok(dir.to_path_buf())
}

/// Load an image file as RGB the way PIL's `Image.open(path).convert('RGB')` does (alpha
/// dropped, gray replicated, no EXIF orientation; JPEGs decoded as PIL's libjpeg-turbo
/// decodes them, [`crate::yolo::jpeg::decode_image`]).
pub fn load_rgb(path: &Path) -> Result<RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let img = crate::yolo::jpeg::decode_image(&bytes, true)
        .map_err(|e| Error::format(path.display(), e))?;
    Ok(img.to_rgb8())
}

/// Load the 12 reference views from a folder of the 216 renders (`rendering_EEE_AAA.png`,
/// directly in `dir` or in `dir/crop`). Missing files are listed in the error.
pub fn load_views_dir(dir: &Path) -> Result<Vec<RgbImage>> {
    let folder = views_folder(dir)?;
    let paths: Vec<PathBuf> = REFERENCE_VIEWS
        .iter()
        .map(|&(e, a)| folder.join(view_file_name(e, a)))
        .collect();
    let missing: Vec<String> = paths
        .iter()
        .filter(|p| !p.is_file())
        .map(|p| {
            p.file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    if !missing.is_empty() {
        return Err(Error::invalid(format!(
            "views folder {} lacks {} of the 12 reference views: {}",
            folder.display(),
            missing.len(),
            missing.join(", ")
        )));
    }
    let views = paths
        .iter()
        .map(|p| load_rgb(p))
        .collect::<Result<Vec<_>>>()?;
    check_views(&views, VIEW_NUM)?;
    Ok(views)
}

/// Check that there are `expected` views, all non-empty and of one size.
pub fn check_views(views: &[RgbImage], expected: usize) -> Result<(usize, usize)> {
    if views.len() != expected || views.is_empty() {
        return Err(Error::invalid(format!(
            "the shape encoder takes {expected} views, got {}",
            views.len()
        )));
    }
    let (w, h) = (views[0].width(), views[0].height());
    if w < 8 || h < 8 {
        return Err(Error::invalid(format!(
            "view 0 is {w}x{h}: too small (at least 8x8)"
        )));
    }
    for (i, v) in views.iter().enumerate() {
        if (v.width(), v.height()) != (w, h) {
            return Err(Error::invalid(format!(
                "view {i} is {}x{}, view 0 is {w}x{h}: all views must have one size",
                v.width(),
                v.height()
            )));
        }
    }
    Ok((w as usize, h as usize))
}

/// `[K, 3, H, W]` tensor of the views, /255 only.
pub fn views_tensor_into(views: &[RgbImage], expected: usize, out: &mut Tensor) -> Result<()> {
    let (w, h) = check_views(views, expected)?;
    out.resize(&[views.len(), 3, h, w]);
    let per = 3 * h * w;
    for (i, v) in views.iter().enumerate() {
        to_tensor_into(v, &mut out.data_mut()[i * per..(i + 1) * per])?;
    }
    Ok(())
}

/// RGBA renders (e.g. from the renderer) to RGB as PIL `convert('RGB')` does: alpha dropped.
pub fn rgba_to_rgb(img: &image::RgbaImage) -> RgbImage {
    image::DynamicImage::ImageRgba8(img.clone()).to_rgb8()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_picks() {
        assert_eq!(
            reference_grid_indices(),
            [0, 12, 24, 36, 48, 60, 72, 84, 96, 108, 120, 132]
        );
        assert_eq!(view_file_name(30, 5), "rendering_030_005.png");
        assert!(grid_index(90, 0).is_err());
        assert!(grid_index(0, 7).is_err());
        let grid: Vec<usize> = (0..216).collect();
        assert_eq!(pick_reference_views(&grid).unwrap()[7], 84);
        assert!(pick_reference_views(&grid[..215]).is_err());
        // sorted file names are the render order
        let mut names: Vec<String> = (0..216)
            .map(|i| view_file_name((i / 72) * 30, (i % 72) * 5))
            .collect();
        let order = names.clone();
        names.sort();
        assert_eq!(names, order);
    }

    #[test]
    fn bad_views() {
        let v = vec![RgbImage::new(32, 32); 11];
        assert!(check_views(&v, 12).is_err());
        let mut v = vec![RgbImage::new(32, 32); 12];
        v[5] = RgbImage::new(32, 31);
        let e = check_views(&v, 12).unwrap_err().to_string();
        assert!(e.contains("view 5"), "{e}");
        assert!(check_views(&[], 12).is_err());
        let rgba = image::RgbaImage::from_pixel(2, 2, image::Rgba([10, 20, 30, 0]));
        assert_eq!(rgba_to_rgb(&rgba).get_pixel(1, 1).0, [10, 20, 30]);
    }
}
