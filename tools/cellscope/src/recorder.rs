//! The cell's recorder (`sandcell service recorder`, started by the supervisor): every topic of
//! the cell into `<folder>/<batch start>-object<N>-<part>.mcap`, a new file for every object,
//! whenever a file reaches its size limit, and whenever the recorder starts again (a restart
//! never touches a file already written). The oldest files go when the folder holds more than
//! its limit. Each file's `sandcell` metadata names the batch as the journal does (its start),
//! the object, the part and the cell.
//!
//! The journal's disk comes first: below `--reserve-mb` of free space (and after a write that
//! failed) the recorder holds, takes and drops the samples, says why in its heartbeat (the cell
//! state shows it degraded), and records again into a new part once there is space. Nothing
//! the recorder cannot write ever stops it or the batch.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{JobState, ServiceState};
use sandcell_ipc::runtime::{Runtime, RuntimeOptions};
use sandcell_ipc::services::CELL_STATE;

use crate::recording::{Compression, Drain, Entry, RecordingFile, Taken};

/// How often the size of the open file and the folder are looked at.
const SIZE_CHECK: Duration = Duration::from_secs(1);
/// Free space above the reserve before a held recorder writes again.
const RESERVE_MARGIN: u64 = 64 << 20;
/// The shortest hold after a write failed.
const RETRY_AFTER: Duration = Duration::from_secs(5);
/// Samples kept in memory before the batch is known (the cell's first state): at most this many
/// bytes, the oldest dropped beyond.
const PENDING_LIMIT: usize = 256 << 20;

/// Arguments of `sandcell service recorder`.
#[derive(Debug, Args, Clone)]
pub struct RecorderArgs {
    /// The folder the recordings go to (created if missing).
    #[arg(long)]
    pub folder: PathBuf,
    /// The cell's journal: its last `batch_started` record names the batch.
    #[arg(long)]
    pub journal: PathBuf,
    /// Keep at most this many GB of recordings in the folder; the oldest files go first.
    #[arg(long, default_value_t = 20.0)]
    pub keep_gb: f64,
    /// Start a new file when one reaches this many MB.
    #[arg(long, default_value_t = 2048)]
    pub file_mb: u64,
    /// Hold (write nothing) while the folder's disk has less than this many MB free: the
    /// journal and the logs share it.
    #[arg(long, default_value_t = 1024)]
    pub reserve_mb: u64,
    /// How chunks are compressed.
    #[arg(long, value_enum, default_value_t = Compression::Zstd)]
    pub compression: Compression,
    /// Record only these services (default: every topic of the cell).
    #[arg(long = "service")]
    pub services: Vec<String>,
}

/// Runs the recorder until SIGTERM/SIGINT.
pub fn run(args: RecorderArgs) -> anyhow::Result<()> {
    if !(args.keep_gb.is_finite() && args.keep_gb > 0.0) || args.file_mb == 0 {
        anyhow::bail!(
            "--keep-gb {} --file-mb {}: give a folder limit > 0 GB and a file limit > 0 MB",
            args.keep_gb,
            args.file_mb
        );
    }
    std::fs::create_dir_all(&args.folder).map_err(|e| {
        anyhow::anyhow!("cannot create the recordings folder {}: {e}", args.folder.display())
    })?;
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let mut rt = Runtime::start(RuntimeOptions::new("recorder", domain))?;
    let states = CELL_STATE.receiver(&rt.node, 16)?;
    let mut drain = Drain::start(rt.domain(), "recorder-drain", &args.services)?;
    rt.heartbeat.set_state(ServiceState::Ready);
    rt.heartbeat.beat(rt.clock.now_ns())?;
    tracing::info!(folder = %args.folder.display(), compression = args.compression.name(), "recording");
    let mut recorder = Recorder::new(&args, rt.domain().name());
    let mut beat = Instant::now();
    let mut reported_missing = 0;
    while !rt.shutdown_requested() {
        while let Some(sample) = states.receive()? {
            let state = *sample.payload();
            recorder.cell_state(
                JobState::from_code(state.state) != Some(JobState::Idle),
                state.object_index + 1,
            );
        }
        if let Some(batch) = drain.next(Duration::from_millis(20)) {
            recorder.take(batch);
        }
        recorder.look();
        if beat.elapsed() >= Duration::from_millis(50) {
            rt.heartbeat.set_fault(recorder.held.as_ref().map(|(why, _)| why.as_str()));
            let missing = drain.missing();
            if missing > reported_missing {
                rt.heartbeat.record_missed(missing - reported_missing);
                tracing::warn!(missing, "samples lost before the recorder took them");
                reported_missing = missing;
            }
            rt.heartbeat.beat(rt.clock.now_ns())?;
            beat = Instant::now();
        }
    }
    let taken = drain.stop()?;
    for batch in drain.remaining() {
        recorder.take(batch);
    }
    recorder.finish(&taken);
    rt.stop();
    Ok(())
}

