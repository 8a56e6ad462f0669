//! `sandcell model --views DIR` on simulated views written as PCD and PLY files, and on bad
//! input: missing files, bad manifests, truncated PCD, empty and all-NaN clouds.

mod common;

use std::path::Path;
use std::process::Command;

use common::TempFolder;
use sandcell_pointcloud::{Cloud, pcd, ply};

fn folder(tag: &str) -> TempFolder {
    TempFolder::new(&format!("views-{tag}"))
}

fn run_model(dir: &Path) -> (bool, String, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_sandcell"))
        .args(["model", "--views"])
        .arg(dir)
        .output()
        .unwrap();
    (
        output.status.success(),
        String::from_utf8_lossy(&output.stdout).into(),
        String::from_utf8_lossy(&output.stderr).into(),
    )
}

fn manifest(entries: &[(String, [f64; 4])]) -> String {
    entries.iter().map(|(file, q)| format!("[[view]]\nfile = \"{file}\"\nq = {q:?}\n\n")).collect()
}

#[test]
fn a_folder_of_pcd_and_ply_views_gives_the_watch_box_model() {
    let dir = folder("good");
    let (_, views) = common::scan_set("watch_box.toml");
    let mut entries = Vec::new();
    for (i, view) in views.into_iter().enumerate() {
        let (cloud, q) = (view.cloud, view.q);
        let file = match i % 3 {
            0 => {
                let f = format!("view{i}.pcd");
                pcd::write_pcd(&dir.0.join(&f), &cloud, pcd::Encoding::BinaryCompressed).unwrap();
                f
            }
            1 => {
                let f = format!("view{i}.pcd");
                pcd::write_pcd(&dir.0.join(&f), &cloud, pcd::Encoding::Binary).unwrap();
                f
            }
            _ => {
                let f = format!("view{i}.ply");
                ply::write_ply(&dir.0.join(&f), &cloud, true).unwrap();
                f
            }
        };
        entries.push((file, q));
    }
    std::fs::write(dir.0.join("views.toml"), manifest(&entries)).unwrap();
    let (ok, stdout, stderr) = run_model(&dir.0);
    assert!(ok, "{stderr}");
    println!("{stdout}");
    assert!(stdout.contains("faces: 14 (13 to sand)"), "{stdout}");
    assert!(stdout.contains("(held by the gripper)"));
}

#[test]
fn bad_view_folders_get_errors_naming_the_file_and_the_problem() {
    let dir = folder("bad");
    let q = [0.0; 4];
    // No manifest.
    let (ok, _, stderr) = run_model(&dir.0);
    assert!(!ok && stderr.contains("views.toml"), "{stderr}");
    // Unknown key.
    std::fs::write(
        dir.0.join("views.toml"),
        "[[view]]\nfile = \"a.pcd\"\nq = [0, 0, 0, 0]\nangle = 3\n",
    )
    .unwrap();
    let (ok, _, stderr) = run_model(&dir.0);
    assert!(!ok && stderr.contains("views.toml") && stderr.contains("angle"), "{stderr}");
    // A listed file that does not exist.
    std::fs::write(dir.0.join("views.toml"), manifest(&[("missing.pcd".into(), q)])).unwrap();
    let (ok, _, stderr) = run_model(&dir.0);
    assert!(!ok && stderr.contains("missing.pcd"), "{stderr}");
    // A truncated binary_compressed PCD.
    let mut cloud = Cloud::default();
    for i in 0..5000 {
        cloud.push([i as f32 * 1e-5, 0.3, 0.3], 0.5);
    }
    pcd::write_pcd(&dir.0.join("cut.pcd"), &cloud, pcd::Encoding::BinaryCompressed).unwrap();
    let bytes = std::fs::read(dir.0.join("cut.pcd")).unwrap();
    std::fs::write(dir.0.join("cut.pcd"), &bytes[..bytes.len() / 2]).unwrap();
    std::fs::write(dir.0.join("views.toml"), manifest(&[("cut.pcd".into(), q)])).unwrap();
    let (ok, _, stderr) = run_model(&dir.0);
    assert!(!ok && stderr.contains("cut.pcd") && stderr.contains("byte offset"), "{stderr}");
    // An empty cloud and an all-NaN cloud.
    pcd::write_pcd(&dir.0.join("empty.pcd"), &Cloud::default(), pcd::Encoding::Binary).unwrap();
    let mut nan = Cloud::default();
    for _ in 0..100 {
        nan.push([f32::NAN, f32::INFINITY, 0.0], 0.0);
    }
    pcd::write_pcd(&dir.0.join("nan.pcd"), &nan, pcd::Encoding::Ascii).unwrap();
    for file in ["empty.pcd", "nan.pcd"] {
        std::fs::write(dir.0.join("views.toml"), manifest(&[(file.into(), q)])).unwrap();
        let (ok, _, stderr) = run_model(&dir.0);
        assert!(
            !ok && stderr.contains("view 0 has 0 of its") && stderr.contains("field limits"),
            "{file}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
}
