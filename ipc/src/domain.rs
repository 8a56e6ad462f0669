//! Domains: isolated namespaces of iceoryx2 resources, one per cell (or per test run).
//!
//! Every node of a cell is created from [`Domain::iceoryx2_config`], whose file prefix contains
//! the domain name, so two cells (or two test runs) on one machine never see each other's
//! services, nodes or shared memory.

use std::path::{Path, PathBuf};

use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, SemanticString};

/// Environment variable naming the domain of a process (set by the supervisor for every service
/// it starts; read by the introspection tool).
pub const DOMAIN_ENV: &str = "SANDCELL_DOMAIN";
/// Environment variable naming the iceoryx2 root directory (optional; iceoryx2's default,
/// `/tmp/iceoryx2/`, otherwise).
pub const IPC_ROOT_ENV: &str = "SANDCELL_IPC_ROOT";
/// The domain used when neither the cell config nor the environment names one.
pub const DEFAULT_DOMAIN: &str = "cell";
/// Longest domain name, in bytes.
pub const MAX_DOMAIN_LEN: usize = 40;

/// Where iceoryx2 keeps its shared-memory files on Linux.
const SHM_DIR: &str = "/dev/shm";

/// A domain name is bad.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DomainError {
    /// Empty, too long, or with characters outside `[A-Za-z0-9_-]`.
    #[error(
        "domain name {name:?} is not valid: use 1 to {MAX_DOMAIN_LEN} characters from \
         A-Z, a-z, 0-9, '_' and '-' (set it in the cell config's `domain` or in ${DOMAIN_ENV})"
    )]
    InvalidName {
        /// The rejected name.
        name: String,
    },
    /// The iceoryx2 root directory is not an absolute path iceoryx2 accepts.
    #[error(
        "iceoryx2 root {root:?} is not usable: give an absolute directory path ending in '/' \
         (in ${IPC_ROOT_ENV} or the cell config's `ipc-root`)"
    )]
    InvalidRoot {
        /// The rejected path.
        root: String,
    },
    /// The domain's event sockets would have paths longer than a Unix socket allows.
    #[error(
        "the iceoryx2 root {root:?} and domain {name:?} give event socket paths of up to {length} \
         bytes, above the {SOCKET_PATH_MAX} a Unix socket path may have: give a shorter domain \
         name or iceoryx2 root (${DOMAIN_ENV}, ${IPC_ROOT_ENV}, or the cell config's `domain` and \
         `ipc-root`)"
    )]
    PathTooLong {
        /// The root directory.
        root: String,
        /// The domain name.
        name: String,
        /// The longest socket path, bytes.
        length: usize,
    },
}

/// The longest path a Unix domain socket may have, bytes (`sun_path` less its terminating NUL).
pub const SOCKET_PATH_MAX: usize = 107;

/// iceoryx2 names an event socket `<root><prefix><id>.event`, the id a u128 in decimal.
const EVENT_SOCKET_TAIL: usize = 39 + ".event".len();

/// A file of the domain is open to another local user.
#[derive(Debug, thiserror::Error)]
pub enum AccessError {
    /// A file of the domain (or its iceoryx2 root) belongs to another user, who could read and
    /// write the cell's samples through it.
    #[error(
        "{path} belongs to uid {owner}, not to this process's user (uid {user}): another user \
         created it for domain {domain:?}; remove it (as root), or give the cell a domain and an \
         iceoryx2 root of its own (`domain`, `ipc-root` in the cell config)"
    )]
    Foreign {
        /// The file.
        path: PathBuf,
        /// Its owner.
        owner: u32,
        /// This process's effective user.
        user: u32,
        /// The domain.
        domain: String,
    },
    /// Group and other permissions could not be taken off a file of the domain.
    #[error("cannot make {path} private to its owner: {source}")]
    Chmod {
        /// The file.
        path: PathBuf,
        /// The system's reason.
        source: std::io::Error,
    },
}

/// An isolated namespace of iceoryx2 resources.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Domain {
    name: String,
    root: Option<PathBuf>,
}

impl Domain {
    /// A domain with iceoryx2's default root directory.
    pub fn new(name: &str) -> Result<Self, DomainError> {
        let valid = !name.is_empty()
            && name.len() <= MAX_DOMAIN_LEN
            && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !valid {
            return Err(DomainError::InvalidName { name: name.to_owned() });
        }
        Ok(Self { name: name.to_owned(), root: None })
    }

