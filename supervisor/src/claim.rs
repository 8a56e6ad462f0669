//! One supervisor per cell: a supervisor takes its cell before it starts anything, and a second
//! one refuses at once instead of commanding the same robot.
//!
//! A cell is its state folder (journal, logs) and its domain (services, robot commands): two
//! configs that share either are the same cell. A supervisor holds an exclusive `flock` on
//! `<state-dir>/supervisor.lock` and on the domain's [lock](Domain::supervisor_lock) for its whole
//! life; the kernel releases both when it ends, however it ends, so a SIGKILLed supervisor never
//! blocks the next start. Each lock file holds its holder's description ([`Holder`]) for the
//! refusal. A live supervisor node in the domain (one that holds no lock: another build, a lock
//! file removed by hand) is refused too.
//!
//! The devices a cell owns exclusively are claimed by their drivers (a Net F/T's address: see
//! `sandcell_netft::service::check_sensor_free`); the supervisor asks the same question before it
//! starts any service.

use std::fs::{File, OpenOptions};
use std::io::{Seek, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use sandcell_ipc::Domain;
use sandcell_ipc::nodes::{self, Liveness};
use serde::{Deserialize, Serialize};

use crate::procfs::ProcessId;

/// The name of the lock file in the state folder.
pub const STATE_LOCK: &str = "supervisor.lock";

/// The supervisor that holds a cell, as its lock files describe it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Holder {
    /// The supervisor's process.
    pub process: ProcessId,
    /// When it took the cell, s since the Unix epoch.
    pub since_unix_s: i64,
    /// Its cell: the domain's name.
    pub cell: String,
    /// Its cell config.
    pub config: PathBuf,
    /// Its state folder.
    pub state_dir: PathBuf,
}

impl Holder {
    /// `pid 4711 since 12:03:11 (supervisor of /cells/quick.toml)`.
    fn describe(&self) -> String {
        format!(
            "pid {} since {} (supervisor of {})",
            self.process.pid,
            crate::wall::local_time(self.since_unix_s),
            self.config.display()
        )
    }
}

/// What another supervisor holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shared {
    /// The same domain and state folder: the same cell.
    Cell,
    /// The state folder (journal and logs) only.
    StateFolder,
    /// The domain only.
    Domain,
}

