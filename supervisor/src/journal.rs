//! The journal: an append-only record of the batch, one JSON object per line, each line
//! written and `fsync`ed before the job goes on.
//!
//! A supervisor that starts with an unfinished batch in its journal resumes it: objects done
//! are not touched again, faces done (passed or marked for rework) are not sanded again, and a
//! face's attempts are those it was judged on (an attempt cut short before its inspection is
//! done again, not counted twice). A line cut short by a crash can only be the last one; it is
//! ignored with a warning. Any other unreadable line is an error that names it.
//!
//! One process writes the journal: each that opens it records itself ([`Record::Opened`]), and
//! a journal whose last writer still runs is not opened by another.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use sandcell_ipc::msg::ObjectModel;

use crate::config::CellDigest;
use crate::procfs::ProcessId;
use crate::wall::now_unix_s;

/// One record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "record", rename_all = "snake_case")]
pub enum Record {
    /// A process opened the journal to write it (not part of any batch).
    Opened {
        /// The writer.
        writer: ProcessId,
        /// Wall time, s since the Unix epoch.
        unix_s: f64,
    },
    /// A batch begins.
    BatchStarted {
        /// Objects in the batch.
        objects: u32,
        /// The cell config.
        config: String,
        /// Wall time, s since the Unix epoch.
        unix_s: f64,
        /// The cell it was begun in: a resume in a changed cell is refused (absent in journals
        /// of older builds).
        #[serde(default)]
        digest: Option<CellDigest>,
    },
    /// The supervisor (re)started work on an unfinished batch.
    Resumed {
        /// The object it goes on with.
        object: u32,
        /// Wall time, s since the Unix epoch.
        unix_s: f64,
    },
    /// Work on an object begins (again, after a resume).
    ObjectStarted {
        /// The object, 0-based.
        object: u32,
    },
    /// An object was modeled and planned.
    Planned {
        /// The object.
        object: u32,
        /// The model.
        model_id: u64,
        /// The faces still to sand, in the planned order.
        order: Vec<u32>,
    },
    /// The operator took the part in the gripper as a new one (it was not the part being
    /// sanded): the object's faces done before do not count for it.
    NewPart {
        /// The object.
        object: u32,
    },
    /// A face of an object the cell cannot present to the belt: it is not sanded.
    Unreachable {
        /// The object.
        object: u32,
        /// The face.
        face: u32,
        /// Where it points, e.g. `overhang, 0° / 15° down`.
        direction: String,
        /// Why the planner cannot reach it, e.g. `θ1 would need −0.26 rad, limit −0.17`.
        reason: String,
        /// Where the face is on the object (absent in journals of older builds).
        #[serde(default)]
        geometry: Option<FaceGeometry>,
    },
    /// A face was sanded once.
    Sanded {
        /// The object.
        object: u32,
        /// The face.
        face: u32,
        /// The attempt, 1-based.
        attempt: u32,
        /// Mean contact force, N.
        force_mean_n: f64,
        /// Its standard deviation, N.
        force_std_n: f64,
        /// RMS of f − f_d, N.
        force_rms_error_n: f64,
        /// Cell time of the contact phase, s.
        duration_s: f64,
    },
    /// A face was judged.
    Inspected {
        /// The object.
        object: u32,
        /// The face.
        face: u32,
        /// The attempt.
        attempt: u32,
        /// It passed.
        passed: bool,
        /// Surface displacement along the normal, mm (negative: inwards).
        displacement_mm: f64,
        /// Overexposed fraction after sanding.
        overexposed_fraction: f64,
        /// Why it failed; empty if it passed.
        reasons: String,
        /// Where the face is on the object, from the model it was sanded on (absent in journals
        /// of older builds).
        #[serde(default)]
        geometry: Option<FaceGeometry>,
    },
    /// A face is done: passed, or failed on its last attempt (rework).
    FaceDone {
        /// The object.
        object: u32,
        /// The face.
        face: u32,
        /// Attempts used.
        attempts: u32,
        /// It passed.
        passed: bool,
        /// Where the face is on the object, from the model it was sanded on (absent in journals
        /// of older builds): a re-scan may number the faces otherwise.
        #[serde(default)]
        geometry: Option<FaceGeometry>,
    },
    /// A service failed and the job recovered (or faulted).
    Incident {
        /// The job state.
        state: String,
        /// The service.
        service: String,
        /// What happened and what the job did.
        what: String,
    },
    /// Every face of an object is done.
    ObjectDone {
        /// The object.
        object: u32,
        /// Cell time spent on it, s.
        cell_s: f64,
        /// Wall time spent on it, s.
        wall_s: f64,
    },
    /// The batch ended.
    BatchEnded {
        /// `done`, `aborted` or `fault`.
        how: String,
        /// Why, for aborted and fault.
        reason: String,
    },
}