    /// Checks that the domain's longest event socket path fits in a Unix socket address (with
    /// a root of its own the domain is checked when the root is set; with iceoryx2's default
    /// root, when a node is created).
    pub fn check_paths(&self) -> Result<(), DomainError> {
        let root = self.root_dir().to_string_lossy().into_owned();
        let length = root.len() + self.prefix().len() + EVENT_SOCKET_TAIL;
        if length > SOCKET_PATH_MAX {
            return Err(DomainError::PathTooLong { root, name: self.name.clone(), length });
        }
        Ok(())
    }

    /// The same domain with its non-shared-memory files (service descriptions, node records,
    /// event sockets) under `root` instead of iceoryx2's default.
    pub fn with_root(mut self, root: impl Into<PathBuf>) -> Result<Self, DomainError> {
        let mut root: PathBuf = root.into();
        let text = root.to_string_lossy().into_owned();
        if !root.is_absolute() {
            return Err(DomainError::InvalidRoot { root: text });
        }
        if !text.ends_with('/') {
            root = PathBuf::from(format!("{text}/"));
        }
        iceoryx2::prelude::Path::new(root.to_string_lossy().as_bytes())
            .map_err(|_| DomainError::InvalidRoot { root: text })?;
        self.root = Some(root);
        self.check_paths()?;
        Ok(self)
    }

    /// The domain named by `$SANDCELL_DOMAIN` (and `$SANDCELL_IPC_ROOT`), else `fallback`.
    pub fn from_env_or(fallback: &str) -> Result<Self, DomainError> {
        let name = std::env::var(DOMAIN_ENV).unwrap_or_else(|_| fallback.to_owned());
        let domain = Self::new(&name)?;
        match std::env::var(IPC_ROOT_ENV) {
            Ok(root) if !root.is_empty() => domain.with_root(root),
            _ => Ok(domain),
        }
    }

    /// The domain's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The iceoryx2 root directory, if not the default.
    pub fn root(&self) -> Option<&Path> {
        self.root.as_deref()
    }

    /// The prefix of every iceoryx2 file of this domain.
    pub fn prefix(&self) -> String {
        format!("iox2_sc_{}_", self.name)
    }

    /// The iceoryx2 config every node of the domain is created from.
    pub fn iceoryx2_config(&self) -> Config {
        let mut config = Config::default();
        // The name was validated in `new`: the prefix is a valid file name.
        config.global.prefix = FileName::new(self.prefix().as_bytes())
            .unwrap_or_else(|_| unreachable!("validated domain name gives a valid prefix"));
        if let Some(root) = &self.root
            && let Ok(path) = iceoryx2::prelude::Path::new(root.to_string_lossy().as_bytes())
        {
            config.global.set_root_path(&path);
        }
        config
    }

    /// The iceoryx2 root directory in effect.
    pub fn root_dir(&self) -> PathBuf {
        match &self.root {
            Some(root) => root.clone(),
            None => PathBuf::from(Config::default().global.root_path().to_string()),
        }
    }

    /// Every file and directory of this domain: shared memory in `/dev/shm` and the records
    /// under the iceoryx2 root. Empty when nothing of the domain exists.
    pub fn resources(&self) -> Vec<PathBuf> {
        let prefix = self.prefix();
        let mut found = Vec::new();
        collect_prefixed(Path::new(SHM_DIR), &prefix, false, &mut found);
        collect_prefixed(&self.root_dir(), &prefix, true, &mut found);
        found.sort();
        found
    }

    /// The file a cell's supervisor holds locked (`flock`) for its whole life: one supervisor
    /// per domain. It lies beside the domain's other records under the iceoryx2 root and stays
    /// there, unlocked, when its supervisor ends; it holds the last holder's description.
    pub fn supervisor_lock(&self) -> PathBuf {
        self.root_dir().join(format!("{}supervisor.lock", self.prefix()))
    }

