//! The planner's face order on the watch box: the genetic algorithm against the exact optimum.

use std::path::Path;

use sandcell_cell::CellGeometry;
use sandcell_planner::order::{GaParams, genetic, held_karp};
use sandcell_planner::path::cost_matrix;
use sandcell_planner::poses::{FaceTarget, sanding_poses};
use sandcell_sim::object::Object;

#[test]
fn on_the_watch_box_the_ga_stays_within_1_percent_of_the_held_karp_optimum_for_every_seed() {
    let object =
        Object::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/watch_box.toml"))
            .unwrap();
    let faces: Vec<FaceTarget> = object
        .sandable_faces()
        .map(|(_, f)| FaceTarget { name: f.name.clone(), normal: f.normal, centroid: f.centroid })
        .collect();
    let geometry = CellGeometry::default();
    let poses = sanding_poses(&geometry, &faces, 0.02).expect("every face of the box is reachable");
    let reach = 0.15;
    let w = [1.0, 1.0, reach, reach];
    let cost = cost_matrix(&[0.0; 4], &poses, &w, reach, 1e-3);
    let optimum = held_karp(&cost).unwrap();
    let (mut optimal, mut worst_gap) = (0, 0.0f64);
    for seed in 0..100 {
        let tour = genetic(&cost, &GaParams { seed, ..GaParams::default() }).unwrap();
        let gap = tour.cost / optimum.cost - 1.0;
        worst_gap = worst_gap.max(gap);
        optimal += usize::from(gap < 1e-9);
    }
    println!(
        "watch box: optimum {:.6}, GA optimal for {optimal} of 100 seeds, worst gap {:.3} %",
        optimum.cost,
        worst_gap * 100.0
    );
    assert!(worst_gap < 0.01, "worst gap {:.3} %", worst_gap * 100.0);
    assert!(optimal >= 50, "GA optimal for {optimal} of 100 seeds");
}
