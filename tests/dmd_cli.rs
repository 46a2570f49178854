//! `twinchange motion` / `motion-eval` end to end on the built-in clip.

use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_twinchange"))
}

#[test]
fn motion_json_events_masks_and_eval() {
    let d = std::env::temp_dir().join(format!("twinchange-dmd-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let clip = d.join("clip");
    let st = bin()
        .args(["motion", "--export-synthetic"])
        .arg(&clip)
        .args([
            "--synthetic-size",
            "160x120",
            "--synthetic-frames",
            "150",
            "-q",
        ])
        .status()
        .unwrap();
    assert!(st.success());
    let (masks, events) = (d.join("masks"), d.join("events"));
    let out = bin()
        .args(["motion"])
        .arg(clip.join("input"))
        .arg("--save-masks")
        .arg(&masks)
        .arg("--save-events")
        .arg(&events)
        .args(["--json", "-q"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let kinds: Vec<&str> = lines.iter().map(|v| v["event"].as_str().unwrap()).collect();
    assert_eq!(
        kinds,
        ["motion_start", "motion_end", "summary"],
        "{lines:?}"
    );
    // The kept frame is named after the input frame (frame index + 1 in CDnet numbering).
    let end = &lines[1];
    let name = end["frame_name"].as_str().unwrap();
    assert_eq!(name, format!("in{:06}", end["frame"].as_u64().unwrap() + 1));
    // Stored as it came: the input frame's own file.
    assert_eq!(
        std::fs::read(events.join(format!("{name}.png"))).unwrap(),
        std::fs::read(clip.join("input").join(format!("{name}.png"))).unwrap()
    );
    assert_eq!(lines[2]["frames"], 150);
    assert!(lines[2]["kept_bytes"].as_u64().unwrap() > 0);
    // One mask per frame, at the input's resolution, named after the input frame.
    let m = image::open(masks.join("in000100.png")).unwrap().to_luma8();
    assert_eq!(m.dimensions(), (160, 120));
    assert!(m.pixels().all(|p| p.0[0] == 0 || p.0[0] == 255));
    let out = bin()
        .args(["motion-eval", "--masks"])
        .arg(&masks)
        .arg("--gt")
        .arg(clip.join("groundtruth"))
        .arg("--roi")
        .arg(clip.join("temporalROI.txt"))
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["frames"], 110);
    // At 160x120 (40x30 after downscale) the masks are coarser: F bound 0.8.
    let f = r["at_threshold"]["f_measure"].as_f64().unwrap();
    assert!(f > 0.8, "{r}");
    // A missing mask is an error naming the file.
    std::fs::remove_file(masks.join("in000100.png")).unwrap();
    let out = bin()
        .args(["motion-eval", "--masks"])
        .arg(&masks)
        .arg("--gt")
        .arg(clip.join("groundtruth"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("in000100.png"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn motion_errors_are_clean() {
    let d = std::env::temp_dir().join(format!("twinchange-dmd-cli-empty-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let out = bin().arg("motion").arg(&d).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no image files"));
    let out = bin()
        .args(["motion", "-", "--format", "i420"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--width"));
    let _ = std::fs::remove_dir_all(&d);
}