    /// The resources that a process of the domain left behind: [`Domain::resources`] less the
    /// files the domain keeps for its whole life: iceoryx2's global management segment
    /// (`*.global_mgmt`, a persistent counter iceoryx2 never removes) and the
    /// [supervisor's lock](Domain::supervisor_lock). Empty after every process of the domain
    /// ended cleanly.
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let lock = self.supervisor_lock();
        self.resources()
            .into_iter()
            .filter(|path| !path.to_string_lossy().ends_with(".global_mgmt") && *path != lock)
            .collect()
    }

    /// Checks that the domain's iceoryx2 root and every file of the domain belong to this
    /// process's user. Called before a node opens anything of the domain, so that a cell never
    /// exchanges samples through a file another local user planted.
    pub fn check_owner(&self) -> Result<(), AccessError> {
        use std::os::unix::fs::MetadataExt;
        // SAFETY: geteuid has no preconditions and cannot fail.
        let user = unsafe { libc::geteuid() };
        let root = self.root_dir();
        for path in std::iter::once(root).chain(self.resources()) {
            // A file that vanished since the listing is no one's.
            let Ok(meta) = std::fs::symlink_metadata(&path) else { continue };
            if meta.uid() != user {
                return Err(AccessError::Foreign {
                    path,
                    owner: meta.uid(),
                    user,
                    domain: self.name.clone(),
                });
            }
        }
        Ok(())
    }

    /// Takes group and other permissions off every file of the domain that has them (call
    /// [`Domain::check_owner`] first: a file of another user cannot be changed and fails with
    /// [`AccessError::Chmod`]). iceoryx2 creates its per-domain global management segment (a
    /// node counter in `/dev/shm`) readable and writable by every user; every other file it
    /// creates is already private. A file still being created (owner write only) is left to
    /// iceoryx2.
    pub fn make_private(&self) -> Result<(), AccessError> {
        use std::os::unix::fs::{MetadataExt, PermissionsExt};
        for path in self.resources() {
            let Ok(meta) = std::fs::symlink_metadata(&path) else { continue };
            let mode = meta.mode() & 0o7777;
            if !meta.is_file() || mode & 0o077 == 0 {
                continue;
            }
            match std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode & 0o700)) {
                Ok(()) => {}
                Err(error) if error.kind() == std::io::ErrorKind::NotFound => {}
                Err(source) => return Err(AccessError::Chmod { path, source }),
            }
        }
        Ok(())
    }

    /// Removes every resource of this domain. Only for a domain no live process uses (a test's
    /// own domain after its processes ended); a running cell cleans up dead nodes through
    /// iceoryx2 instead. Returns what could not be removed.
    pub fn remove_all_resources(&self) -> Vec<(PathBuf, std::io::Error)> {
        let mut failed = Vec::new();
        for path in self.resources() {
            let result = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            match result {
                Ok(()) => {}
                Err(error) if error.kind() == std::io::ErrorKind::NotFound => {}
                Err(error) => failed.push((path, error)),
            }
        }
        failed
    }
}

/// Adds every entry of `dir` whose name starts with `prefix`; with `recurse`, also looks into
/// subdirectories whose names do not start with it.
fn collect_prefixed(dir: &Path, prefix: &str, recurse: bool, found: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if name.to_string_lossy().starts_with(prefix) {
            found.push(path);
        } else if recurse && entry.file_type().is_ok_and(|t| t.is_dir()) {
            collect_prefixed(&path, prefix, true, found);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_plain_names_and_rejects_others() {
        assert!(Domain::new("cell_1-a").is_ok());
        for bad in ["", "with space", "slash/", "dot.", &"x".repeat(MAX_DOMAIN_LEN + 1)] {
            let error = Domain::new(bad).unwrap_err();
            assert!(error.to_string().contains("SANDCELL_DOMAIN"), "{error}");
        }
    }

    #[test]
    fn prefix_names_the_domain() {
        let domain = Domain::new("line3").unwrap();
        assert_eq!(domain.prefix(), "iox2_sc_line3_");
        assert_eq!(domain.iceoryx2_config().global.prefix.to_string(), "iox2_sc_line3_");
    }

    #[test]
    fn a_domain_whose_event_sockets_would_not_fit_a_socket_path_is_refused() {
        let name = "a".repeat(30);
        let ok = Domain::new(&name).unwrap().with_root("/tmp/short").unwrap();
        assert!(ok.check_paths().is_ok());
        let long_root = format!("/tmp/{}", "r".repeat(40));
        let error = Domain::new(&name).unwrap().with_root(&long_root).unwrap_err();
        assert!(
            matches!(error, DomainError::PathTooLong { length, .. } if length > SOCKET_PATH_MAX)
        );
        assert!(error.to_string().contains("shorter domain"), "{error}");
        let default_root = Domain::new(&"d".repeat(MAX_DOMAIN_LEN)).unwrap();
        assert!(default_root.check_paths().is_err(), "{:?}", default_root.root_dir());
    }

    #[test]
    fn root_must_be_absolute() {
        assert!(Domain::new("a").unwrap().with_root("relative/dir").is_err());
        let domain = Domain::new("a").unwrap().with_root("/tmp/sandcell-ipc").unwrap();
        assert_eq!(domain.root_dir(), PathBuf::from("/tmp/sandcell-ipc/"));
        assert_eq!(domain.iceoryx2_config().global.root_path().to_string(), "/tmp/sandcell-ipc/");
    }
}
