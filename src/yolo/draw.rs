//! Labelled boxes drawn into an RGB image (for `detect --save-dir`), with a small built-in
//! 6x11 bitmap font (ASCII) so no font dependency is needed. Colours follow ultralytics'
//! palette; the line width given (detect.py passes 3), or for 0 its Annotator's own
//! `max(round(sum(im.shape) / 2 * 0.003), 2)`.

use super::image_io::RgbImage;

const PALETTE: [u32; 20] = [
    0xFF3838, 0xFF9D97, 0xFF701F, 0xFFB21D, 0xCFD231, 0x48F90A, 0x92CC17, 0x3DDB86, 0x1A9334,
    0x00D4BB, 0x2C99A8, 0x00C2FF, 0x344593, 0x6473FF, 0x0018EC, 0x8438FF, 0x520085, 0xCB38FF,
    0xFF95C8, 0xFF37C7,
];

/// The ultralytics colour of class `i`.
pub fn class_color(i: usize) -> [u8; 3] {
    let c = PALETTE[i % PALETTE.len()];
    [(c >> 16) as u8, (c >> 8) as u8, c as u8]
}

fn fill_rect(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, color: [u8; 3]) {
    let (w, h) = (img.width as i64, img.height as i64);
    let (x0, x1) = (x0.clamp(0, w), x1.clamp(0, w));
    let (y0, y1) = (y0.clamp(0, h), y1.clamp(0, h));
    for y in y0..y1 {
        let row = &mut img.data[(y * w * 3) as usize..((y + 1) * w * 3) as usize];
        for x in x0..x1 {
            row[(x * 3) as usize..(x * 3 + 3) as usize].copy_from_slice(&color);
        }
    }
}

/// Draw `text` with its top-left corner at (x, y), each font pixel `scale` x `scale`.
pub fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: i64, color: [u8; 3]) {
    let mut cx = x;
    for ch in text.chars() {
        let code = ch as u32;
        let g = if (32..=126).contains(&code) {
            &GLYPHS[(code - 32) as usize]
        } else {
            &GLYPHS[('?' as u32 - 32) as usize]
        };
        for (gy, bits) in g.iter().enumerate() {
            for gx in 0..GLYPH_W {
                if bits >> gx & 1 == 1 {
                    let px = cx + gx as i64 * scale;
                    let py = y + gy as i64 * scale;
                    fill_rect(img, px, py, px + scale, py + scale, color);
                }
            }
        }
        cx += GLYPH_W as i64 * scale;
    }
}

/// Text width and height in pixels at `scale`.
pub fn text_size(text: &str, scale: i64) -> (i64, i64) {
    (
        text.chars().count() as i64 * GLYPH_W as i64 * scale,
        GLYPH_H as i64 * scale,
    )
}

/// Draw one labelled box (`xyxy` in image pixels) with lines `line_width` pixels wide, or for
/// 0 as ultralytics' Annotator without a width: `max(round(sum(im.shape) / 2 * 0.003), 2)`,
/// the shape `(h, w, 3)`, Python's round (half to even).
pub fn draw_box(img: &mut RgbImage, xyxy: [f32; 4], label: &str, color: [u8; 3], line_width: u32) {
    let lw = if line_width > 0 {
        line_width as i64
    } else {
        (((img.width + img.height + 3) as f64 / 2.0 * 0.003).round_ties_even() as i64).max(2)
    };
    let [x0, y0, x1, y1] = xyxy.map(|v| v.round() as i64);
    fill_rect(img, x0, y0, x1 + 1, y0 + lw, color);
    fill_rect(img, x0, y1 + 1 - lw, x1 + 1, y1 + 1, color);
    fill_rect(img, x0, y0, x0 + lw, y1 + 1, color);
    fill_rect(img, x1 + 1 - lw, y0, x1 + 1, y1 + 1, color);
    if label.is_empty() {
        return;
    }
    let scale = ((lw + 1) / 2).max(1);
    let (tw, th) = text_size(label, scale);
    let pad = scale;
    // Label above the box if it fits, else inside it.
    let ty = if y0 - th - 2 * pad >= 0 {
        y0 - th - 2 * pad
    } else {
        y0
    };
    fill_rect(img, x0, ty, x0 + tw + 2 * pad, ty + th + 2 * pad, color);
    let luminance = 0.299 * color[0] as f32 + 0.587 * color[1] as f32 + 0.114 * color[2] as f32;
    let fg = if luminance > 150.0 {
        [0, 0, 0]
    } else {
        [255, 255, 255]
    };
    draw_text(img, x0 + pad, ty + pad, label, scale, fg);
}

const GLYPH_W: usize = 6;
const GLYPH_H: usize = 11;

