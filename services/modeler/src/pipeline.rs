//! Views in, object model out.

use nalgebra::{Isometry3, Point3, Vector3};
use sandcell_cell::polytope::{self, HalfSpace};
use sandcell_cell::{CellGeometry, world_from_object};
use sandcell_pointcloud::Cloud;
use sandcell_pointcloud::filter::{CropBox, voxel_grid};
use sandcell_pointcloud::icp::{IcpMethod, IcpParams, Target, icp};
use sandcell_pointcloud::normals::estimate_normals;
use sandcell_pointcloud::sor::{SorError, SorParams, statistical_outlier_removal};

use crate::segment::{SegmentParams, segment_planes};

/// One scan view as the scanner delivered it.
#[derive(Debug, Clone)]
pub struct View {
    /// The points, world frame W, m.
    pub cloud: Cloud,
    /// Joint positions at capture [m, m, rad, rad].
    pub q: [f64; 4],
}

/// Modeling settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelParams {
    /// The field limits, object frame O: drops the fingers, the holder and the background.
    pub field_limits: CropBox,
    /// Statistical Outlier Removal per view.
    pub sor: SorParams,
    /// Registration of each view against the views before it.
    pub icp: IcpParams,
    /// Voxel edge of the merged cloud, m.
    pub voxel_m: f32,
    /// Neighbours for the normals.
    pub normal_k: usize,
    /// Plane segmentation.
    pub segment: SegmentParams,
    /// Fewest points a view must keep after filtering.
    pub min_view_points: usize,
}

impl Default for ModelParams {
    fn default() -> Self {
        Self {
            field_limits: CropBox { min: [-0.15, -0.15, 0.012], max: [0.15, 0.15, 0.20] },
            sor: SorParams::default(),
            icp: IcpParams {
                method: IcpMethod::PointToPlane,
                max_correspondence_m: 0.003,
                max_rmse_m: 0.3e-3,
                ..IcpParams::default()
            },
            voxel_m: 0.001,
            normal_k: 20,
            segment: SegmentParams::default(),
            min_view_points: 1000,
        }
    }
}

/// What happened to one view.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewReport {
    /// Index of the view.
    pub view: usize,
    /// Points delivered.
    pub raw: usize,
    /// Points inside the field limits.
    pub cropped: usize,
    /// Points kept by SOR.
    pub kept: usize,
    /// Correction ICP applied on top of the joint-angle pose (identity for the first view).
    pub correction: Isometry3<f64>,
    /// Registration RMSE, m (0 for the first view).
    pub rmse_m: f64,
}

/// One face of the object model, object frame O.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFace {
    /// Outward unit normal.
    pub normal: Vector3<f64>,
    /// `normal · p = offset`, m.
    pub offset: f64,
    /// Boundary polygon, counter-clockwise seen from outside.
    pub polygon: Vec<Point3<f64>>,
    /// Area, m².
    pub area_m2: f64,
    /// Centroid of the polygon.
    pub centroid: Point3<f64>,
    /// Points the plane was fitted to (0 for the grasp plane).
    pub point_count: usize,
    /// RMS distance of those points from the plane, m.
    pub fit_rms_m: f64,
    /// False for the grasp plane (the face the gripper holds).
    pub sandable: bool,
}

/// The object model.
#[derive(Debug, Clone)]
pub struct Model {
    /// Faces; the held face (the grasp plane) last.
    pub faces: Vec<ModelFace>,
    /// The merged, down-sampled cloud, object frame.
    pub merged: Cloud,
    /// Per-view reports.
    pub views: Vec<ViewReport>,
}

/// Why a model could not be built; each names the view or the step and what to check.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelError {
    /// No views.
    #[error("no views to model: capture the scan set first")]
    NoViews,
    /// A view has no points inside the field limits.
    #[error(
        "view {view} has 0 of its {raw} points inside the field limits {min:?}..{max:?} (object \
         frame): check the crop box in the cell config and the joint angles of the view"
    )]
    NothingInFieldLimits {
        /// The view.
        view: usize,
        /// Points delivered.
        raw: usize,
        /// Crop box lower corner.
        min: [f32; 3],
        /// Crop box upper corner.
        max: [f32; 3],
    },
    /// Too few points survived filtering.
    #[error(
        "view {view} keeps {kept} points after filtering, at least {needed} are needed: check the scanner and the field limits"
    )]
    TooFewPoints {
        /// The view.
        view: usize,
        /// Points kept.
        kept: usize,
        /// Points needed.
        needed: usize,
    },
    /// Outlier removal could not run.
    #[error("view {view}: {source}")]
    Sor {
        /// The view.
        view: usize,
        /// Why.
        source: SorError,
    },
    /// Registration failed.
    #[error(
        "view {view} does not register against the views before it (RMSE {rmse_mm:.3} mm, \
         overlap {overlap:.0} %): check its joint angles and that the object did not move in the gripper"
    )]
    NotRegistered {
        /// The view.
        view: usize,
        /// Final RMSE, mm.
        rmse_mm: f64,
        /// Overlap, %.
        overlap: f64,
    },
    /// Too few faces for a solid.
    #[error(
        "the merged cloud gives {found} faces, a solid needs at least 4: check the scan coverage"
    )]
    TooFewFaces {
        /// Faces found.
        found: usize,
    },
}

