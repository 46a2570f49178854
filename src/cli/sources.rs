//! The inputs of `twinchange detect`, expanded as detect.py's `LoadImages` expands its
//! `--source` (yolov5 v7.0 `utils/dataloaders.py`):
//! - a folder: its files named `*.*` (not hidden, not recursive), in name order;
//! - a path with a `*`: Python's `glob.glob(path, recursive=True)`, sorted (`**` is any
//!   number of folders; `*`, `?` and `[...]` match within a name; names starting with `.`
//!   only where the pattern's own name does);
//! - a `.txt` file: a list of sources separated by white space (relative ones from the
//!   working directory, as detect.py resolves them), sorted, each expanded as above;
//! - any other path: itself.
//!
//! What a folder, pattern or list gives is kept where its extension is one of detect.py's
//! image or video formats (or `.y4m`, `.mjpeg`, `.mjpg`, which this engine reads too), the
//! images first and then the videos (detect.py's `images + videos`); a named file is kept
//! whatever its name. Formats detect.py reads
//! through OpenCV and this engine does not (`.mp4`, `.dng`, ...) stay in the list, so that
//! they fail on their own with an error naming the way in, instead of vanishing.

use std::path::{Path, PathBuf};
use twinchange::{Error, Result};

/// detect.py's `IMG_FORMATS`.
pub const IMG_FORMATS: [&str; 10] = [
    "bmp", "dng", "jpeg", "jpg", "mpo", "png", "tif", "tiff", "webp", "pfm",
];
/// detect.py's `VID_FORMATS`.
pub const VID_FORMATS: [&str; 11] = [
    "asf", "avi", "gif", "m4v", "mkv", "mov", "mp4", "mpeg", "mpg", "ts", "wmv",
];

/// The extension of `path`'s file name, lower-cased (detect.py's `x.split('.')[-1].lower()`).
pub fn ext_lower(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
}

/// The video formats this engine reads that detect.py does not take (with its videos).
pub const MORE_VIDEO_FORMATS: [&str; 3] = ["mjpeg", "mjpg", "y4m"];

fn is_in(path: &Path, formats: &[&str]) -> bool {
    ext_lower(path).is_some_and(|e| formats.contains(&e.as_str()))
}

