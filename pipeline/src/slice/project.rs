//! Proj(p) of REFERENCE.md §3: the n nearest mesh vertices (k-d tree), a plane fitted to them,
//! orthogonal projection, containment in the 2-D convex hull of the neighbours; then the
//! projected point is snapped onto the mesh itself (closest point on the triangles around the
//! neighbours), which the paper's method lacks: it puts every layer point exactly on the
//! surface instead of on a local plane (an error of up to ~0.1 mm on tight curvature).

use std::collections::HashSet;
use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, SymmetricEigen};

use crate::mesh::Mesh;
use crate::vec3::Vec3;

type Tree = ImmutableKdTree<f64, 3>;

/// A point on the mesh with its interpolated outward normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub p: Vec3,
    pub n: Vec3,
}

/// Projection onto one mesh (built once, shared by all threads).
#[derive(Debug)]
pub struct Projector<'m> {
    mesh: &'m Mesh,
    tree: Tree,
    normals: Vec<Vec3>,
    /// Triangles around each vertex.
    vertex_triangles: Vec<Vec<u32>>,
    /// Boundary edges (a < b): used by exactly one triangle.
    boundary: HashSet<(u32, u32)>,
    k: NonZero<usize>,
    near_sq: f64,
    far_sq: f64,
}

/// Beyond the mesh's edge by more than this (mm), a snapped point counts as off the surface.
const EDGE_TOLERANCE_MM: f64 = 1e-3;

impl<'m> Projector<'m> {
    /// `k`: neighbours of the plane fit; a point whose nearest vertex is within `near_mm` skips
    /// the hull test; one whose nearest vertex is farther than `far_mm` is outside at once.
    pub fn new(mesh: &'m Mesh, k: usize, near_mm: f64, far_mm: f64) -> Self {
        let pts: Vec<[f64; 3]> = mesh.vertices.iter().map(|v| [v.x, v.y, v.z]).collect();
        // Construction fails only for an empty point set, which validation has excluded.
        let tree = Tree::new_from_slice(&pts).expect("a validated mesh has vertices");
        let mut vertex_triangles = vec![Vec::new(); mesh.vertices.len()];
        for (i, t) in mesh.triangles.iter().enumerate() {
            for &v in t {
                vertex_triangles[v as usize].push(i as u32);
            }
        }
        let boundary =
            mesh.edge_use().into_iter().filter(|(_, n)| *n == 1).map(|(e, _)| e).collect();
        Projector {
            mesh,
            tree,
            normals: mesh.vertex_normals(),
            vertex_triangles,
            boundary,
            k: NonZero::new(k.clamp(3, mesh.vertices.len().max(3)))
                .unwrap_or(NonZero::<usize>::MIN),
            near_sq: near_mm * near_mm,
            far_sq: far_mm * far_mm,
        }
    }

    pub fn mesh(&self) -> &Mesh {
        self.mesh
    }

    /// Proj(q): `None` when q lies beyond the surface (outside the neighbours' hull, beyond a
    /// boundary edge, or far from every vertex).
    pub fn project(&self, q: Vec3) -> Option<Sample> {
        let near =
            self.tree.query(&[q.x, q.y, q.z]).nearest_n::<SquaredEuclidean<f64>>(self.k).execute();
        let nearest = near.first()?.distance;
        if nearest > self.far_sq {
            return None;
        }
        let idx: Vec<u32> = near.iter().map(|n| n.item).collect();
        // Close to a vertex the point is inside (the plane fit of a sharp fold would fail the
        // hull test); the boundary check of the snap still catches the mesh's edges. Only
        // farther points pay for the plane fit and the hull.
        if nearest > self.near_sq {
            let pts: Vec<Vec3> = idx.iter().map(|&i| self.mesh.vertices[i as usize]).collect();
            let (centroid, normal) = fit_plane(&pts)?;
            let qp = q - normal * (q - centroid).dot(&normal);
            if !inside_hull(&pts, centroid, normal, qp) {
                return None;
            }
        }
        // The closest point of the mesh to q itself: at a sharp fold the fitted plane cuts
        // inside the corner, and snapping its projection would pull points along the fold.
        self.snap_from(q, &idx)
    }