/// 6x11 glyphs for ASCII 32..=126, one u8 per row, bit x = column x.
const GLYPHS: [[u8; 11]; 95] = [
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 0, 6, 6, 6, 6, 0, 6, 0, 0],
    [0, 0, 0, 10, 10, 10, 0, 0, 0, 0, 0],
    [0, 0, 10, 10, 31, 10, 10, 31, 10, 10, 0],
    [0, 4, 30, 19, 15, 30, 24, 27, 15, 4, 0],
    [0, 0, 7, 21, 15, 4, 30, 21, 28, 0, 0],
    [0, 0, 0, 14, 3, 6, 31, 13, 31, 0, 0],
    [0, 0, 12, 4, 2, 0, 0, 0, 0, 0, 0],
    [0, 0, 8, 4, 6, 6, 6, 6, 4, 8, 0],
    [0, 0, 2, 4, 12, 12, 12, 12, 4, 2, 0],
    [0, 0, 4, 15, 6, 9, 0, 0, 0, 0, 0],
    [0, 0, 0, 4, 4, 31, 4, 4, 0, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 0, 12, 4, 2],
    [0, 0, 0, 0, 0, 31, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 0, 6, 0, 0],
    [0, 0, 16, 16, 8, 8, 4, 4, 2, 2, 0],
    [0, 0, 14, 27, 27, 27, 27, 27, 14, 0, 0],
    [0, 0, 12, 15, 12, 12, 12, 12, 63, 0, 0],
    [0, 0, 14, 27, 24, 12, 6, 27, 31, 0, 0],
    [0, 0, 14, 27, 24, 14, 24, 27, 14, 0, 0],
    [0, 0, 24, 28, 26, 27, 63, 24, 24, 0, 0],
    [0, 0, 31, 3, 15, 27, 24, 25, 15, 0, 0],
    [0, 0, 14, 27, 3, 15, 27, 27, 14, 0, 0],
    [0, 0, 31, 27, 24, 12, 12, 6, 6, 0, 0],
    [0, 0, 14, 27, 27, 14, 27, 27, 14, 0, 0],
    [0, 0, 14, 27, 27, 30, 24, 27, 14, 0, 0],
    [0, 0, 0, 0, 0, 6, 0, 0, 6, 0, 0],
    [0, 0, 0, 0, 0, 6, 0, 0, 6, 2, 1],
    [0, 0, 0, 12, 6, 3, 6, 12, 0, 0, 0],
    [0, 0, 0, 0, 15, 0, 15, 0, 0, 0, 0],
    [0, 0, 0, 6, 12, 24, 12, 6, 0, 0, 0],
    [0, 0, 0, 14, 25, 12, 6, 0, 6, 0, 0],
    [0, 0, 14, 19, 25, 21, 21, 57, 3, 14, 0],
    [0, 0, 0, 15, 14, 10, 31, 27, 59, 0, 0],
    [0, 0, 0, 15, 27, 15, 27, 27, 15, 0, 0],
    [0, 0, 0, 30, 27, 3, 3, 27, 14, 0, 0],
    [0, 0, 0, 15, 27, 27, 27, 27, 15, 0, 0],
    [0, 0, 0, 31, 3, 15, 3, 27, 31, 0, 0],
    [0, 0, 0, 31, 3, 15, 3, 3, 7, 0, 0],
    [0, 0, 0, 14, 27, 3, 31, 27, 30, 0, 0],
    [0, 0, 0, 59, 27, 31, 27, 27, 59, 0, 0],
    [0, 0, 0, 15, 6, 6, 6, 6, 15, 0, 0],
    [0, 0, 0, 30, 12, 12, 13, 13, 7, 0, 0],
    [0, 0, 0, 27, 11, 7, 15, 27, 55, 0, 0],
    [0, 0, 0, 7, 3, 3, 3, 27, 31, 0, 0],
    [0, 0, 0, 17, 27, 27, 31, 21, 21, 0, 0],
    [0, 0, 0, 59, 23, 23, 27, 27, 19, 0, 0],
    [0, 0, 0, 14, 27, 27, 27, 27, 14, 0, 0],
    [0, 0, 0, 15, 27, 27, 15, 3, 7, 0, 0],
    [0, 0, 0, 14, 27, 27, 27, 27, 14, 24, 0],
    [0, 0, 0, 15, 27, 27, 15, 27, 55, 0, 0],
    [0, 0, 0, 30, 19, 15, 28, 25, 15, 0, 0],
    [0, 0, 0, 31, 22, 6, 6, 6, 15, 0, 0],
    [0, 0, 0, 59, 27, 27, 27, 27, 14, 0, 0],
    [0, 0, 0, 59, 27, 10, 14, 14, 4, 0, 0],
    [0, 0, 0, 53, 21, 21, 31, 14, 10, 0, 0],
    [0, 0, 0, 51, 30, 12, 12, 30, 51, 0, 0],
    [0, 0, 0, 51, 51, 30, 12, 12, 30, 0, 0],
    [0, 0, 0, 31, 27, 12, 6, 27, 31, 0, 0],
    [0, 0, 14, 6, 6, 6, 6, 6, 6, 14, 0],
    [0, 0, 1, 1, 2, 2, 4, 4, 8, 8, 0],
    [0, 0, 14, 12, 12, 12, 12, 12, 12, 14, 0],
    [0, 0, 4, 14, 27, 0, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 63],
    [0, 0, 6, 4, 8, 0, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, 14, 27, 30, 27, 63, 0, 0],
    [0, 0, 3, 3, 15, 27, 27, 27, 15, 0, 0],
    [0, 0, 0, 0, 14, 27, 3, 27, 14, 0, 0],
    [0, 0, 28, 24, 30, 27, 27, 27, 62, 0, 0],
    [0, 0, 0, 0, 14, 27, 31, 3, 30, 0, 0],
    [0, 0, 28, 6, 31, 6, 6, 6, 31, 0, 0],
    [0, 0, 0, 0, 54, 27, 27, 27, 30, 24, 15],
    [0, 0, 3, 3, 15, 27, 27, 27, 27, 0, 0],
    [0, 0, 12, 0, 15, 12, 12, 12, 63, 0, 0],
    [0, 0, 12, 0, 15, 12, 12, 12, 12, 12, 7],
    [0, 0, 3, 3, 27, 15, 7, 15, 59, 0, 0],
    [0, 0, 15, 12, 12, 12, 12, 12, 63, 0, 0],
    [0, 0, 0, 0, 15, 31, 21, 21, 21, 0, 0],
    [0, 0, 0, 0, 13, 27, 27, 27, 27, 0, 0],
    [0, 0, 0, 0, 14, 27, 27, 27, 14, 0, 0],
    [0, 0, 0, 0, 15, 27, 27, 27, 15, 3, 7],
    [0, 0, 0, 0, 54, 27, 27, 27, 30, 24, 60],
    [0, 0, 0, 0, 59, 46, 6, 6, 15, 0, 0],
    [0, 0, 0, 0, 30, 7, 30, 56, 31, 0, 0],
    [0, 0, 6, 6, 31, 6, 6, 54, 28, 0, 0],
    [0, 0, 0, 0, 27, 27, 27, 27, 62, 0, 0],
    [0, 0, 0, 0, 27, 27, 14, 14, 4, 0, 0],
    [0, 0, 0, 0, 53, 21, 31, 30, 10, 0, 0],
    [0, 0, 0, 0, 55, 30, 12, 30, 59, 0, 0],
    [0, 0, 0, 0, 59, 27, 27, 10, 14, 6, 3],
    [0, 0, 0, 0, 31, 13, 6, 27, 31, 0, 0],
    [0, 0, 24, 12, 12, 6, 12, 12, 12, 24, 0],
    [0, 0, 0, 4, 4, 4, 4, 4, 4, 4, 0],
    [0, 0, 3, 6, 6, 12, 6, 6, 6, 3, 0],
    [0, 0, 0, 0, 22, 13, 0, 0, 0, 0, 0],
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_inside_bounds_even_when_box_leaves_the_image() {
        let mut img = RgbImage::new(40, 30, vec![0; 40 * 30 * 3]).unwrap();
        draw_box(
            &mut img,
            [-10.0, 5.0, 100.0, 29.0],
            "person 0.88",
            class_color(0),
            0,
        );
        draw_box(&mut img, [5.0, 5.0, 20.0, 20.0], "", class_color(1), 3);
        assert!(img.data.iter().any(|&v| v != 0));
        let (w, h) = text_size("ab", 2);
        assert_eq!((w, h), (24, 22));
    }

    /// Rows painted down the middle of a box's top edge.
    fn top_line_rows(w: usize, h: usize, line_width: u32) -> usize {
        let mut img = RgbImage::new(w, h, vec![0; w * h * 3]).unwrap();
        draw_box(
            &mut img,
            [10.0, 20.0, 60.0, 90.0],
            "",
            [255, 0, 0],
            line_width,
        );
        (0..50)
            .filter(|&y| img.data[(y * w + 35) * 3] == 255)
            .count()
    }

    #[test]
    fn line_width_is_the_given_one_or_the_annotators_rule() {
        assert_eq!(top_line_rows(200, 100, 3), 3);
        assert_eq!(top_line_rows(200, 100, 7), 7);
        // max(round((h + w + 3) / 2 * 0.003), 2): 2 for small images, 5 at 2000x1500.
        assert_eq!(top_line_rows(200, 100, 0), 2);
        assert_eq!(top_line_rows(2000, 1500, 0), 5);
        // (997 + 2000 + 3) / 2 * 0.003 = 4.5 rounds to 4 as Python rounds it, not 5.
        assert_eq!(top_line_rows(2000, 997, 0), 4);
        assert_eq!(top_line_rows(2000, 999, 0), 5);
    }
}
