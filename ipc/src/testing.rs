//! Isolation for tests: every test runs in a domain of its own and removes its resources.

use std::sync::atomic::{AtomicU32, Ordering};

use crate::domain::Domain;

/// A domain unique to one test, with an iceoryx2 root directory of its own under the system's
/// temporary directory. Dropping it removes every shared-memory file with its prefix and its
/// root directory. Stop every process of the test before it drops.
#[derive(Debug)]
pub struct TestDomain {
    domain: Domain,
    root: std::path::PathBuf,
}

impl TestDomain {
    /// A fresh domain named after `tag`, this process and a counter.
    pub fn new(tag: &str) -> Self {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        // Short: the domain's event sockets live under a root named after it, and a Unix
        // socket path has at most 107 bytes.
        let tag: String = tag.chars().filter(|c| c.is_ascii_alphanumeric()).take(8).collect();
        let name = format!("t{}{}x{}", tag, std::process::id(), n);
        let root = std::env::temp_dir().join(format!("sandcell-{name}"));
        let domain = Domain::new(&name)
            .and_then(|d| d.with_root(&root))
            .unwrap_or_else(|e| panic!("test domain {name}: {e}"));
        Self { domain, root }
    }

    /// Environment for a spawned process of the test: the domain and its iceoryx2 root.
    pub fn env(&self) -> [(&'static str, String); 2] {
        [
            (crate::domain::DOMAIN_ENV, self.domain.name().to_owned()),
            (crate::domain::IPC_ROOT_ENV, self.root.display().to_string()),
        ]
    }

    /// The domain.
    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// The domain's name, for `SANDCELL_DOMAIN` of spawned processes.
    pub fn name(&self) -> &str {
        self.domain.name()
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        for (path, error) in self.domain.remove_all_resources() {
            tracing::warn!(domain = self.domain.name(), path = %path.display(), %error, "cannot remove");
        }
        if let Err(error) = std::fs::remove_dir_all(&self.root)
            && error.kind() != std::io::ErrorKind::NotFound
        {
            tracing::warn!(domain = self.domain.name(), path = %self.root.display(), %error, "cannot remove");
        }
    }
}
