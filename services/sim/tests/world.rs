//! The simulated world against the physics it must reproduce (CELL.md §2–4), without IPC.

use std::path::Path;

use nalgebra::{Point3, Vector4};
use sandcell_ipc::msg::{CommandMode, JointCommand, OVEREXPOSED_INTENSITY, drive_flags};
use sandcell_sim::contact::wear;
use sandcell_sim::dynamics::State;
use sandcell_sim::object::Object;
use sandcell_sim::{SimConfig, world::World};

const TOP_TILT: f64 = core::f64::consts::FRAC_PI_2;

fn object(name: &str) -> Object {
    Object::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../objects").join(name)).unwrap()
}

fn world() -> World {
    World::new(SimConfig::default(), object("watch_box.toml"))
}

fn face(world: &World, name: &str) -> usize {
    world.object().faces.iter().position(|f| f.name == name).unwrap()
}

/// Joint positions that press the top face (turned to +x by θ1) into the belt by `depth`, tilted
/// by `tilt` about θ1.
fn pressing_top(world: &World, depth: f64, tilt: f64) -> [f64; 4] {
    let g = &world.config().geometry;
    let mut q = [0.0, 0.0, TOP_TILT - tilt, 0.0];
    // Place the deepest coat cell of the top face exactly `depth` beyond the belt.
    let top = face(world, "top");
    let grid = world.coat().face(top).unwrap();
    let pose = sandcell_cell::world_from_object(g, &q);
    let deepest = grid
        .cells
        .iter()
        .map(|c| (pose * (c.centre + world.object().faces[top].normal * c.thickness_m)).x)
        .fold(f64::MIN, f64::max);
    q[0] = g.belt.x_m + depth - deepest;
    q
}

fn at_rest(q: [f64; 4]) -> State {
    State { q: Vector4::from(q), qd: Vector4::zeros() }
}

#[test]
fn pressing_a_face_at_constant_depth_gives_k_e_delta() {
    let mut world = world();
    let k_e = world.config().geometry.belt.stiffness_n_m;
    // Bias the sensor away from the belt, then press.
    world.set_state(at_rest([0.2, 0.0, TOP_TILT, 0.0]));
    world.bias_sensor();
    for depth in [0.5e-3, 1.25e-3, 2.0e-3] {
        let q = pressing_top(&world, depth, 0.0);
        world.set_state(at_rest(q));
        let contact = world.contact().clone();
        assert!((contact.normal_force_n - k_e * depth).abs() < 1e-9 * k_e, "{contact:?}");
        // The measured force along the top face's normal (tool z), averaged over the noise.
        let n = 400;
        let mean: f64 = (0..n).map(|_| world.wrench().force[2]).sum::<f64>() / n as f64;
        let expected = k_e * depth;
        assert!(((-mean) - expected).abs() < 0.01 * expected, "measured {mean} N for {expected} N");
        assert!((contact.joint_force[0] + expected).abs() < 1e-9 * k_e, "τ_e,x = −F_n");
    }
}

/// Holds the top face against the belt at 25 N (a simple force servo on x) for `seconds` of cell
/// time while the coat wears; returns the first time every cell was clear, if any.
fn sand_top(world: &mut World, tilt: f64, seconds: f64) -> Option<f64> {
    let target = 25.0;
    let k_e = world.config().geometry.belt.stiffness_n_m;
    let preston = world.config().wear.preston_per_pa;
    let top = face(world, "top");
    let mut q = pressing_top(world, target / k_e, tilt);
    let mut cleared_at = None;
    for tick in 0..(seconds * 1000.0) as usize {
        world.set_state(at_rest(q));
        let contact = world.contact().clone();
        q[0] += (target - contact.normal_force_n) / k_e;
        wear(world.coat_mut(), &contact.patch, preston, 1e-3);
        if cleared_at.is_none() && world.coat().face(top).unwrap().max_thickness_m() == 0.0 {
            cleared_at = Some(tick as f64 / 1000.0);
        }
    }
    cleared_at
}

#[test]
fn full_face_contact_at_25_n_clears_the_coat_in_20_to_40_s() {
    let mut world = world();
    let cleared = sand_top(&mut world, 0.0, 45.0).expect("the top face is cleared");
    println!("top face at 25 N cleared after {cleared:.1} s of cell time");
    assert!((20.0..=40.0).contains(&cleared), "cleared after {cleared} s");
}

#[test]
fn a_face_tilted_by_2_degrees_is_left_partly_glossy() {
    let mut flat = world();
    let flat_time = sand_top(&mut flat, 0.0, 45.0).unwrap();
    let mut tilted = world();
    let top = face(&tilted, "top");
    assert_eq!(sand_top(&mut tilted, 2f64.to_radians(), flat_time), None);
    let grid = tilted.coat().face(top).unwrap();
    let cleared = grid.cleared_fraction(1e-9);
    let glossy = 1.0 - grid.cleared_fraction(0.1e-3);
    println!(
        "tilted 2°: {:.0} % of the area cleared, {:.0} % still glossy",
        cleared * 100.0,
        glossy * 100.0
    );
    assert!(cleared > 0.05, "the deep side is sanded: {cleared}");
    assert!(glossy > 0.3, "the shallow side keeps its coat: {glossy}");
}

