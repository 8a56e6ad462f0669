//! `sandcell model --views DIR`: the modeler on a folder of PCD/PLY views, for scans made
//! outside the cell. The folder holds the views and a manifest `views.toml`:
//!
//! ```toml
//! # Joint angles [x m, y m, θ1 rad, θ2 rad] of the robot when each view was captured; the
//! # points of each file are in the cell's world frame.
//! [[view]]
//! file = "view0.pcd"
//! q = [0.0, 0.0, 0.0, -3.0]
//! ```

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use sandcell_cell::CellGeometry;
use sandcell_pointcloud::{Cloud, pcd, ply};
use serde::Deserialize;

use crate::pipeline::{Model, ModelParams, View, build_model};

/// The manifest's file name.
pub const MANIFEST: &str = "views.toml";

/// A view folder could not be modeled.
#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    /// The manifest is missing or unreadable.
    #[error(
        "{path}: cannot read the manifest (a views.toml listing each view's file and joint angles)"
    )]
    Manifest {
        /// The manifest.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The manifest is not valid.
    #[error("{path}: {message}")]
    BadManifest {
        /// The manifest.
        path: PathBuf,
        /// The parser's message (with line and column) or the rule broken.
        message: String,
    },
    /// A view file could not be read.
    #[error(transparent)]
    Pcd(#[from] pcd::PcdError),
    /// A view file could not be read.
    #[error(transparent)]
    Ply(#[from] ply::PlyError),
    /// A view file has an unknown format.
    #[error("{0}: unknown cloud format; give .pcd or .ply files")]
    Format(PathBuf),
    /// Modeling failed.
    #[error(transparent)]
    Model(#[from] crate::pipeline::ModelError),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    view: Vec<ManifestView>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestView {
    file: PathBuf,
    q: [f64; 4],
}

/// Reads a cloud file by its extension.
pub fn read_cloud(path: &Path) -> Result<Cloud, OfflineError> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("pcd") => Ok(pcd::read_pcd(path)?),
        Some("ply") => Ok(ply::read_ply(path)?),
        _ => Err(OfflineError::Format(path.to_owned())),
    }
}

/// Reads the views of a folder.
pub fn read_views(dir: &Path) -> Result<Vec<View>, OfflineError> {
    let path = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&path)
        .map_err(|source| OfflineError::Manifest { path: path.clone(), source })?;
    let manifest: Manifest = toml::from_str(&text)
        .map_err(|e| OfflineError::BadManifest { path: path.clone(), message: e.to_string() })?;
    if manifest.view.is_empty() {
        return Err(OfflineError::BadManifest { path, message: "it lists no [[view]]".into() });
    }
    manifest
        .view
        .iter()
        .map(|v| Ok(View { cloud: read_cloud(&dir.join(&v.file))?, q: v.q }))
        .collect()
}

/// Models a folder of views.
pub fn model_folder(dir: &Path) -> Result<Model, OfflineError> {
    let views = read_views(dir)?;
    Ok(build_model(&views, &CellGeometry::default(), &ModelParams::default())?)
}

/// The model as a table for a person.
pub fn report(model: &Model) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "views:");
    for v in &model.views {
        let _ = writeln!(
            out,
            "  {:>2}: {:>7} points, {:>7} in the field limits, {:>7} kept, registration {:.3} mm RMS, correction {:.3} mm {:.3}°",
            v.view,
            v.raw,
            v.cropped,
            v.kept,
            v.rmse_m * 1e3,
            v.correction.translation.vector.norm() * 1e3,
            v.correction.rotation.angle().to_degrees()
        );
    }
    let sandable = model.faces.iter().filter(|f| f.sandable).count();
    let _ = writeln!(out, "faces: {} ({sandable} to sand), object frame:", model.faces.len());
    let _ = writeln!(
        out,
        "  face  normal                      offset mm  area cm²  vertices  points  fit µm"
    );
    for (i, f) in model.faces.iter().enumerate() {
        let _ = writeln!(
            out,
            "  {:>4}  [{:+.4} {:+.4} {:+.4}]  {:>9.3}  {:>8.2}  {:>8}  {:>6}  {:>6.1}{}",
            i,
            f.normal.x,
            f.normal.y,
            f.normal.z,
            f.offset * 1e3,
            f.area_m2 * 1e4,
            f.polygon.len(),
            f.point_count,
            f.fit_rms_m * 1e6,
            if f.sandable { "" } else { "  (held by the gripper)" }
        );
    }
    out
}
