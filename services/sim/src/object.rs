//! Objects are data: a convex solid from a file of half-spaces (TOML) or a convex mesh (PLY).
//!
//! ```toml
//! name = "watch box"
//! coat-mm = 0.2
//! [[face]]
//! name = "bottom"
//! normal = [0, 0, -1]   # outward, any length
//! offset = 0.0          # the face is n·p = offset (for the normal as given), m
//! sandable = false      # the gripper holds it
//! ```

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use parry3d::shape::{ConvexPolyhedron, TriMesh};
use sandcell_cell::polytope::{self, HalfSpace};
use serde::Deserialize;

/// An object file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ObjectError {
    /// The file could not be read.
    #[error("object file {path}: cannot read it")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not valid TOML or has unknown keys.
    #[error("object file {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (with line and column).
        message: String,
    },
    /// The solid is not a bounded, non-empty convex solid with real faces.
    #[error("object file {path}: {problem}")]
    Geometry {
        /// The file.
        path: PathBuf,
        /// What is wrong and what to do.
        problem: String,
    },
    /// The PLY file is malformed.
    #[error("object file {0}")]
    Ply(#[from] sandcell_pointcloud::ply::PlyError),
    /// The file's extension is neither `.toml` nor `.ply`.
    #[error(
        "object file {path}: unknown format; give a half-space file (.toml) or a convex mesh (.ply)"
    )]
    Format {
        /// The file.
        path: PathBuf,
    },
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
struct ObjectFile {
    name: String,
    #[serde(default = "default_coat_mm")]
    coat_mm: f64,
    face: Vec<FaceFile>,
}

