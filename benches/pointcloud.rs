//! Statistical Outlier Removal and ICP against the real peer, PCL 1.13's command-line tools
//! (`pcl_outlier_removal`, `pcl_icp` from Debian's pcl-tools), on the same files in one run:
//! times, ratios, and whether the outputs agree. Prints Markdown tables.
//!
//! `cargo bench --bench pointcloud` (full) or `-- --smoke` (smaller clouds). Without pcl-tools
//! on the PATH the PCL columns say so.

#[path = "summary.rs"]
mod summary;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use nalgebra::{Isometry3, Matrix4, Point3, Translation3, UnitQuaternion, Vector3, Vector4};
use sandcell_pointcloud::icp::{IcpMethod, IcpParams, Target, icp};
use sandcell_pointcloud::normals::estimate_normals;
use sandcell_pointcloud::pcd::{Encoding, read_pcd, write_pcd};
use sandcell_pointcloud::sor::{SorParams, statistical_outlier_removal};
use sandcell_pointcloud::{Cloud, filter};
use sandcell_sim::SimConfig;
use sandcell_sim::dynamics::State;
use sandcell_sim::object::Object;
use sandcell_sim::scanner::Profile;
use sandcell_sim::world::World;

fn on_path(tool: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")
        .and_then(|paths| std::env::split_paths(&paths).map(|d| d.join(tool)).find(|p| p.is_file()))
}

fn work_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sandcell-pcbench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// PCL's SOR on `input`: (compute ms as PCL reports it, kept points).
fn pcl_sor(tool: &Path, input: &Path, output: &Path) -> (f64, Cloud) {
    let out = Command::new(tool)
        .arg(input)
        .arg(output)
        .args(["-method", "statistical", "-mean_k", "50", "-std_dev_mul", "1.0"])
        .output()
        .expect("pcl_outlier_removal");
    let text = String::from_utf8_lossy(&out.stdout);
    // "Computing filtered cloud ... [done, 1815.58 ms : 451410 points, ...]"
    let ms = text
        .lines()
        .find(|l| l.contains("Computing filtered cloud"))
        .and_then(|l| l.split("[done, ").nth(1))
        .and_then(|r| r.split(" ms").next())
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(f64::NAN);
    (ms, read_pcd(output).expect("PCL's output"))
}

/// Runs of each SOR measurement; the best is reported (this machine's timings vary by tens of
/// per cent from run to run).
const SOR_RUNS: usize = 3;

/// The command line of this run, for the summary table.
fn command() -> &'static str {
    if std::env::args().any(|a| a == "--smoke") {
        "cargo bench --bench pointcloud -- --smoke"
    } else {
        "cargo bench --bench pointcloud"
    }
}

fn sor_row(label: &str, input: &Path, dir: &Path) {
    let cloud = read_pcd(input).unwrap();
    let mut ours_ms = f64::MAX;
    let mut kept = Vec::new();
    for _ in 0..SOR_RUNS {
        let started = Instant::now();
        kept = statistical_outlier_removal(&cloud, &SorParams::default()).unwrap();
        ours_ms = ours_ms.min(started.elapsed().as_secs_f64() * 1e3);
    }
    let ours = cloud.select(&kept);
    match on_path("pcl_outlier_removal") {
        Some(tool) => {
            let mut pcl_ms = f64::MAX;
            let mut theirs = Cloud::default();
            for _ in 0..SOR_RUNS {
                let (ms, cloud) = pcl_sor(&tool, input, &dir.join("sor_pcl.pcd"));
                pcl_ms = pcl_ms.min(ms);
                theirs = cloud;
            }
            let same = ours.points == theirs.points;
            println!(
                "| SOR k=50, 1.0: {label} | {} | {} | {pcl_ms:.0} | {ours_ms:.0} | {:.1}× | {} |",
                cloud.len(),
                ours.len(),
                pcl_ms / ours_ms,
                if same { "identical kept set" } else { "DIFFERENT" }
            );
            summary::row(
                "SOR (k = 50, 1.0 σ) vs PCL pcl_outlier_removal",
                &format!("{label}, {} points: PCL / ours, best of {SOR_RUNS}", cloud.len()),
                &format!(
                    "{pcl_ms:.0} ms / {ours_ms:.0} ms = {:.1}×, {}",
                    pcl_ms / ours_ms,
                    if same { "identical kept set" } else { "DIFFERENT kept set" }
                ),
                command(),
            );
        }
        None => println!(
            "| SOR k=50, 1.0: {label} | {} | {} | pcl-tools missing | {ours_ms:.0} | | |",
            cloud.len(),
            ours.len()
        ),
    }
}