/// A face's plane and extent in the object frame, as a model gave it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FaceGeometry {
    /// Outward unit normal.
    pub normal: [f64; 3],
    /// Plane offset d of n·p = d, m.
    pub offset_m: f64,
    /// Centroid, m.
    pub centroid: [f64; 3],
    /// Area, m².
    pub area_m2: f64,
}

impl FaceGeometry {
    /// The geometry of a model's face.
    pub fn of(face: &sandcell_ipc::msg::Face) -> Self {
        Self {
            normal: face.normal,
            offset_m: face.offset_m,
            centroid: face.centroid,
            area_m2: face.area_m2,
        }
    }

    /// The geometry of a face of the model if every number of it is finite (a JSON journal
    /// cannot hold another, and such a face could be found nowhere).
    pub fn finite(face: &sandcell_ipc::msg::Face) -> Option<Self> {
        let geometry = Self::of(face);
        let numbers = geometry.normal.iter().chain(&geometry.centroid);
        let finite = numbers.chain([&geometry.offset_m, &geometry.area_m2]).all(|v| v.is_finite());
        finite.then_some(geometry)
    }
}

/// Which records [`Progress::placed`] picks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Placed {
    Done,
    Unreachable,
    Judged,
}

/// The faces of a journal found in a model.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DoneFaces {
    /// The model's ids of the faces found.
    pub found: BTreeSet<u32>,
    /// How many done faces the journal holds.
    pub journalled: usize,
}

/// How far a face of a new scan may lie from a journalled face and still be the same face of
/// the same part. On a convex part a plane holds one face, so the plane decides: the normals
/// within 3°, the offsets within 1 mm + 3 × the new model's registration RMS (sanding moves a
/// face inwards by tenths of a millimetre). The centroid (within 20 mm + 3 × RMS) and the area
/// (within 50 %) only rule out a plane that another part happens to share, since how much of a
/// face a scan sees changes both.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceTolerance {
    /// Along the normal, m.
    pub offset_m: f64,
    /// Between the normals, rad.
    pub angle_rad: f64,
    /// Between the centroids, m.
    pub centroid_m: f64,
    /// Of the larger area.
    pub area_fraction: f64,
}

impl FaceTolerance {
    /// The tolerances for a model registered with `registration_rms_m`.
    pub fn for_registration(registration_rms_m: f64) -> Self {
        let slack = 3.0 * registration_rms_m.max(0.0);
        Self {
            offset_m: 0.001 + slack,
            angle_rad: 3f64.to_radians(),
            centroid_m: 0.020 + slack,
            area_fraction: 0.5,
        }
    }
}

impl FaceGeometry {
    /// How far `other` is from this face, in tolerances (the largest of the four ratios); `None`
    /// beyond any of them.
    pub fn distance(&self, other: &FaceGeometry, tol: &FaceTolerance) -> Option<f64> {
        let dot: f64 = (0..3).map(|i| self.normal[i] * other.normal[i]).sum();
        let angle = dot.clamp(-1.0, 1.0).acos();
        let offset = (self.offset_m - other.offset_m).abs();
        let centroid =
            (0..3).map(|i| (self.centroid[i] - other.centroid[i]).powi(2)).sum::<f64>().sqrt();
        let larger = self.area_m2.max(other.area_m2);
        let area = if larger > 0.0 { (self.area_m2 - other.area_m2).abs() / larger } else { 0.0 };
        let ratios = [
            angle / tol.angle_rad,
            offset / tol.offset_m,
            centroid / tol.centroid_m,
            area / tol.area_fraction,
        ];
        // A non-finite ratio (a degenerate face) matches nothing: NaN passes no comparison.
        if !ratios.iter().all(|r| *r <= 1.0) {
            return None;
        }
        Some(ratios.into_iter().fold(0.0, f64::max))
    }
}