/// The cell could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum ClaimError {
    /// Another supervisor runs the cell, or a cell that shares its state folder or domain.
    #[error("{}", refusal(cell, *shared, holder.as_deref(), lock))]
    Taken {
        /// This config's cell (domain).
        cell: String,
        /// What the two share.
        shared: Shared,
        /// The other supervisor, if its lock file names it.
        holder: Option<Box<Holder>>,
        /// The lock file it holds.
        lock: PathBuf,
    },
    /// A supervisor node is alive in the domain without holding its lock.
    #[error(
        "cell {cell:?} is run by pid {pid} (a live supervisor node in domain {cell:?} that holds \
         no lock: another sandcell build?); `sandcell cell state` shows it; stop it first"
    )]
    LiveSupervisor {
        /// The cell (domain).
        cell: String,
        /// The node's process.
        pid: i32,
    },
    /// A lock file cannot be created, read or locked.
    #[error(
        "cannot lock {path}: {source}; the cell's state folder and the iceoryx2 root must be \
         writable by this user, and the lock a regular file of this user (remove it if it is \
         not)"
    )]
    Lock {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The domain's nodes cannot be listed.
    #[error(transparent)]
    Nodes(#[from] nodes::NodeListError),
}

fn refusal(cell: &str, shared: Shared, holder: Option<&Holder>, lock: &Path) -> String {
    let Some(holder) = holder else {
        return format!(
            "cell {cell:?} is taken by a supervisor that is starting or stopping right now (it \
             holds {}); try again in a moment",
            lock.display()
        );
    };
    let state = format!("`sandcell cell state --config {}` shows it", holder.config.display());
    match shared {
        Shared::Cell => {
            format!("cell {cell:?} is run by {}; {state}; stop it first", holder.describe())
        }
        Shared::StateFolder => format!(
            "cell {cell:?} shares its state folder {} with cell {:?}, run by {}: two cells \
             cannot share a journal; {state}; stop it first, or give this config a state-dir of \
             its own",
            holder.state_dir.display(),
            holder.cell,
            holder.describe()
        ),
        Shared::Domain => format!(
            "cell {cell:?} shares its domain with the cell of state folder {}, run by {}: two \
             cells in one domain would command one robot; {state}; stop it first, or give this \
             config a domain of its own",
            holder.state_dir.display(),
            holder.describe()
        ),
    }
}

/// A cell taken: held until dropped (or until the process ends).
#[derive(Debug)]
pub struct Claim {
    _state: File,
    _domain: File,
}

impl Claim {
    /// Takes the cell of `domain` and `state_dir` (which exists) for this process, run from
    /// `config`; refuses if another supervisor holds either, or runs in the domain.
    pub fn take(domain: &Domain, state_dir: &Path, config: &Path) -> Result<Self, ClaimError> {
        let config = std::fs::canonicalize(config).unwrap_or_else(|_| config.to_owned());
        let me = Holder {
            process: ProcessId::this(),
            since_unix_s: crate::wall::now_unix_s() as i64,
            cell: domain.name().to_owned(),
            config,
            state_dir: state_dir.to_owned(),
        };
        let state = take_lock(&state_dir.join(STATE_LOCK), &me, |holder| {
            if holder.is_some_and(|h| h.cell == me.cell) {
                Shared::Cell
            } else {
                Shared::StateFolder
            }
        })?;
        let lock = domain.supervisor_lock();
        if let Some(root) = lock.parent() {
            // The iceoryx2 root, if this is the domain's first process: private, as iceoryx2
            // makes it.
            use std::os::unix::fs::DirBuilderExt;
            std::fs::DirBuilder::new()
                .recursive(true)
                .mode(0o700)
                .create(root)
                .map_err(|source| ClaimError::Lock { path: root.to_owned(), source })?;
        }
        let domain_lock = take_lock(&lock, &me, |_| Shared::Domain)?;
        let other = nodes::list(domain)?.into_iter().find(|n| {
            n.name == "supervisor"
                && n.liveness == Liveness::Alive
                && n.pid != me.process.pid as i32
        });
        if let Some(node) = other {
            return Err(ClaimError::LiveSupervisor { cell: me.cell, pid: node.pid });
        }
        Ok(Self { _state: state, _domain: domain_lock })
    }
}

/// Locks `path` for `me` and writes `me` into it; if another process holds it, the refusal
/// with what `shared` makes of its holder.
fn take_lock(
    path: &Path,
    me: &Holder,
    shared: impl Fn(Option<&Holder>) -> Shared,
) -> Result<File, ClaimError> {
    let io = |source| ClaimError::Lock { path: path.to_owned(), source };
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        // The previous holder's description stays until this process has the lock.
        .truncate(false)
        .mode(0o600)
        // A link planted in the lock's place (in a shared root) is never followed, and
        // another user's file never written.
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
        .map_err(io)?;
    {
        use std::os::unix::fs::MetadataExt;
        let meta = file.metadata().map_err(io)?;
        // SAFETY: geteuid has no preconditions.
        let uid = unsafe { libc::geteuid() };
        if !meta.is_file() || meta.uid() != uid {
            return Err(io(std::io::Error::other(format!(
                "it is not a regular file of user {uid} (owner {})",
                meta.uid()
            ))));
        }
    }
    // SAFETY: flock on a file descriptor this function owns; no memory is involved.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let error = std::io::Error::last_os_error();
        if error.raw_os_error() != Some(libc::EWOULDBLOCK) {
            return Err(io(error));
        }
        let holder = read_holder(path);
        return Err(ClaimError::Taken {
            cell: me.cell.clone(),
            shared: shared(holder.as_ref()),
            holder: holder.map(Box::new),
            lock: path.to_owned(),
        });
    }
    let text = serde_json::to_string(me).map_err(|e| io(std::io::Error::other(e)))?;
    file.set_len(0).map_err(io)?;
    file.rewind().map_err(io)?;
    file.write_all(format!("{text}\n").as_bytes()).map_err(io)?;
    Ok(file)
}

