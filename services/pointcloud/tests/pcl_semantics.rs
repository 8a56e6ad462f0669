//! Statistical Outlier Removal keeps exactly the points PCL 1.13 keeps on PCL's own tutorial
//! cloud (a real laser scan), checked against a list of the indices PCL removed; where Debian's
//! `pcl_outlier_removal` is installed, also against a live run of it.

use std::path::{Path, PathBuf};

use sandcell_pointcloud::pcd::read_pcd;
use sandcell_pointcloud::sor::{SorParams, statistical_outlier_removal};

/// A file of this crate's test data (`tests/data/`, its origin and licence in the README there).
fn data(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(file)
}

fn pcl_removed() -> Vec<usize> {
    let text = std::fs::read_to_string(data("table_scene_sor_k50_removed.txt")).unwrap();
    text.lines().filter(|l| !l.starts_with('#')).map(|l| l.parse().unwrap()).collect()
}

#[test]
fn sor_on_table_scene_keeps_exactly_pcl_s_451410_points() {
    let cloud = read_pcd(&data("table_scene_lms400.pcd")).expect("PCL's table scene");
    assert_eq!(cloud.len(), 460_400);
    let kept = statistical_outlier_removal(&cloud, &SorParams { k: 50, std_mul: 1.0 }).unwrap();
    assert_eq!(kept.len(), 451_410);
    let mut removed = Vec::new();
    let mut next = kept.iter().peekable();
    for i in 0..cloud.len() {
        if next.peek() == Some(&&i) {
            next.next();
        } else {
            removed.push(i);
        }
    }
    assert_eq!(removed, pcl_removed(), "the removed set differs from PCL's");
}

#[test]
fn sor_agrees_with_a_live_pcl_run_where_pcl_tools_is_installed() {
    let Ok(tool) = which("pcl_outlier_removal") else {
        println!("pcl_outlier_removal not installed; the checked-in reference covers this");
        return;
    };
    let input = data("bun0.pcd");
    let out = std::env::temp_dir().join(format!("sandcell-sor-{}.pcd", std::process::id()));
    let status = std::process::Command::new(tool)
        .arg(&input)
        .arg(&out)
        .args(["-method", "statistical", "-mean_k", "50", "-std_dev_mul", "1.0"])
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let cloud = read_pcd(&input).unwrap();
    let theirs = read_pcd(&out).unwrap();
    std::fs::remove_file(&out).unwrap();
    let ours = cloud.select(&statistical_outlier_removal(&cloud, &SorParams::default()).unwrap());
    assert_eq!(ours.len(), theirs.len());
    assert_eq!(ours.points, theirs.points);
}

fn which(tool: &str) -> Result<PathBuf, ()> {
    std::env::var_os("PATH")
        .and_then(|paths| std::env::split_paths(&paths).map(|d| d.join(tool)).find(|p| p.is_file()))
        .ok_or(())
}