    /// The closest point of the mesh to `q` among the triangles around its nearest vertices
    /// (no containment test beyond the boundary-edge check).
    pub fn snap(&self, q: Vec3) -> Option<Sample> {
        const SNAP_NEIGHBOURS: NonZero<usize> = NonZero::new(8).expect("8 > 0");
        let near = self
            .tree
            .query(&[q.x, q.y, q.z])
            .nearest_n::<SquaredEuclidean<f64>>(SNAP_NEIGHBOURS)
            .execute();
        let idx: Vec<u32> = near.iter().map(|n| n.item).collect();
        self.snap_from(q, &idx)
    }

    fn snap_from(&self, q: Vec3, near: &[u32]) -> Option<Sample> {
        let mut best: Option<(f64, u32, [f64; 3])> = None;
        // Triangles around the nearest few vertices are enough: the closest point of a
        // well-shaped mesh lies on one of them.
        for &v in near.iter().take(8) {
            for &t in &self.vertex_triangles[v as usize] {
                let [a, b, c] =
                    self.mesh.triangles[t as usize].map(|i| self.mesh.vertices[i as usize]);
                let (p, bary) = closest_on_triangle(q, a, b, c);
                let d = (p - q).norm_squared();
                if best.is_none_or(|(bd, bt, _)| d < bd || (d == bd && t < bt)) {
                    best = Some((d, t, bary));
                }
            }
        }
        let (_, t, bary) = best?;
        let tri = self.mesh.triangles[t as usize];
        let [a, b, c] = tri.map(|i| self.mesh.vertices[i as usize]);
        let p = a * bary[0] + b * bary[1] + c * bary[2];
        // On an edge of the triangle that is a boundary of the mesh, with q beyond it along
        // the surface: off the surface.
        for k in 0..3 {
            // Edge opposite vertex k has barycentric k = 0.
            if bary[k] <= 1e-12 {
                let (e0, e1) = (tri[(k + 1) % 3], tri[(k + 2) % 3]);
                if self.boundary.contains(&(e0.min(e1), e0.max(e1))) {
                    let face_n = (b - a).cross(&(c - a)).normalize();
                    let off = q - p;
                    let tangential = off - face_n * off.dot(&face_n);
                    if tangential.norm() > EDGE_TOLERANCE_MM {
                        return None;
                    }
                }
            }
        }
        let n = self.normals[tri[0] as usize] * bary[0]
            + self.normals[tri[1] as usize] * bary[1]
            + self.normals[tri[2] as usize] * bary[2];
        let n = n.try_normalize(1e-12).or_else(|| (b - a).cross(&(c - a)).try_normalize(0.0))?;
        Some(Sample { p, n })
    }
}

/// Least-squares plane (centroid, unit normal) through `pts`: the eigenvector of the smallest
/// eigenvalue of the scatter matrix (the SVD of the centred points).
pub fn fit_plane(pts: &[Vec3]) -> Option<(Vec3, Vec3)> {
    if pts.len() < 3 {
        return None;
    }
    let c = pts.iter().sum::<Vec3>() / pts.len() as f64;
    let mut m = Matrix3::zeros();
    for p in pts {
        let d = p - c;
        m += d * d.transpose();
    }
    let eig = SymmetricEigen::new(m);
    let (mut imin, mut vmin) = (0, f64::INFINITY);
    for (i, &v) in eig.eigenvalues.iter().enumerate() {
        if v < vmin {
            (imin, vmin) = (i, v);
        }
    }
    let n: Vec3 = eig.eigenvectors.column(imin).into_owned();
    n.try_normalize(0.0).map(|n| (c, n))
}