/// Each journalled face (by its index in `journalled`) found in `model`: one model face for one
/// journalled face, the closest pairs first; a face without geometry by its id.
fn match_faces(
    journalled: &[(u32, Option<FaceGeometry>)],
    model: &ObjectModel,
) -> BTreeMap<usize, u32> {
    let tol = FaceTolerance::for_registration(model.registration_rms_m);
    let mut pairs = Vec::new();
    for (i, (id, geometry)) in journalled.iter().enumerate() {
        match geometry {
            Some(g) => {
                for face in model.faces() {
                    if let Some(d) = g.distance(&FaceGeometry::of(face), &tol) {
                        pairs.push((d, i, face.face_id));
                    }
                }
            }
            None if model.face(*id).is_some() => pairs.push((0.0, i, *id)),
            None => {}
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut found = BTreeMap::new();
    let mut taken = BTreeSet::new();
    for (_, i, face) in pairs {
        if !found.contains_key(&i) && taken.insert(face) {
            found.insert(i, face);
        }
    }
    found
}

/// What the journal says of the current batch.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Progress {
    /// The batch's records, oldest first (empty: no batch yet, or the last one ended).
    pub records: Vec<Record>,
}

impl Progress {
    /// True if a batch was begun and has not ended.
    pub fn unfinished(&self) -> bool {
        matches!(self.records.first(), Some(Record::BatchStarted { .. }))
            && !matches!(self.records.last(), Some(Record::BatchEnded { .. }))
    }

    /// The cell the batch was begun in, if its journal says.
    pub fn digest(&self) -> Option<&CellDigest> {
        match self.records.first() {
            Some(Record::BatchStarted { digest, .. }) => digest.as_ref(),
            _ => None,
        }
    }

    /// Objects done.
    pub fn objects_done(&self) -> BTreeSet<u32> {
        self.records
            .iter()
            .filter_map(|r| match r {
                Record::ObjectDone { object, .. } => Some(*object),
                _ => None,
            })
            .collect()
    }

    /// The records since `object`'s part was last taken as a new one (all, if never).
    fn part(&self, object: u32) -> &[Record] {
        let since = self
            .records
            .iter()
            .rposition(|r| matches!(r, Record::NewPart { object: o } if *o == object))
            .map_or(0, |i| i + 1);
        &self.records[since..]
    }

    /// (face, geometry) of the records of `object`'s part of one kind.
    fn placed(&self, object: u32, kind: Placed) -> Vec<(u32, Option<FaceGeometry>)> {
        self.part(object)
            .iter()
            .filter_map(|r| match (kind, r) {
                (Placed::Done, Record::FaceDone { object: o, face, geometry, .. })
                | (Placed::Unreachable, Record::Unreachable { object: o, face, geometry, .. })
                | (Placed::Judged, Record::Inspected { object: o, face, geometry, .. })
                    if *o == object =>
                {
                    Some((*face, *geometry))
                }
                _ => None,
            })
            .collect()
    }

    /// The faces of `model` that the batch has done on `object`, found by their geometry (a
    /// re-scan may number the faces otherwise; a record of an older build, without geometry,
    /// by its id), and how many done faces the journal holds. Fewer found than journalled: the
    /// part is not the one that was sanded.
    pub fn done_in(&self, object: u32, model: &ObjectModel) -> DoneFaces {
        let journalled = self.placed(object, Placed::Done);
        let found = match_faces(&journalled, model);
        DoneFaces { found: found.into_values().collect(), journalled: journalled.len() }
    }

    /// The faces of `model` journalled as not reachable on `object`, found by geometry as in
    /// [`Progress::done_in`].
    pub fn unreachable_in(&self, object: u32, model: &ObjectModel) -> BTreeSet<u32> {
        match_faces(&self.placed(object, Placed::Unreachable), model).into_values().collect()
    }

    /// Attempts the face `face` of `model` was judged on for `object`: the journal's
    /// inspections of the same face, found by geometry as in [`Progress::done_in`].
    pub fn attempts_in(&self, object: u32, face: u32, model: &ObjectModel) -> u32 {
        // Each inspection on its own: one face is judged once per attempt.
        self.placed(object, Placed::Judged)
            .iter()
            .filter(|one| {
                match_faces(std::slice::from_ref(one), model).values().any(|f| *f == face)
            })
            .count() as u32
    }

    /// The first object not done, of `objects`.
    pub fn next_object(&self, objects: u32) -> u32 {
        let done = self.objects_done();
        (0..objects).find(|o| !done.contains(o)).unwrap_or(objects)
    }
}

/// The journal could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    /// It cannot be opened, read or written.
    #[error("journal {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Another process that still runs writes the journal.
    #[error(
        "journal {path} is written by pid {pid} since {}, which still runs: one journal, one \
         writer; stop that process first",
        crate::wall::local_time(*unix_s as i64)
    )]
    InUse {
        /// The file.
        path: PathBuf,
        /// The writer's pid.
        pid: u32,
        /// When it opened the journal.
        unix_s: f64,
    },
    /// A line that is not the last cannot be read.
    #[error(
        "journal {path}, line {line}: {message}; the journal is damaged: move it away to start a \
         new batch"
    )]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The line, 1-based.
        line: usize,
        /// serde's message.
        message: String,
    },
}