#[test]
fn the_watchdog_brakes_the_drives_after_5_ms_without_a_command() {
    let mut world = world();
    world.set_state(at_rest([0.3, 0.0, 0.3, 0.0]));
    world.release().expect("the emergency-stop chain is closed");
    let command = JointCommand {
        tick: 0,
        tau: [0.0, 0.0, 1.0, 0.0],
        mode: CommandMode::Torque.code(),
        ..Default::default()
    };
    world.apply_command(&command);
    for _ in 0..4 {
        world.step();
        assert!(!world.braked());
    }
    for _ in 0..2 {
        world.step();
    }
    assert!(world.braked());
    assert_ne!(world.joint_state().drive_flags & drive_flags::WATCHDOG_TRIPPED, 0);
    // Braked, it holds position, and a torque command alone does not release it.
    let held = world.state().q;
    world.apply_command(&command);
    for _ in 0..500 {
        world.step();
    }
    assert!((world.state().q - held).norm() < 1e-3, "drifted {:?}", world.state().q - held);
    assert!(world.braked());
}

#[test]
fn a_braked_drive_backs_off_the_belt() {
    let mut world = world();
    let q = pressing_top(&world, 1.25e-3, 0.0);
    world.set_state(at_rest(q));
    assert!(world.contact().normal_force_n > 20.0);
    for _ in 0..500 {
        world.step();
    }
    assert!(world.braked());
    assert!(
        world.contact().normal_force_n < 0.5,
        "still pressing {} N",
        world.contact().normal_force_n
    );
}

#[test]
fn a_non_finite_command_brakes_instead_of_integrating_it() {
    let mut world = world();
    world.set_state(at_rest([0.3, 0.0, 0.3, 0.0]));
    world.release().expect("the emergency-stop chain is closed");
    let command = JointCommand {
        tau: [f64::NAN, 0.0, 0.0, 0.0],
        mode: CommandMode::Torque.code(),
        ..Default::default()
    };
    world.apply_command(&command);
    world.step();
    assert!(world.braked());
    assert!(world.state().q.iter().all(|v| v.is_finite()));
}

#[test]
fn a_scan_of_the_box_lies_on_its_faces_with_the_holder_and_about_half_a_percent_outliers() {
    let world = world();
    let (points, stats) = world.capture(1);
    let pose = world.pose();
    let object = world.object();
    let coat = world.coat();
    let sigma_max = world.config().scanner.range_noise_m * (0.8f64 / 0.5).powi(2);
    // Distance of a point to the coated surface of the box, object frame.
    let surface_distance = |p: &Point3<f64>| {
        object
            .faces
            .iter()
            .map(|f| {
                f.normal.dot(&p.coords) - f.offset - if f.sandable { coat.initial_m } else { 0.0 }
            })
            .fold(f64::MIN, f64::max)
    };
    let (mut on_object, mut within) = (0usize, 0usize);
    let mut below_bottom = 0;
    for point in &points {
        let local = pose.inverse_transform_point(&Point3::new(
            point.x as f64,
            point.y as f64,
            point.z as f64,
        ));
        if local.z < -1e-3 && local.z > -0.02 && local.coords.xy().norm() < 0.1 {
            below_bottom += 1;
        }
        let distance = surface_distance(&local);
        if distance.abs() < 3e-3 && local.z > 0.012 {
            on_object += 1;
            if distance.abs() <= 3.0 * sigma_max {
                within += 1;
            }
        }
    }
    println!(
        "scan: {} points, {} on the object, {within} of {on_object} within 3σ, {} fixture points, {:.2} % outliers",
        points.len(),
        stats.object_points,
        stats.fixture_points,
        100.0 * stats.outliers as f64 / points.len() as f64
    );
    assert!(stats.object_points > 10_000, "{stats:?}");
    assert!(within as f64 >= 0.997 * on_object as f64, "{within} of {on_object} within 3σ");
    assert!(
        stats.fixture_points > 100 && below_bottom > 100,
        "holder visible: {stats:?}, {below_bottom}"
    );
    let outliers = stats.outliers as f64 / points.len() as f64;
    assert!((0.003..0.007).contains(&outliers), "outlier fraction {outliers}");
}

