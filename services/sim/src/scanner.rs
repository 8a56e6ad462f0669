//! The structured-light scanner: a pinhole camera at the scan station that ray-casts every pixel
//! against the object, the gripper's jaws, the holder plate and the floor (parry3d), with range
//! noise, flying pixels and overexposure from the remaining glossy coat (CELL.md §4).

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d::query::Ray;
use parry3d::shape::{Cuboid, Shape};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use sandcell_cell::{BoxBody, ScannerMount, gripper_boxes};
use sandcell_ipc::msg::Point;
use serde::{Deserialize, Serialize};

use crate::coat::Coat;
use crate::object::Object;

/// Camera resolution profiles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Profile {
    /// 640 × 480 (tests, default).
    Standard,
    /// 1920 × 1200 (benchmarks).
    Fine,
}

impl Profile {
    /// (width, height) in pixels.
    pub fn resolution(self) -> (usize, usize) {
        match self {
            Self::Standard => (640, 480),
            Self::Fine => (1920, 1200),
        }
    }
}

/// Optical and noise settings of the scanner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct ScannerParams {
    /// Resolution profile.
    pub profile: Profile,
    /// Range noise σ at 0.5 m, m (grows with range²).
    pub range_noise_m: f64,
    /// Fraction of flying pixels (outliers along the ray).
    pub outlier_fraction: f64,
    /// Largest offset of a flying pixel along its ray, m.
    pub outlier_max_offset_m: f64,
    /// Projector position relative to the camera, in W, m.
    pub projector_offset: [f64; 3],
    /// Largest angle between the mirrored projector ray and the camera ray for a specular
    /// highlight on a glossy face, rad.
    pub specular_angle_rad: f64,
    /// Chance that a point on a fully coated face is overexposed away from the highlight.
    pub glossy_overexposure: f64,
    /// Chance that a point on a matte surface is overexposed.
    pub matte_overexposure: f64,
    /// Farthest range measured, m.
    pub max_range_m: f64,
}

impl Default for ScannerParams {
    fn default() -> Self {
        Self {
            profile: Profile::Standard,
            range_noise_m: 0.05e-3,
            outlier_fraction: 0.005,
            outlier_max_offset_m: 0.05,
            projector_offset: [0.0, 0.08, 0.0],
            specular_angle_rad: 15f64.to_radians(),
            glossy_overexposure: 0.35,
            matte_overexposure: 0.003,
            max_range_m: 2.0,
        }
    }
}

/// What a capture produced besides its points.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CaptureStats {
    /// Points on the object.
    pub object_points: usize,
    /// Points on the gripper (jaws and holder plate).
    pub fixture_points: usize,
    /// Flying pixels.
    pub outliers: usize,
    /// Overexposed points.
    pub overexposed: usize,
}

/// What a pixel's ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Hit {
    /// The object's face (index into its faces).
    Object(usize),
    /// A gripper part (jaws, holder plate).
    Fixture,
    /// The floor plate.
    Floor,
}

/// The fixture and background, in their own frames.
struct Scene<'a> {
    object: &'a Object,
    /// The gripper holds the object (else the scanner sees the empty gripper).
    held: bool,
    coat: &'a Coat,
    world_from_object: Isometry3<f64>,
    fixtures: Vec<(Cuboid, Isometry3<f64>)>,
    floor: (Cuboid, Isometry3<f64>),
}

/// A box body placed in W: its parry3d cuboid and pose.
fn placed(body: &BoxBody, frame: &Isometry3<f64>) -> (Cuboid, Isometry3<f64>) {
    let h = body.half_extents;
    (
        Cuboid::new(parry3d::math::Vector::new(h[0] as f32, h[1] as f32, h[2] as f32)),
        frame * body.pose(),
    )
}

/// The gripper (holder plate and jaws, [`gripper_boxes`]) as cuboids in W.
fn fixture_boxes(
    object: &Object,
    world_from_object: &Isometry3<f64>,
) -> Vec<(Cuboid, Isometry3<f64>)> {
    gripper_boxes(&object.vertices).iter().map(|body| placed(body, world_from_object)).collect()
}