fn default_coat_mm() -> f64 {
    0.2
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
struct FaceFile {
    name: String,
    normal: [f64; 3],
    offset: f64,
    #[serde(default = "yes")]
    sandable: bool,
}

fn yes() -> bool {
    true
}

/// One planar face of the object, in the object frame O.
#[derive(Debug, Clone, PartialEq)]
pub struct Face {
    /// Name from the file (or `face N` for meshes).
    pub name: String,
    /// Outward unit normal.
    pub normal: Vector3<f64>,
    /// Plane offset: the face is `normal · p = offset`, m.
    pub offset: f64,
    /// Boundary polygon, counter-clockwise seen from outside, m.
    pub polygon: Vec<Point3<f64>>,
    /// Area, m².
    pub area_m2: f64,
    /// Centroid of the polygon, m.
    pub centroid: Point3<f64>,
    /// Whether the face is sanded (false for the face the gripper holds).
    pub sandable: bool,
}

/// A convex solid object.
#[derive(Debug, Clone)]
pub struct Object {
    /// Name.
    pub name: String,
    /// Coat thickness on every sandable face when the object is new, m.
    pub coat_m: f64,
    /// Faces.
    pub faces: Vec<Face>,
    /// Vertices of the solid, m.
    pub vertices: Vec<Point3<f64>>,
    /// The convex hull for contact (f32, parry3d support map).
    pub hull: ConvexPolyhedron,
    /// The hull's surface as a triangle mesh, for exact ray casting (parry3d's convex-polyhedron
    /// ray cast iterates GJK to a tolerance of about a millimetre at scanner range).
    pub mesh: TriMesh,
}

impl Object {
    /// Loads an object from a half-space file (`.toml`) or a convex mesh (`.ply`).
    pub fn load(path: &Path) -> Result<Self, ObjectError> {
        match path.extension().and_then(|e| e.to_str()) {
            Some("toml") => {
                let text = std::fs::read_to_string(path)
                    .map_err(|source| ObjectError::Read { path: path.to_owned(), source })?;
                Self::from_toml(&text, path)
            }
            Some("ply") => {
                let cloud = sandcell_pointcloud::ply::read_ply(path)?;
                let vertices: Vec<Point3<f64>> = cloud
                    .points
                    .iter()
                    .map(|p| Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
                    .collect();
                if let Some(i) =
                    vertices.iter().position(|v| !v.coords.iter().all(|c| c.is_finite()))
                {
                    return Err(ObjectError::Geometry {
                        path: path.to_owned(),
                        problem: format!("vertex {i} is not finite"),
                    });
                }
                Self::from_convex_mesh(&vertices, path)
            }
            _ => Err(ObjectError::Format { path: path.to_owned() }),
        }
    }

    /// Parses a half-space description; `path` names it in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ObjectError> {
        let file: ObjectFile = toml::from_str(text)
            .map_err(|e| ObjectError::Parse { path: path.to_owned(), message: e.to_string() })?;
        let geometry = |problem: String| ObjectError::Geometry { path: path.to_owned(), problem };
        if !(file.coat_mm.is_finite() && (0.0..=5.0).contains(&file.coat_mm)) {
            return Err(geometry(format!("coat-mm = {} is out of range 0..=5", file.coat_mm)));
        }
        let mut planes = Vec::with_capacity(file.face.len());
        for face in &file.face {
            let n = Vector3::from(face.normal);
            let length = n.norm();
            if !(length.is_finite() && length > 1e-12 && face.offset.is_finite()) {
                return Err(geometry(format!(
                    "face {:?} has normal {:?} and offset {}: give a non-zero finite normal",
                    face.name, face.normal, face.offset
                )));
            }
            planes.push((face.name.clone(), n / length, face.offset / length, face.sandable));
        }
        Self::from_planes(file.name, file.coat_mm * 1e-3, planes, path)
    }

    /// Builds the object from a convex mesh's vertices; `path` names it in errors. Faces are the
    /// hull's planes; the face whose normal points most downwards is the held (unsanded) one.
    pub fn from_convex_mesh(vertices: &[Point3<f64>], path: &Path) -> Result<Self, ObjectError> {
        let geometry = |problem: String| ObjectError::Geometry { path: path.to_owned(), problem };
        if vertices.len() < 4 {
            return Err(geometry(format!("{} vertices do not make a solid", vertices.len())));
        }
        let points: Vec<_> = vertices.iter().map(to_parry).collect();
        let hull = ConvexPolyhedron::from_convex_hull(&points)
            .ok_or_else(|| geometry("the vertices are coplanar: the mesh has no volume".into()))?;
        // Planes of the hull's triangles, merged when coplanar.
        let mut planes: Vec<(Vector3<f64>, f64)> = Vec::new();
        for face in hull.faces() {
            let n = Vector3::new(face.normal.x as f64, face.normal.y as f64, face.normal.z as f64);
            let first = hull.vertices_adj_to_face()[face.first_vertex_or_edge as usize];
            let p = hull.points()[first as usize];
            let d = n.dot(&Vector3::new(p.x as f64, p.y as f64, p.z as f64));
            if !planes.iter().any(|(m, e)| (m - n).norm() < 1e-4 && (e - d).abs() < 1e-5) {
                planes.push((n, d));
            }
        }
        // A convex mesh has every vertex on or inside every hull plane, and on the surface.
        let scale = vertices.iter().map(|v| v.coords.norm()).fold(0.0, f64::max).max(1e-3);
        for (i, v) in vertices.iter().enumerate() {
            let outside = planes.iter().map(|(n, d)| n.dot(&v.coords) - d).fold(f64::MIN, f64::max);
            if outside < -1e-4 * scale {
                return Err(geometry(format!(
                    "the mesh is not convex: vertex {i} at {:?} lies {:.3} mm inside the hull; \
                     give a convex mesh or a half-space file",
                    [v.x, v.y, v.z],
                    -outside * 1e3
                )));
            }
        }
        let lowest = planes
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.0.z.total_cmp(&b.1.0.z))
            .map(|(i, _)| i)
            .unwrap_or(0);
        let named = planes
            .into_iter()
            .enumerate()
            .map(|(i, (n, d))| (format!("face {i}"), n, d, i != lowest))
            .collect();
        Self::from_planes(
            path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
            default_coat_mm() * 1e-3,
            named,
            path,
        )
    }

    fn from_planes(
        name: String,
        coat_m: f64,
        planes: Vec<(String, Vector3<f64>, f64, bool)>,
        path: &Path,
    ) -> Result<Self, ObjectError> {
        let geometry = |problem: String| ObjectError::Geometry { path: path.to_owned(), problem };
        if planes.len() < 4 {
            return Err(geometry(format!(
                "{} half-spaces cannot bound a solid: a convex solid needs at least 4",
                planes.len()
            )));
        }
        check_bounded(&planes).map_err(geometry)?;
        let half_spaces: Vec<HalfSpace> = planes
            .iter()
            .map(|(_, normal, offset, _)| HalfSpace { normal: *normal, offset: *offset })
            .collect();
        let vertices = polytope::vertices(&half_spaces);
        if vertices.len() < 4 {
            return Err(geometry(
                "the half-spaces have no common interior: the solid is empty; check the offsets"
                    .into(),
            ));
        }
        let bounded = polytope::faces(&half_spaces, &vertices);
        let mut faces = Vec::with_capacity(planes.len());
        for (plane, (face_name, normal, offset, sandable)) in planes.into_iter().enumerate() {
            let Some(face) = bounded.iter().find(|f| f.plane == plane) else {
                let touching = vertices
                    .iter()
                    .filter(|v| (normal.dot(&v.coords) - offset).abs() < 1e-6)
                    .count();
                return Err(geometry(format!(
                    "face {face_name:?} touches the solid in {touching} vertices only, so it bounds \
                     no face: remove it or correct its offset"
                )));
            };
            faces.push(Face {
                name: face_name,
                normal,
                offset,
                polygon: face.polygon.clone(),
                area_m2: face.area_m2,
                centroid: face.centroid,
                sandable,
            });
        }
        let points: Vec<_> = vertices.iter().map(to_parry).collect();
        let hull = ConvexPolyhedron::from_convex_hull(&points)
            .ok_or_else(|| geometry("the solid is flat: it has no volume".into()))?;
        let (mesh_vertices, triangles) = hull.to_trimesh();
        let mesh = TriMesh::new(mesh_vertices, triangles)
            .map_err(|e| geometry(format!("its surface does not make a triangle mesh: {e}")))?;
        Ok(Self { name, coat_m, faces, vertices, hull, mesh })
    }

    /// The sandable faces, with their indices.
    pub fn sandable_faces(&self) -> impl Iterator<Item = (usize, &Face)> {
        self.faces.iter().enumerate().filter(|(_, f)| f.sandable)
    }

    /// The face whose outward normal is closest to `normal` (object frame).
    pub fn face_by_normal(&self, normal: &Vector3<f64>) -> usize {
        self.faces
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.normal.dot(normal).total_cmp(&b.1.normal.dot(normal)))
            .map(|(i, _)| i)
            .unwrap_or(0)
    }
}