fn object_frame(world: &World, q: [f64; 4], capture: u64) -> Cloud {
    let mut world_q = World::new(world.config().clone(), world.object().clone());
    world_q.set_state(State { q: Vector4::from(q), qd: Vector4::zeros() });
    let (points, _) = world_q.capture(capture);
    let pose = world_q.pose();
    let mut cloud = Cloud::default();
    for p in points {
        let local = pose.inverse_transform_point(&Point3::new(p.x as f64, p.y as f64, p.z as f64));
        cloud.push([local.x as f32, local.y as f32, local.z as f32], p.intensity);
    }
    let crop = filter::CropBox { min: [-0.15, -0.15, 0.012], max: [0.15, 0.15, 0.2] };
    cloud.select(&crop.inside(&cloud))
}

fn transform(cloud: &Cloud, t: &Isometry3<f64>) -> Cloud {
    let mut out = Cloud::default();
    for (p, &i) in cloud.points.iter().zip(&cloud.intensity) {
        let q = t * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        out.push([q.x as f32, q.y as f32, q.z as f32], i);
    }
    out
}

fn errors(estimate: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
    let e = estimate * truth;
    (e.rotation.angle().to_degrees(), e.translation.vector.norm() * 1e3)
}

/// The watch box in a simulated cell, scanned at the fine profile (standard in smoke mode).
fn simulated_world(smoke: bool) -> World {
    let object =
        Object::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/watch_box.toml"))
            .unwrap();
    let mut config = SimConfig::default();
    config.scanner.profile = if smoke { Profile::Standard } else { Profile::Fine };
    World::new(config, object)
}

