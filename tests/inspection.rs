//! The inspector's core on simulated scans of a face before and after (partial) sanding.

use std::path::Path;

use nalgebra::{Point3, Vector4};
use sandcell_inspector::{FaceGeometry, FailReason, InspectParams, Sample, inspect};
use sandcell_sim::SimConfig;
use sandcell_sim::dynamics::State;
use sandcell_sim::object::Object;
use sandcell_sim::world::World;

const FACE: &str = "side -x";

fn world() -> World {
    let object =
        Object::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/watch_box.toml"))
            .unwrap();
    let mut world = World::new(SimConfig::default(), object);
    // Inspection pose: the face turned to the scanner.
    world.set_state(State { q: Vector4::new(0.0, 0.0, 0.0, 0.0), qd: Vector4::zeros() });
    world
}

fn face_index(world: &World) -> usize {
    world.object().faces.iter().position(|f| f.name == FACE).unwrap()
}

/// The face as the model gives it: the coated surface the scanner saw before sanding.
fn geometry(world: &World) -> FaceGeometry {
    let face = &world.object().faces[face_index(world)];
    let coat = world.object().coat_m;
    FaceGeometry {
        normal: face.normal,
        offset: face.offset + coat,
        polygon: face.polygon.iter().map(|p| p + face.normal * coat).collect(),
    }
}

/// A scan in the object frame.
fn scan(world: &World, capture: u64) -> Vec<Sample> {
    let pose = world.pose();
    let (points, _) = world.capture(capture);
    points
        .iter()
        .map(|p| {
            let q = pose.inverse_transform_point(&Point3::new(p.x as f64, p.y as f64, p.z as f64));
            ([q.x as f32, q.y as f32, q.z as f32], p.intensity)
        })
        .collect()
}

/// Sets the coat of the face's cells for which `sanded(cell centre)` holds to zero.
fn sand(world: &mut World, sanded: impl Fn(&Point3<f64>) -> bool) {
    let face = face_index(world);
    for cell in &mut world.coat_mut().face_mut(face).unwrap().cells {
        if sanded(&cell.centre) {
            cell.thickness_m = 0.0;
        }
    }
}

#[test]
fn an_unsanded_face_fails() {
    let world = world();
    let params = InspectParams::default();
    let result = inspect(&geometry(&world), &scan(&world, 1), &scan(&world, 2), &params).unwrap();
    println!("unsanded: {result:?}");
    assert!(!result.passed());
    assert!(
        result.reasons.contains(&FailReason::Overexposed)
            && result.reasons.contains(&FailReason::NotMoved)
    );
}

#[test]
fn a_fully_sanded_face_passes() {
    let mut world = world();
    let before = scan(&world, 1);
    sand(&mut world, |_| true);
    let params = InspectParams::default();
    let result = inspect(&geometry(&world), &before, &scan(&world, 2), &params).unwrap();
    println!("sanded: {result:?}");
    assert!(result.passed(), "{}", result.explain(&params));
    assert!(
        (result.displacement_m + 0.2e-3).abs() < 0.03e-3,
        "moved {} mm",
        result.displacement_m * 1e3
    );
    assert!(result.coverage > 0.9 && result.overexposed_fraction < 0.02);
}

#[test]
fn a_half_sanded_face_fails_and_says_why() {
    let mut world = world();
    let before = scan(&world, 1);
    sand(&mut world, |c| c.y > 0.0);
    let params = InspectParams::default();
    let result = inspect(&geometry(&world), &before, &scan(&world, 2), &params).unwrap();
    println!("half sanded: {result:?}: {}", result.explain(&params));
    assert!(!result.passed());
    assert!(result.reasons.contains(&FailReason::Overexposed), "{result:?}");
    assert!(result.explain(&params).contains("coat left"));
}

/// Presses the face against the belt at 25 N (a force servo on x, the robot otherwise at rest)
/// for `seconds` of cell time, the coat wearing by the world's own contact and Preston's law.
fn press_face(world: &mut World, seconds: f64) {
    use sandcell_sim::contact::wear;
    let face = face_index(world);
    let normal = world.object().faces[face].normal;
    // θ2 = π turns the −x face to the belt.
    let mut q = [0.0, 0.0, 0.0, core::f64::consts::PI];
    let pose = sandcell_cell::world_from_object(&world.config().geometry, &q);
    let deepest = world
        .coat()
        .face(face)
        .unwrap()
        .cells
        .iter()
        .map(|c| (pose * (c.centre + normal * c.thickness_m)).x)
        .fold(f64::MIN, f64::max);
    let k_e = world.config().geometry.belt.stiffness_n_m;
    let target = 25.0;
    q[0] = world.config().geometry.belt.x_m + target / k_e - deepest;
    let preston = world.config().wear.preston_per_pa;
    for _ in 0..(seconds * 1000.0) as usize {
        world.set_state(State { q: Vector4::from(q), qd: Vector4::zeros() });
        let contact = world.contact().clone();
        q[0] += (target - contact.normal_force_n) / k_e;
        wear(world.coat_mut(), &contact.patch, preston, 1e-3);
    }
    assert!(world.contact().normal_force_n > 20.0, "the face was pressed: {:?}", world.contact());
    world.set_state(State { q: Vector4::zeros(), qd: Vector4::zeros() });
}

#[test]
fn a_face_pressed_against_a_stopped_belt_is_not_sanded_and_fails() {
    use sandcell_ipc::msg::{BeltOp, BeltRequest};
    let params = InspectParams::default();
    // The belt running: 40 s at 25 N clear the face.
    let mut running = world();
    let before = scan(&running, 1);
    press_face(&mut running, 40.0);
    let result = inspect(&geometry(&running), &before, &scan(&running, 2), &params).unwrap();
    assert!(result.passed(), "on the running belt: {}", result.explain(&params));

    // Stopped (and coasted down), the same pressing removes nothing: there is no sliding.
    let mut stopped = world();
    let stop = BeltRequest { op: BeltOp::Stop.code(), ..BeltRequest::default() };
    stopped.belt_request(&stop).unwrap();
    for _ in 0..2100 {
        stopped.step();
    }
    assert_eq!(stopped.belt_state().frequency_hz, 0.0, "coasted down");
    stopped.set_state(State { q: Vector4::zeros(), qd: Vector4::zeros() });
    let before = scan(&stopped, 1);
    press_face(&mut stopped, 40.0);
    let face = face_index(&stopped);
    let coat = stopped.coat().face(face).unwrap();
    assert_eq!(coat.cleared_fraction(1e-9), 0.0, "nothing removed");
    let result = inspect(&geometry(&stopped), &before, &scan(&stopped, 2), &params).unwrap();
    println!("on the stopped belt: {result:?}");
    assert!(!result.passed());
    assert!(
        result.reasons.contains(&FailReason::Overexposed)
            && result.reasons.contains(&FailReason::NotMoved),
        "{result:?}"
    );
}