fn to_f32(p: &Point3<f64>) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

/// Builds the object model from the views of one scan set.
pub fn build_model(
    views: &[View],
    geometry: &CellGeometry,
    params: &ModelParams,
) -> Result<Model, ModelError> {
    if views.is_empty() {
        return Err(ModelError::NoViews);
    }
    let mut merged = Cloud::default();
    let mut reports = Vec::with_capacity(views.len());
    for (index, view) in views.iter().enumerate() {
        // Into the object frame by the joint angles.
        let object_from_world = world_from_object(geometry, &view.q).inverse();
        let mut local = Cloud::with_capacity(view.cloud.len());
        for (p, &i) in view.cloud.points.iter().zip(&view.cloud.intensity) {
            let q =
                object_from_world * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            local.push(to_f32(&q), i);
        }
        let inside = params.field_limits.inside(&local);
        if inside.is_empty() {
            return Err(ModelError::NothingInFieldLimits {
                view: index,
                raw: view.cloud.len(),
                min: params.field_limits.min,
                max: params.field_limits.max,
            });
        }
        let cropped = local.select(&inside);
        let kept_indices =
            statistical_outlier_removal(&cropped, &params.sor).map_err(|source| match source {
                SorError::TooFewPoints { finite, .. } => ModelError::TooFewPoints {
                    view: index,
                    kept: finite,
                    needed: params.min_view_points,
                },
                source => ModelError::Sor { view: index, source },
            })?;
        let kept = cropped.select(&kept_indices);
        if kept.len() < params.min_view_points {
            return Err(ModelError::TooFewPoints {
                view: index,
                kept: kept.len(),
                needed: params.min_view_points,
            });
        }
        let (correction, rmse_m, registered) = if merged.is_empty() {
            (Isometry3::identity(), 0.0, kept)
        } else {
            let target_cloud = voxel_grid(&merged, params.voxel_m);
            let normals = estimate_normals(&target_cloud.points, params.normal_k, [0.0, 0.0, 1.0]);
            let target = Target::new(target_cloud.points, normals).map_err(|_| {
                ModelError::TooFewPoints { view: index, kept: 0, needed: params.min_view_points }
            })?;
            let source = voxel_grid(&kept, params.voxel_m);
            let result =
                icp(&source.points, &target, Isometry3::identity(), &params.icp).map_err(|_| {
                    ModelError::TooFewPoints {
                        view: index,
                        kept: source.len(),
                        needed: params.min_view_points,
                    }
                })?;
            if !result.converged {
                return Err(ModelError::NotRegistered {
                    view: index,
                    rmse_mm: result.rmse_m * 1e3,
                    overlap: result.overlap * 100.0,
                });
            }
            let mut moved = Cloud::with_capacity(kept.len());
            for (p, &i) in kept.points.iter().zip(&kept.intensity) {
                let q = result.transform
                    * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                moved.push(to_f32(&q), i);
            }
            (result.transform, result.rmse_m, moved)
        };
        reports.push(ViewReport {
            view: index,
            raw: view.cloud.len(),
            cropped: cropped.len(),
            kept: registered.len(),
            correction,
            rmse_m,
        });
        merged.points.extend(registered.points);
        merged.intensity.extend(registered.intensity);
    }
    let merged = voxel_grid(&merged, params.voxel_m);
    // Normals point away from the object's centroid: outward for a convex object.
    let centre = merged.points.iter().fold([0.0f64; 3], |mut acc, p| {
        for (a, &c) in acc.iter_mut().zip(p) {
            *a += f64::from(c);
        }
        acc
    });
    let n = merged.len().max(1) as f64;
    let centre = [(centre[0] / n) as f32, (centre[1] / n) as f32, (centre[2] / n) as f32];
    let mut normals = estimate_normals(&merged.points, params.normal_k, centre);
    for normal in &mut normals {
        *normal = normal.map(|c| -c);
    }
    let planes = segment_planes(&merged.points, &normals, &params.segment);
    // The model: the polytope of the fitted planes and the grasp plane (the object's bottom on
    // the gripper, z = 0 in the object frame).
    let mut half_spaces: Vec<HalfSpace> =
        planes.iter().map(|p| HalfSpace { normal: p.normal, offset: p.offset }).collect();
    half_spaces.push(HalfSpace { normal: -Vector3::z(), offset: 0.0 });
    let vertices = polytope::vertices(&half_spaces);
    let faces: Vec<ModelFace> = polytope::faces(&half_spaces, &vertices)
        .into_iter()
        .map(|face| {
            let fitted = planes.get(face.plane);
            ModelFace {
                normal: half_spaces[face.plane].normal,
                offset: half_spaces[face.plane].offset,
                polygon: face.polygon,
                area_m2: face.area_m2,
                centroid: face.centroid,
                point_count: fitted.map_or(0, |p| p.inliers.len()),
                fit_rms_m: fitted.map_or(0.0, |p| p.rms_m),
                sandable: fitted.is_some(),
            }
        })
        .collect();
    if faces.len() < 4 {
        return Err(ModelError::TooFewFaces { found: faces.len() });
    }
    Ok(Model { faces, merged, views: reports })
}
