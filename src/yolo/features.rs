//! Feature maps as detect.py's `--visualize` saves them (ultralytics'
//! `utils.plots.feature_visualization`): for each layer but Detect whose output is at least
//! 2x2, `stage{i}_{Module}_features.npy` (the whole output `[c, h, w]` as float32) and
//! `stage{i}_{Module}_features.png`: its first 32 channels, 8 to a row, each scaled from its
//! own minimum to its maximum through matplotlib's default colormap (viridis), as
//! `plt.imshow` shows a channel. The PNG is a plain grid (no axes, tiles enlarged to about
//! 128 pixels by pixel repetition), not matplotlib's figure; the `.npy` holds the values.

use super::model::LayerOutput;
use crate::{Error, Result};
use std::path::Path;

/// Channels shown in the PNG, and per row (`feature_visualization`'s `n=32`, 8 columns).
const SHOWN: usize = 32;
const COLUMNS: usize = 8;
/// White between tiles, in pixels.
const GAP: usize = 4;

/// matplotlib's `viridis`, its 256 colours rounded to 8 bits.
#[rustfmt::skip]
const VIRIDIS: [[u8; 3]; 256] = [
    [68, 1, 84], [68, 2, 86], [69, 4, 87], [69, 5, 89],
    [70, 7, 90], [70, 8, 92], [70, 10, 93], [70, 11, 94],
    [71, 13, 96], [71, 14, 97], [71, 16, 99], [71, 17, 100],
    [71, 19, 101], [72, 20, 103], [72, 22, 104], [72, 23, 105],
    [72, 24, 106], [72, 26, 108], [72, 27, 109], [72, 28, 110],
    [72, 29, 111], [72, 31, 112], [72, 32, 113], [72, 33, 115],
    [72, 35, 116], [72, 36, 117], [72, 37, 118], [72, 38, 119],
    [72, 40, 120], [72, 41, 121], [71, 42, 122], [71, 44, 122],
    [71, 45, 123], [71, 46, 124], [71, 47, 125], [70, 48, 126],
    [70, 50, 126], [70, 51, 127], [70, 52, 128], [69, 53, 129],
    [69, 55, 129], [69, 56, 130], [68, 57, 131], [68, 58, 131],
    [68, 59, 132], [67, 61, 132], [67, 62, 133], [66, 63, 133],
    [66, 64, 134], [66, 65, 134], [65, 66, 135], [65, 68, 135],
    [64, 69, 136], [64, 70, 136], [63, 71, 136], [63, 72, 137],
    [62, 73, 137], [62, 74, 137], [62, 76, 138], [61, 77, 138],
    [61, 78, 138], [60, 79, 138], [60, 80, 139], [59, 81, 139],
    [59, 82, 139], [58, 83, 139], [58, 84, 140], [57, 85, 140],
    [57, 86, 140], [56, 88, 140], [56, 89, 140], [55, 90, 140],
    [55, 91, 141], [54, 92, 141], [54, 93, 141], [53, 94, 141],
    [53, 95, 141], [52, 96, 141], [52, 97, 141], [51, 98, 141],
    [51, 99, 141], [50, 100, 142], [50, 101, 142], [49, 102, 142],
    [49, 103, 142], [49, 104, 142], [48, 105, 142], [48, 106, 142],
    [47, 107, 142], [47, 108, 142], [46, 109, 142], [46, 110, 142],
    [46, 111, 142], [45, 112, 142], [45, 113, 142], [44, 113, 142],
    [44, 114, 142], [44, 115, 142], [43, 116, 142], [43, 117, 142],
    [42, 118, 142], [42, 119, 142], [42, 120, 142], [41, 121, 142],
    [41, 122, 142], [41, 123, 142], [40, 124, 142], [40, 125, 142],
    [39, 126, 142], [39, 127, 142], [39, 128, 142], [38, 129, 142],
    [38, 130, 142], [38, 130, 142], [37, 131, 142], [37, 132, 142],
    [37, 133, 142], [36, 134, 142], [36, 135, 142], [35, 136, 142],
    [35, 137, 142], [35, 138, 141], [34, 139, 141], [34, 140, 141],
    [34, 141, 141], [33, 142, 141], [33, 143, 141], [33, 144, 141],
    [33, 145, 140], [32, 146, 140], [32, 146, 140], [32, 147, 140],
    [31, 148, 140], [31, 149, 139], [31, 150, 139], [31, 151, 139],
    [31, 152, 139], [31, 153, 138], [31, 154, 138], [30, 155, 138],
    [30, 156, 137], [30, 157, 137], [31, 158, 137], [31, 159, 136],
    [31, 160, 136], [31, 161, 136], [31, 161, 135], [31, 162, 135],
    [32, 163, 134], [32, 164, 134], [33, 165, 133], [33, 166, 133],
    [34, 167, 133], [34, 168, 132], [35, 169, 131], [36, 170, 131],
    [37, 171, 130], [37, 172, 130], [38, 173, 129], [39, 173, 129],
    [40, 174, 128], [41, 175, 127], [42, 176, 127], [44, 177, 126],
    [45, 178, 125], [46, 179, 124], [47, 180, 124], [49, 181, 123],
    [50, 182, 122], [52, 182, 121], [53, 183, 121], [55, 184, 120],
    [56, 185, 119], [58, 186, 118], [59, 187, 117], [61, 188, 116],
    [63, 188, 115], [64, 189, 114], [66, 190, 113], [68, 191, 112],
    [70, 192, 111], [72, 193, 110], [74, 193, 109], [76, 194, 108],
    [78, 195, 107], [80, 196, 106], [82, 197, 105], [84, 197, 104],
    [86, 198, 103], [88, 199, 101], [90, 200, 100], [92, 200, 99],
    [94, 201, 98], [96, 202, 96], [99, 203, 95], [101, 203, 94],
    [103, 204, 92], [105, 205, 91], [108, 205, 90], [110, 206, 88],
    [112, 207, 87], [115, 208, 86], [117, 208, 84], [119, 209, 83],
    [122, 209, 81], [124, 210, 80], [127, 211, 78], [129, 211, 77],
    [132, 212, 75], [134, 213, 73], [137, 213, 72], [139, 214, 70],
    [142, 214, 69], [144, 215, 67], [147, 215, 65], [149, 216, 64],
    [152, 216, 62], [155, 217, 60], [157, 217, 59], [160, 218, 57],
    [162, 218, 55], [165, 219, 54], [168, 219, 52], [170, 220, 50],
    [173, 220, 48], [176, 221, 47], [178, 221, 45], [181, 222, 43],
    [184, 222, 41], [186, 222, 40], [189, 223, 38], [192, 223, 37],
    [194, 223, 35], [197, 224, 33], [200, 224, 32], [202, 225, 31],
    [205, 225, 29], [208, 225, 28], [210, 226, 27], [213, 226, 26],
    [216, 226, 25], [218, 227, 25], [221, 227, 24], [223, 227, 24],
    [226, 228, 24], [229, 228, 25], [231, 228, 25], [234, 229, 26],
    [236, 229, 27], [239, 229, 28], [241, 229, 29], [244, 230, 30],
    [246, 230, 32], [248, 230, 33], [251, 231, 35], [253, 231, 37],
];

