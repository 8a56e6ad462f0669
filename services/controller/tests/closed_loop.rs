//! The control law in closed loop with the simulator's world (its dynamics unknown to the
//! controller), tick by tick in one process: free-motion tracking and sanding a face.

use std::path::Path;

use nalgebra::{Point3, Vector3, Vector4};
use sandcell_controller::kinematics::joint_forces;
use sandcell_controller::law::{AdaptiveImpedance, LawParams, Setpoint};
use sandcell_ipc::msg::{CommandMode, JointCommand};
use sandcell_planner::poses::{FaceTarget, sanding_pose};
use sandcell_planner::trajectory::time_scale;
use sandcell_sim::SimConfig;
use sandcell_sim::dynamics::State;
use sandcell_sim::object::Object;
use sandcell_sim::world::World;

const DT: f64 = 1e-3;

fn world(q: [f64; 4]) -> World {
    let object =
        Object::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../objects/watch_box.toml"))
            .unwrap();
    let mut world = World::new(SimConfig::default(), object);
    world.set_state(State { q: Vector4::from(q), qd: Vector4::zeros() });
    world.bias_sensor();
    world.release().expect("the emergency-stop chain is closed");
    world
}

/// One closed-loop tick: read the world, run the law, command, step. Returns the law's output.
fn tick(
    world: &mut World,
    law: &mut AdaptiveImpedance,
    setpoint: &Setpoint,
) -> sandcell_controller::law::Output {
    let state = world.joint_state();
    let wrench = world.wrench();
    let (q, qd) = (Vector4::from(state.q), Vector4::from(state.qd));
    let geometry = world.config().geometry.clone();
    let tau_e =
        joint_forces(&geometry, &q, &Vector3::from(wrench.force), &Vector3::from(wrench.torque));
    let out = law.step(&q, &qd, &tau_e, setpoint, DT);
    let effort = Vector4::from(geometry.limits.effort);
    let u = out.u.zip_map(&effort, |u, e| u.clamp(-e, e));
    assert!(u.iter().all(|v| v.is_finite()), "non-finite command {u:?}");
    world.apply_command(&JointCommand {
        tick: state.tick,
        tau: u.into(),
        mode: CommandMode::Torque.code(),
        ..Default::default()
    });
    world.step();
    out
}

#[test]
fn free_motion_tracks_an_lspb_trajectory_within_1_mm_and_half_a_degree() {
    let start = [0.1, 0.0, 0.0, 0.0];
    let goal = [0.35, 0.12, 0.9, -1.5];
    let mut world = world(start);
    let geometry = world.config().geometry.clone();
    let mut law = AdaptiveImpedance::new(&LawParams::default(), &geometry).unwrap();
    // The network starts from zero; what it learns on the first move stays.
    let first = follow(&mut world, &mut law, &[start, goal, start]);
    let after = follow(&mut world, &mut law, &[start, goal, start]);
    println!(
        "free motion: first move {:.3} mm / {:.3}°, once learned {:.3} mm / {:.3}°",
        first.0, first.1, after.0, after.1
    );
    assert!(after.0 < 1.0 && after.1 < 0.5, "{after:?}");
    assert!(first.0 < 2.0 && first.1 < 1.0, "even the first move: {first:?}");
}

/// Follows the joint trajectory through `vias` (free motion); the worst position errors
/// (mm on x, y; degrees on θ1, θ2).
fn follow(world: &mut World, law: &mut AdaptiveImpedance, vias: &[[f64; 4]]) -> (f64, f64) {
    let limits = world.config().geometry.limits.clone();
    let samples = time_scale(vias, &limits.velocity, &limits.acceleration, DT).unwrap();
    let (mut worst_mm, mut worst_deg) = (0.0f64, 0.0f64);
    for k in 0..samples.len() + 300 {
        let s = samples[k.min(samples.len() - 1)];
        let (x, xd, xdd) =
            law.map().motion(&Vector4::from(s.q), &Vector4::from(s.qd), &Vector4::from(s.qdd));
        let state = world.joint_state();
        let error = Vector4::from(state.q) - Vector4::from(s.q);
        worst_mm = worst_mm.max(error[0].abs().max(error[1].abs()) * 1e3);
        worst_deg = worst_deg.max(error[2].abs().max(error[3].abs()).to_degrees());
        tick(world, law, &Setpoint { x, xd, xdd, ..Setpoint::hold(x) });
    }
    (worst_mm, worst_deg)
}