/// The files of one recorder's life.
struct Recorder {
    folder: PathBuf,
    journal: PathBuf,
    compression: Compression,
    keep_bytes: u64,
    file_bytes: u64,
    reserve_bytes: u64,
    domain: String,
    /// Why nothing is written now, and since when.
    held: Option<(String, Instant)>,
    /// Samples taken and not written (held).
    unrecorded: u64,
    /// The object the cell works on; `None` until the cell's job has begun.
    object: Option<u32>,
    /// The open file and the object it is of.
    open: Option<(u32, RecordingFile)>,
    pending: Vec<Entry>,
    pending_bytes: usize,
    last_size_check: Instant,
}

impl Recorder {
    fn new(args: &RecorderArgs, domain: &str) -> Self {
        Self {
            folder: args.folder.clone(),
            journal: args.journal.clone(),
            compression: args.compression,
            keep_bytes: (args.keep_gb * 1e9) as u64,
            file_bytes: args.file_mb * 1_000_000,
            reserve_bytes: args.reserve_mb * 1_000_000,
            domain: domain.to_owned(),
            held: None,
            unrecorded: 0,
            object: None,
            open: None,
            pending: Vec::new(),
            pending_bytes: 0,
            last_size_check: Instant::now(),
        }
    }

    /// The cell's state: once its job runs, samples go to the object's file.
    fn cell_state(&mut self, running: bool, object: u32) {
        if !running && self.object.is_none() {
            return;
        }
        if self.object != Some(object) {
            self.object = Some(object);
            if self.open.as_ref().is_some_and(|(of, _)| *of != object) {
                self.close();
            }
        }
    }

    fn take(&mut self, batch: Vec<Entry>) {
        let Some(object) = self.object else {
            for entry in batch {
                self.pending_bytes += entry.raw_len();
                self.pending.push(entry);
            }
            while self.pending_bytes > PENDING_LIMIT && !self.pending.is_empty() {
                let dropped = self.pending.remove(0);
                self.pending_bytes -= dropped.raw_len();
            }
            return;
        };
        let pending = std::mem::take(&mut self.pending);
        self.pending_bytes = 0;
        if self.held.is_none() && self.open.is_none() {
            if let Some(why) = self.short_of_space() {
                self.hold(why);
            } else if let Err(error) = self.open_file(object) {
                self.hold(format!("{error:#}"));
            }
        }
        let Some((_, file)) = self.open.as_mut() else {
            self.unrecorded += (pending.len() + batch.len()) as u64;
            return;
        };
        for entry in pending.iter().chain(&batch) {
            if let Err(error) = file.write(entry) {
                // The file stays readable up to its last complete chunk.
                let why = format!("cannot write {}: {error:#}", file.path().display());
                self.open = None;
                self.hold(why);
                return;
            }
        }
    }

    /// Why nothing may be written now: the disk is short of the reserve.
    fn short_of_space(&self) -> Option<String> {
        let free = free_bytes(&self.folder)?;
        (free < self.reserve_bytes).then(|| {
            format!(
                "{} MB free on the disk of {}, less than the {} MB kept for the journal \
                 (record.reserve-mb): free space to record again",
                free / 1_000_000,
                self.folder.display(),
                self.reserve_bytes / 1_000_000
            )
        })
    }

    /// Writes nothing until [`Recorder::look`] finds space again.
    fn hold(&mut self, why: String) {
        tracing::warn!(%why, "recording held");
        self.held = Some((why, Instant::now()));
    }

    fn open_file(&mut self, object: u32) -> anyhow::Result<()> {
        let (batch, batch_unix_s) = batch_of(&self.journal);
        let stem = format!("{batch}-object{object}");
        let part = (1..)
            .find(|part| !self.folder.join(format!("{stem}-{part}.mcap")).exists())
            .expect("a free part number");
        let path = self.folder.join(format!("{stem}-{part}.mcap"));
        let mut metadata = BTreeMap::new();
        metadata.insert("batch".to_owned(), batch);
        metadata.insert("batch_started_unix_s".to_owned(), format!("{batch_unix_s:.3}"));
        metadata.insert("object".to_owned(), object.to_string());
        metadata.insert("part".to_owned(), part.to_string());
        metadata.insert("domain".to_owned(), self.domain.clone());
        metadata.insert("journal".to_owned(), self.journal.display().to_string());
        metadata
            .insert("recorder".to_owned(), format!("sandcell recorder pid {}", std::process::id()));
        metadata.insert("compression".to_owned(), self.compression.name().to_owned());
        let file = RecordingFile::create(&path, self.compression, &metadata)?;
        tracing::info!(file = %path.display(), "recording to");
        self.open = Some((object, file));
        if let Err(error) = self.retain() {
            tracing::warn!(error = format!("{error:#}"), "old recordings not removed");
        }
        Ok(())
    }