/// A point as parry3d's f32 vector.
pub fn to_parry(p: &Point3<f64>) -> parry3d::math::Vector {
    parry3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32)
}

/// The solid is bounded iff no direction v ≠ 0 has n·v ≤ 0 for every normal, iff the origin is
/// inside the convex hull of the normals.
fn check_bounded(planes: &[(String, Vector3<f64>, f64, bool)]) -> Result<(), String> {
    let unbounded = "the half-spaces leave the solid unbounded (it extends to infinity in some \
                     direction): add faces that close it";
    let normals: Vec<_> = planes
        .iter()
        .map(|(_, n, _, _)| parry3d::math::Vector::new(n.x as f32, n.y as f32, n.z as f32))
        .collect();
    let hull = ConvexPolyhedron::from_convex_hull(&normals).ok_or_else(|| unbounded.to_owned())?;
    // The origin must lie strictly inside every face plane of the normals' hull.
    for face in hull.faces() {
        let first = hull.vertices_adj_to_face()[face.first_vertex_or_edge as usize];
        let p = hull.points()[first as usize];
        if face.normal.dot(p) <= 1e-6 {
            return Err(unbounded.to_owned());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn watch_box() -> Object {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../objects/watch_box.toml");
        Object::load(&path).expect("watch box loads")
    }

    #[test]
    fn the_watch_box_has_13_sandable_faces_with_the_vertex_counts_of_cell_md() {
        let object = watch_box();
        assert_eq!(object.faces.len(), 14);
        assert_eq!(object.sandable_faces().count(), 13);
        let count =
            |name: &str| object.faces.iter().find(|f| f.name == name).unwrap().polygon.len();
        assert_eq!(count("top"), 4);
        assert_eq!(count("side +x"), 4);
        assert_eq!(count("chamfer +x+y"), 5);
        assert_eq!(count("top chamfer +x"), 6);
        let top = object.faces.iter().find(|f| f.name == "top").unwrap();
        assert!((top.area_m2 - 0.104 * 0.074).abs() < 1e-9, "top area {}", top.area_m2);
        assert!((top.centroid - Point3::new(0.0, 0.0, 0.06)).norm() < 1e-9);
    }

    fn toml_error(text: &str) -> String {
        Object::from_toml(text, Path::new("bad.toml")).unwrap_err().to_string()
    }

    #[test]
    fn unbounded_empty_and_redundant_half_spaces_are_named() {
        let open_top = r#"
            name = "open"
            [[face]]
            name = "bottom"
            normal = [0, 0, -1]
            offset = 0
            [[face]]
            name = "a"
            normal = [1, 0, 0]
            offset = 1
            [[face]]
            name = "b"
            normal = [-1, 0, 0]
            offset = 1
            [[face]]
            name = "c"
            normal = [0, 1, 0]
            offset = 1
            [[face]]
            name = "d"
            normal = [0, -1, 0]
            offset = 1
        "#;
        let error = toml_error(open_top);
        assert!(error.contains("bad.toml") && error.contains("unbounded"), "{error}");
        let empty =
            open_top.to_owned() + "[[face]]\nname = \"top\"\nnormal = [0, 0, 1]\noffset = -1\n";
        assert!(toml_error(&empty).contains("empty"), "{}", toml_error(&empty));
        let redundant = open_top.to_owned()
            + "[[face]]\nname = \"top\"\nnormal = [0, 0, 1]\noffset = 1\n[[face]]\nname = \"far\"\nnormal = [1, 1, 1]\noffset = 10\n";
        let error = toml_error(&redundant);
        assert!(error.contains("\"far\"") && error.contains("bounds no face"), "{error}");
        assert!(toml_error("name = 1").contains("bad.toml"));
        assert!(toml_error("name = \"x\"\nface = []\nsurprise = 1").contains("surprise"));
    }

    #[test]
    fn a_convex_mesh_loads_and_a_non_convex_one_is_refused() {
        let cube: Vec<_> = (0..8)
            .map(|i| {
                Point3::new(
                    (i & 1) as f64 * 0.1 - 0.05,
                    ((i >> 1) & 1) as f64 * 0.1 - 0.05,
                    ((i >> 2) & 1) as f64 * 0.1,
                )
            })
            .collect();
        let object = Object::from_convex_mesh(&cube, Path::new("cube.ply")).unwrap();
        assert_eq!(object.faces.len(), 6);
        assert_eq!(object.sandable_faces().count(), 5);
        let mut dented = cube.clone();
        dented.push(Point3::new(0.0, 0.0, 0.05));
        let error =
            Object::from_convex_mesh(&dented, Path::new("dent.ply")).unwrap_err().to_string();
        assert!(error.contains("dent.ply") && error.contains("not convex"), "{error}");
    }
}

#[cfg(test)]
mod file_tests {
    use super::*;

    #[test]
    fn the_shipped_convex_ply_loads_with_its_faces() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../objects/frustum.ply");
        let object = Object::load(&path).unwrap();
        assert_eq!(object.faces.len(), 6);
        assert_eq!(object.sandable_faces().count(), 5);
        let held = object.faces.iter().find(|f| !f.sandable).unwrap();
        assert!((held.normal - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6);
        assert!((held.area_m2 - 0.1 * 0.08).abs() < 1e-6, "{}", held.area_m2);
    }

    #[test]
    fn the_overhang_box_loads_with_its_side_leaning_out_15_degrees() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../objects/overhang_box.toml");
        let object = Object::load(&path).unwrap();
        assert_eq!(object.faces.len(), 14);
        assert_eq!(object.sandable_faces().count(), 13);
        let side = object.faces.iter().find(|f| f.name == "overhang +x").unwrap();
        let below_horizon = (-side.normal.z).asin().to_degrees();
        assert!((below_horizon - 15.0).abs() < 1e-9, "{below_horizon}°");
        // It leans out as it goes up: 0.052 m from the centre at the bottom, x = 0.052 + z tan 15°
        // up to the top chamfer (x + z = 0.120).
        let tan = 15f64.to_radians().tan();
        let (bottom_edge, top_edge): (Vec<&Point3<f64>>, Vec<_>) =
            side.polygon.iter().partition(|v| v.z.abs() < 1e-9);
        assert_eq!((bottom_edge.len(), top_edge.len()), (2, 2), "{:?}", side.polygon);
        assert!(bottom_edge.iter().all(|v| (v.x - 0.052).abs() < 1e-9), "{bottom_edge:?}");
        let top_z = 0.068 / (1.0 + tan);
        for v in &top_edge {
            assert!((v.z - top_z).abs() < 1e-9 && (v.x - (0.052 + top_z * tan)).abs() < 1e-9);
        }
        // The footprint: 0.112 m × 0.090 m less the vertical chamfers' corners (12 mm at −x,
        // 4 mm at +x, where the side is 8 mm further in than the watch box's).
        let bottom = object.faces.iter().find(|f| !f.sandable).unwrap();
        let footprint = 0.112 * 0.09 - 0.012f64.powi(2) - 0.004f64.powi(2);
        assert!((bottom.area_m2 - footprint).abs() < 1e-9, "{} vs {footprint}", bottom.area_m2);
    }

    #[test]
    fn a_malformed_ply_is_named_with_the_problem() {
        let dir = std::env::temp_dir().join(format!("sandcell-ply-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("broken.ply");
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n",
        )
        .unwrap();
        let error = Object::load(&path).unwrap_err().to_string();
        assert!(error.contains("broken.ply"), "{error}");
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
        )
        .unwrap();
        let error = Object::load(&path).unwrap_err().to_string();
        assert!(error.contains("broken.ply") && error.contains("`y`"), "{error}");
        let text = Path::new("model.stl");
        assert!(Object::load(text).unwrap_err().to_string().contains(".toml"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
