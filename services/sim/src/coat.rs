//! The lacquer coat: a grid of thickness cells on every sandable face, worn by Preston's law.

use nalgebra::{Point3, Vector3};

use crate::object::{Face, Object};

/// One cell of a face's coat grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cell {
    /// Centre on the face's substrate plane, object frame, m.
    pub centre: Point3<f64>,
    /// Area, m².
    pub area_m2: f64,
    /// Remaining coat thickness, m.
    pub thickness_m: f64,
}

/// The coat grid of one face.
#[derive(Debug, Clone, PartialEq)]
pub struct FaceCoat {
    /// Index of the face in [`Object::faces`].
    pub face: usize,
    /// In-plane axes of the grid (object frame): u, v with u × v = normal.
    pub axes: (Vector3<f64>, Vector3<f64>),
    /// Grid origin (a corner of the polygon's bounding box in (u, v)), m.
    pub origin_uv: (f64, f64),
    /// Cell edge length, m.
    pub cell_m: f64,
    /// Grid size in cells along u and v.
    pub size: (usize, usize),
    /// Cell index of each grid position (row-major over v, then u), or `usize::MAX` outside the
    /// polygon.
    pub index: Vec<usize>,
    /// The cells inside the polygon.
    pub cells: Vec<Cell>,
    /// The corners of the rectangle (in u, v) around the cells' centres, on the substrate
    /// plane, object frame: every centre is a convex combination of them, so no cell reaches
    /// farther in any direction than they do.
    pub corners: [Point3<f64>; 4],
}

impl FaceCoat {
    fn new(face_index: usize, face: &Face, cell_target_m: f64, thickness_m: f64) -> Self {
        let n = face.normal;
        let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let u = (helper - n * n.dot(&helper)).normalize();
        let v = n.cross(&u);
        let project = |p: &Point3<f64>| (p.coords.dot(&u), p.coords.dot(&v));
        let uv: Vec<_> = face.polygon.iter().map(project).collect();
        let (min_u, max_u) =
            uv.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
        let (min_v, max_v) =
            uv.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
        // Cells of about `cell_target_m`, fitted to the face so no strip is left out.
        let nu = ((max_u - min_u) / cell_target_m).ceil().max(1.0) as usize;
        let nv = ((max_v - min_v) / cell_target_m).ceil().max(1.0) as usize;
        let cell_m = ((max_u - min_u) / nu as f64).max((max_v - min_v) / nv as f64);
        let (nu, nv) = (
            ((max_u - min_u) / cell_m).ceil().max(1.0) as usize,
            ((max_v - min_v) / cell_m).ceil().max(1.0) as usize,
        );
        let mut index = vec![usize::MAX; nu * nv];
        let mut cells = Vec::new();
        for j in 0..nv {
            for i in 0..nu {
                let cu = min_u + (i as f64 + 0.5) * cell_m;
                let cv = min_v + (j as f64 + 0.5) * cell_m;
                if point_in_convex_polygon((cu, cv), &uv) {
                    index[j * nu + i] = cells.len();
                    let centre = Point3::from(u * cu + v * cv + n * face.offset);
                    cells.push(Cell { centre, area_m2: cell_m * cell_m, thickness_m });
                }
            }
        }
        let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
        for cell in &cells {
            let (cu, cv) = project(&cell.centre);
            (lo, hi) = ((lo.0.min(cu), lo.1.min(cv)), (hi.0.max(cu), hi.1.max(cv)));
        }
        let corner = |cu: f64, cv: f64| Point3::from(u * cu + v * cv + n * face.offset);
        let corners = if cells.is_empty() {
            [Point3::from(n * face.offset); 4]
        } else {
            [corner(lo.0, lo.1), corner(hi.0, lo.1), corner(hi.0, hi.1), corner(lo.0, hi.1)]
        };
        // Scale the cell areas so they add up to the face's exact area.
        let total: f64 = cells.iter().map(|c| c.area_m2).sum();
        if total > 0.0 {
            for cell in &mut cells {
                cell.area_m2 *= face.area_m2 / total;
            }
        }
        Self {
            face: face_index,
            axes: (u, v),
            origin_uv: (min_u, min_v),
            cell_m,
            size: (nu, nv),
            index,
            cells,
            corners,
        }
    }