    /// Once a second: holds when the disk is short of the reserve, records again when there is
    /// space, starts the next part when the open file has reached its limit.
    fn look(&mut self) {
        if self.last_size_check.elapsed() < SIZE_CHECK {
            return;
        }
        self.last_size_check = Instant::now();
        if let Some((_, since)) = &self.held {
            let free = free_bytes(&self.folder);
            if since.elapsed() >= RETRY_AFTER
                && free.is_none_or(|f| f >= self.reserve_bytes + RESERVE_MARGIN)
            {
                tracing::info!(unrecorded = self.unrecorded, "recording again");
                self.held = None;
            }
            return;
        }
        if let Some(why) = self.short_of_space() {
            self.close();
            self.hold(why);
            return;
        }
        if let Some((object, file)) = &self.open
            && file.bytes_on_disk() >= self.file_bytes
        {
            let object = *object;
            self.close();
            if let Err(error) = self.open_file(object) {
                self.hold(format!("{error:#}"));
            }
        }
    }

    fn close(&mut self) {
        if let Some((_, file)) = self.open.take() {
            let path = file.path().to_owned();
            match file.finish() {
                Ok(written) => {
                    let samples: u64 = written.values().sum();
                    tracing::info!(file = %path.display(), samples, "recording finished");
                }
                Err(error) => tracing::warn!(
                    file = %path.display(),
                    error = format!("{error:#}"),
                    "recording not finished: readable up to its last complete chunk"
                ),
            }
        }
    }

    /// Removes the oldest recordings until the folder holds at most `keep_bytes`; never the
    /// open file.
    fn retain(&self) -> anyhow::Result<()> {
        let open = self.open.as_ref().map(|(_, f)| f.path().to_owned());
        let mut files: Vec<(std::time::SystemTime, u64, PathBuf)> =
            std::fs::read_dir(&self.folder)?
                .filter_map(Result::ok)
                .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
                .filter_map(|e| {
                    let meta = e.metadata().ok()?;
                    Some((meta.modified().ok()?, meta.len(), e.path()))
                })
                .collect();
        files.sort();
        let mut total: u64 = files.iter().map(|f| f.1).sum();
        for (_, len, path) in files {
            if total <= self.keep_bytes {
                break;
            }
            if Some(&path) == open.as_ref() {
                continue;
            }
            std::fs::remove_file(&path).map_err(|e| {
                anyhow::anyhow!("cannot remove the old recording {}: {e}", path.display())
            })?;
            tracing::info!(file = %path.display(), bytes = len, "old recording removed (folder limit)");
            total -= len;
        }
        Ok(())
    }

    fn finish(&mut self, taken: &BTreeMap<&'static str, Taken>) {
        if self.open.is_none() && !self.pending.is_empty() {
            // The job never began: what there is goes to a file of its own.
            self.object = Some(0);
            self.take(Vec::new());
        }
        self.close();
        for (service, t) in taken {
            tracing::info!(service, samples = t.samples, missing = t.missing, "taken");
        }
        if self.unrecorded > 0 {
            tracing::warn!(
                samples = self.unrecorded,
                "taken while recording was held, not written"
            );
        }
        if let Some(cpu_s) = cpu_seconds() {
            tracing::info!(cpu_s, "recorder CPU time (user and system, every thread)");
        }
    }
}

/// Bytes free to this user on the disk of `folder`; `None` if it cannot be told.
fn free_bytes(folder: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt as _;
    let path = std::ffi::CString::new(folder.as_os_str().as_bytes()).ok()?;
    // SAFETY: `path` is a valid C string; statvfs writes only into `stat`.
    let mut stat: libc::statvfs = unsafe { std::mem::zeroed() };
    (unsafe { libc::statvfs(path.as_ptr(), &mut stat) } == 0)
        .then(|| stat.f_bavail as u64 * stat.f_frsize as u64)
}

/// The CPU time of this process, every thread, user and system, s (`/proc/self/stat`, in
/// clock ticks of 1/100 s).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit(')').next()?.split_whitespace().collect();
    let ticks = |i: usize| fields.get(i)?.parse::<f64>().ok();
    // After the command: state is field 3, utime 14 and stime 15 (1-based, proc(5)).
    Some((ticks(11)? + ticks(12)?) / 100.0)
}

