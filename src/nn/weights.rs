//! Safetensors weights: memory-mapped, F32/F16/BF16 (and F64) converted to f32 on lookup,
//! with name-scoped, shape-checked lookups.
//!
//! The file is validated completely when it is opened: header length, JSON, each entry's
//! dtype, shape and byte range, and that the ranges tile the data buffer exactly (no
//! overlap, no hole, nothing past the end). Every error names the file, the tensor and
//! expected vs actual.

use crate::{Error, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// Largest header accepted (the reference implementation's limit is 100 MB).
const MAX_HEADER: u64 = 100_000_000;

/// Element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    F32,
    F16,
    BF16,
    F64,
    I64,
    I32,
    I16,
    I8,
    U64,
    U32,
    U16,
    U8,
    Bool,
    F8E4M3,
    F8E5M2,
}

impl Dtype {
    /// Parse the safetensors dtype string.
    pub fn parse(s: &str) -> Option<Dtype> {
        Some(match s {
            "F32" => Dtype::F32,
            "F16" => Dtype::F16,
            "BF16" => Dtype::BF16,
            "F64" => Dtype::F64,
            "I64" => Dtype::I64,
            "I32" => Dtype::I32,
            "I16" => Dtype::I16,
            "I8" => Dtype::I8,
            "U64" => Dtype::U64,
            "U32" => Dtype::U32,
            "U16" => Dtype::U16,
            "U8" => Dtype::U8,
            "BOOL" => Dtype::Bool,
            "F8_E4M3" => Dtype::F8E4M3,
            "F8_E5M2" => Dtype::F8E5M2,
            _ => return None,
        })
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            Dtype::F64 | Dtype::I64 | Dtype::U64 => 8,
            Dtype::F32 | Dtype::I32 | Dtype::U32 => 4,
            Dtype::F16 | Dtype::BF16 | Dtype::I16 | Dtype::U16 => 2,
            Dtype::I8 | Dtype::U8 | Dtype::Bool | Dtype::F8E4M3 | Dtype::F8E5M2 => 1,
        }
    }

    /// The safetensors spelling.
    pub fn name(self) -> &'static str {
        match self {
            Dtype::F32 => "F32",
            Dtype::F16 => "F16",
            Dtype::BF16 => "BF16",
            Dtype::F64 => "F64",
            Dtype::I64 => "I64",
            Dtype::I32 => "I32",
            Dtype::I16 => "I16",
            Dtype::I8 => "I8",
            Dtype::U64 => "U64",
            Dtype::U32 => "U32",
            Dtype::U16 => "U16",
            Dtype::U8 => "U8",
            Dtype::Bool => "BOOL",
            Dtype::F8E4M3 => "F8_E4M3",
            Dtype::F8E5M2 => "F8_E5M2",
        }
    }
}

impl std::fmt::Display for Dtype {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

enum Storage {
    Mmap(memmap2::Mmap),
    Owned(Vec<u8>),
}

impl Storage {
    fn bytes(&self) -> &[u8] {
        match self {
            Storage::Mmap(m) => m,
            Storage::Owned(v) => v,
        }
    }
}

#[derive(Clone, Debug)]
struct Entry {
    dtype: Dtype,
    shape: Vec<usize>,
    /// Absolute byte range in the file.
    start: usize,
    end: usize,
}

/// A validated safetensors file (memory-mapped when opened from disk).
pub struct Weights {
    label: String,
    storage: Storage,
    entries: BTreeMap<String, Entry>,
    metadata: BTreeMap<String, String>,
}

impl std::fmt::Debug for Weights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Weights")
            .field("label", &self.label)
            .field("tensors", &self.entries.len())
            .finish()
    }
}

fn werr(file: &str, msg: impl std::fmt::Display) -> Error {
    Error::Weights {
        file: file.to_string(),
        msg: msg.to_string(),
    }
}

impl Weights {
    /// Memory-map and validate the safetensors file at `path`.
    pub fn open(path: impl AsRef<Path>) -> Result<Weights> {
        let path = path.as_ref();
        let label = path.display().to_string();
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        if len == 0 {
            return Err(werr(
                &label,
                "not a safetensors file: the file is empty (expected an 8-byte header length)",
            ));
        }
        // SAFETY: the map is read-only; the file is not modified by this process. A file
        // truncated by another process while mapped is outside what any reader can guard.
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
        Self::parse(label, Storage::Mmap(map))
    }

