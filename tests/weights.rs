//! Safetensors loader: good files (F32/F16/BF16, metadata, scopes) and every kind of bad
//! file, written into a temp dir. Every error must name the file and (where there is one)
//! the tensor, and say expected vs actual; none may panic.

use std::collections::BTreeMap;
use std::path::PathBuf;
use twinchange::nn::{Dtype, Weights};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("twinchange_weights_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn raw(header: &str, data: &[u8]) -> Vec<u8> {
    let mut v = (header.len() as u64).to_le_bytes().to_vec();
    v.extend_from_slice(header.as_bytes());
    v.extend_from_slice(data);
    v
}

/// Write `bytes` to a temp file, open it, return the error text (the file must fail).
fn open_err(name: &str, bytes: &[u8]) -> String {
    let p = tmp(name);
    std::fs::write(&p, bytes).unwrap();
    let e = Weights::open(&p)
        .expect_err("malformed file must be rejected")
        .to_string();
    assert!(e.contains(name), "error must name the file {name}: {e}");
    e
}

fn good_file() -> Vec<u8> {
    let mut data = Vec::new();
    for v in [1.0f32, -2.5, 3.25, 0.5, 6.0, -7.0] {
        data.extend_from_slice(&v.to_le_bytes());
    }
    for v in [0.5f32, -1.0, 65504.0] {
        data.extend_from_slice(&half::f16::from_f32(v).to_le_bytes());
    }
    for v in [1.0f32, -3.0] {
        data.extend_from_slice(&half::bf16::from_f32(v).to_le_bytes());
    }
    data.extend_from_slice(&7i64.to_le_bytes());
    let h = r#"{"__metadata__":{"format":"pt","arch":"test"},"layer.conv.weight":{"dtype":"F32","shape":[2,3],"data_offsets":[0,24]},"layer.half":{"dtype":"F16","shape":[3],"data_offsets":[24,30]},"layer.bf":{"dtype":"BF16","shape":[1,2],"data_offsets":[30,34]},"bn.num_batches_tracked":{"dtype":"I64","shape":[],"data_offsets":[34,42]}}"#;
    raw(h, &data)
}

#[test]
fn reads_memory_mapped_f32_f16_bf16_with_scopes_and_metadata() {
    let p = tmp("good.safetensors");
    std::fs::write(&p, good_file()).unwrap();
    let w = Weights::open(&p).unwrap();
    assert_eq!(w.metadata().get("arch").map(|s| s.as_str()), Some("test"));
    assert_eq!(
        w.names(),
        vec![
            "bn.num_batches_tracked",
            "layer.bf",
            "layer.conv.weight",
            "layer.half"
        ]
    );
    assert_eq!(w.info("layer.half"), Some((Dtype::F16, &[3usize][..])));
    let s = w.scope("layer");
    assert_eq!(
        s.scope("conv").get("weight", &[2, 3]).unwrap(),
        vec![1.0, -2.5, 3.25, 0.5, 6.0, -7.0]
    );
    assert_eq!(s.get("half", &[3]).unwrap(), vec![0.5, -1.0, 65504.0]);
    assert_eq!(s.get_any("bf").unwrap(), (vec![1, 2], vec![1.0, -3.0]));
    assert!(s.contains("half") && !s.contains("nope"));
    assert_eq!(w.total_params(), 6 + 3 + 2 + 1);
    // An integer tensor is listed but cannot be read as weights.
    let e = w
        .get("bn.num_batches_tracked", &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bn.num_batches_tracked") && e.contains("I64"),
        "{e}"
    );
    // The same bytes from memory behave the same.
    let m = Weights::from_bytes("mem", good_file()).unwrap();
    assert_eq!(m.get("layer.half", &[3]).unwrap(), vec![0.5, -1.0, 65504.0]);
}