/// The live holder a lock file names. A holder that has just taken the lock may not have
/// written itself yet: the file is read again for up to a second.
fn read_holder(path: &Path) -> Option<Holder> {
    let deadline = Instant::now() + Duration::from_secs(1);
    loop {
        let holder = std::fs::read_to_string(path)
            .ok()
            .and_then(|text| serde_json::from_str::<Holder>(text.trim()).ok())
            .filter(|h| h.process.alive());
        if holder.is_some() || Instant::now() >= deadline {
            return holder;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[cfg(test)]
mod tests {
    use sandcell_ipc::testing::TestDomain;

    use super::*;

    /// A fresh folder, removed when dropped (also when the test fails).
    struct TempDir(PathBuf);

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    impl std::ops::Deref for TempDir {
        type Target = Path;
        fn deref(&self) -> &Path {
            &self.0
        }
    }

    fn temp_dir(tag: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!("sandcell-claim-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    /// Holds a lock file in a child process, `flock(1)`, described as a supervisor of `cell`
    /// and `state_dir`; dropped, the child ends and the lock is free.
    struct OtherHolder(std::process::Child);

    impl OtherHolder {
        fn start(lock: &Path, cell: &str, state_dir: &Path) -> Self {
            std::fs::create_dir_all(lock.parent().unwrap()).unwrap();
            // `cat` holds the lock with flock(1) until its stdin closes.
            let child = std::process::Command::new("flock")
                .arg("--exclusive")
                .arg(lock)
                .arg("cat")
                .stdin(std::process::Stdio::piped())
                .spawn()
                .expect("flock(1) from util-linux");
            let holder = Holder {
                process: ProcessId {
                    pid: child.id(),
                    start_ticks: crate::procfs::start_ticks(child.id()).unwrap(),
                },
                since_unix_s: 1_800_000_000,
                cell: cell.to_owned(),
                config: PathBuf::from("/cells/other.toml"),
                state_dir: state_dir.to_owned(),
            };
            // flock(1) opens the file without truncating it: the description is written here.
            std::fs::write(lock, serde_json::to_string(&holder).unwrap()).unwrap();
            let deadline = Instant::now() + Duration::from_secs(10);
            while !locked(lock) {
                assert!(Instant::now() < deadline, "flock(1) did not take {}", lock.display());
                std::thread::sleep(Duration::from_millis(10));
            }
            Self(child)
        }
    }

    fn locked(path: &Path) -> bool {
        let file = File::open(path).unwrap();
        // SAFETY: flock on a descriptor of this function.
        unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) != 0 }
    }

    // Another test of this process that starts a child holds a copy of every descriptor of
    // this process from its fork to its exec (close-on-exec closes them only then): a lock just
    // released may be held for that moment.
    fn free_soon(path: &Path) -> bool {
        let deadline = Instant::now() + Duration::from_secs(2);
        while locked(path) {
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        true
    }

    fn take_soon(domain: &Domain, state: &Path) -> Claim {
        let deadline = Instant::now() + Duration::from_secs(2);
        loop {
            match Claim::take(domain, state, Path::new("/cells/a.toml")) {
                Ok(claim) => return claim,
                Err(e) if Instant::now() >= deadline => panic!("{e}"),
                Err(_) => std::thread::sleep(Duration::from_millis(5)),
            }
        }
    }

    impl Drop for OtherHolder {
        fn drop(&mut self) {
            drop(self.0.stdin.take());
            let _ = self.0.wait();
        }
    }

    #[test]
    fn a_cell_is_taken_once_and_free_again_when_its_claim_drops() {
        let domain = TestDomain::new("claim");
        let state = temp_dir("once");
        let claim = Claim::take(domain.domain(), &state, Path::new("/cells/a.toml")).unwrap();
        let text = std::fs::read_to_string(state.join(STATE_LOCK)).unwrap();
        let holder: Holder = serde_json::from_str(text.trim()).unwrap();
        assert_eq!(holder.process, ProcessId::this());
        assert_eq!(holder.cell, domain.name());
        assert!(locked(&state.join(STATE_LOCK)) && locked(&domain.domain().supervisor_lock()));
        drop(claim);
        assert!(
            free_soon(&state.join(STATE_LOCK)) && free_soon(&domain.domain().supervisor_lock())
        );
        take_soon(domain.domain(), &state);
        assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
        let root = domain.domain().root_dir();
        let mode = std::os::unix::fs::PermissionsExt::mode(
            &std::fs::metadata(&root).unwrap().permissions(),
        );
        assert_eq!(mode & 0o077, 0, "the iceoryx2 root {} is private: {mode:o}", root.display());
    }

    #[test]
    fn a_link_in_the_locks_place_is_never_followed_and_its_target_never_written() {
        let domain = TestDomain::new("claimlink");
        let state = temp_dir("link");
        let victim = state.join("victim.toml");
        std::fs::write(&victim, "precious = true\n").unwrap();
        std::os::unix::fs::symlink(&victim, state.join(STATE_LOCK)).unwrap();
        let error = Claim::take(domain.domain(), &state, Path::new("/cells/a.toml")).unwrap_err();
        assert!(matches!(error, ClaimError::Lock { .. }), "{error}");
        assert!(error.to_string().contains("supervisor.lock"), "{error}");
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious = true\n");
    }

    #[test]
    fn a_held_state_folder_or_domain_is_refused_with_its_holder_named() {
        let domain = TestDomain::new("claimed");
        let state = temp_dir("held");
        let lock = state.join(STATE_LOCK);

        // Same domain and state folder: the same cell.
        let other = OtherHolder::start(&lock, domain.name(), &state);
        let error = Claim::take(domain.domain(), &state, Path::new("/cells/a.toml")).unwrap_err();
        let text = error.to_string();
        assert!(matches!(error, ClaimError::Taken { shared: Shared::Cell, .. }), "{text}");
        let pid = other.0.id();
        assert!(
            text.starts_with(&format!("cell {:?} is run by pid {pid} since ", domain.name()))
                && text.contains("(supervisor of /cells/other.toml)")
                && text.contains("`sandcell cell state --config /cells/other.toml` shows it")
                && text.ends_with("stop it first"),
            "{text}"
        );
        drop(other);

        // Another domain's cell in this state folder.
        let other = OtherHolder::start(&lock, "elsewhere", &state);
        let error = Claim::take(domain.domain(), &state, Path::new("/cells/a.toml")).unwrap_err();
        let text = error.to_string();
        assert!(matches!(error, ClaimError::Taken { shared: Shared::StateFolder, .. }), "{text}");
        assert!(text.contains("with cell \"elsewhere\"") && text.contains("state-dir"), "{text}");
        drop(other);

        // The domain held for another state folder.
        let elsewhere = temp_dir("elsewhere");
        let other =
            OtherHolder::start(&domain.domain().supervisor_lock(), domain.name(), &elsewhere);
        let error = Claim::take(domain.domain(), &state, Path::new("/cells/a.toml")).unwrap_err();
        let text = error.to_string();
        assert!(matches!(error, ClaimError::Taken { shared: Shared::Domain, .. }), "{text}");
        assert!(
            text.contains(&elsewhere.display().to_string()) && text.contains("a domain of its own"),
            "{text}"
        );
        // The refused claim took nothing: with the holder gone, the cell is free.
        drop(other);
        assert!(free_soon(&lock));
        take_soon(domain.domain(), &state);
    }
}
