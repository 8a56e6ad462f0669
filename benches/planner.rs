//! The planner's costs: the face order (genetic algorithm 200 × 100 and Held–Karp, on 13 and 16
//! faces), collision checks per second, and the whole plan of the watch box. Prints Markdown
//! tables.
//!
//! `cargo bench --bench planner` (full) or `cargo bench --bench planner -- --smoke`.

#[path = "summary.rs"]
mod summary;

use std::path::Path;
use std::time::Instant;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sandcell_cell::{CellGeometry, Joints};
use sandcell_planner::collision::{CollisionModel, Phase};
use sandcell_planner::config::PlannerConfig;
use sandcell_planner::job::{JobFace, JobPlan, job_face};
use sandcell_planner::order::{GaParams, genetic, held_karp};
use sandcell_sim::object::Object;

fn watch_box() -> (Object, Vec<JobFace>) {
    let object =
        Object::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/watch_box.toml"))
            .expect("watch box");
    let faces = object
        .sandable_faces()
        .map(|(i, f)| job_face(i as u32, f.name.clone(), f.normal, f.centroid))
        .collect();
    (object, faces)
}

/// Eq. 12 costs of straight moves between `n` random poses and a start (weights as the
/// planner's defaults), for an object with more faces than the watch box.
fn random_costs(n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let g = CellGeometry::default();
    let w = PlannerConfig::default().weights;
    let nodes: Vec<Joints> = (0..=n)
        .map(|_| [0, 1, 2, 3].map(|j| rng.random_range(g.limits.min[j]..g.limits.max[j])))
        .collect();
    nodes
        .iter()
        .map(|a| {
            nodes.iter().map(|b| (0..4).map(|j| (w[j] * (a[j] - b[j])).powi(2)).sum()).collect()
        })
        .collect()
}

/// Median wall time of `runs` calls, ms, and the last result.
fn timed<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut times = Vec::with_capacity(runs);
    let mut last = None;
    for _ in 0..runs {
        let started = Instant::now();
        last = Some(f());
        times.push(started.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], last.expect("at least one run"))
}

fn main() {
    let smoke = std::env::args().any(|a| a == "--smoke");
    let runs = if smoke { 1 } else { 5 };
    let (object, faces) = watch_box();
    let config = PlannerConfig::default();
    let start = config.geometry.scan_views(sandcell_cell::SCAN_TURNS)[0];

    println!("## Whole plan of the watch box (13 faces)\n");
    println!("| step | median ms |");
    println!("|---|---:|");
    let (plan_ms, plan) = timed(runs, || {
        JobPlan::new(&config, &object.vertices, faces.clone(), &start).expect("watch box plan")
    });
    println!("| poses, 195 planned transitions, cost matrix, order (Held–Karp) | {plan_ms:.1} |");
    let command = if smoke {
        "cargo bench --bench planner -- --smoke"
    } else {
        "cargo bench --bench planner"
    };
    summary::row(
        "planner",
        "whole plan of the watch box (poses, 195 transitions, costs, order), median",
        &format!("{plan_ms:.1} ms"),
        command,
    );
    let (segments_ms, waypoints) = timed(runs, || {
        let mut q = start;
        let mut waypoints = 0;
        for &i in &plan.order().order {
            let id = plan.faces()[i].face_id;
            let station = plan.to_scan_station(&q, Some(id)).expect("to the station");
            let inspect = plan.poses()[i].inspect;
            let segments = plan.sanding_segments(&inspect, id).expect("segments");
            waypoints +=
                station.samples.len() + segments.iter().map(|s| s.samples.len()).sum::<usize>();
            q = inspect;
        }
        waypoints
    });
    println!("| all 65 segments of the job ({waypoints} waypoints at 1 kHz) | {segments_ms:.1} |");
    summary::row(
        "planner",
        &format!("all 65 segments of the job ({waypoints} waypoints), median"),
        &format!("{segments_ms:.1} ms"),
        command,
    );

    println!("\n## Face order\n");
    println!("| faces | method | median ms | cost / optimum |");
    println!("|---:|---|---:|---:|");
    let matrices = [
        (13, plan.cost_matrix().to_vec()),
        (14, random_costs(14, 7)),
        (15, random_costs(15, 7)),
        (16, random_costs(16, 7)),
    ];
    for (n, cost) in matrices {
        let (hk_ms, exact) = timed(runs, || held_karp(&cost).expect("held-karp"));
        let (ga_ms, ga) = timed(runs, || genetic(&cost, &GaParams::default()).expect("ga"));
        println!("| {n} | Held–Karp | {hk_ms:.2} | 1 |");
        println!("| {n} | GA 200 × 100 | {ga_ms:.2} | {:.4} |", ga.cost / exact.cost);
    }

    println!("\n## Collision checks (object hull + 5 gripper boxes against 3 cell bodies)\n");
    println!("| poses | checks | checks/s | colliding |");
    println!("|---|---:|---:|---:|");
    let model = CollisionModel::new(&config.geometry, &object.vertices, 0.005, 0.001).unwrap();
    let n = if smoke { 2_000 } else { 200_000 };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let limits = &config.geometry.limits;
    let random: Vec<Joints> = (0..n)
        .map(|_| [0, 1, 2, 3].map(|j| rng.random_range(limits.min[j]..limits.max[j])))
        .collect();
    let near_belt: Vec<Joints> = (0..n)
        .map(|_| {
            [
                rng.random_range(0.45..0.55),
                rng.random_range(-0.05..0.05),
                rng.random_range(0.0..1.6),
                rng.random_range(-3.0..3.0),
            ]
        })
        .collect();
    for (name, poses) in
        [("random within the joint limits", &random), ("in front of the belt", &near_belt)]
    {
        let started = Instant::now();
        let colliding = poses.iter().filter(|q| model.check(q, Phase::Free).is_err()).count();
        let rate = poses.len() as f64 / started.elapsed().as_secs_f64();
        summary::row(
            "planner, collision checks (GJK)",
            &format!("poses {name}"),
            &format!("{rate:.0} checks/s"),
            command,
        );
        println!(
            "| {name} | {} | {:.0} | {:.0} % |",
            poses.len(),
            rate,
            100.0 * colliding as f64 / poses.len() as f64
        );
    }
}