#[test]
fn missing_tensor_and_wrong_shape_name_file_tensor_expected_actual() {
    let p = tmp("lookup.safetensors");
    std::fs::write(&p, good_file()).unwrap();
    let w = Weights::open(&p).unwrap();
    let e = w
        .scope("layer.conv")
        .get("bias", &[2])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("lookup.safetensors") && e.contains("missing tensor 'layer.conv.bias'"),
        "{e}"
    );
    let e = w.get("layer.conv.weight", &[3, 2]).unwrap_err().to_string();
    assert!(
        e.contains("lookup.safetensors")
            && e.contains("layer.conv.weight")
            && e.contains("expected shape [3, 2]")
            && e.contains("got [2, 3]"),
        "{e}"
    );
}

#[test]
fn rejects_files_that_are_not_safetensors() {
    let e = open_err("empty.safetensors", b"");
    assert!(e.contains("empty"), "{e}");
    let e = open_err("short.safetensors", b"abc");
    assert!(e.contains("too short"), "{e}");
    let e = open_err("text.safetensors", b"[package]\nname = \"x\"\n");
    assert!(e.contains("not a safetensors file"), "{e}");
    // A PyTorch checkpoint given where the converted weights belong: named as such, with
    // the command that converts it (a bare pickle here; the zip form just below).
    let e = open_err("old.pt", b"\x80\x02}q\x00(X\x05\x00\x00\x00modelq\x01");
    assert!(
        e.contains("PyTorch checkpoint") && e.contains("export_weights.py"),
        "{e}"
    );
    let pt = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/weights/yolov5n.pt"
    ));
    if pt.is_file() {
        let e = twinchange::nn::Weights::open(pt).err().unwrap().to_string();
        assert!(e.contains("PyTorch checkpoint") && e.contains("zip"), "{e}");
    }
    // The start of a torch.onnx.export file (ir_version 9, producer "pytorch").
    let e = open_err(
        "m.onnx",
        b"\x08\t\x12\x07pytorch\x1a\x062.15.0:\xc0\x05\n\x89\x01\n\x05input",
    );
    assert!(
        e.contains("ONNX model") && e.contains("export_weights.py"),
        "{e}"
    );
    let e = open_err("notjson.safetensors", &raw("abcd", b""));
    assert!(e.contains("not a safetensors file"), "{e}");
    let e = open_err("badjson.safetensors", &raw("{\"a\":", b""));
    assert!(e.contains("not JSON"), "{e}");
    let e = open_err("array.safetensors", &raw("{\"a\": 3}", b""));
    assert!(e.contains("'a'") && e.contains("not an object"), "{e}");
}

#[test]
fn rejects_absurd_header_length_and_truncation() {
    let mut b = u64::MAX.to_le_bytes().to_vec();
    b.extend_from_slice(b"{}");
    let e = open_err("absurd.safetensors", &b);
    assert!(e.contains("absurd"), "{e}");
    // Header length larger than the file.
    let mut b = 1000u64.to_le_bytes().to_vec();
    b.extend_from_slice(b"{}");
    let e = open_err("trunc_header.safetensors", &b);
    assert!(e.contains("truncated") && e.contains("1008"), "{e}");
    // Data cut short: the last tensor's offsets run past the end.
    let mut g = good_file();
    g.truncate(g.len() - 5);
    let e = open_err("trunc_data.safetensors", &g);
    assert!(
        e.contains("bn.num_batches_tracked")
            && e.contains("out of range")
            && e.contains("truncated"),
        "{e}"
    );
}

