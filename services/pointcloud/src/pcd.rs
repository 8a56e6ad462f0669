//! PCD files (the Point Cloud Library's format): ascii, binary and binary_compressed, through the
//! `pcd-rs` crate. Errors name the file, the header line or the byte offset, and the problem.

use std::io::BufReader;
use std::path::{Path, PathBuf};

use pcd_rs::{DataKind, DynReader, DynRecord, Field, Schema, ValueKind, WriterInit};

pub use pcd_rs::DataKind as Encoding;

use crate::Cloud;

/// A PCD file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum PcdError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The header is malformed.
    #[error("{path}: header line {line}: {problem}")]
    Header {
        /// The file.
        path: PathBuf,
        /// 1-based line of the header.
        line: usize,
        /// What is wrong.
        problem: String,
    },
    /// The header lacks a field the cell needs.
    #[error(
        "{path}: the header has no field `{field}` (fields: {fields}); a cloud needs x, y and z"
    )]
    MissingField {
        /// The file.
        path: PathBuf,
        /// The missing field.
        field: &'static str,
        /// The fields present.
        fields: String,
    },
    /// The point data is malformed or ends early.
    #[error("{path}: {location}: {problem}")]
    Data {
        /// The file.
        path: PathBuf,
        /// Where: "line N" (ascii) or "byte offset N" (binary).
        location: String,
        /// What is wrong.
        problem: String,
    },
}

/// Reads the x, y, z and (if present) intensity fields of a PCD file.
pub fn read_pcd(path: &Path) -> Result<Cloud, PcdError> {
    let io = |source| PcdError::Io { path: path.to_owned(), source };
    let bytes = std::fs::read(path).map_err(io)?;
    let header_bytes = header_length(&bytes);
    let header_lines = bytes[..header_bytes].iter().filter(|&&b| b == b'\n').count();
    let reader = DynReader::from_reader(BufReader::new(std::io::Cursor::new(&bytes[..])))
        .map_err(|e| translate(path, e, header_lines, header_bytes, 0, 0))?;
    let meta = reader.meta().clone();
    let names: Vec<&str> = meta.field_defs.iter().map(|f| f.name.as_str()).collect();
    let column = |field: &'static str| {
        names.iter().position(|n| *n == field).ok_or_else(|| PcdError::MissingField {
            path: path.to_owned(),
            field,
            fields: names.join(" "),
        })
    };
    let (x, y, z) = (column("x")?, column("y")?, column("z")?);
    let intensity = names.iter().position(|n| *n == "intensity");
    let record_bytes: usize =
        meta.field_defs.iter().map(|f| f.kind.byte_size() * f.count as usize).sum();
    let mut cloud = Cloud::with_capacity(meta.num_points as usize);
    for (i, record) in reader.enumerate() {
        let record =
            record.map_err(|e| translate(path, e, header_lines, header_bytes, i, record_bytes))?;
        let value = |c: usize| first_value(&record.0[c]);
        cloud.push(
            [value(x) as f32, value(y) as f32, value(z) as f32],
            intensity.map_or(0.0, |c| value(c) as f32),
        );
    }
    if cloud.len() as u64 != meta.num_points {
        let location = match meta.data {
            DataKind::Ascii => format!("line {}", header_lines + cloud.len() + 1),
            _ => format!("byte offset {}", header_bytes + cloud.len() * record_bytes),
        };
        return Err(PcdError::Data {
            path: path.to_owned(),
            location,
            problem: format!(
                "the header announces {} points, the data holds {}",
                meta.num_points,
                cloud.len()
            ),
        });
    }
    Ok(cloud)
}

/// Writes a cloud with fields x y z intensity (f32) in the given encoding.
pub fn write_pcd(path: &Path, cloud: &Cloud, encoding: Encoding) -> Result<(), PcdError> {
    let file = std::fs::File::create(path)
        .map_err(|source| PcdError::Io { path: path.to_owned(), source })?;
    write_pcd_to(std::io::BufWriter::new(file), cloud, encoding)
        .map_err(|source| PcdError::Io { path: path.to_owned(), source })
}

/// A cloud as the bytes of a PCD file (fields x y z intensity, f32), to send whole.
pub fn pcd_bytes(cloud: &Cloud, encoding: Encoding) -> std::io::Result<Vec<u8>> {
    let mut bytes = std::io::Cursor::new(Vec::new());
    write_pcd_to(&mut bytes, cloud, encoding)?;
    Ok(bytes.into_inner())
}

fn write_pcd_to<W: std::io::Write + std::io::Seek>(
    out: W,
    cloud: &Cloud,
    encoding: Encoding,
) -> std::io::Result<()> {
    let to_io = |e: pcd_rs::Error| match e {
        pcd_rs::Error::IoError(e) => e,
        other => std::io::Error::other(other.to_string()),
    };
    let schema = Schema::from_iter([
        ("x", ValueKind::F32, 1),
        ("y", ValueKind::F32, 1),
        ("z", ValueKind::F32, 1),
        ("intensity", ValueKind::F32, 1),
    ]);
    let mut writer = WriterInit {
        width: cloud.len() as u64,
        height: 1,
        viewpoint: Default::default(),
        data_kind: encoding,
        schema: Some(schema),
        version: None,
    }
    .build_from_writer(out)
    .map_err(to_io)?;
    for (p, &i) in cloud.points.iter().zip(&cloud.intensity) {
        let record = DynRecord(vec![
            Field::F32(vec![p[0]]),
            Field::F32(vec![p[1]]),
            Field::F32(vec![p[2]]),
            Field::F32(vec![i]),
        ]);
        writer.push(&record).map_err(to_io)?;
    }
    writer.finish().map_err(to_io)
}