    /// Validate an in-memory safetensors file; `label` names it in errors.
    pub fn from_bytes(label: &str, bytes: Vec<u8>) -> Result<Weights> {
        Self::parse(label.to_string(), Storage::Owned(bytes))
    }

    /// Build from f32 tensors `(name, shape, data)` (tests, generated weights).
    pub fn from_tensors(
        label: &str,
        tensors: Vec<(String, Vec<usize>, Vec<f32>)>,
        metadata: BTreeMap<String, String>,
    ) -> Result<Weights> {
        let mut entries = BTreeMap::new();
        let total: usize = tensors.iter().map(|t| t.2.len() * 4).sum();
        let mut bytes = Vec::with_capacity(total);
        for (name, shape, data) in tensors {
            let n = shape
                .iter()
                .try_fold(1usize, |a, &d| a.checked_mul(d))
                .ok_or_else(|| {
                    werr(label, format!("tensor '{name}': shape {shape:?} overflows"))
                })?;
            if n != data.len() {
                return Err(werr(
                    label,
                    format!(
                        "tensor '{name}': shape {shape:?} has {n} elements, data has {}",
                        data.len()
                    ),
                ));
            }
            let start = bytes.len();
            for v in &data {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            let e = Entry {
                dtype: Dtype::F32,
                shape,
                start,
                end: bytes.len(),
            };
            if entries.insert(name.clone(), e).is_some() {
                return Err(werr(label, format!("tensor '{name}' given twice")));
            }
        }
        Ok(Weights {
            label: label.to_string(),
            storage: Storage::Owned(bytes),
            entries,
            metadata,
        })
    }

    fn parse(label: String, storage: Storage) -> Result<Weights> {
        let bytes = storage.bytes();
        let file_len = bytes.len() as u64;
        if file_len < 8 {
            return Err(werr(
                &label,
                format!(
                    "not a safetensors file: {file_len} bytes, too short for the 8-byte header length"
                ),
            ));
        }
        if let Some(kind) = torch_checkpoint_kind(bytes) {
            return Err(werr(
                &label,
                format!(
                    "this is a PyTorch checkpoint ({kind}), not safetensors: convert it once with \
                     `python3 tools/export_weights.py yolov5|posefromshape|resnet18 IN.pt OUT.safetensors`"
                ),
            ));
        }
        if looks_like_onnx(bytes) {
            return Err(werr(
                &label,
                "this is an ONNX model, not safetensors: convert the PyTorch checkpoint it was \
                 exported from with `python3 tools/export_weights.py yolov5|posefromshape|resnet18 IN.pt OUT.safetensors`",
            ));
        }
        let hlen = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
        if hlen > MAX_HEADER {
            return Err(werr(
                &label,
                format!(
                    "not a safetensors file: header length {hlen} is absurd (limit {MAX_HEADER}, file is {file_len} bytes)"
                ),
            ));
        }
        if hlen > file_len - 8 {
            return Err(werr(
                &label,
                format!(
                    "truncated file: header length {hlen} needs {} bytes, the file has {file_len}",
                    hlen + 8
                ),
            ));
        }
        let hlen = hlen as usize;
        let header = &bytes[8..8 + hlen];
        if header.first() != Some(&b'{') {
            return Err(werr(
                &label,
                "not a safetensors file: the header does not start with '{'",
            ));
        }
        let json: serde_json::Value = serde_json::from_slice(header).map_err(|e| {
            werr(
                &label,
                format!("not a safetensors file: header is not JSON: {e}"),
            )
        })?;
        let obj = json.as_object().ok_or_else(|| {
            werr(
                &label,
                "not a safetensors file: header is not a JSON object",
            )
        })?;
        let data_start = 8 + hlen;
        let buf_len = bytes.len() - data_start;
        let mut entries = BTreeMap::new();
        let mut metadata = BTreeMap::new();
        for (name, v) in obj {
            if name == "__metadata__" {
                let m = v
                    .as_object()
                    .ok_or_else(|| werr(&label, "__metadata__ must be an object of strings"))?;
                for (k, val) in m {
                    let s = val.as_str().ok_or_else(|| {
                        werr(
                            &label,
                            format!("__metadata__ value of '{k}' is not a string"),
                        )
                    })?;
                    metadata.insert(k.clone(), s.to_string());
                }
                continue;
            }
            let e = Self::parse_entry(&label, name, v, buf_len)?;
            entries.insert(
                name.clone(),
                Entry {
                    start: e.start + data_start,
                    end: e.end + data_start,
                    ..e
                },
            );
        }
        // The byte ranges must tile [0, buf_len) exactly.
        let mut ranges: Vec<(usize, usize, &str)> = entries
            .iter()
            .map(|(n, e)| (e.start - data_start, e.end - data_start, n.as_str()))
            .collect();
        ranges.sort();
        let mut cursor = 0usize;
        let mut prev = "";
        for &(a, b, n) in &ranges {
            if a < cursor {
                return Err(werr(
                    &label,
                    format!(
                        "tensor '{n}': data_offsets [{a}, {b}] overlap tensor '{prev}' (which ends at {cursor})"
                    ),
                ));
            }
            if a > cursor {
                return Err(werr(
                    &label,
                    format!(
                        "tensor '{n}': data_offsets start at {a}, expected {cursor} (a hole of {} bytes after '{prev}')",
                        a - cursor
                    ),
                ));
            }
            cursor = b;
            prev = n;
        }
        if cursor != buf_len {
            return Err(werr(
                &label,
                format!(
                    "the tensors cover {cursor} bytes of a {buf_len}-byte data buffer ({} trailing bytes)",
                    buf_len - cursor
                ),
            ));
        }
        Ok(Weights {
            label,
            storage,
            entries,
            metadata,
        })
    }

    fn parse_entry(
        label: &str,
        name: &str,
        v: &serde_json::Value,
        buf_len: usize,
    ) -> Result<Entry> {
        let bad = |msg: String| werr(label, format!("tensor '{name}': {msg}"));
        let o = v
            .as_object()
            .ok_or_else(|| bad("header entry is not an object".into()))?;
        let dt = o
            .get("dtype")
            .and_then(|d| d.as_str())
            .ok_or_else(|| bad("missing or non-string 'dtype'".into()))?;
        let dtype = Dtype::parse(dt).ok_or_else(|| bad(format!("unknown dtype '{dt}'")))?;
        let shape_v = o
            .get("shape")
            .and_then(|s| s.as_array())
            .ok_or_else(|| bad("missing or non-array 'shape'".into()))?;
        let mut shape = Vec::with_capacity(shape_v.len());
        for d in shape_v {
            let d = d
                .as_u64()
                .and_then(|d| usize::try_from(d).ok())
                .ok_or_else(|| bad(format!("shape {shape_v:?} has a non-integer dimension")))?;
            shape.push(d);
        }
        let offs = o
            .get("data_offsets")
            .and_then(|s| s.as_array())
            .ok_or_else(|| bad("missing or non-array 'data_offsets'".into()))?;
        let (a, b) = match offs[..] {
            [ref a, ref b] => match (a.as_u64(), b.as_u64()) {
                (Some(a), Some(b)) => (a, b),
                _ => return Err(bad(format!("data_offsets {offs:?} are not integers"))),
            },
            _ => return Err(bad(format!("data_offsets {offs:?} must be [start, end]"))),
        };
        if a > b {
            return Err(bad(format!("data_offsets [{a}, {b}]: start after end")));
        }
        if b > buf_len as u64 {
            return Err(bad(format!(
                "data_offsets [{a}, {b}] out of range: the data buffer has {buf_len} bytes (truncated file?)"
            )));
        }
        let (a, b) = (a as usize, b as usize);
        let nbytes = shape
            .iter()
            .try_fold(dtype.size(), |acc, &d| acc.checked_mul(d))
            .ok_or_else(|| bad(format!("shape {shape:?} overflows")))?;
        if nbytes != b - a {
            return Err(bad(format!(
                "shape {shape:?} x {dtype} needs {nbytes} bytes, data_offsets [{a}, {b}] hold {}",
                b - a
            )));
        }
        Ok(Entry {
            dtype,
            shape,
            start: a,
            end: b,
        })
    }

    /// The file as safetensors bytes (header with the metadata, then the tensors in name
    /// order, as stored): what [`Weights::open`] reads back. For writing weights made in
    /// memory ([`Weights::from_tensors`], seeded models) to disk.
    pub fn to_safetensors(&self) -> Vec<u8> {
        let bytes = self.storage.bytes();
        let mut header = serde_json::Map::new();
        if !self.metadata.is_empty() {
            let meta: serde_json::Map<String, serde_json::Value> = self
                .metadata
                .iter()
                .map(|(k, v)| (k.clone(), serde_json::Value::String(v.clone())))
                .collect();
            header.insert("__metadata__".into(), serde_json::Value::Object(meta));
        }
        let mut off = 0usize;
        for (name, e) in &self.entries {
            let n = e.end - e.start;
            header.insert(
                name.clone(),
                serde_json::json!({
                    "dtype": e.dtype.name(),
                    "shape": e.shape,
                    "data_offsets": [off, off + n],
                }),
            );
            off += n;
        }
        let mut h = serde_json::Value::Object(header).to_string().into_bytes();
        // Pad the header with spaces to an 8-byte multiple, as the reference writer does.
        while !h.len().is_multiple_of(8) {
            h.push(b' ');
        }
        let mut out = Vec::with_capacity(8 + h.len() + off);
        out.extend_from_slice(&(h.len() as u64).to_le_bytes());
        out.extend_from_slice(&h);
        for e in self.entries.values() {
            out.extend_from_slice(&bytes[e.start..e.end]);
        }
        out
    }

    /// The name used in errors (the path, or the label given).
    pub fn label(&self) -> &str {
        &self.label
    }

    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// Tensor names, sorted.
    pub fn names(&self) -> Vec<&str> {
        self.entries.keys().map(|s| s.as_str()).collect()
    }

    /// Stored dtype and shape of `name`.
    pub fn info(&self, name: &str) -> Option<(Dtype, &[usize])> {
        self.entries.get(name).map(|e| (e.dtype, &e.shape[..]))
    }

    pub fn contains(&self, name: &str) -> bool {
        self.entries.contains_key(name)
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Total element count over all tensors.
    pub fn total_params(&self) -> u64 {
        self.entries
            .values()
            .map(|e| e.shape.iter().map(|&d| d as u64).product::<u64>())
            .sum()
    }

    fn entry(&self, name: &str) -> Result<&Entry> {
        self.entries.get(name).ok_or_else(|| {
            let near: Vec<&str> = self
                .entries
                .keys()
                .filter(|k| {
                    let tail = name.rsplit('.').next().unwrap_or(name);
                    k.ends_with(tail)
                })
                .take(3)
                .map(|s| s.as_str())
                .collect();
            let hint = if near.is_empty() {
                String::new()
            } else {
                format!(" (similar: {})", near.join(", "))
            };
            werr(
                &self.label,
                format!(
                    "missing tensor '{name}' ({} tensors in file){hint}",
                    self.entries.len()
                ),
            )
        })
    }

    /// `name` as f32, checking that its shape is `expected`.
    pub fn get(&self, name: &str, expected: &[usize]) -> Result<Vec<f32>> {
        let e = self.entry(name)?;
        if e.shape != expected {
            return Err(werr(
                &self.label,
                format!(
                    "tensor '{name}': expected shape {expected:?}, got {:?}",
                    e.shape
                ),
            ));
        }
        self.convert(name, e)
    }

    /// `name` as f32 with its stored shape.
    pub fn get_any(&self, name: &str) -> Result<(Vec<usize>, Vec<f32>)> {
        let e = self.entry(name)?;
        Ok((e.shape.clone(), self.convert(name, e)?))
    }

    fn convert(&self, name: &str, e: &Entry) -> Result<Vec<f32>> {
        let raw = &self.storage.bytes()[e.start..e.end];
        Ok(match e.dtype {
            Dtype::F32 => raw
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            Dtype::F16 => raw
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            Dtype::BF16 => raw
                .chunks_exact(2)
                .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            Dtype::F64 => raw
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")) as f32)
                .collect(),
            other => {
                return Err(werr(
                    &self.label,
                    format!(
                        "tensor '{name}': dtype {other} cannot be read as float weights (F32, F16, BF16 or F64 expected)"
                    ),
                ));
            }
        })
    }

    /// A view that prefixes every name with `prefix.`.
    pub fn scope(&self, prefix: &str) -> Scope<'_> {
        Scope {
            w: self,
            prefix: prefix.to_string(),
        }
    }
}

/// Name-scoped view into [`Weights`]: `w.scope("model.0").get("conv.weight", ..)` reads
/// `model.0.conv.weight`.
#[derive(Clone, Debug)]
pub struct Scope<'a> {
    w: &'a Weights,
    prefix: String,
}

