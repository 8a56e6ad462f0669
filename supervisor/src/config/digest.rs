//! What a batch was begun with: every key of the cell config and the contents of every file it
//! names. The journal keeps it with the batch, and a supervisor refuses to resume the batch in a
//! cell that has changed since (another object file, another service config, an edited object),
//! saying what changed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The cell a batch was begun in.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CellDigest {
    /// Every key of the config file, dotted (`batch.object-file`), with its value as TOML.
    pub keys: BTreeMap<String, String>,
    /// Every file the config names, by the key that names it.
    pub files: BTreeMap<String, FileDigest>,
}

/// One file a config names.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileDigest {
    /// Where it was, resolved against the config's folder.
    pub path: String,
    /// The CRC-32 of its bytes; `None` if it could not be read.
    pub crc32: Option<u32>,
}

impl FileDigest {
    fn of(path: &Path) -> Self {
        Self {
            path: path.display().to_string(),
            crc32: std::fs::read(path).ok().map(|bytes| crc32fast::hash(&bytes)),
        }
    }
}

impl CellDigest {
    /// The digest of a config file's `table` and of the `files` it names (by key).
    pub fn new(table: &toml::Table, files: &BTreeMap<String, PathBuf>) -> Self {
        let mut keys = BTreeMap::new();
        flatten("", table, &mut keys);
        let files = files.iter().map(|(key, path)| (key.clone(), FileDigest::of(path))).collect();
        Self { keys, files }
    }

    /// What changed from `self` (the batch's) to `now`, one line a change:
    /// `batch.object-file was "watch_box.toml", is "hex_box.toml"`.
    pub fn changes(&self, now: &CellDigest) -> Vec<String> {
        let mut changes = Vec::new();
        for (key, was) in &self.keys {
            match now.keys.get(key) {
                None => changes.push(format!("{key} was {was}, is not set")),
                Some(is) if is != was => changes.push(format!("{key} was {was}, is {is}")),
                Some(_) => {}
            }
        }
        for (key, is) in &now.keys {
            if !self.keys.contains_key(key) {
                changes.push(format!("{key} is {is}, was not set"));
            }
        }
        for (key, was) in &self.files {
            // A key whose own value changed is named above.
            let same_key = self.keys.get(key) == now.keys.get(key);
            match now.files.get(key) {
                Some(is) if is.crc32 != was.crc32 && is.path == was.path => {
                    changes.push(format!("{} ({key}) changed since the batch began", is.path));
                }
                // The same key naming another file (a config copied to another folder beside
                // other files): only its contents matter.
                Some(is) if is.crc32 != was.crc32 && same_key => changes.push(format!(
                    "{key} was {} and is {}, a file with other contents",
                    was.path, is.path
                )),
                None if same_key => {
                    changes.push(format!("{key} was {}, names no file now", was.path))
                }
                _ => {}
            }
        }
        for (key, is) in &now.files {
            if !self.files.contains_key(key) && self.keys.get(key) == now.keys.get(key) {
                changes.push(format!("{key} is {}, named no file when the batch began", is.path));
            }
        }
        changes
    }
}

/// Every value of `table` under its dotted key.
fn flatten(prefix: &str, table: &toml::Table, out: &mut BTreeMap<String, String>) {
    for (key, value) in table {
        let key = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
        match value {
            toml::Value::Table(inner) => flatten(&key, inner, out),
            other => {
                out.insert(key, other.to_string());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn digest(keys: &[(&str, &str)], files: &[(&str, &str, Option<u32>)]) -> CellDigest {
        CellDigest {
            keys: keys.iter().map(|(k, v)| ((*k).to_owned(), (*v).to_owned())).collect(),
            files: files
                .iter()
                .map(|(k, p, c)| ((*k).to_owned(), FileDigest { path: (*p).to_owned(), crc32: *c }))
                .collect(),
        }
    }

    #[test]
    fn the_same_key_naming_another_file_is_a_change_only_if_its_contents_differ() {
        let was = digest(
            &[("batch.object-file", "\"box.toml\"")],
            &[("batch.object-file", "/a/box.toml", Some(1))],
        );
        let moved = digest(
            &[("batch.object-file", "\"box.toml\"")],
            &[("batch.object-file", "/b/box.toml", Some(1))],
        );
        assert!(was.changes(&moved).is_empty(), "the same file copied along");
        let other = digest(
            &[("batch.object-file", "\"box.toml\"")],
            &[("batch.object-file", "/b/box.toml", Some(2))],
        );
        assert_eq!(
            was.changes(&other),
            ["batch.object-file was /a/box.toml and is /b/box.toml, a file with other contents"]
        );
    }

    #[test]
    fn a_changed_key_a_removed_one_an_added_one_and_an_edited_file_are_each_named() {
        let was = digest(
            &[
                ("batch.object-file", "\"watch_box.toml\""),
                ("batch.objects", "1"),
                ("clock", "\"lockstep\""),
            ],
            &[
                ("batch.object-file", "/o/watch_box.toml", Some(1)),
                ("services.sim.config", "/c/sim.toml", Some(7)),
            ],
        );
        assert!(was.changes(&was).is_empty());
        let is = digest(
            &[
                ("batch.object-file", "\"hex_box.toml\""),
                ("batch.objects", "1"),
                ("domain", "\"b\""),
            ],
            &[
                ("batch.object-file", "/o/hex_box.toml", Some(2)),
                ("services.sim.config", "/c/sim.toml", Some(8)),
            ],
        );
        assert_eq!(
            was.changes(&is),
            [
                "batch.object-file was \"watch_box.toml\", is \"hex_box.toml\"",
                "clock was \"lockstep\", is not set",
                "domain is \"b\", was not set",
                "/c/sim.toml (services.sim.config) changed since the batch began",
            ]
        );
    }

    #[test]
    fn nested_tables_are_flattened_to_dotted_keys() {
        let table: toml::Table =
            toml::from_str("a = 1\n[b]\nc = \"x\"\n[b.d]\ne = [1, 2]\n").unwrap();
        let mut keys = BTreeMap::new();
        flatten("", &table, &mut keys);
        let keys: Vec<(&str, &str)> = keys.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
        assert_eq!(keys, [("a", "1"), ("b.c", "\"x\""), ("b.d.e", "[1, 2]")]);
    }
}