/// `data` (`shape`, row-major float32) as a `.npy` file (format 1.0, little-endian).
pub fn npy_f32(shape: &[usize], data: &[f32]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let tuple = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {tuple}, }}");
    // The magic, version and length take 10 bytes; numpy pads the header with spaces to a
    // multiple of 64 and ends it with a newline.
    let total = (10 + header.len() + 1).div_ceil(64) * 64;
    header.push_str(&" ".repeat(total - 10 - header.len() - 1));
    header.push('\n');
    let mut out = Vec::with_capacity(total + 4 * data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// The viridis colour of `v` in `[lo, hi]` as matplotlib's `Normalize` and a 256-colour
/// map give it (`lo == hi`: the first colour).
fn colour(v: f32, lo: f32, hi: f32) -> [u8; 3] {
    let t = if hi > lo { (v - lo) / (hi - lo) } else { 0.0 };
    let i = (t * 256.0).clamp(0.0, 255.0) as usize;
    VIRIDIS[i]
}

/// The PNG grid of the first 32 channels of a `[c, h, w]` output.
pub fn feature_grid(shape: [usize; 3], data: &[f32]) -> Result<image::RgbImage> {
    let [c, h, w] = shape;
    if c == 0 || h == 0 || w == 0 || data.len() != c * h * w {
        return Err(Error::invalid(format!(
            "feature map {c}x{h}x{w} with {} values",
            data.len()
        )));
    }
    let n = c.min(SHOWN);
    let scale = (128 / h.max(w)).max(1);
    let (tw, th) = (w * scale, h * scale);
    let rows = n.div_ceil(COLUMNS);
    let (gw, gh) = (
        COLUMNS * tw + (COLUMNS - 1) * GAP,
        rows * th + (rows - 1) * GAP,
    );
    if gw > 1 << 15 || gh > 1 << 15 {
        return Err(Error::invalid(format!(
            "feature map {c}x{h}x{w}: a {gw}x{gh} grid is too large to draw"
        )));
    }
    let mut img = image::RgbImage::from_pixel(gw as u32, gh as u32, image::Rgb([255; 3]));
    for ch in 0..n {
        let plane = &data[ch * h * w..(ch + 1) * h * w];
        let (lo, hi) = plane
            .iter()
            .filter(|v| v.is_finite())
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let (x0, y0) = ((ch % COLUMNS) * (tw + GAP), (ch / COLUMNS) * (th + GAP));
        for y in 0..th {
            for x in 0..tw {
                let v = plane[(y / scale) * w + x / scale];
                let px = if v.is_finite() {
                    colour(v, lo, hi)
                } else {
                    [255; 3]
                };
                img.put_pixel((x0 + x) as u32, (y0 + y) as u32, image::Rgb(px));
            }
        }
    }
    Ok(img)
}

/// Save layer `l`'s feature maps into `dir` as detect.py names them; `false` (nothing
/// written) for a layer whose output is 1 pixel high or wide, as detect.py skips it.
pub fn save_layer(dir: &Path, l: &LayerOutput<'_>) -> Result<bool> {
    let [_, h, w] = l.shape;
    if h <= 1 || w <= 1 {
        return Ok(false);
    }
    let base = dir.join(format!("stage{}_{}_features", l.index, l.module));
    let npy = base.with_extension("npy");
    std::fs::write(&npy, npy_f32(&l.shape, l.data)).map_err(|e| Error::io(&npy, e))?;
    let png = base.with_extension("png");
    feature_grid(l.shape, l.data)?
        .save(&png)
        .map_err(|e| Error::io(&png, std::io::Error::other(e.to_string())))?;
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_header_is_numpys() {
        let b = npy_f32(&[2, 3, 1], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.5]);
        assert_eq!(&b[..8], b"\x93NUMPY\x01\x00");
        let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hl) % 64, 0);
        let header = std::str::from_utf8(&b[10..10 + hl]).unwrap();
        assert!(
            header.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3, 1), }")
        );
        assert!(header.ends_with(" \n"));
        assert_eq!(b.len(), 10 + hl + 24);
        assert_eq!(&b[b.len() - 4..], &5.5f32.to_le_bytes());
        let one = npy_f32(&[4], &[0.0; 4]);
        assert!(
            std::str::from_utf8(&one[10..74])
                .unwrap()
                .contains("'shape': (4,), }")
        );
    }

    #[test]
    fn grid_scales_each_channel_to_its_range() {
        // Two 2x2 channels: a ramp and a constant; 9 channels to make a second row.
        let mut data = vec![-1.0, 0.0, 0.5, 3.0];
        data.extend([7.0; 4]);
        data.extend(std::iter::repeat_n(0.25, 7 * 4));
        let img = feature_grid([9, 2, 2], &data).unwrap();
        // Tiles of 128 (2 pixels times 64), 8 columns and 2 rows with 4-pixel gaps.
        assert_eq!(img.dimensions(), (8 * 128 + 7 * 4, 2 * 128 + 4));
        let at = |x: u32, y: u32| img.get_pixel(x, y).0;
        assert_eq!(at(0, 0), VIRIDIS[0]);
        assert_eq!(at(127, 127), VIRIDIS[255]);
        // (0 + 1) / 4 of the way: index 64; (0.5 + 1) / 4: 96.
        assert_eq!(at(64, 0), VIRIDIS[64]);
        assert_eq!(at(0, 64), VIRIDIS[96]);
        assert_eq!(at(128 + 4, 0), VIRIDIS[0]);
        assert_eq!(at(128, 0), [255; 3]);
        // The ninth channel starts the second row; the rest of that row is blank.
        assert_eq!(at(0, 132), VIRIDIS[0]);
        assert_eq!(at(132, 132), [255; 3]);
        assert!(feature_grid([1, 2, 2], &[0.0; 3]).is_err());
    }
}