fn to_parry(v: &Vector3<f64>) -> parry3d::math::Vector {
    parry3d::math::Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

/// Distance along a world ray to a shape placed at `pose`, and the hit normal in W.
fn cast(
    shape: &dyn Shape,
    pose: &Isometry3<f64>,
    origin: &Point3<f64>,
    dir: &Vector3<f64>,
    max: f64,
) -> Option<(f64, Vector3<f64>)> {
    let local_origin = pose.inverse_transform_point(origin);
    let local_dir = pose.inverse_transform_vector(dir);
    let ray = Ray::new(to_parry(&local_origin.coords), to_parry(&local_dir));
    let hit = shape.cast_local_ray_and_get_normal(&ray, max as f32, true)?;
    let n = Vector3::new(hit.normal.x as f64, hit.normal.y as f64, hit.normal.z as f64);
    Some((hit.time_of_impact as f64, pose.rotation * n))
}

/// A scanner at its mount.
#[derive(Debug, Clone)]
pub struct Scanner {
    mount: ScannerMount,
    floor: BoxBody,
    params: ScannerParams,
}

impl Scanner {
    /// A scanner at `mount` with `params`, seeing the object in front of `floor`.
    pub fn new(mount: ScannerMount, floor: BoxBody, params: ScannerParams) -> Self {
        Self { mount, floor, params }
    }

    /// The settings.
    pub fn params(&self) -> &ScannerParams {
        &self.params
    }

    /// The optical centre in W.
    pub fn origin(&self) -> Point3<f64> {
        Point3::from(self.mount.position)
    }

    /// Captures one view of `object` (posed by `world_from_object`, coated by `coat`) in the
    /// gripper, or of the empty gripper unless `held`. The noise is drawn from `seed` and
    /// `capture`, row by row, so the result does not depend on how many threads render it.
    /// Points are in W.
    pub fn capture(
        &self,
        object: &Object,
        held: bool,
        coat: &Coat,
        world_from_object: &Isometry3<f64>,
        seed: u64,
        capture: u64,
    ) -> (Vec<Point>, CaptureStats) {
        let scene = Scene {
            object,
            held,
            coat,
            world_from_object: *world_from_object,
            fixtures: fixture_boxes(object, world_from_object),
            floor: placed(&self.floor, &Isometry3::identity()),
        };
        let (width, height) = self.params.profile.resolution();
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 8);
        let rows_per = height.div_ceil(threads);
        let parts: Vec<(Vec<Point>, CaptureStats)> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..threads)
                .map(|t| {
                    let scene = &scene;
                    scope.spawn(move || {
                        let mut points = Vec::new();
                        let mut stats = CaptureStats::default();
                        for row in t * rows_per..((t + 1) * rows_per).min(height) {
                            self.render_row(
                                scene,
                                row,
                                width,
                                height,
                                seed,
                                capture,
                                &mut points,
                                &mut stats,
                            );
                        }
                        (points, stats)
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap_or_default()).collect()
        });
        let mut points = Vec::with_capacity(parts.iter().map(|p| p.0.len()).sum());
        let mut stats = CaptureStats::default();
        for (part, s) in parts {
            points.extend(part);
            stats.object_points += s.object_points;
            stats.fixture_points += s.fixture_points;
            stats.outliers += s.outliers;
            stats.overexposed += s.overexposed;
        }
        (points, stats)
    }

    #[allow(clippy::too_many_arguments)]
    fn render_row(
        &self,
        scene: &Scene<'_>,
        row: usize,
        width: usize,
        height: usize,
        seed: u64,
        capture: u64,
        points: &mut Vec<Point>,
        stats: &mut CaptureStats,
    ) {
        let p = &self.params;
        let mut rng = ChaCha8Rng::seed_from_u64(
            seed ^ capture.wrapping_mul(0x9e37_79b9_7f4a_7c15)
                ^ (row as u64).wrapping_mul(0xd1b5_4a32_d192_ed03),
        );
        let unit = Normal::new(0.0, 1.0).unwrap_or_else(|_| unreachable!("σ = 1 is valid"));
        let origin = self.origin();
        let forward = (Vector3::from(self.mount.look_at) - origin.coords).normalize();
        let right = forward.cross(&Vector3::z()).normalize();
        let down = forward.cross(&right);
        let focal = (width as f64 / 2.0) / (self.mount.horizontal_fov_rad / 2.0).tan();
        let projector = origin + Vector3::from(p.projector_offset);
        let hull_pose = &scene.world_from_object;
        let y = (row as f64 + 0.5 - height as f64 / 2.0) / focal;
        for col in 0..width {
            let x = (col as f64 + 0.5 - width as f64 / 2.0) / focal;
            let dir = (forward + right * x + down * y).normalize();
            let mut best: Option<(f64, Vector3<f64>, Hit)> = None;
            let mut consider = |hit: Option<(f64, Vector3<f64>)>, kind: Hit| {
                if let Some((t, n)) = hit
                    && best.is_none_or(|b| t < b.0)
                {
                    best = Some((t, n, kind));
                }
            };
            let object_hit = if scene.held {
                cast(&scene.object.mesh, hull_pose, &origin, &dir, p.max_range_m)
            } else {
                None
            };
            if let Some((_, n)) = object_hit {
                let local_n = hull_pose.rotation.inverse() * n;
                consider(object_hit, Hit::Object(scene.object.face_by_normal(&local_n)));
            }
            for (shape, pose) in &scene.fixtures {
                consider(cast(shape, pose, &origin, &dir, p.max_range_m), Hit::Fixture);
            }
            consider(
                cast(&scene.floor.0, &scene.floor.1, &origin, &dir, p.max_range_m),
                Hit::Floor,
            );
            let Some((mut t, normal, kind)) = best else { continue };
            let cos_incidence = (-dir.dot(&normal)).max(1e-3);
            let mut intensity = (0.15 + 0.6 * cos_incidence) as f32;
            let mut saturated = rng.random_bool(p.matte_overexposure);
            if let Hit::Object(face) = kind {
                let hit_local = hull_pose.inverse_transform_point(&(origin + dir * t));
                let coat = scene.coat.thickness_at(face, &hit_local);
                // The coated surface lies `coat` above the substrate along the normal.
                t -= coat / cos_incidence;
                let glossy =
                    if scene.coat.initial_m > 0.0 { coat / scene.coat.initial_m } else { 0.0 };
                if coat > 0.02e-3 {
                    let point = origin + dir * t;
                    let incoming = (point - projector).normalize();
                    let mirrored = incoming - normal * (2.0 * incoming.dot(&normal));
                    let specular =
                        mirrored.dot(&-dir).clamp(-1.0, 1.0).acos() < p.specular_angle_rad;
                    saturated |= specular
                        || rng.random_bool((p.glossy_overexposure * glossy).clamp(0.0, 1.0));
                }
                intensity *= (1.0 - 0.3 * glossy) as f32;
                stats.object_points += 1;
            } else if kind == Hit::Fixture {
                stats.fixture_points += 1;
            }
            let sigma = p.range_noise_m * (t / 0.5).powi(2);
            t += sigma * unit.sample(&mut rng);
            if rng.random_bool(p.outlier_fraction) {
                let offset = rng.random_range(0.1..1.0) * p.outlier_max_offset_m;
                t += if rng.random_bool(0.5) { offset } else { -offset };
                stats.outliers += 1;
            }
            if saturated {
                intensity = 1.0;
                stats.overexposed += 1;
            } else {
                intensity = intensity.min(0.99);
            }
            let point = origin + dir * t;
            points.push(Point {
                x: point.x as f32,
                y: point.y as f32,
                z: point.z as f32,
                intensity,
            });
        }
    }
}
