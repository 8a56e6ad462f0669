//! PLY files: ascii and binary (both byte orders), through the `ply-rs-bw` crate. A cloud is the
//! `vertex` element's x, y, z and, if present, intensity (or `scalar_intensity`).

use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{
    Addable, DefaultElement, ElementDef, Encoding, Ply, Property, PropertyDef, PropertyType,
    ScalarType,
};
use ply_rs_bw::writer::Writer;

use crate::Cloud;

/// A PLY file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    /// The file could not be opened or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not valid PLY.
    #[error("{path}: not a valid PLY file: {problem}")]
    Format {
        /// The file.
        path: PathBuf,
        /// The parser's description (with the line for ascii files).
        problem: String,
    },
    /// A vertex lacks a coordinate or has a non-numeric one.
    #[error("{path}: vertex {vertex}: {problem}")]
    Vertex {
        /// The file.
        path: PathBuf,
        /// 0-based vertex index.
        vertex: usize,
        /// What is wrong.
        problem: String,
    },
}

fn number(property: Option<&Property>) -> Option<f64> {
    Some(match property? {
        Property::Float(v) => f64::from(*v),
        Property::Double(v) => *v,
        Property::Int(v) => f64::from(*v),
        Property::UInt(v) => f64::from(*v),
        Property::Short(v) => f64::from(*v),
        Property::UShort(v) => f64::from(*v),
        Property::Char(v) => f64::from(*v),
        Property::UChar(v) => f64::from(*v),
        _ => return None,
    })
}

/// Reads the vertices of a PLY file as a cloud.
pub fn read_ply(path: &Path) -> Result<Cloud, PlyError> {
    let file = std::fs::File::open(path)
        .map_err(|source| PlyError::Io { path: path.to_owned(), source })?;
    let ply = Parser::<DefaultElement>::new()
        .read_ply(&mut BufReader::new(file))
        .map_err(|e| PlyError::Format { path: path.to_owned(), problem: e.to_string() })?;
    let vertices = ply.payload.get("vertex").ok_or_else(|| PlyError::Format {
        path: path.to_owned(),
        problem: "it has no `vertex` element".into(),
    })?;
    let mut cloud = Cloud::with_capacity(vertices.len());
    for (i, v) in vertices.iter().enumerate() {
        let coordinate = |key: &str| {
            number(v.get(key)).ok_or_else(|| PlyError::Vertex {
                path: path.to_owned(),
                vertex: i,
                problem: format!("no numeric property `{key}`"),
            })
        };
        let intensity =
            number(v.get("intensity").or_else(|| v.get("scalar_intensity"))).unwrap_or(0.0);
        cloud.push(
            [coordinate("x")? as f32, coordinate("y")? as f32, coordinate("z")? as f32],
            intensity as f32,
        );
    }
    Ok(cloud)
}

/// Writes a cloud as PLY vertices x y z intensity (float), ascii or binary little endian.
pub fn write_ply(path: &Path, cloud: &Cloud, binary: bool) -> Result<(), PlyError> {
    let io = |source| PlyError::Io { path: path.to_owned(), source };
    let mut ply = Ply::<DefaultElement>::new();
    ply.header.encoding = if binary { Encoding::BinaryLittleEndian } else { Encoding::Ascii };
    let mut element = ElementDef::new("vertex".to_owned());
    for key in ["x", "y", "z", "intensity"] {
        element
            .properties
            .add(PropertyDef::new(key.to_owned(), PropertyType::Scalar(ScalarType::Float)));
    }
    element.count = cloud.len();
    ply.header.elements.add(element);
    let rows = cloud
        .points
        .iter()
        .zip(&cloud.intensity)
        .map(|(p, &i)| {
            let mut row = DefaultElement::new();
            row.insert("x".to_owned(), Property::Float(p[0]));
            row.insert("y".to_owned(), Property::Float(p[1]));
            row.insert("z".to_owned(), Property::Float(p[2]));
            row.insert("intensity".to_owned(), Property::Float(i));
            row
        })
        .collect();
    ply.payload.insert("vertex".to_owned(), rows);
    let file = std::fs::File::create(path).map_err(io)?;
    Writer::new()
        .write_ply(&mut BufWriter::new(file), &mut ply)
        .map_err(|e| PlyError::Format { path: path.to_owned(), problem: e.to_string() })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_and_binary_round_trip_and_bad_files_are_named() {
        let dir = std::env::temp_dir().join(format!("sandcell-ply-rt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut cloud = Cloud::default();
        for i in 0..500 {
            cloud.push([i as f32 * 0.001, 0.25, -(i as f32) * 0.003], 0.5);
        }
        for binary in [false, true] {
            let path = dir.join(format!("c{binary}.ply"));
            write_ply(&path, &cloud, binary).unwrap();
            let back = read_ply(&path).unwrap();
            assert_eq!(back.points, cloud.points);
            assert_eq!(back.intensity, cloud.intensity);
        }
        let bad = dir.join("bad.ply");
        std::fs::write(
            &bad,
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
        )
        .unwrap();
        let error = read_ply(&bad).unwrap_err().to_string();
        assert!(error.contains("bad.ply") && error.contains("`y`"), "{error}");
        std::fs::write(
            &bad,
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n",
        )
        .unwrap();
        assert!(read_ply(&bad).unwrap_err().to_string().contains("bad.ply"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
