//! A folder of scans: PCD/PLY files and a manifest `views.toml` that says, for each file, the
//! robot's joint angles when it was captured and what it was captured for. The cell writes such
//! folders (`sandcell scans record`), replays them as its scanner (`sandcell service
//! scanner-files`) and models them offline (`sandcell model --views`).
//!
//! ```toml
//! # Joint angles [x m, y m, θ1 rad, θ2 rad] at capture; the points are in the world frame.
//! [[view]]
//! file = "view0.pcd"
//! q = [0.0, 0.0, 0.0, -3.0]
//!
//! [[view]]
//! file = "face3-before.pcd"
//! q = [0.0, 0.0, 0.3, 1.2]
//! purpose = "inspect"   # default "model"
//! face = 3              # the face inspected (inspect views only)
//! scanner-origin = [-0.5, 0.0, 0.25]   # optional: the scanner's optical centre in W, m
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{Cloud, pcd, ply};

/// The manifest's file name.
pub const MANIFEST: &str = "views.toml";

/// What a view was captured for.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Purpose {
    /// A view of the scan set the object model is built from.
    #[default]
    Model,
    /// A view of one face for its inspection (before or after sanding, in capture order).
    Inspect,
}

/// The manifest of a scan folder.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// The views in capture order.
    #[serde(default)]
    pub view: Vec<ScanView>,
}

/// One view of the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ScanView {
    /// The cloud file, relative to the folder (`.pcd` or `.ply`).
    pub file: PathBuf,
    /// Joint positions at capture.
    pub q: [f64; 4],
    /// What it was captured for.
    #[serde(default)]
    pub purpose: Purpose,
    /// The face inspected (inspect views only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub face: Option<u32>,
    /// The scanner's optical centre in W, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scanner_origin: Option<[f64; 3]>,
}

/// A scan folder could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ScanSetError {
    /// The manifest could not be read or written.
    #[error(
        "{path}: cannot use the manifest (a views.toml listing each view's file and joint angles): {source}"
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
    /// A view file could not be read or written.
    #[error(transparent)]
    Pcd(#[from] pcd::PcdError),
    /// A view file could not be read or written.
    #[error(transparent)]
    Ply(#[from] ply::PlyError),
    /// A view file has an unknown format.
    #[error("{0}: unknown cloud format; give .pcd or .ply files")]
    Format(PathBuf),
    /// A view has more points than a cloud sample can carry.
    #[error(
        "{path}: {points} points, above the {capacity} a cloud sample carries; downsample the \
         scan (for example with a voxel grid) or split it"
    )]
    TooLarge {
        /// The view file.
        path: PathBuf,
        /// Its points.
        points: usize,
        /// The most a cloud sample carries.
        capacity: usize,
    },
}

impl Manifest {
    /// Reads and checks `dir/views.toml`.
    pub fn read(dir: &Path) -> Result<Manifest, ScanSetError> {
        let path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path)
            .map_err(|source| ScanSetError::Manifest { path: path.clone(), source })?;
        let manifest: Manifest = toml::from_str(&text).map_err(|e| ScanSetError::BadManifest {
            path: path.clone(),
            message: e.to_string(),
        })?;
        manifest.check().map_err(|message| ScanSetError::BadManifest { path, message })?;
        Ok(manifest)
    }

    /// Writes `dir/views.toml` (through a temporary file, so a reader never sees half of it).
    pub fn write(&self, dir: &Path) -> Result<(), ScanSetError> {
        let path = dir.join(MANIFEST);
        let text = toml::to_string(self).map_err(|e| ScanSetError::BadManifest {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let partial = dir.join(format!(".{MANIFEST}.partial"));
        let io = |source| ScanSetError::Manifest { path: path.clone(), source };
        std::fs::write(&partial, text).map_err(io)?;
        std::fs::rename(&partial, &path).map_err(io)
    }

    /// The rules a manifest keeps.
    fn check(&self) -> Result<(), String> {
        if self.view.is_empty() {
            return Err("it lists no [[view]]".into());
        }
        for (i, view) in self.view.iter().enumerate() {
            let name = format!("view {} ({})", i + 1, view.file.display());
            if view.q.iter().any(|v| !v.is_finite()) {
                return Err(format!("{name}: q must be four finite joint positions"));
            }
            match (view.purpose, view.face) {
                (Purpose::Inspect, None) => {
                    return Err(format!(
                        "{name}: an inspect view needs the face it shows (face = N)"
                    ));
                }
                (Purpose::Model, Some(_)) => {
                    return Err(format!(
                        "{name}: face is for inspect views; set purpose = \"inspect\" or drop it"
                    ));
                }
                _ => {}
            }
            if view.file.is_absolute() || view.file.components().any(|c| c.as_os_str() == "..") {
                return Err(format!("{name}: file must be inside the folder (a relative path)"));
            }
        }
        Ok(())
    }

    /// The model views, in order.
    pub fn model_views(&self) -> impl Iterator<Item = &ScanView> {
        self.view.iter().filter(|v| v.purpose == Purpose::Model)
    }
}

/// Reads a cloud file by its extension.
pub fn read_cloud(path: &Path) -> Result<Cloud, ScanSetError> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("pcd") => Ok(pcd::read_pcd(path)?),
        Some("ply") => Ok(ply::read_ply(path)?),
        _ => Err(ScanSetError::Format(path.to_owned())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn folder(tag: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("sandcell-scanset-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_manifest_round_trips_and_its_rules_are_named() {
        let dir = folder("rules");
        let manifest = Manifest {
            view: vec![
                ScanView {
                    file: "a.pcd".into(),
                    q: [0.0, 0.0, 0.1, -3.0],
                    purpose: Purpose::Model,
                    face: None,
                    scanner_origin: Some([-0.5, 0.0, 0.25]),
                },
                ScanView {
                    file: "b.pcd".into(),
                    q: [0.0; 4],
                    purpose: Purpose::Inspect,
                    face: Some(3),
                    scanner_origin: None,
                },
            ],
        };
        manifest.write(&dir).unwrap();
        assert_eq!(Manifest::read(&dir).unwrap(), manifest);
        for (text, expected) in [
            ("", "no [[view]]"),
            ("[[view]]\nfile = \"a.pcd\"\nq = [0.0, 0.0, 0.0]\n", "q"),
            (
                "[[view]]\nfile = \"a.pcd\"\nq = [0.0, 0.0, 0.0, 0.0]\npurpose = \"inspect\"\n",
                "face",
            ),
            ("[[view]]\nfile = \"a.pcd\"\nq = [0.0, 0.0, 0.0, 0.0]\nface = 2\n", "inspect views"),
            ("[[view]]\nfile = \"../a.pcd\"\nq = [0.0, 0.0, 0.0, 0.0]\n", "inside the folder"),
            ("[[view]]\nfile = \"a.pcd\"\nq = [0.0, 0.0, 0.0, 0.0]\nangle = 1\n", "angle"),
            ("[[view]]\nfile = \"a.pcd\"\nq = [0.0, 0.0, 0.0, 0.0]\npurpose = \"x\"\n", "purpose"),
        ] {
            std::fs::write(dir.join(MANIFEST), text).unwrap();
            let error = Manifest::read(&dir).unwrap_err().to_string();
            assert!(error.contains("views.toml") && error.contains(expected), "{text:?}: {error}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
        let error = Manifest::read(&dir).unwrap_err().to_string();
        assert!(error.contains("views.toml"), "{error}");
    }
}