impl<'a> Scope<'a> {
    fn full(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else if name.is_empty() {
            self.prefix.clone()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    pub fn weights(&self) -> &'a Weights {
        self.w
    }

    pub fn scope(&self, sub: &str) -> Scope<'a> {
        Scope {
            w: self.w,
            prefix: self.full(sub),
        }
    }

    pub fn get(&self, name: &str, expected: &[usize]) -> Result<Vec<f32>> {
        self.w.get(&self.full(name), expected)
    }

    pub fn get_any(&self, name: &str) -> Result<(Vec<usize>, Vec<f32>)> {
        self.w.get_any(&self.full(name))
    }

    pub fn contains(&self, name: &str) -> bool {
        self.w.contains(&self.full(name))
    }

    pub fn info(&self, name: &str) -> Option<(Dtype, &'a [usize])> {
        self.w.info(&self.full(name))
    }
}

/// An ONNX `ModelProto`: field 1 (`ir_version`, a small varint) first, and the producer
/// or an `onnx` domain named within the first bytes.
fn looks_like_onnx(bytes: &[u8]) -> bool {
    let head = &bytes[..bytes.len().min(256)];
    bytes.len() > 2
        && bytes[0] == 0x08
        && bytes[1] < 0x80
        && [&b"pytorch"[..], b"onnx", b"tf2onnx", b"skl2onnx"]
            .iter()
            .any(|p| head.windows(p.len()).any(|w| w == *p))
}