/// The journal file, open for appending.
#[derive(Debug)]
pub struct Journal {
    path: PathBuf,
    file: File,
    /// The length of its whole records: a write cut short (a full disk) is cut off again.
    len: u64,
}

impl Journal {
    /// Opens (or creates) the journal at `path` for this process to write, and reads its
    /// current batch. Refused while another process that opened it still runs.
    pub fn open(path: &Path) -> Result<(Self, Progress), JournalError> {
        let io = |source| JournalError::Io { path: path.to_owned(), source };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let mut progress = Progress::default();
        // The bytes of the whole records, and whether the last of them lacks its newline (a
        // line appended by hand, say): the next record must not run on from it.
        let mut valid_len = 0u64;
        let mut unterminated = false;
        let mut last_writer = None;
        if path.exists() {
            let text = std::fs::read_to_string(path).map_err(io)?;
            let lines: Vec<&str> = text.split_inclusive('\n').collect();
            let count = lines.len();
            for (i, piece) in lines.iter().enumerate() {
                let line = piece.strip_suffix('\n').unwrap_or(piece);
                if line.trim().is_empty() {
                    valid_len += piece.len() as u64;
                    unterminated = !piece.ends_with('\n');
                    continue;
                }
                match serde_json::from_str::<Record>(line) {
                    Ok(record) => {
                        valid_len += piece.len() as u64;
                        unterminated = !piece.ends_with('\n');
                        match record {
                            Record::Opened { writer, unix_s } => {
                                last_writer = Some((writer, unix_s))
                            }
                            Record::BatchStarted { .. } => progress.records = vec![record],
                            _ => progress.records.push(record),
                        }
                    }
                    Err(e) if i + 1 == count => {
                        tracing::warn!(
                            journal = %path.display(),
                            line = i + 1,
                            error = %e,
                            "ignoring the journal's last line, cut short"
                        );
                    }
                    Err(e) => {
                        return Err(JournalError::Corrupt {
                            path: path.to_owned(),
                            line: i + 1,
                            message: e.to_string(),
                        });
                    }
                }
            }
        }
        let me = ProcessId::this();
        if let Some((writer, unix_s)) = last_writer
            && writer.pid != me.pid
            && writer.alive()
        {
            return Err(JournalError::InUse { path: path.to_owned(), pid: writer.pid, unix_s });
        }
        let file = OpenOptions::new().create(true).append(true).open(path).map_err(io)?;
        // Drop a cut-short last line so that the next record starts on a line of its own.
        if file.metadata().map_err(io)?.len() > valid_len {
            file.set_len(valid_len).map_err(io)?;
        }
        if !progress.unfinished() {
            progress.records.clear();
        }
        let mut journal = Self { path: path.to_owned(), file, len: valid_len };
        if unterminated {
            journal.file.write_all(b"\n").and_then(|()| journal.file.sync_data()).map_err(io)?;
            journal.len += 1;
        }
        journal.append(&Record::Opened { writer: me, unix_s: now_unix_s() })?;
        Ok((journal, progress))
    }