#[test]
fn rejects_bad_offsets_dtypes_and_sizes() {
    let e = open_err(
        "range.safetensors",
        &raw(
            r#"{"w":{"dtype":"F32","shape":[4],"data_offsets":[0,16]}}"#,
            &[0; 8],
        ),
    );
    assert!(
        e.contains("'w'") && e.contains("[0, 16]") && e.contains("out of range"),
        "{e}"
    );
    let e = open_err(
        "overlap.safetensors",
        &raw(
            r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"b":{"dtype":"F32","shape":[2],"data_offsets":[4,12]}}"#,
            &[0; 12],
        ),
    );
    assert!(
        e.contains("'b'") && e.contains("overlap") && e.contains("'a'"),
        "{e}"
    );
    let e = open_err(
        "hole.safetensors",
        &raw(
            r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}}"#,
            &[0; 8],
        ),
    );
    assert!(e.contains("'a'") && e.contains("expected 0"), "{e}");
    let e = open_err(
        "trailing.safetensors",
        &raw(
            r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#,
            &[0; 12],
        ),
    );
    assert!(e.contains("8 trailing bytes"), "{e}");
    let e = open_err(
        "reversed.safetensors",
        &raw(
            r#"{"a":{"dtype":"F32","shape":[0],"data_offsets":[4,0]}}"#,
            &[0; 4],
        ),
    );
    assert!(e.contains("start after end"), "{e}");
    let e = open_err(
        "dtype.safetensors",
        &raw(
            r#"{"a":{"dtype":"Q4","shape":[1],"data_offsets":[0,4]}}"#,
            &[0; 4],
        ),
    );
    assert!(e.contains("'a'") && e.contains("unknown dtype 'Q4'"), "{e}");
    let e = open_err(
        "size.safetensors",
        &raw(
            r#"{"a":{"dtype":"F16","shape":[3],"data_offsets":[0,4]}}"#,
            &[0; 4],
        ),
    );
    assert!(
        e.contains("'a'") && e.contains("needs 6 bytes") && e.contains("hold 4"),
        "{e}"
    );
    let e = open_err(
        "overflow.safetensors",
        &raw(
            r#"{"a":{"dtype":"F32","shape":[18446744073709551615,4],"data_offsets":[0,4]}}"#,
            &[0; 4],
        ),
    );
    assert!(e.contains("'a'") && e.contains("overflows"), "{e}");
    let e = open_err(
        "shape.safetensors",
        &raw(
            r#"{"a":{"dtype":"F32","shape":[-1],"data_offsets":[0,4]}}"#,
            &[0; 4],
        ),
    );
    assert!(e.contains("'a'") && e.contains("non-integer"), "{e}");
    let e = open_err("meta.safetensors", &raw(r#"{"__metadata__":{"k":3}}"#, b""));
    assert!(e.contains("__metadata__"), "{e}");
}

#[test]
fn missing_file_is_an_io_error_naming_the_path() {
    let e = Weights::open(tmp("does_not_exist.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("does_not_exist.safetensors"), "{e}");
}

#[test]
fn from_tensors_checks_lengths() {
    let w = Weights::from_tensors(
        "gen",
        vec![("x".into(), vec![2, 2], vec![1.0, 2.0, 3.0, 4.0])],
        BTreeMap::from([("k".to_string(), "v".to_string())]),
    )
    .unwrap();
    assert_eq!(w.get("x", &[2, 2]).unwrap(), vec![1.0, 2.0, 3.0, 4.0]);
    assert!(
        Weights::from_tensors(
            "gen",
            vec![("x".into(), vec![3], vec![1.0])],
            BTreeMap::new()
        )
        .is_err()
    );
}

#[test]
fn to_safetensors_round_trips_every_dtype_and_the_metadata() {
    let a = Weights::from_bytes("good", good_file()).unwrap();
    let p = tmp("round_trip.safetensors");
    let bytes = a.to_safetensors();
    assert_eq!(u64::from_le_bytes(bytes[..8].try_into().unwrap()) % 8, 0);
    std::fs::write(&p, &bytes).unwrap();
    let b = Weights::open(&p).unwrap();
    assert_eq!(a.metadata(), b.metadata());
    assert_eq!(a.names(), b.names());
    for n in a.names() {
        assert_eq!(a.info(n), b.info(n), "{n}");
        if a.info(n).unwrap().0 != Dtype::I64 {
            assert_eq!(a.get_any(n).unwrap(), b.get_any(n).unwrap(), "{n}");
        }
    }
    // Tensors made in memory, no metadata.
    let t = vec![("x".to_string(), vec![2, 2], vec![1.0, 2.0, 3.0, -4.0])];
    let m = Weights::from_tensors("mem", t, BTreeMap::new()).unwrap();
    let back = Weights::from_bytes("back", m.to_safetensors()).unwrap();
    assert_eq!(back.get("x", &[2, 2]).unwrap(), [1.0, 2.0, 3.0, -4.0]);
    assert!(back.metadata().is_empty());
}