/// The batch the journal's last `batch_started` record names: its start as
/// `YYYYmmddTHHMMSSZ` (UTC) and in s since the Unix epoch. Without one (no journal yet), now.
fn batch_of(journal: &Path) -> (String, f64) {
    let started = std::fs::read_to_string(journal).ok().and_then(|text| {
        text.lines().rev().find_map(|line| {
            let record: serde_json::Value = serde_json::from_str(line).ok()?;
            (record["record"] == "batch_started").then(|| record["unix_s"].as_f64()).flatten()
        })
    });
    let unix_s = started.unwrap_or_else(|| crate::recording::wall_now_ns() as f64 * 1e-9);
    (utc_stamp(unix_s as i64), unix_s)
}

/// `20261224T042623Z` for a time in s since the Unix epoch.
fn utc_stamp(unix_s: i64) -> String {
    let (days, secs) = (unix_s.div_euclid(86_400), unix_s.rem_euclid(86_400));
    // Howard Hinnant's civil-from-days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z",
        secs / 3600,
        secs % 3600 / 60,
        secs % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A test's folder, removed when the test ends, also when it fails.
    struct Folder(PathBuf);

    impl Folder {
        fn new(tag: &str) -> Self {
            let dir = std::env::temp_dir().join(format!("sandcell-{tag}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            Self(dir)
        }
    }

    impl Drop for Folder {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn batch_stamps_are_utc() {
        assert_eq!(utc_stamp(0), "19700101T000000Z");
        assert_eq!(utc_stamp(1_798_086_383), "20261224T042623Z");
        assert_eq!(utc_stamp(951_782_400), "20000229T000000Z");
    }

    fn args(dir: &Path, keep_gb: f64, reserve_mb: u64) -> RecorderArgs {
        RecorderArgs {
            folder: dir.to_owned(),
            journal: dir.join("journal.jsonl"),
            keep_gb,
            file_mb: 100,
            reserve_mb,
            compression: Compression::Zstd,
            services: Vec::new(),
        }
    }

    #[test]
    fn the_oldest_recordings_go_beyond_the_folder_limit_and_never_the_open_one() {
        let folder = Folder::new("retain");
        let dir = folder.0.clone();
        let args = args(&dir, 1.5e-6, 0);
        let mut recorder = Recorder::new(&args, "test");
        let old = std::time::SystemTime::now() - Duration::from_secs(3600);
        for (i, name) in ["a.mcap", "b.mcap", "c.mcap", "notes.txt"].iter().enumerate() {
            let file = std::fs::File::create(dir.join(name)).unwrap();
            file.set_len(1000).unwrap();
            file.set_modified(old + Duration::from_secs(60 * i as u64)).unwrap();
        }
        // 3,000 bytes of recordings and a new one, 1,500 allowed: a.mcap and b.mcap go, the
        // other files of the folder stay.
        recorder.cell_state(true, 1);
        recorder.open_file(1).unwrap();
        let mut left: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left.len(), 3, "{left:?}");
        assert!(left.contains(&"c.mcap".to_owned()) && left.contains(&"notes.txt".to_owned()));
        assert!(left.iter().any(|f| f.ends_with("-object1-1.mcap")), "{left:?}");
        // A second recorder's file for the same object is the next part.
        recorder.close();
        recorder.open_file(1).unwrap();
        let (_, file) = recorder.open.as_ref().unwrap();
        assert!(file.path().display().to_string().ends_with("-object1-2.mcap"));
        recorder.close();
    }

    #[test]
    fn a_disk_short_of_the_reserve_holds_the_recording_and_says_why() {
        let folder = Folder::new("reserve");
        let dir = folder.0.clone();
        let args = args(&dir, 1.0, u64::MAX / 2_000_000);
        let mut recorder = Recorder::new(&args, "test");
        recorder.cell_state(true, 1);
        recorder.open_file(1).unwrap();
        recorder.last_size_check = Instant::now() - SIZE_CHECK;
        recorder.look();
        let (why, _) = recorder.held.as_ref().expect("held");
        assert!(why.contains("record.reserve-mb") && why.contains("MB free"), "{why}");
        assert!(recorder.open.is_none(), "the open file finished");
        recorder.take(Vec::new());
        assert!(recorder.open.is_none(), "no new file while held");
    }

    #[test]
    fn the_batch_is_the_journals_last_batch_started() {
        let folder = Folder::new("recorder");
        let dir = folder.0.clone();
        let journal = dir.join("journal.jsonl");
        std::fs::write(
            &journal,
            "{\"record\":\"batch_started\",\"unix_s\":1000.5}\n{\"record\":\"face_done\"}\n\
             {\"record\":\"batch_started\",\"unix_s\":1798086383.6}\n{\"record\":\"opened\"}\n",
        )
        .unwrap();
        assert_eq!(batch_of(&journal), ("20261224T042623Z".to_owned(), 1_798_086_383.6));
    }
}