/// Sands the top face for `seconds` after first contact: from the scan station to 10 mm short
/// of the belt (free motion, the network learning), the approach at 10 mm/s until first
/// contact, then the contact phase with the feed profile. Every tick of the contact phase.
fn sand_top_face(params: &LawParams, seconds: f64) -> Contact {
    let object =
        Object::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../objects/watch_box.toml"))
            .unwrap();
    let top = object.faces.iter().find(|f| f.name == "top").unwrap().clone();
    let geometry = SimConfig::default().geometry;
    let target = FaceTarget { name: top.name.clone(), normal: top.normal, centroid: top.centroid };
    let contact = sanding_pose(&geometry, &target, object.coat_m, 0.0).unwrap();
    let mut standoff = contact;
    standoff[0] -= 0.01;
    let station = [0.0, 0.0, 0.0, 0.0];
    let mut world = world(station);
    let mut law = AdaptiveImpedance::new(params, &geometry).unwrap();
    follow(&mut world, &mut law, &[station, standoff, station, standoff]);
    law.set_reference_point(Point3::from(top.centroid.coords + top.normal * object.coat_m));
    // Approach: towards 5 mm past the belt surface at 10 mm/s, until the force says contact.
    let mut beyond = contact;
    beyond[0] += 5e-3;
    let mut slow = geometry.limits.velocity;
    slow[0] = 0.01;
    let approach =
        time_scale(&[standoff, beyond], &slow, &geometry.limits.acceleration, DT).unwrap();
    let mut reached = None;
    for s in &approach {
        let (x, xd, xdd) =
            law.map().motion(&Vector4::from(s.q), &Vector4::from(s.qd), &Vector4::from(s.qdd));
        let out = tick(&mut world, &mut law, &Setpoint { x, xd, xdd, ..Setpoint::hold(x) });
        if out.force[0] < -CONTACT_N {
            reached = Some(out.x);
            break;
        }
    }
    let x_contact = reached.expect("the approach reaches the belt");
    law.reset_force_filter();
    let feed = [(0.0, 0.0), (15.0, 0.5e-3), (30.0, 1.0e-3), (40.0, 1.2e-3)];
    let feed_at = |t: f64| {
        let i = feed.iter().rposition(|p| p.0 <= t).unwrap_or(0);
        match feed.get(i + 1) {
            Some(&(t1, f1)) => feed[i].1 + (f1 - feed[i].1) * (t - feed[i].0) / (t1 - feed[i].0),
            None => feed[i].1,
        }
    };
    let mut run = Contact::default();
    for k in 0..(seconds / DT) as usize {
        let mut x = x_contact;
        x[0] += feed_at(k as f64 * DT);
        let setpoint = Setpoint {
            force: Vector4::new(-25.0, 0.0, 0.0, 0.0),
            force_axes: Vector4::new(1.0, 0.0, 0.0, 0.0),
            ..Setpoint::hold(x)
        };
        let out = tick(&mut world, &mut law, &setpoint);
        run.measured.push(out.force[0]);
        run.actual.push(-world.contact().normal_force_n);
        run.z_q.push(out.z_q);
    }
    run
}

/// What a sanding run recorded, tick by tick.
#[derive(Debug, Default)]
struct Contact {
    /// The force along the normal as measured (sensor noise included), N.
    measured: Vec<f64>,
    /// The back plate's force on the object, N (negative: pressing).
    actual: Vec<f64>,
    /// z_q.
    z_q: Vec<Vector4<f64>>,
}

impl Contact {
    /// The norm of z_q averaged over `window` ticks (the switching term makes z_q chatter
    /// around its mean at the tick rate), from tick `from` for `len` ticks, averaged.
    fn mean_z(&self, from: usize, len: usize) -> f64 {
        let window = 50;
        let means: Vec<f64> = (from..from + len - window)
            .step_by(window)
            .map(|k| (self.z_q[k..k + window].iter().sum::<Vector4<f64>>() / window as f64).norm())
            .collect();
        means.iter().sum::<f64>() / means.len() as f64
    }
}

/// Contact is detected when the force along the normal exceeds this, N.
const CONTACT_N: f64 = 2.0;

fn rms_error(forces: &[f64]) -> f64 {
    (forces.iter().map(|f| (f + 25.0).powi(2)).sum::<f64>() / forces.len() as f64).sqrt()
}

#[test]
fn sanding_the_top_face_holds_25_n_through_the_feed_profile() {
    let run = sand_top_face(&LawParams::default(), 45.0);
    let settle = 2000;
    let worst = run.actual[settle..].iter().map(|f| (f + 25.0).abs()).fold(0.0, f64::max);
    let peak = run.actual.iter().copied().fold(0.0, f64::min);
    let rms = rms_error(&run.measured[settle..]);
    let z_early = run.mean_z(0, 500);
    let z_late = run.mean_z(run.z_q.len() - 5000, 5000);
    println!(
        "sanding 45 s: peak {peak:.1} N at first contact; after 2 s worst |f + 25| {worst:.3} N, RMS of the measured error {rms:.3} N; mean ‖z_q‖ first 0.5 s {z_early:.2e}, last 5 s {z_late:.2e}"
    );
    assert!(worst < 1.0, "force error up to {worst} N after 2 s");
    assert!(rms < 0.5, "RMS {rms} N");
    // The network learns: ‖z_q‖ falls while the contact goes on (with conditional integration
    // the first half second no longer winds up, so it starts lower than it did without).
    assert!(z_late < 0.7 * z_early, "‖z_q‖ decays: {z_early} → {z_late}");
}

#[test]
fn without_adaptation_the_force_error_is_larger() {
    let adaptive = sand_top_face(&LawParams::default(), 10.0);
    let fixed = sand_top_face(&LawParams { adapt: false, ..LawParams::default() }, 10.0);
    let (with, without) = (rms_error(&adaptive.actual[2000..]), rms_error(&fixed.actual[2000..]));
    println!("RMS force error after 2 s: adaptive {with:.3} N, adaptation off {without:.3} N");
    assert!(without > 3.0 * with, "adaptive {with} N, without {without} N");
}