/// Overexposed fraction of the points that fall on face `face`.
fn overexposed_on(world: &World, face: usize, capture: u64) -> f64 {
    let (points, _) = world.capture(capture);
    let pose = world.pose();
    let f = &world.object().faces[face];
    let (mut total, mut bright) = (0usize, 0usize);
    for point in &points {
        let local = pose.inverse_transform_point(&Point3::new(
            point.x as f64,
            point.y as f64,
            point.z as f64,
        ));
        let height = f.normal.dot(&local.coords) - f.offset;
        let others = world
            .object()
            .faces
            .iter()
            .filter(|g| g.name != f.name)
            .all(|g| g.normal.dot(&local.coords) < g.offset - 1e-3);
        if height.abs() < 1e-3 && others {
            total += 1;
            if point.intensity >= OVEREXPOSED_INTENSITY {
                bright += 1;
            }
        }
    }
    assert!(total > 1000, "face seen by {total} points only");
    bright as f64 / total as f64
}

#[test]
fn removing_the_coat_cuts_the_overexposed_fraction_at_least_fivefold() {
    let mut world = world();
    world.set_state(at_rest([0.0, 0.0, 0.0, 0.4]));
    for name in ["side -x", "top"] {
        let f = face(&world, name);
        let before = overexposed_on(&world, f, 1);
        for cell in &mut world.coat_mut().face_mut(f).unwrap().cells {
            cell.thickness_m = 0.0;
        }
        let after = overexposed_on(&world, f, 2);
        println!(
            "{name}: overexposed {:.1} % coated, {:.2} % sanded",
            before * 100.0,
            after * 100.0
        );
        assert!(before >= 5.0 * after && before > 0.1, "{name}: {before} before, {after} after");
    }
}

#[test]
fn the_second_object_loads_and_the_scanner_sees_it() {
    let object = object("hex_box.toml");
    assert_eq!(object.sandable_faces().count(), 13);
    let world = World::new(SimConfig::default(), object);
    let (points, stats) = world.capture(1);
    assert!(stats.object_points > 5_000 && !points.is_empty(), "{stats:?}");
}

#[test]
fn an_open_emergency_stop_chain_cuts_the_torque_at_once_and_holds_until_released() {
    use sandcell_ipc::msg::{IoInput, SimOp, SimRequest};
    let mut world = world();
    world.set_state(at_rest([0.3, 0.0, 0.3, 0.0]));
    world.release().unwrap();
    let torque = |tick| JointCommand {
        tick,
        tau: [5.0, 0.0, 0.0, 0.0],
        mode: CommandMode::Torque.code(),
        ..JointCommand::default()
    };
    world.apply_command(&torque(world.tick()));
    world.step();
    assert_eq!(world.joint_state().drive_flags & drive_flags::BRAKED, 0);
    let hold = |value| SimRequest {
        op: SimOp::HoldInput.code(),
        input: IoInput::EstopClosed.code(),
        value,
        ..SimRequest::default()
    };
    world.drill(&hold(0)).unwrap();
    world.apply_command(&torque(world.tick()));
    world.step();
    // The state published for the tick the chain opened says so.
    let flags = world.joint_state().drive_flags;
    assert!(flags & drive_flags::SAFE_TORQUE_OFF != 0 && flags & drive_flags::BRAKED != 0);
    // Torque commands change nothing, a release is refused while the chain is open.
    let q = world.state().q;
    for _ in 0..200 {
        world.apply_command(&torque(world.tick()));
        world.step();
    }
    assert!((world.state().q - q).norm() < 1e-3, "held: {:?} → {:?}", q, world.state().q);
    assert!(world.release().unwrap_err().contains("emergency-stop chain is open"));
    // Closed again, the drives stay braked until released.
    let release = SimRequest {
        op: SimOp::ReleaseInput.code(),
        input: IoInput::EstopClosed.code(),
        ..SimRequest::default()
    };
    world.drill(&release).unwrap();
    world.step();
    assert!(world.joint_state().drive_flags & drive_flags::SAFE_TORQUE_OFF != 0);
    world.release().unwrap();
    world.step();
    assert_eq!(world.joint_state().drive_flags & drive_flags::BRAKED, 0);
}

#[test]
fn at_power_on_the_gripper_is_empty_the_belt_stopped_and_nothing_touches_or_is_scanned() {
    let mut world = World::at_power_on(SimConfig::default(), object("watch_box.toml"));
    assert!(!world.holding());
    assert!(!world.belt_state().running());
    // Where the face would press the belt, nothing touches it: the gripper holds nothing.
    let q = pressing_top(&world, 1.25e-3, 0.0);
    world.set_state(at_rest(q));
    assert_eq!(world.contact().normal_force_n, 0.0);
    world.set_state(at_rest([0.0; 4]));
    let empty = world.capture(1).1.object_points;
    let held =
        World::new(SimConfig::default(), object("watch_box.toml")).capture(1).1.object_points;
    assert_eq!(empty, 0, "no point of the object in the empty gripper");
    assert!(held > 10_000, "{held} points of the held object");
}