    /// Appends `record` and waits until it is on disk. A record that cannot be written whole
    /// (a full disk) leaves nothing behind: the file is cut back to its last whole record, and
    /// the same record can be appended again later.
    pub fn append(&mut self, record: &Record) -> Result<(), JournalError> {
        let io = |source| JournalError::Io { path: self.path.clone(), source };
        let mut line =
            serde_json::to_string(record).map_err(|e| io(std::io::Error::other(e.to_string())))?;
        line.push('\n');
        // A partial record an earlier failure could not cut off is cut first: nothing is ever
        // written after one.
        if self.file.metadata().map_err(io)?.len() != self.len {
            self.file.set_len(self.len).map_err(io)?;
        }
        let written = self.file.write_all(line.as_bytes()).and_then(|()| self.file.sync_data());
        if let Err(error) = written {
            // Cutting a file shorter needs no free space; should it fail, the next append
            // tries again before it writes.
            if let Err(cut) = self.file.set_len(self.len) {
                tracing::error!(journal = %self.path.display(), %cut, "cannot cut a partial record");
            }
            return Err(io(error));
        }
        self.len += line.len() as u64;
        Ok(())
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// One object's line of the batch report.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ObjectReport {
    /// The object.
    pub object: u32,
    /// Faces that passed.
    pub passed: u32,
    /// Faces marked for rework.
    pub rework: u32,
    /// Sanding attempts judged by the inspection.
    pub attempts: u32,
    /// Faces the cell cannot reach, each as `face 4 (overhang, 0° / 15° down): why`.
    pub unreachable: Vec<String>,
    /// Mean contact force over all contact phases, N.
    pub force_mean_n: f64,
    /// Spread of the contact force (pooled standard deviation), N.
    pub force_std_n: f64,
    /// Cell time, s.
    pub cell_s: f64,
    /// Wall time, s.
    pub wall_s: f64,
    /// The object is done.
    pub done: bool,
    /// Safe stops on the object that the job recovered (host stalls not among them).
    pub safe_stops: u32,
    /// The host stalls recovered on the object, each as the controller gave it.
    pub host_stalls: Vec<String>,
}

/// How the journal's incident records tell a host stall (the supervisor's text for one).
pub const HOST_STALL_PREFIX: &str = "host stall: ";

/// The per-object report of a batch's records.
pub fn report(records: &[Record]) -> Vec<ObjectReport> {
    let mut objects: BTreeMap<u32, ObjectReport> = BTreeMap::new();
    let mut forces: BTreeMap<u32, Vec<(f64, f64, f64)>> = BTreeMap::new();
    // Incidents name no object: they belong to the one started last.
    let mut current = None;
    for record in records {
        match record {
            Record::ObjectStarted { object } => current = Some(*object),
            Record::Incident { what, .. } if current.is_some() => {
                let object = current.unwrap_or_default();
                let o = objects
                    .entry(object)
                    .or_insert_with(|| ObjectReport { object, ..Default::default() });
                if let Some(why) = what.strip_prefix(HOST_STALL_PREFIX) {
                    o.host_stalls.push(why.to_owned());
                } else if what.starts_with("the controller") {
                    o.safe_stops += 1;
                }
            }
            // The faces done on another part do not count for the object.
            Record::NewPart { object } => {
                objects.remove(object);
                forces.remove(object);
            }
            Record::Sanded { object, force_mean_n, force_std_n, duration_s, .. } => {
                forces.entry(*object).or_default().push((*force_mean_n, *force_std_n, *duration_s));
            }
            // An attempt counts once it is judged: a pass cut short by a failure and sanded
            // again is one attempt (its contact phases still count for the force).
            Record::Inspected { object, .. } => {
                objects
                    .entry(*object)
                    .or_insert_with(|| ObjectReport { object: *object, ..Default::default() })
                    .attempts += 1;
            }
            Record::FaceDone { object, passed, .. } => {
                let o = objects
                    .entry(*object)
                    .or_insert_with(|| ObjectReport { object: *object, ..Default::default() });
                if *passed {
                    o.passed += 1;
                } else {
                    o.rework += 1;
                }
            }
            Record::Unreachable { object, face, direction, reason, .. } => {
                objects
                    .entry(*object)
                    .or_insert_with(|| ObjectReport { object: *object, ..Default::default() })
                    .unreachable
                    .push(format!("face {face} ({direction}): {reason}"));
            }
            Record::ObjectDone { object, cell_s, wall_s } => {
                let o = objects
                    .entry(*object)
                    .or_insert_with(|| ObjectReport { object: *object, ..Default::default() });
                o.cell_s += cell_s;
                o.wall_s += wall_s;
                o.done = true;
            }
            _ => {}
        }
    }
    for (object, phases) in forces {
        let total: f64 = phases.iter().map(|p| p.2).sum();
        if total <= 0.0 {
            continue;
        }
        let mean = phases.iter().map(|p| p.0 * p.2).sum::<f64>() / total;
        // Pooled over the phases, weighted by their duration: within-phase and between-phase.
        let var =
            phases.iter().map(|p| (p.1 * p.1 + (p.0 - mean).powi(2)) * p.2).sum::<f64>() / total;
        if let Some(o) = objects.get_mut(&object) {
            o.force_mean_n = mean;
            o.force_std_n = var.sqrt();
        }
    }
    objects.into_values().collect()
}

/// The report as a table.
pub fn format_report(lines: &[ObjectReport]) -> String {
    let mut out = String::from(
        "object  faces passed  rework  not reachable  attempts  contact force (N)   safe stops  \
         host stalls   cell time   wall time\n",
    );
    for o in lines {
        out.push_str(&format!(
            "{:>6}  {:>12}  {:>6}  {:>13}  {:>8}  {:>8.2} ± {:<6.2}  {:>10}  {:>11}  {:>8.1} s  \
             {:>8.1} s{}\n",
            o.object + 1,
            o.passed,
            o.rework,
            o.unreachable.len(),
            o.attempts,
            o.force_mean_n,
            o.force_std_n,
            o.safe_stops,
            o.host_stalls.len(),
            o.cell_s,
            o.wall_s,
            if o.done { "" } else { "  (not done)" }
        ));
    }
    for o in lines.iter().filter(|o| !o.host_stalls.is_empty()) {
        out.push_str(&format!(
            "object {}: host stalls (recovered): {}\n",
            o.object + 1,
            o.host_stalls.join("; ")
        ));
    }
    for o in lines.iter().filter(|o| !o.unreachable.is_empty()) {
        out.push_str(&format!(
            "object {}: not reachable in this cell: {}\n",
            o.object + 1,
            o.unreachable.join("; ")
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Dir(PathBuf);
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
    fn dir(tag: &str) -> Dir {
        let d = std::env::temp_dir().join(format!("sandcell-journal-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        Dir(d)
    }

    fn started() -> Record {
        Record::BatchStarted {
            objects: 2,
            config: "cells/sim.toml".into(),
            unix_s: 1.0,
            digest: None,
        }
    }

    fn inspected(face: u32, attempt: u32, passed: bool) -> Record {
        Record::Inspected {
            object: 0,
            face,
            attempt,
            passed,
            displacement_mm: -0.2,
            overexposed_fraction: 0.0,
            reasons: String::new(),
            geometry: None,
        }
    }

    #[test]
    fn a_reopened_journal_says_what_is_done_and_resumes_the_unfinished_batch() {
        let d = dir("resume");
        let path = d.0.join("journal.jsonl");
        {
            let (mut journal, progress) = Journal::open(&path).unwrap();
            assert!(!progress.unfinished());
            for record in [
                started(),
                Record::ObjectStarted { object: 0 },
                inspected(3, 1, false),
                inspected(3, 2, true),
                Record::FaceDone { object: 0, face: 3, attempts: 2, passed: true, geometry: None },
                inspected(5, 1, false),
            ] {
                journal.append(&record).unwrap();
            }
        }
        let (_, progress) = Journal::open(&path).unwrap();
        assert!(progress.unfinished());
        // Records without geometry (as these) are found by their face ids.
        let model = model(&[(3, [1.0, 0.0, 0.0], 0.03), (5, [0.0, 1.0, 0.0], 0.03)], 0.0);
        assert_eq!(progress.done_in(0, &model).found, BTreeSet::from([3]));
        assert_eq!(progress.attempts_in(0, 5, &model), 1);
        assert_eq!(progress.attempts_in(0, 3, &model), 2);
        assert_eq!(progress.next_object(2), 0);
    }

    #[test]
    fn a_record_appended_by_hand_without_its_newline_is_kept_and_the_next_starts_a_line() {
        let d = dir("handmade");
        let path = d.0.join("journal.jsonl");
        {
            let (mut journal, _) = Journal::open(&path).unwrap();
            journal.append(&started()).unwrap();
        }
        // As an operator appends a line the end of a run printed: no newline after it.
        let line = serde_json::to_string(&Record::ObjectStarted { object: 0 }).unwrap();
        let mut file = OpenOptions::new().append(true).open(&path).unwrap();
        file.write_all(line.as_bytes()).unwrap();
        drop(file);
        let (_, progress) = Journal::open(&path).unwrap();
        assert!(progress.records.iter().any(|r| matches!(r, Record::ObjectStarted { object: 0 })));
        // Every line whole again, and the file reads back.
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.ends_with('\n') && !text.contains('\0'), "{text:?}");
        for line in text.lines() {
            serde_json::from_str::<Record>(line).unwrap_or_else(|e| panic!("{line:?}: {e}"));
        }
        Journal::open(&path).unwrap();
    }

    #[test]
    fn an_ended_batch_is_not_resumed_and_a_cut_line_is_dropped() {
        let d = dir("ended");
        let path = d.0.join("journal.jsonl");
        {
            let (mut journal, _) = Journal::open(&path).unwrap();
            journal.append(&started()).unwrap();
            journal
                .append(&Record::BatchEnded { how: "done".into(), reason: String::new() })
                .unwrap();
        }
        let (mut journal, progress) = Journal::open(&path).unwrap();
        assert!(!progress.unfinished() && progress.records.is_empty());
        journal.append(&started()).unwrap();
        journal.append(&Record::ObjectStarted { object: 0 }).unwrap();
        drop(journal);
        // A crash in the middle of a write leaves half a line.
        let mut file = OpenOptions::new().append(true).open(&path).unwrap();
        file.write_all(b"{\"record\":\"object_do").unwrap();
        drop(file);
        let (mut journal, progress) = Journal::open(&path).unwrap();
        assert_eq!(progress.records.len(), 2);
        journal.append(&Record::ObjectDone { object: 0, cell_s: 1.0, wall_s: 1.0 }).unwrap();
        let (_, progress) = Journal::open(&path).unwrap();
        assert_eq!(progress.objects_done(), BTreeSet::from([0]));
        assert_eq!(progress.next_object(2), 1);
    }

    #[test]
    fn a_journal_whose_last_writer_runs_is_not_opened_by_another_process() {
        let d = dir("writer");
        let path = d.0.join("journal.jsonl");
        drop(Journal::open(&path).unwrap());
        // Another process opened it after this one and still runs.
        let mut other =
            std::process::Command::new("cat").stdin(std::process::Stdio::piped()).spawn().unwrap();
        let writer = ProcessId {
            pid: other.id(),
            start_ticks: crate::procfs::start_ticks(other.id()).unwrap(),
        };
        let mut file = OpenOptions::new().append(true).open(&path).unwrap();
        let opened = Record::Opened { writer, unix_s: now_unix_s() };
        writeln!(file, "{}", serde_json::to_string(&opened).unwrap()).unwrap();
        writeln!(file, "{}", serde_json::to_string(&started()).unwrap()).unwrap();
        drop(file);
        let before = std::fs::read_to_string(&path).unwrap();
        let error = Journal::open(&path).unwrap_err();
        assert!(matches!(error, JournalError::InUse { pid, .. } if pid == writer.pid), "{error}");
        let text = error.to_string();
        assert!(text.contains(&format!("written by pid {} since ", writer.pid)), "{text}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), before, "refused: not touched");

        // Once it has ended, the journal is this process's, and says so.
        drop(other.stdin.take());
        other.wait().unwrap();
        let (_, progress) = Journal::open(&path).unwrap();
        assert!(progress.unfinished(), "the other writer's batch goes on");
        let text = std::fs::read_to_string(&path).unwrap();
        let last: Record = serde_json::from_str(text.lines().last().unwrap()).unwrap();
        assert!(
            matches!(last, Record::Opened { writer, .. } if writer == ProcessId::this()),
            "{last:?}"
        );
    }

    fn model(faces: &[(u32, [f64; 3], f64)], rms_m: f64) -> ObjectModel {
        let mut model = ObjectModel {
            registration_rms_m: rms_m,
            face_count: faces.len() as u32,
            ..Default::default()
        };
        for (slot, (id, normal, offset)) in model.faces.iter_mut().zip(faces) {
            slot.face_id = *id;
            slot.normal = *normal;
            slot.offset_m = *offset;
            slot.centroid = [normal[0] * offset, normal[1] * offset, normal[2] * offset];
            slot.area_m2 = 0.002;
        }
        model
    }

    fn done(face: u32, model: &ObjectModel) -> Record {
        Record::FaceDone {
            object: 0,
            face,
            attempts: 1,
            passed: true,
            geometry: model.face(face).map(FaceGeometry::of),
        }
    }

    #[test]
    fn a_degenerate_face_matches_nothing_and_is_journalled_without_geometry() {
        let good = model(&[(0, [1.0, 0.0, 0.0], 0.03)], 0.0);
        let mut bad = good;
        bad.faces[0].area_m2 = f64::NAN;
        let tol = FaceTolerance::for_registration(0.0);
        let a = FaceGeometry::of(&good.faces[0]);
        assert_eq!(FaceGeometry::of(&bad.faces[0]).distance(&a, &tol), None);
        assert_eq!(a.distance(&FaceGeometry::of(&bad.faces[0]), &tol), None);
        assert_eq!(FaceGeometry::finite(&bad.faces[0]), None);
        assert_eq!(FaceGeometry::finite(&good.faces[0]), Some(a));
    }

    #[test]
    fn done_faces_are_found_in_a_rescan_by_geometry_and_not_on_another_part() {
        let (x, y, z) = ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]);
        let first = model(&[(0, x, 0.03), (1, y, 0.03), (2, z, 0.05)], 0.0002);
        let records = vec![started(), done(0, &first), done(2, &first)];
        let progress = Progress { records };
        // The same part scanned again: the faces numbered otherwise, a little off.
        let rescan = model(&[(0, z, 0.0503), (1, x, 0.0298), (2, y, 0.03)], 0.0003);
        let found = progress.done_in(0, &rescan);
        assert_eq!(found, DoneFaces { found: BTreeSet::from([0, 1]), journalled: 2 });
        // Another part: its top 12 mm higher.
        let other = model(&[(0, z, 0.062), (1, x, 0.03), (2, y, 0.03)], 0.0003);
        assert_eq!(progress.done_in(0, &other).found, BTreeSet::from([1]));
        // A record without geometry (an older build's) by its id.
        let old =
            Record::FaceDone { object: 0, face: 1, attempts: 1, passed: true, geometry: None };
        let progress = Progress { records: vec![started(), old] };
        assert_eq!(progress.done_in(0, &rescan).found, BTreeSet::from([1]));
        // The part taken as a new one: nothing done on it.
        let progress =
            Progress { records: vec![started(), done(0, &first), Record::NewPart { object: 0 }] };
        assert_eq!(progress.done_in(0, &first), DoneFaces::default());
    }

    #[test]
    fn a_damaged_line_in_the_middle_is_named() {
        let d = dir("corrupt");
        std::fs::create_dir_all(&d.0).unwrap();
        let path = d.0.join("journal.jsonl");
        let good = serde_json::to_string(&started()).unwrap();
        std::fs::write(&path, format!("{good}\nnot json\n{good}\n")).unwrap();
        let error = Journal::open(&path).unwrap_err().to_string();
        assert!(error.contains("line 2") && error.contains("journal.jsonl"), "{error}");
    }

    #[test]
    fn the_report_pools_the_contact_force_over_the_phases() {
        let sanded = |mean: f64, std: f64| Record::Sanded {
            object: 0,
            face: 1,
            attempt: 1,
            force_mean_n: mean,
            force_std_n: std,
            force_rms_error_n: 0.0,
            duration_s: 10.0,
        };
        let records = [
            started(),
            sanded(-24.0, 1.0),
            inspected(1, 1, false),
            sanded(-26.0, 1.0),
            inspected(1, 2, true),
            Record::FaceDone { object: 0, face: 1, attempts: 2, passed: true, geometry: None },
            Record::ObjectDone { object: 0, cell_s: 30.0, wall_s: 3.0 },
        ];
        let lines = report(&records);
        assert_eq!(lines.len(), 1);
        let o = &lines[0];
        assert_eq!((o.passed, o.rework, o.attempts, o.done), (1, 0, 2, true));
        assert!((o.force_mean_n + 25.0).abs() < 1e-12);
        assert!((o.force_std_n - 2f64.sqrt()).abs() < 1e-12, "{}", o.force_std_n);
        assert!(format_report(&lines).contains("-25.00 ± 1.41"));
    }

    #[test]
    fn the_report_counts_each_objects_safe_stops_and_host_stalls() {
        let incident = |what: &str| Record::Incident {
            state: "sanding".into(),
            service: "controller".into(),
            what: what.into(),
        };
        let records = vec![
            incident("the controller stopped segment 1: force limit"),
            Record::ObjectStarted { object: 0 },
            incident("host stall: the controller stopped segment 5: stale joint state"),
            incident("the controller stopped segment 6: force limit"),
            incident("planner: it died; recovery: Retry"),
            Record::ObjectDone { object: 0, cell_s: 30.0, wall_s: 3.0 },
            Record::ObjectStarted { object: 1 },
            incident("host stall: the controller stopped segment 9: drives braked, drive watchdog"),
        ];
        let lines = report(&records);
        assert_eq!(lines[0].safe_stops, 1);
        assert_eq!(lines[0].host_stalls, ["the controller stopped segment 5: stale joint state"]);
        assert_eq!((lines[1].safe_stops, lines[1].host_stalls.len()), (0, 1));
        let text = format_report(&lines);
        assert!(text.contains("safe stops  host stalls"), "{text}");
        assert!(
            text.contains("object 2: host stalls (recovered): the controller stopped segment 9")
        );
    }
}