    /// The cell under a point of the face (object frame). A point in a strip along the
    /// polygon's edge, whose grid square has its centre outside the polygon, belongs to the
    /// nearest cell within two squares; `None` farther out.
    pub fn cell_at(&self, p: &Point3<f64>) -> Option<usize> {
        let (u, v) = (p.coords.dot(&self.axes.0), p.coords.dot(&self.axes.1));
        let i = ((u - self.origin_uv.0) / self.cell_m).floor() as i64;
        let j = ((v - self.origin_uv.1) / self.cell_m).floor() as i64;
        let at = |i: i64, j: i64| -> Option<usize> {
            if i < 0 || j < 0 || i as usize >= self.size.0 || j as usize >= self.size.1 {
                return None;
            }
            let k = self.index[j as usize * self.size.0 + i as usize];
            (k != usize::MAX).then_some(k)
        };
        if let Some(k) = at(i, j) {
            return Some(k);
        }
        for ring in 1..=2i64 {
            let mut best: Option<(f64, usize)> = None;
            for dj in -ring..=ring {
                for di in -ring..=ring {
                    if di.abs() != ring && dj.abs() != ring {
                        continue;
                    }
                    if let Some(k) = at(i + di, j + dj) {
                        let d = (self.cells[k].centre - p).norm_squared();
                        if best.is_none_or(|b| d < b.0) {
                            best = Some((d, k));
                        }
                    }
                }
            }
            if let Some((_, k)) = best {
                return Some(k);
            }
        }
        None
    }

    /// Fraction of the face's area whose coat is thinner than `threshold_m`.
    pub fn cleared_fraction(&self, threshold_m: f64) -> f64 {
        let total: f64 = self.cells.iter().map(|c| c.area_m2).sum();
        let cleared: f64 =
            self.cells.iter().filter(|c| c.thickness_m < threshold_m).map(|c| c.area_m2).sum();
        if total > 0.0 { cleared / total } else { 0.0 }
    }

    /// Largest remaining thickness, m.
    pub fn max_thickness_m(&self) -> f64 {
        self.cells.iter().map(|c| c.thickness_m).fold(0.0, f64::max)
    }
}

/// Whether a 2-D point lies inside a convex polygon given counter-clockwise or clockwise.
fn point_in_convex_polygon(p: (f64, f64), polygon: &[(f64, f64)]) -> bool {
    let mut sign = 0.0;
    for k in 0..polygon.len() {
        let a = polygon[k];
        let b = polygon[(k + 1) % polygon.len()];
        let cross = (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0);
        if cross.abs() < 1e-15 {
            continue;
        }
        if sign == 0.0 {
            sign = cross.signum();
        } else if cross.signum() != sign {
            return false;
        }
    }
    true
}

/// The coat of a whole object.
#[derive(Debug, Clone, PartialEq)]
pub struct Coat {
    /// One grid per sandable face.
    pub faces: Vec<FaceCoat>,
    /// Initial thickness, m.
    pub initial_m: f64,
}

impl Coat {
    /// A fresh coat of `object.coat_m` on every sandable face, in cells of about `cell_m`.
    pub fn new(object: &Object, cell_m: f64) -> Self {
        let faces = object
            .sandable_faces()
            .map(|(i, face)| FaceCoat::new(i, face, cell_m, object.coat_m))
            .collect();
        Self { faces, initial_m: object.coat_m }
    }

    /// The grid of face `face` (index into the object's faces), if it is sandable.
    pub fn face(&self, face: usize) -> Option<&FaceCoat> {
        self.faces.iter().find(|f| f.face == face)
    }

    /// The grid of face `face`, mutable.
    pub fn face_mut(&mut self, face: usize) -> Option<&mut FaceCoat> {
        self.faces.iter_mut().find(|f| f.face == face)
    }

    /// Remaining thickness at a point of face `face` (object frame), m; 0 off the grid.
    pub fn thickness_at(&self, face: usize, p: &Point3<f64>) -> f64 {
        self.face(face)
            .and_then(|grid| grid.cell_at(p).map(|k| grid.cells[k].thickness_m))
            .unwrap_or(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn grids_cover_each_face_with_cells_of_about_5_mm_and_the_exact_area() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../objects/watch_box.toml");
        let object = Object::load(&path).unwrap();
        let coat = Coat::new(&object, 0.005);
        assert_eq!(coat.faces.len(), 13);
        for grid in &coat.faces {
            let face = &object.faces[grid.face];
            let area: f64 = grid.cells.iter().map(|c| c.area_m2).sum();
            assert!((area - face.area_m2).abs() < 1e-12, "{}", face.name);
            assert!(
                grid.cell_m <= 0.005 + 1e-12 && grid.cell_m > 0.0025,
                "{}: {}",
                face.name,
                grid.cell_m
            );
            assert!(!grid.cells.is_empty(), "{}", face.name);
            for cell in &grid.cells {
                assert!((face.normal.dot(&cell.centre.coords) - face.offset).abs() < 1e-12);
                assert_eq!(
                    grid.cell_at(&cell.centre).map(|k| grid.cells[k].centre),
                    Some(cell.centre)
                );
            }
        }
    }
}
