//! Rows of the summary table in `docs/benchmarks.md`: every benchmark appends its headline
//! figures to the file named by `SANDCELL_BENCH_SUMMARY` (set by `benches/run`, which adds the
//! date and the machine and writes the table). Without the variable nothing is written.

#![allow(dead_code)]

use std::io::Write;

/// Appends one row: what was measured (`area`, `measure`), the figure, and the command that
/// measured it.
pub fn row(area: &str, measure: &str, value: &str, command: &str) {
    let Some(path) = std::env::var_os("SANDCELL_BENCH_SUMMARY") else { return };
    let clean = |s: &str| s.replace(['|', '\t', '\n'], " ");
    let line =
        format!("{}\t{}\t{}\t{}\n", clean(area), clean(measure), clean(value), clean(command));
    let written = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|mut file| file.write_all(line.as_bytes()));
    if let Err(error) = written {
        panic!("cannot append to the summary {}: {error}", path.to_string_lossy());
    }
}