fn icp_rows(smoke: bool, dir: &Path) {
    let world = simulated_world(smoke);
    let target = object_frame(&world, [0.0, 0.0, 0.0, -3.0], 1);
    let view = object_frame(&world, [0.0, 0.0, 0.0, -3.0 + core::f64::consts::FRAC_PI_4], 2);
    let n = if smoke { 20_000 } else { 100_000 };
    let thin = |c: &Cloud| {
        let step = (c.len() / n).max(1);
        let idx: Vec<usize> = (0..c.len()).step_by(step).take(n).collect();
        c.select(&idx)
    };
    let (target, view) = (thin(&target), thin(&view));
    // The source is the second view moved by a known 3°, 6 mm; the truth maps it back.
    let offset = Isometry3::from_parts(
        Translation3::new(0.004, -0.003, 0.003),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 3f64.to_radians()),
    );
    let source = transform(&view, &offset);
    let (target_file, source_file) = (dir.join("target.pcd"), dir.join("source.pcd"));
    write_pcd(&target_file, &target, Encoding::Binary).unwrap();
    write_pcd(&source_file, &source, Encoding::Binary).unwrap();

    let load_start = Instant::now();
    let target_loaded = read_pcd(&target_file).unwrap();
    let source_loaded = read_pcd(&source_file).unwrap();
    let load_ms = load_start.elapsed().as_secs_f64() * 1e3;
    for (label, method) in
        [("point-to-point", IcpMethod::PointToPoint), ("point-to-plane", IcpMethod::PointToPlane)]
    {
        let started = Instant::now();
        let normals = if method == IcpMethod::PointToPlane {
            estimate_normals(&target_loaded.points, 20, [0.0, 0.0, 1.0])
        } else {
            vec![]
        };
        let t = Target::new(target_loaded.points.clone(), normals).unwrap();
        // Our convergence criterion (relative RMSE change below 1e-5) ends a run early; PCL's
        // tool runs its 50 iterations.
        let params = IcpParams {
            method,
            max_correspondence_m: 0.02,
            max_iterations: 50,
            keep_fraction: 1.0,
            ..IcpParams::default()
        };
        let result = icp(&source_loaded.points, &t, Isometry3::identity(), &params).unwrap();
        let ms = started.elapsed().as_secs_f64() * 1e3 + load_ms;
        let (deg, mm) = errors(&result.transform, &offset);
        println!(
            "| ICP {label}, ours | {} → {} | {ms:.0} | {deg:.4} | {mm:.4} | {} |",
            source.len(),
            target.len(),
            result.iterations
        );
        summary::row(
            "ICP vs PCL pcl_icp",
            &format!(
                "ours, {label}, {} → {} points: time; rotation / translation error",
                source.len(),
                target.len()
            ),
            &format!("{ms:.0} ms; {deg:.4}° / {mm:.4} mm"),
            command(),
        );
    }
    if let Some(tool) = on_path("pcl_icp") {
        let started = Instant::now();
        let out = Command::new(tool)
            .current_dir(dir)
            .arg(&target_file)
            .arg(&source_file)
            .args(["-d", "0.02", "-i", "50"])
            .output()
            .expect("pcl_icp");
        let ms = started.elapsed().as_secs_f64() * 1e3;
        let text = String::from_utf8_lossy(&out.stdout);
        let numbers: Vec<f64> = text
            .lines()
            .filter(|l| {
                l.split_whitespace().count() == 4
                    && l.split_whitespace().all(|t| t.parse::<f64>().is_ok())
            })
            .flat_map(|l| {
                l.split_whitespace().map(|t| t.parse::<f64>().unwrap()).collect::<Vec<_>>()
            })
            .collect();
        // pcl_icp prints a matrix per registration; the last one is the result.
        if numbers.len() >= 16 {
            let m = Matrix4::from_row_slice(&numbers[numbers.len() - 16..]);
            let rotation =
                nalgebra::Rotation3::from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned());
            let estimate = Isometry3::from_parts(
                Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
                UnitQuaternion::from_rotation_matrix(&rotation),
            );
            let (deg, mm) = errors(&estimate, &offset);
            println!(
                "| ICP point-to-point, PCL pcl_icp | {} → {} | {ms:.0} | {deg:.4} | {mm:.4} | 50 max |",
                source.len(),
                target.len()
            );
            summary::row(
                "ICP vs PCL pcl_icp",
                &format!(
                    "PCL, point-to-point, {} → {} points: time; rotation / translation error",
                    source.len(),
                    target.len()
                ),
                &format!("{ms:.0} ms; {deg:.4}° / {mm:.4} mm"),
                command(),
            );
        } else {
            println!("| ICP, PCL pcl_icp | could not read its result | | | | |");
        }
    } else {
        println!("| ICP, PCL pcl_icp | pcl-tools missing | | | | |");
    }
}

fn main() {
    let smoke = std::env::args().any(|a| a == "--smoke");
    let dir = work_dir();
    // PCL's table scene, from the point-cloud crate's test data (origin and licence there).
    let table = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("services/pointcloud/tests/data/table_scene_lms400.pcd");
    println!(
        "| filter | points in | kept | PCL ms (best of {SOR_RUNS}) | ours ms (best of {SOR_RUNS}) | PCL / ours | outputs |"
    );
    println!("|---|---:|---:|---:|---:|---:|---|");
    sor_row("table_scene_lms400.pcd (real)", &table, &dir);
    // A simulated fine-profile capture, cut to 1 M points (200 k in smoke mode).
    let world = simulated_world(smoke);
    let (points, _) = world.capture(1);
    let count = if smoke { 200_000 } else { 1_000_000 };
    let mut sim = Cloud::default();
    for p in points.iter().take(count) {
        sim.push([p.x, p.y, p.z], p.intensity);
    }
    let sim_file = dir.join("sim.pcd");
    write_pcd(&sim_file, &sim, Encoding::Binary).unwrap();
    sor_row(&format!("simulated scan, {} points", sim.len()), &sim_file, &dir);
    println!();
    println!(
        "| registration | points source → target | ms (load + register) | rotation error ° | translation error mm | iterations |"
    );
    println!("|---|---:|---:|---:|---:|---:|");
    icp_rows(smoke, &dir);
    let _ = std::fs::remove_dir_all(&dir);
}
