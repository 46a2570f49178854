//! A folder of images, sorted by file name.

use super::{Frame, FrameSource, Original, SizeGuard};
use crate::{Error, Result};
use std::path::{Path, PathBuf};
use std::sync::Arc;

const EXTENSIONS: [&str; 9] = [
    "png", "jpg", "jpeg", "bmp", "webp", "tif", "tiff", "pgm", "ppm",
];

/// Every PNG/JPEG/BMP/WebP/TIFF/PGM/PPM file of a folder (not recursive), sorted by file name,
/// decoded to 8-bit gray (ITU-R 601 luma, as `image`'s `to_luma8`). Each frame keeps its
/// file's bytes ([`Original::Encoded`]).
pub struct ImageFolder {
    dir: PathBuf,
    files: Vec<PathBuf>,
    next: usize,
    fps: f64,
    guard: SizeGuard,
}

impl ImageFolder {
    /// List `dir`; an empty folder (no image files) is an error. `fps` sets timestamps.
    pub fn open(dir: impl AsRef<Path>, fps: f64) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        let rd = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
        let mut files = Vec::new();
        for entry in rd {
            let entry = entry.map_err(|e| Error::io(&dir, e))?;
            let p = entry.path();
            let is_image = p
                .extension()
                .and_then(|e| e.to_str())
                .map(|e| EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
                .unwrap_or(false);
            if is_image && p.is_file() {
                files.push(p);
            }
        }
        files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
        if files.is_empty() {
            return Err(Error::format(
                dir.display(),
                "folder has no image files (.png, .jpg, .jpeg, .bmp, .webp, .tif, .tiff, .pgm, .ppm)",
            ));
        }
        Ok(Self {
            dir,
            files,
            next: 0,
            fps: if fps > 0.0 { fps } else { 30.0 },
            guard: SizeGuard::default(),
        })
    }

    /// The files in the order they are delivered.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }
}

impl FrameSource for ImageFolder {
    fn next_frame(&mut self) -> Result<Option<Frame>> {
        let Some(path) = self.files.get(self.next).cloned() else {
            return Ok(None);
        };
        let index = self.next;
        self.next = self.files.len(); // an error ends the source
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        // (A Motion JPEG frame saved as is may carry no Huffman tables: decode_image adds
        // the standard ones.)
        let img = crate::yolo::jpeg::decode_image(&bytes, false).map_err(|e| {
            Error::format(
                path.display(),
                format!("frame {index}: cannot decode image: {e}"),
            )
        })?;
        let gray = img.to_luma8();
        let (w, h) = (gray.width() as usize, gray.height() as usize);
        if w == 0 || h == 0 {
            return Err(Error::format(path.display(), "image is empty (0 pixels)"));
        }
        self.guard
            .check(&format!("{} (frame {index})", path.display()), w, h)?;
        self.next = index + 1;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| Frame::stream_name(index));
        let input_bytes = bytes.len();
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        let frame = Frame {
            index,
            name,
            timestamp: index as f64 / self.fps,
            width: w,
            height: h,
            input_bytes,
            data: gray.into_raw(),
            original: None,
        };
        Ok(Some(match ext {
            Some(ext) => frame.with_original(
                Original::Encoded {
                    bytes: Arc::new(bytes),
                    ext,
                    stream: false,
                },
                input_bytes,
            ),
            None => frame,
        }))
    }

    fn describe(&self) -> String {
        format!(
            "image folder {} ({} files)",
            self.dir.display(),
            self.files.len()
        )
    }

    fn len_hint(&self) -> Option<usize> {
        Some(self.files.len())
    }
}