/// Every input of `given`, expanded (see the module doc). `-` (stdin) stays as it is.
pub fn expand(given: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in given {
        if p.as_os_str() == "-" {
            out.push(p.clone());
        } else if p.extension().is_some_and(|e| e == "txt") && p.is_file() {
            let text = std::fs::read(p).map_err(|e| Error::io(p, e))?;
            let text = String::from_utf8_lossy(&text);
            let mut entries: Vec<&str> = text.split_whitespace().collect();
            entries.sort_unstable();
            let mut files = Vec::new();
            for e in entries {
                files.extend(expand_one(Path::new(e))?);
            }
            out.extend(media(files, true).ok_or_else(|| {
                Error::invalid(format!(
                    "{}: the list names no images or videos ({})",
                    p.display(),
                    formats_text()
                ))
            })?);
        } else if p.to_string_lossy().contains('*') || p.is_dir() {
            let what = if p.is_dir() {
                "no images or videos in this folder"
            } else {
                "no images or videos match this pattern"
            };
            out.extend(media(expand_one(p)?, false).ok_or_else(|| {
                Error::invalid(format!("{}: {what} ({})", p.display(), formats_text()))
            })?);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

/// Why `source`, a path that does not exist, is none of the inputs read here when detect.py
/// would take it as a camera, a stream, a URL or the screen (its `run()`'s tests: a number is
/// a webcam, `*.streams` a list of streams, `rtsp://`, `rtmp://`, `http://`, `https://` a
/// download or a stream, `screen [N [left top width height]]` a screenshot), with the pipe
/// that brings it in;
/// `None` for anything else.
pub fn stream_source(source: &Path) -> Option<String> {
    if source.as_os_str() == "-" || std::fs::symlink_metadata(source).is_ok() {
        return None;
    }
    let s = source.to_string_lossy();
    let lower = s.to_lowercase();
    let pipe = "-f yuv4mpegpipe - | twinchange detect --weights W -";
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_digit()) {
        return Some(format!(
            "detect.py's webcam {s}: cameras are read through a pipe, e.g. \
             `ffmpeg -f v4l2 -i /dev/video{s} {pipe}`, or a Raspberry Pi camera's Motion JPEG: \
             `rpicam-vid -t 0 --codec mjpeg -o - | twinchange detect --weights W -`"
        ));
    }
    let is_url = ["rtsp://", "rtmp://", "http://", "https://"]
        .iter()
        .any(|p| lower.starts_with(p));
    if is_url {
        let file = Path::new(s.split(['?', '#']).next().unwrap_or(&s));
        return Some(if is_in(file, &IMG_FORMATS) || is_in(file, &VID_FORMATS) {
            "a URL: nothing is downloaded here; fetch the file first (`curl -LO URL`) and name it"
                .to_string()
        } else {
            format!("a stream URL: streams are read through a pipe, e.g. `ffmpeg -i {s} {pipe}`")
        });
    }
    if lower.ends_with(".streams") {
        return Some(format!(
            "a list of streams: each is read through a pipe, e.g. `ffmpeg -i URL {pipe}`"
        ));
    }
    // `screen`, `screen 0`, `screen 0 100 100 512 256` (a missing `screenshots/a.jpg` is
    // a missing file, not detect.py's screen).
    if lower == "screen" || lower.starts_with("screen ") {
        return Some(format!(
            "detect.py's screenshot source: the screen is read through a pipe, e.g. \
             `ffmpeg -f x11grab -i :0.0 {pipe}`"
        ));
    }
    None
}

fn formats_text() -> String {
    let all: Vec<String> = IMG_FORMATS
        .iter()
        .chain(&VID_FORMATS)
        .chain(&MORE_VIDEO_FORMATS)
        .map(|e| format!(".{e}"))
        .collect();
    format!("files ending {}", all.join(", "))
}

/// One source as detect.py's loop over a list takes it: a pattern, a folder, or a path.
fn expand_one(p: &Path) -> Result<Vec<PathBuf>> {
    let text = p.to_string_lossy();
    if text.contains('*') {
        // detect.py resolves the path first, which drops a trailing `/`.
        return Ok(glob(text.trim_end_matches('/')));
    }
    if p.is_dir() {
        let mut found = Vec::new();
        for entry in std::fs::read_dir(p).map_err(|e| Error::io(p, e))? {
            let name = entry.map_err(|e| Error::io(p, e))?.file_name();
            let n = name.to_string_lossy();
            // `glob(os.path.join(p, '*.*'))`: a dot in the name, not a hidden one.
            if !n.starts_with('.') && n.contains('.') {
                found.push(p.join(&name));
            }
        }
        found.sort_by(|a, b| a.as_os_str().cmp(b.as_os_str()));
        return Ok(found);
    }
    Ok(vec![p.to_path_buf()])
}

/// The images, then the videos, of `files` (files only: a folder named like an image is
/// not one). `keep_missing`: a path that does not exist stays (it fails on its own later,
/// naming itself) instead of being dropped. `None` when nothing is left.
fn media(files: Vec<PathBuf>, keep_missing: bool) -> Option<Vec<PathBuf>> {
    let mut images = Vec::new();
    let mut videos = Vec::new();
    for f in files {
        let exists = f.exists();
        if exists && !f.is_file() {
            continue;
        }
        if is_in(&f, &IMG_FORMATS) {
            images.push(f);
        } else if is_in(&f, &VID_FORMATS)
            || is_in(&f, &MORE_VIDEO_FORMATS)
            || (keep_missing && !exists)
        {
            videos.push(f);
        }
    }
    images.extend(videos);
    (!images.is_empty()).then_some(images)
}

/// Python's `glob.glob(pattern, recursive=True)`, sorted and without repeats.
pub fn glob(pattern: &str) -> Vec<PathBuf> {
    let absolute = pattern.starts_with('/');
    let comps: Vec<&str> = pattern.split('/').filter(|c| !c.is_empty()).collect();
    let dir_only = pattern.ends_with('/');
    let mut current = vec![if absolute {
        PathBuf::from("/")
    } else {
        PathBuf::new()
    }];
    for (i, comp) in comps.iter().enumerate() {
        let last = i + 1 == comps.len();
        let dirs_only = !last || dir_only;
        let mut next = Vec::new();
        for base in &current {
            if *comp == "**" {
                // Zero or more folders (and, as the last name, the files beneath too).
                next.push(base.clone());
                let mut stack = Vec::new();
                walk(base, dirs_only, &mut stack, &mut next);
            } else if has_magic(comp) {
                let pat = Pattern::new(comp);
                let hidden_ok = comp.starts_with('.');
                for (name, is_dir) in list(base) {
                    let n = name.to_string_lossy();
                    if (hidden_ok || !n.starts_with('.'))
                        && (is_dir || !dirs_only)
                        && pat.matches(&n)
                    {
                        next.push(base.join(&name));
                    }
                }
            } else {
                let p = base.join(comp);
                if std::fs::symlink_metadata(&p).is_ok() {
                    next.push(p);
                }
            }
        }
        current = next;
    }
    let mut out: Vec<PathBuf> = current
        .into_iter()
        .filter(|p| !p.as_os_str().is_empty() && (!dir_only || p.is_dir()))
        .collect();
    // As Python sorts the strings (not path components: `a.b` before `a/b`).
    out.sort_by(|a, b| a.as_os_str().cmp(b.as_os_str()));
    out.dedup();
    out
}

/// The entries of `dir` (the working directory for an empty path) with whether each is a
/// folder (symbolic links followed); none where it cannot be read, as Python's glob.
fn list(dir: &Path) -> Vec<(std::ffi::OsString, bool)> {
    let d = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let Ok(rd) = std::fs::read_dir(d) else {
        return Vec::new();
    };
    rd.filter_map(|e| e.ok())
        .map(|e| {
            let is_dir = std::fs::metadata(e.path()).is_ok_and(|m| m.is_dir());
            (e.file_name(), is_dir)
        })
        .collect()
}

/// Everything below `dir` that is not hidden (folders only with `dirs_only`), each folder
/// before what it holds; a link back to a folder already on the way down is not entered.
fn walk(dir: &Path, dirs_only: bool, stack: &mut Vec<PathBuf>, out: &mut Vec<PathBuf>) {
    let here = std::fs::canonicalize(if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    });
    let Ok(here) = here else { return };
    if stack.contains(&here) {
        return;
    }
    stack.push(here);
    let mut entries = list(dir);
    entries.sort();
    for (name, is_dir) in entries {
        if name.to_string_lossy().starts_with('.') {
            continue;
        }
        let p = dir.join(&name);
        if is_dir || !dirs_only {
            out.push(p.clone());
        }
        if is_dir {
            walk(&p, dirs_only, stack, out);
        }
    }
    stack.pop();
}

fn has_magic(s: &str) -> bool {
    s.contains(['*', '?', '['])
}

/// One name's pattern, as Python's `fnmatch` reads it: `*` any run of characters, `?` one,
/// `[abc]`, `[a-z]` and `[!...]` one of (or none of) a set; a `[` without its `]` is itself.
struct Pattern {
    tokens: Vec<Token>,
}

enum Token {
    Char(char),
    Any,
    Star,
    /// Negated, and the inclusive ranges of the set.
    Set(bool, Vec<(char, char)>),
}

impl Pattern {
    fn new(pat: &str) -> Pattern {
        let chars: Vec<char> = pat.chars().collect();
        let mut tokens = Vec::new();
        let mut i = 0;
        while i < chars.len() {
            match chars[i] {
                '*' => {
                    if !matches!(tokens.last(), Some(Token::Star)) {
                        tokens.push(Token::Star);
                    }
                    i += 1;
                }
                '?' => {
                    tokens.push(Token::Any);
                    i += 1;
                }
                '[' => {
                    let mut j = i + 1;
                    let negated = chars.get(j) == Some(&'!');
                    if negated {
                        j += 1;
                    }
                    let start = j;
                    if chars.get(j) == Some(&']') {
                        j += 1;
                    }
                    while j < chars.len() && chars[j] != ']' {
                        j += 1;
                    }
                    if j >= chars.len() {
                        tokens.push(Token::Char('['));
                        i += 1;
                        continue;
                    }
                    let body = &chars[start..j];
                    let mut ranges = Vec::new();
                    let mut k = 0;
                    while k < body.len() {
                        if k + 2 < body.len() && body[k + 1] == '-' {
                            // A reversed range matches nothing, as in Python.
                            if body[k] <= body[k + 2] {
                                ranges.push((body[k], body[k + 2]));
                            }
                            k += 3;
                        } else {
                            ranges.push((body[k], body[k]));
                            k += 1;
                        }
                    }
                    tokens.push(Token::Set(negated, ranges));
                    i = j + 1;
                }
                c => {
                    tokens.push(Token::Char(c));
                    i += 1;
                }
            }
        }
        Pattern { tokens }
    }

    fn matches(&self, name: &str) -> bool {
        let chars: Vec<char> = name.chars().collect();
        // Iterative wildcard matching with one backtrack point (the last star).
        let (mut t, mut c) = (0usize, 0usize);
        let mut star: Option<(usize, usize)> = None;
        while c < chars.len() {
            match self.tokens.get(t) {
                Some(Token::Star) => {
                    star = Some((t, c));
                    t += 1;
                    continue;
                }
                Some(tok) if one(tok, chars[c]) => {
                    t += 1;
                    c += 1;
                    continue;
                }
                _ => {}
            }
            match star {
                Some((st, sc)) => {
                    t = st + 1;
                    c = sc + 1;
                    star = Some((st, sc + 1));
                }
                None => return false,
            }
        }
        self.tokens[t..].iter().all(|x| matches!(x, Token::Star))
    }
}

fn one(tok: &Token, ch: char) -> bool {
    match tok {
        Token::Char(x) => *x == ch,
        Token::Any => true,
        Token::Star => false,
        Token::Set(neg, ranges) => ranges.iter().any(|&(a, b)| a <= ch && ch <= b) != *neg,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn stream_sources_are_named_with_their_pipe() {
        use super::stream_source;
        use std::path::Path;
        let says = |s: &str| stream_source(Path::new(s)).unwrap_or_default();
        assert!(says("0").contains("webcam 0") && says("0").contains("/dev/video0"));
        assert!(says("rtsp://cam.local/live").contains("ffmpeg -i rtsp://cam.local/live -f"));
        assert!(says("https://example.com/a.jpg?x=1").contains("curl"));
        assert!(says("HTTP://example.com/feed").contains("stream URL"));
        assert!(says("list.streams").contains("list of streams"));
        assert!(says("screen 0 100 100 512 256").contains("x11grab"));
        for other in ["no/such.jpg", "-", "zero", "", "screenshots/a.jpg"] {
            assert_eq!(stream_source(Path::new(other)), None, "{other}");
        }
        // A file of that name is a file.
        let d = std::env::temp_dir().join(format!("twinchange-streams-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("x.streams"), b"x").unwrap();
        assert_eq!(stream_source(&d.join("x.streams")), None);
        assert!(stream_source(&d.join("y.streams")).is_some());
        let _ = std::fs::remove_dir_all(&d);
    }

    use super::*;

    #[test]
    fn fnmatch_as_python() {
        let m = |p: &str, n: &str| Pattern::new(p).matches(n);
        assert!(m("*.jpg", "a.jpg") && m("*.jpg", ".jpg") && !m("*.jpg", "a.jpeg"));
        assert!(m("img?.png", "img1.png") && !m("img?.png", "img12.png"));
        assert!(m("[ab]*", "apple") && !m("[!ab]*", "apple") && m("[!ab]*", "cherry"));
        assert!(m("x[0-9][0-9]", "x42") && !m("x[0-9]", "xa"));
        assert!(m("[]]", "]") && m("[!]]", "a") && !m("[!]]", "]"));
        assert!(m("a[", "a[") && !m("a[", "a"));
        assert!(m("[a-]", "-") && m("[-a]", "-") && !m("[z-a]", "m"));
        assert!(m("*a*b*", "xaxxbx") && !m("*a*b", "xaxxbx") && m("**", "anything"));
        assert!(m("*", "") && !m("?", ""));
    }

    fn names(root: &Path, v: &[PathBuf]) -> Vec<String> {
        v.iter()
            .map(|p| {
                p.strip_prefix(root)
                    .unwrap()
                    .to_string_lossy()
                    .trim_end_matches('/')
                    .to_string()
            })
            .collect()
    }

    /// detect.py's own `LoadImages` expansions of a folder, patterns and a list
    /// (tests/golden/yolo_sources.txt, tools/goldens_yolo_sources.py), on the same tree.
    #[test]
    fn sources_expand_as_load_images() {
        let golden = include_str!("../../tests/golden/yolo_sources.txt");
        let root = std::env::temp_dir().join(format!("tc_sources_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        let r = root.to_string_lossy().to_string();
        let mut dirs = Vec::new();
        let mut cases: Vec<(String, Vec<String>)> = Vec::new();
        for line in golden.lines().filter(|l| !l.starts_with('#')) {
            let (key, rest) = line.split_once(' ').unwrap_or((line, ""));
            match key {
                "dir" => {
                    std::fs::create_dir_all(root.join(rest)).unwrap();
                    dirs.push(rest.to_string());
                }
                "file" => std::fs::write(root.join(rest), b"").unwrap(),
                "list" => std::fs::write(
                    root.join("list.txt"),
                    rest.replace("{root}", &r).replace(' ', "\n"),
                )
                .unwrap(),
                "source" => cases.push((rest.to_string(), Vec::new())),
                _ => cases.last_mut().unwrap().1.push(line.to_string()),
            }
        }
        assert!(cases.len() >= 10, "golden read: {} sources", cases.len());
        for (source, want) in &cases {
            let got = expand(&[root.join(source)]);
            match want.as_slice() {
                [w] if w == "none" => {
                    let e = got.unwrap_err().to_string();
                    assert!(e.contains("no images or videos"), "{source}: {e}");
                }
                // Not a pattern (no `*`): the path itself, to fail on its own.
                [w] if w == "missing" => assert_eq!(got.unwrap(), [root.join(source)]),
                _ => {
                    // detect.py also lists a folder named like an image (`dir.jpg`), which
                    // it then fails to read; folders are not taken here.
                    let want: Vec<String> =
                        want.iter().filter(|w| !dirs.contains(w)).cloned().collect();
                    assert_eq!(names(&root, &got.unwrap()), want, "source {source}");
                }
            }
        }
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn glob_as_python() {
        let root = std::env::temp_dir().join(format!("tc_glob_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        for d in ["sub/deep", ".hid"] {
            std::fs::create_dir_all(root.join(d)).unwrap();
        }
        for f in [
            "b.jpg",
            ".h.jpg",
            "sub/d.jpg",
            "sub/deep/e.bmp",
            ".hid/f.jpg",
        ] {
            std::fs::write(root.join(f), b"").unwrap();
        }
        let r = root.to_string_lossy().to_string();
        let g = |p: &str| names(&root, &glob(&format!("{r}/{p}")));
        assert_eq!(
            g("**"),
            [
                "",
                "b.jpg",
                "sub",
                "sub/d.jpg",
                "sub/deep",
                "sub/deep/e.bmp"
            ]
        );
        assert_eq!(g("**/"), ["", "sub", "sub/deep"]);
        assert_eq!(g(".*"), [".h.jpg", ".hid"]);
        assert_eq!(g("*/"), ["sub"]);
        assert_eq!(g(".hid/*"), [".hid/f.jpg"]);
        assert_eq!(g("sub/deep/e.bmp"), ["sub/deep/e.bmp"]);
        assert!(g("nothing*").is_empty() && g("gone/*.jpg").is_empty());
        // A list naming nothing readable.
        let list = root.join("l.txt");
        std::fs::write(&list, " \n").unwrap();
        let e = expand(&[list]).unwrap_err().to_string();
        assert!(
            e.contains("l.txt: the list names no images or videos"),
            "{e}"
        );
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn recursive_glob_survives_a_link_cycle() {
        let root = std::env::temp_dir().join(format!("tc_sources_loop_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(root.join("a")).unwrap();
        std::fs::write(root.join("a/x.jpg"), b"x").unwrap();
        std::os::unix::fs::symlink(&root, root.join("a/up")).unwrap();
        let got = glob(&format!("{}/**/*.jpg", root.display()));
        assert_eq!(names(&root, &got), ["a/x.jpg"]);
        std::fs::remove_dir_all(&root).unwrap();
    }
}