/// Is `q` (in the plane) inside the convex hull of `pts` projected into the plane?
fn inside_hull(pts: &[Vec3], c: Vec3, n: Vec3, q: Vec3) -> bool {
    let e1 = n.cross(&if n.x.abs() < 0.9 { Vec3::x() } else { Vec3::y() }).normalize();
    let e2 = n.cross(&e1);
    let to2 = |p: Vec3| {
        let d = p - c;
        (d.dot(&e1), d.dot(&e2))
    };
    let mut p2: Vec<(f64, f64)> = pts.iter().map(|&p| to2(p)).collect();
    let hull = convex_hull(&mut p2);
    if hull.len() < 3 {
        return false;
    }
    let (qx, qy) = to2(q);
    // Counter-clockwise hull: q is inside when left of (or on) every edge.
    let scale = hull.iter().fold(0.0f64, |m, p| m.max(p.0.abs()).max(p.1.abs())).max(1.0);
    let eps = 1e-9 * scale * scale;
    (0..hull.len()).all(|i| {
        let (a, b) = (hull[i], hull[(i + 1) % hull.len()]);
        (b.0 - a.0) * (qy - a.1) - (b.1 - a.1) * (qx - a.0) >= -eps
    })
}

/// Andrew's monotone chain; returns the hull counter-clockwise without repeated points.
fn convex_hull(p: &mut [(f64, f64)]) -> Vec<(f64, f64)> {
    p.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(p.len() + 1);
    for &q in p.iter() {
        while hull.len() >= 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0 {
            hull.pop();
        }
        hull.push(q);
    }
    let lower = hull.len() + 1;
    for &q in p.iter().rev().skip(1) {
        while hull.len() >= lower && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0 {
            hull.pop();
        }
        hull.push(q);
    }
    hull.pop();
    hull
}

/// Closest point on triangle abc to p (Ericson, Real-Time Collision Detection §5.1.5), with its
/// barycentric coordinates.
pub fn closest_on_triangle(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> (Vec3, [f64; 3]) {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, [1.0, 0.0, 0.0]);
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return (b, [0.0, 1.0, 0.0]);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (a + ab * v, [1.0 - v, v, 0.0]);
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return (c, [0.0, 0.0, 1.0]);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (a + ac * w, [1.0 - w, 0.0, w]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (b + (c - b) * w, [0.0, 1.0 - w, w]);
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    (a + ab * v + ac * w, [1.0 - v - w, v, w])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vec3::v3;

    #[test]
    fn closest_point_regions() {
        let (a, b, c) = (v3(0.0, 0.0, 0.0), v3(1.0, 0.0, 0.0), v3(0.0, 1.0, 0.0));
        let (p, bary) = closest_on_triangle(v3(0.25, 0.25, 2.0), a, b, c);
        assert!((p - v3(0.25, 0.25, 0.0)).norm() < 1e-15);
        assert!((bary[0] - 0.5).abs() < 1e-15);
        let (p, bary) = closest_on_triangle(v3(0.5, -1.0, 0.0), a, b, c);
        assert!((p - v3(0.5, 0.0, 0.0)).norm() < 1e-15);
        assert_eq!(bary[2], 0.0);
        let (p, _) = closest_on_triangle(v3(2.0, 2.0, 0.0), a, b, c);
        assert!((p - v3(0.5, 0.5, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn plane_fit_and_hull() {
        let pts: Vec<Vec3> = (0..25)
            .map(|i| v3(f64::from(i % 5), f64::from(i / 5), 0.1 * f64::from(i % 5)))
            .collect();
        let (c, n) = fit_plane(&pts).unwrap();
        let expected = v3(-0.1, 0.0, 1.0).normalize();
        assert!(n.dot(&expected).abs() > 1.0 - 1e-12, "{n}");
        assert!(inside_hull(&pts, c, n, v3(2.0, 2.0, 0.2)));
        assert!(!inside_hull(&pts, c, n, v3(4.2, 2.0, 0.42)));
        assert!(!inside_hull(&pts, c, n, v3(2.0, -0.1, 0.2)));
    }
}