/// What kind of `torch.save` file `bytes` start like, if any: the zip archive of
/// PyTorch >= 1.6 (with its `data.pkl`), or a bare pickle (older checkpoints).
fn torch_checkpoint_kind(bytes: &[u8]) -> Option<&'static str> {
    if bytes.starts_with(b"PK\x03\x04") {
        let head = &bytes[..bytes.len().min(4096)];
        if head.windows(8).any(|w| w == b"data.pkl") {
            return Some("a torch.save zip archive");
        }
        return None;
    }
    // Pickle protocol 2-5: PROTO opcode, then the version.
    (bytes.len() >= 2 && bytes[0] == 0x80 && (2..=5).contains(&bytes[1]))
        .then_some("a pickle, as torch.save wrote before PyTorch 1.6")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(header: &str, data: &[u8]) -> Vec<u8> {
        let mut v = (header.len() as u64).to_le_bytes().to_vec();
        v.extend_from_slice(header.as_bytes());
        v.extend_from_slice(data);
        v
    }

    #[test]
    fn reads_f32_f16_bf16_and_scopes() {
        let mut data = Vec::new();
        data.extend_from_slice(&1.5f32.to_le_bytes());
        data.extend_from_slice(&half::f16::from_f32(-2.0).to_le_bytes());
        data.extend_from_slice(&half::bf16::from_f32(3.0).to_le_bytes());
        let h = r#"{"a.x":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"a.y":{"dtype":"F16","shape":[1,1],"data_offsets":[4,6]},"b":{"dtype":"BF16","shape":[],"data_offsets":[6,8]},"__metadata__":{"k":"v"}}"#;
        let w = Weights::from_bytes("t", file(h, &data)).unwrap();
        assert_eq!(w.metadata()["k"], "v");
        let s = w.scope("a");
        assert_eq!(s.get("x", &[1]).unwrap(), vec![1.5]);
        assert_eq!(s.get("y", &[1, 1]).unwrap(), vec![-2.0]);
        assert_eq!(w.get("b", &[]).unwrap(), vec![3.0]);
        let e = s.get("x", &[2]).unwrap_err().to_string();
        assert!(
            e.contains("a.x") && e.contains("[2]") && e.contains("[1]"),
            "{e}"
        );
        assert!(
            w.get("a.z", &[1])
                .unwrap_err()
                .to_string()
                .contains("missing tensor 'a.z'")
        );
        assert_eq!(w.total_params(), 3);
    }

    #[test]
    fn rejects_overlap_and_bad_sizes() {
        let h = r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"b":{"dtype":"F32","shape":[1],"data_offsets":[2,6]}}"#;
        let e = Weights::from_bytes("t", file(h, &[0; 6]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("overlap"), "{e}");
        let h = r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,4]}}"#;
        let e = Weights::from_bytes("t", file(h, &[0; 4]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("needs 8 bytes"), "{e}");
    }
}