/// Bytes up to and including the `DATA …` line (the whole file if there is none).
fn header_length(bytes: &[u8]) -> usize {
    let mut start = 0;
    while start < bytes.len() {
        let end =
            bytes[start..].iter().position(|&b| b == b'\n').map_or(bytes.len(), |p| start + p + 1);
        if bytes[start..end].starts_with(b"DATA") {
            return end;
        }
        start = end;
    }
    bytes.len()
}

fn first_value(field: &Field) -> f64 {
    match field {
        Field::I8(v) => v.first().map_or(0.0, |&x| f64::from(x)),
        Field::I16(v) => v.first().map_or(0.0, |&x| f64::from(x)),
        Field::I32(v) => v.first().map_or(0.0, |&x| f64::from(x)),
        Field::I64(v) => v.first().map_or(0.0, |&x| x as f64),
        Field::U8(v) => v.first().map_or(0.0, |&x| f64::from(x)),
        Field::U16(v) => v.first().map_or(0.0, |&x| f64::from(x)),
        Field::U32(v) => v.first().map_or(0.0, |&x| f64::from(x)),
        Field::U64(v) => v.first().map_or(0.0, |&x| x as f64),
        Field::F32(v) => v.first().map_or(0.0, |&x| f64::from(x)),
        Field::F64(v) => v.first().copied().unwrap_or(0.0),
    }
}

/// Turns a `pcd-rs` error into one that says where in the file it happened.
fn translate(
    path: &Path,
    error: pcd_rs::Error,
    header_lines: usize,
    header_bytes: usize,
    record: usize,
    record_bytes: usize,
) -> PcdError {
    match error {
        pcd_rs::Error::ParseError { line, desc } if record == 0 && line <= header_lines.max(1) => {
            PcdError::Header { path: path.to_owned(), line, problem: desc }
        }
        other => {
            let problem = match &other {
                pcd_rs::Error::IoError(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                    "the data ends early (truncated file)".to_owned()
                }
                e => e.to_string(),
            };
            let location = if record_bytes == 0 {
                format!("byte offset {header_bytes} (start of the data)")
            } else {
                format!("byte offset {} (point {record})", header_bytes + record * record_bytes)
            };
            PcdError::Data { path: path.to_owned(), location, problem }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A file in a folder of its own, removed with the folder when the guard drops.
    struct Temp(PathBuf);

    impl Temp {
        fn new(name: &str) -> Self {
            let dir =
                std::env::temp_dir().join(format!("sandcell-pcd-{}-{name}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            Self(dir)
        }

        fn file(&self, name: &str) -> PathBuf {
            self.0.join(name)
        }
    }

    impl Drop for Temp {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn sample() -> Cloud {
        let mut cloud = Cloud::default();
        for i in 0..1000 {
            cloud.push([i as f32 * 0.001, -(i as f32) * 0.002, 0.5], (i % 7) as f32 / 7.0);
        }
        cloud
    }

    #[test]
    fn every_encoding_round_trips() {
        let dir = Temp::new("roundtrip");
        for (name, encoding) in [
            ("a.pcd", Encoding::Ascii),
            ("b.pcd", Encoding::Binary),
            ("c.pcd", Encoding::BinaryCompressed),
        ] {
            let path = dir.file(name);
            write_pcd(&path, &sample(), encoding).unwrap();
            let back = read_pcd(&path).unwrap();
            assert_eq!(back.len(), 1000, "{name}");
            for (a, b) in back.points.iter().zip(&sample().points) {
                for d in 0..3 {
                    assert!(
                        (a[d] - b[d]).abs() <= 1e-6 * b[d].abs().max(1.0),
                        "{name}: {a:?} vs {b:?}"
                    );
                }
            }
            std::fs::remove_file(&path).unwrap();
        }
    }

    #[test]
    fn a_truncated_compressed_file_names_the_file_and_the_offset() {
        let dir = Temp::new("truncated");
        let path = dir.file("truncated.pcd");
        write_pcd(&path, &sample(), Encoding::BinaryCompressed).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 100]).unwrap();
        let error = read_pcd(&path).unwrap_err().to_string();
        assert!(error.contains("truncated.pcd") && error.contains("byte offset"), "{error}");
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn a_bad_header_names_its_line_and_a_missing_field_is_named() {
        let dir = Temp::new("header");
        let path = dir.file("header.pcd");
        std::fs::write(&path, "VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3\n").unwrap();
        let error = read_pcd(&path).unwrap_err().to_string();
        assert!(error.contains("header.pcd") && error.contains("line"), "{error}");
        std::fs::write(&path, "VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA ascii\n1 2\n").unwrap();
        let error = read_pcd(&path).unwrap_err().to_string();
        assert!(error.contains("header.pcd") && error.contains("`z`"), "{error}");
        std::fs::remove_file(&path).unwrap();
    }
}
