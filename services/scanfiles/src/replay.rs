//! Which file answers which capture, without IPC.
//!
//! Model captures take the folder's model views in manifest order: view `i` of the scan set is
//! the `i`-th model view, and the set must have as many views as the folder. Inspection
//! captures of a face take that face's inspect views in manifest order (before, after, the
//! re-sand's before and after, …). A new scan set (the next object) starts both again.

use std::path::{Path, PathBuf};

use sandcell_ipc::msg::{CloudPurpose, MAX_CLOUD_POINTS, Point, ScannerRequest};
use sandcell_pointcloud::scanset::{Manifest, Purpose, ScanSetError, read_cloud};

/// One view of the folder, loaded.
#[derive(Debug, Clone)]
pub struct LoadedView {
    /// The file.
    pub file: PathBuf,
    /// Joint positions at capture.
    pub q: [f64; 4],
    /// What it was captured for.
    pub purpose: Purpose,
    /// The face inspected.
    pub face: Option<u32>,
    /// The scanner's optical centre, m.
    pub scanner_origin: [f64; 3],
    /// The points.
    pub points: Vec<Point>,
}

/// A scan folder loaded into memory (every file read and checked at start, so a bad file is
/// named before the cell relies on it).
#[derive(Debug)]
pub struct Replayer {
    dir: PathBuf,
    views: Vec<LoadedView>,
    scan_set: Option<u64>,
    /// Inspection captures answered per face in the current scan set.
    inspections_taken: std::collections::BTreeMap<u32, usize>,
}

impl Replayer {
    /// Loads `dir`; `default_origin` is the scanner's position where the manifest gives none.
    pub fn load(dir: &Path, default_origin: [f64; 3]) -> Result<Self, ScanSetError> {
        let manifest = Manifest::read(dir)?;
        let views = manifest
            .view
            .iter()
            .map(|v| {
                let cloud = read_cloud(&dir.join(&v.file))?;
                if cloud.len() > MAX_CLOUD_POINTS {
                    return Err(ScanSetError::TooLarge {
                        path: dir.join(&v.file),
                        points: cloud.len(),
                        capacity: MAX_CLOUD_POINTS,
                    });
                }
                let points = cloud
                    .points
                    .iter()
                    .zip(&cloud.intensity)
                    .map(|(p, &intensity)| Point { x: p[0], y: p[1], z: p[2], intensity })
                    .collect();
                Ok(LoadedView {
                    file: dir.join(&v.file),
                    q: v.q,
                    purpose: v.purpose,
                    face: v.face,
                    scanner_origin: v.scanner_origin.unwrap_or(default_origin),
                    points,
                })
            })
            .collect::<Result<Vec<_>, ScanSetError>>()?;
        Ok(Self {
            dir: dir.to_owned(),
            views,
            scan_set: None,
            inspections_taken: Default::default(),
        })
    }

    /// The views.
    pub fn views(&self) -> &[LoadedView] {
        &self.views
    }

    /// The view that answers a capture request, or why none does.
    pub fn answer(&mut self, request: &ScannerRequest) -> Result<&LoadedView, String> {
        let purpose = request.capture_purpose()?;
        if self.scan_set != Some(request.scan_set_id) {
            self.scan_set = Some(request.scan_set_id);
            self.inspections_taken.clear();
        }
        let dir = self.dir.display();
        match purpose {
            CloudPurpose::Inspect => {
                let face = request.face_id as u32;
                let taken = self.inspections_taken.entry(face).or_default();
                let of_face: Vec<usize> = (0..self.views.len())
                    .filter(|&i| {
                        self.views[i].purpose == Purpose::Inspect
                            && self.views[i].face == Some(face)
                    })
                    .collect();
                let Some(&index) = of_face.get(*taken) else {
                    return Err(format!(
                        "{dir} holds {} inspection scan(s) of face {face}; this is capture {} of \
                         it in scan set {}: record the folder from a run that inspected it as \
                         often",
                        of_face.len(),
                        *taken + 1,
                        request.scan_set_id
                    ));
                };
                *taken += 1;
                Ok(&self.views[index])
            }
            _ => {
                let model: Vec<usize> = (0..self.views.len())
                    .filter(|&i| self.views[i].purpose == Purpose::Model)
                    .collect();
                if model.len() != request.view_count as usize {
                    return Err(format!(
                        "{dir} holds {} model view(s), the scan set asks for {}: the cell must \
                         scan as many views as the folder was recorded with",
                        model.len(),
                        request.view_count
                    ));
                }
                Ok(&self.views[model[request.view_index as usize]])
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sandcell_pointcloud::scanset::ScanView;
    use sandcell_pointcloud::{Cloud, pcd};

    fn capture(set: u64, view: u32, count: u32, face: i32) -> ScannerRequest {
        ScannerRequest {
            request_id: 1,
            scan_set_id: set,
            purpose: if face < 0 { CloudPurpose::Model } else { CloudPurpose::Inspect }.code(),
            view_index: view,
            view_count: count,
            face_id: face,
            ..ScannerRequest::default()
        }
    }

    #[test]
    fn captures_take_the_model_views_by_index_and_each_faces_scans_in_order() {
        let dir = std::env::temp_dir().join(format!("sandcell-replay-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut manifest = Manifest::default();
        let mut add = |name: &str, purpose, face, x: f32| {
            let mut cloud = Cloud::default();
            cloud.push([x, 0.0, 0.0], 0.5);
            pcd::write_pcd(&dir.join(name), &cloud, pcd::Encoding::Binary).unwrap();
            manifest.view.push(ScanView {
                file: name.into(),
                q: [0.0; 4],
                purpose,
                face,
                scanner_origin: None,
            });
        };
        add("m0.pcd", Purpose::Model, None, 0.0);
        add("f2a.pcd", Purpose::Inspect, Some(2), 2.0);
        add("m1.pcd", Purpose::Model, None, 1.0);
        add("f2b.pcd", Purpose::Inspect, Some(2), 2.5);
        manifest.write(&dir).unwrap();
        let mut replay = Replayer::load(&dir, [-0.5, 0.0, 0.3]).unwrap();
        let x = |r: Result<&LoadedView, String>| r.unwrap().points[0].x;
        assert_eq!(x(replay.answer(&capture(1, 1, 2, -1))), 1.0);
        assert_eq!(x(replay.answer(&capture(1, 0, 2, -1))), 0.0);
        assert_eq!(x(replay.answer(&capture(1, 0, 1, 2))), 2.0);
        assert_eq!(x(replay.answer(&capture(1, 0, 1, 2))), 2.5);
        let error = replay.answer(&capture(1, 0, 1, 2)).unwrap_err();
        assert!(error.contains("2 inspection scan(s) of face 2; this is capture 3"), "{error}");
        assert!(replay.answer(&capture(1, 0, 1, 4)).unwrap_err().contains("0 inspection"));
        let error = replay.answer(&capture(1, 0, 9, -1)).unwrap_err();
        assert!(error.contains("2 model view(s), the scan set asks for 9"), "{error}");
        // The next object's scan set starts again.
        assert_eq!(x(replay.answer(&capture(2, 0, 1, 2))), 2.0);
        assert_eq!(replay.views()[0].scanner_origin, [-0.5, 0.0, 0.3]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
