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
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::procfs::ProcessId;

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

/// The wall time of a record: s since the Unix epoch.
pub fn now_unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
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

    /// Faces of `object` done (passed or marked for rework).
    pub fn faces_done(&self, object: u32) -> BTreeSet<u32> {
        self.records
            .iter()
            .filter_map(|r| match r {
                Record::FaceDone { object: o, face, .. } if *o == object => Some(*face),
                _ => None,
            })
            .collect()
    }

    /// Faces of `object` journalled as not reachable in this cell.
    pub fn faces_unreachable(&self, object: u32) -> BTreeSet<u32> {
        self.records
            .iter()
            .filter_map(|r| match r {
                Record::Unreachable { object: o, face, .. } if *o == object => Some(*face),
                _ => None,
            })
            .collect()
    }

    /// Attempts `face` of `object` was judged on.
    pub fn attempts(&self, object: u32, face: u32) -> u32 {
        self.records
            .iter()
            .filter(|r| matches!(r, Record::Inspected { object: o, face: f, .. } if *o == object && *f == face))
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
        crate::claim::local_time(*unix_s as i64)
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
        let mut valid_len = 0u64;
        let mut last_writer = None;
        if path.exists() {
            let reader = BufReader::new(File::open(path).map_err(io)?);
            let lines: Vec<String> = reader.lines().collect::<Result<_, _>>().map_err(io)?;
            let count = lines.len();
            for (i, line) in lines.iter().enumerate() {
                if line.trim().is_empty() {
                    valid_len += line.len() as u64 + 1;
                    continue;
                }
                match serde_json::from_str::<Record>(line) {
                    Ok(record) => {
                        valid_len += line.len() as u64 + 1;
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
        let written = self.file.write_all(line.as_bytes()).and_then(|()| self.file.sync_data());
        if let Err(error) = written {
            // Cutting a file shorter needs no free space.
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
}

/// The per-object report of a batch's records.
pub fn report(records: &[Record]) -> Vec<ObjectReport> {
    let mut objects: BTreeMap<u32, ObjectReport> = BTreeMap::new();
    let mut forces: BTreeMap<u32, Vec<(f64, f64, f64)>> = BTreeMap::new();
    for record in records {
        match record {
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
            Record::Unreachable { object, face, direction, reason } => {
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
        "object  faces passed  rework  not reachable  attempts  contact force (N)   cell time   \
         wall time\n",
    );
    for o in lines {
        out.push_str(&format!(
            "{:>6}  {:>12}  {:>6}  {:>13}  {:>8}  {:>8.2} ± {:<6.2}  {:>8.1} s  {:>8.1} s{}\n",
            o.object + 1,
            o.passed,
            o.rework,
            o.unreachable.len(),
            o.attempts,
            o.force_mean_n,
            o.force_std_n,
            o.cell_s,
            o.wall_s,
            if o.done { "" } else { "  (not done)" }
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
        Record::BatchStarted { objects: 2, config: "cells/sim.toml".into(), unix_s: 1.0 }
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
                Record::FaceDone { object: 0, face: 3, attempts: 2, passed: true },
                inspected(5, 1, false),
            ] {
                journal.append(&record).unwrap();
            }
        }
        let (_, progress) = Journal::open(&path).unwrap();
        assert!(progress.unfinished());
        assert_eq!(progress.faces_done(0), BTreeSet::from([3]));
        assert_eq!(progress.attempts(0, 5), 1);
        assert_eq!(progress.attempts(0, 3), 2);
        assert_eq!(progress.next_object(2), 0);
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
            Record::FaceDone { object: 0, face: 1, attempts: 2, passed: true },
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
}
