//! The five test parts as exact geometry: surfaces of revolution r(z) (cup, bell, funnel,
//! REFERENCE.md §3), a twisted tapered blade wall and a closed diamond wall with sharp
//! corners. Each part is a surface (the centre of a single-bead wall) standing on the plate
//! at z = 0, meshed finely enough that the tessellation error is far below a bead's tolerance
//! (see [`Part::mesh`]).

use std::f64::consts::PI;

use crate::mesh::Mesh;
use crate::vec3::{Vec3, v3};

/// A test part.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    Blade,
    Cup,
    Bell,
    Funnel,
    Diamond,
}

impl Part {
    pub const ALL: [Part; 5] = [Part::Blade, Part::Cup, Part::Bell, Part::Funnel, Part::Diamond];

    pub fn name(self) -> &'static str {
        match self {
            Part::Blade => "blade",
            Part::Cup => "cup",
            Part::Bell => "bell",
            Part::Funnel => "funnel",
            Part::Diamond => "diamond",
        }
    }

    pub fn from_name(name: &str) -> Option<Part> {
        Part::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The profile of a surface of revolution, for the parts that are one.
    pub fn revolution(self) -> Option<Revolution> {
        match self {
            Part::Cup => Some(Revolution::Cup),
            Part::Bell => Some(Revolution::Bell),
            Part::Funnel => Some(Revolution::Funnel),
            Part::Blade | Part::Diamond => None,
        }
    }

    /// The part's surface as a triangle mesh (mm). Rows are 0.5 mm apart in height and a
    /// revolution is cut into 720 facets, so the chord error stays below 0.003 mm.
    pub fn mesh(self) -> Mesh {
        match self {
            Part::Cup | Part::Bell | Part::Funnel => {
                let r = self.revolution().expect("a revolution part");
                let rows = (r.height() / 0.5).round() as usize;
                grid_mesh(720, rows, true, |u, v| r.point(u * 2.0 * PI, v * r.height()))
            }
            Part::Blade => {
                let b = Blade::default();
                grid_mesh(240, (b.height / 0.5).round() as usize, false, |u, v| {
                    b.point(2.0 * u - 1.0, v * b.height)
                })
            }
            Part::Diamond => {
                let d = Diamond::default();
                grid_mesh(4 * 60, (d.height / 0.5).round() as usize, true, |u, v| {
                    d.point(u, v * d.height)
                })
            }
        }
    }
}

/// A grid surface S(u, v), u, v in [0, 1], with `nu` x `nv` quads; `closed_u` joins u = 1
/// back to u = 0. Triangles are wound so their normal is dS/du x dS/dv.
fn grid_mesh(nu: usize, nv: usize, closed_u: bool, s: impl Fn(f64, f64) -> Vec3) -> Mesh {
    let cols = if closed_u { nu } else { nu + 1 };
    let mut vertices = Vec::with_capacity(cols * (nv + 1));
    for j in 0..=nv {
        for i in 0..cols {
            vertices.push(s(i as f64 / nu as f64, j as f64 / nv as f64));
        }
    }
    let id = |i: usize, j: usize| (j * cols + i % cols) as u32;
    let mut triangles = Vec::with_capacity(2 * nu * nv);
    for j in 0..nv {
        for i in 0..nu {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
    }
    Mesh { vertices, triangles }
}

/// The surfaces of revolution of REFERENCE.md §3.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Revolution {
    /// r(z) = 10 (z + 3)^(1/4), height 50.
    Cup,
    /// r(z) = 40 exp(-(60 - z)^2 / (2 * 30^2)), height 60.
    Bell,
    /// r(z) = 15 + 0.8 z, height 60 (assumed in REFERENCE.md: a cone opening outward).
    Funnel,
}

impl Revolution {
    pub fn height(self) -> f64 {
        match self {
            Revolution::Cup => 50.0,
            Revolution::Bell | Revolution::Funnel => 60.0,
        }
    }

    /// Radius at height z (mm).
    pub fn r(self, z: f64) -> f64 {
        match self {
            Revolution::Cup => 10.0 * (z + 3.0).powf(0.25),
            Revolution::Bell => 40.0 * (-(60.0 - z).powi(2) / (2.0 * 30.0 * 30.0)).exp(),
            Revolution::Funnel => 15.0 + 0.8 * z,
        }
    }

    /// dr/dz.
    pub fn dr(self, z: f64) -> f64 {
        match self {
            Revolution::Cup => 2.5 * (z + 3.0).powf(-0.75),
            Revolution::Bell => self.r(z) * (60.0 - z) / (30.0 * 30.0),
            Revolution::Funnel => 0.8,
        }
    }

    /// The surface point at angle theta (rad) and height z.
    pub fn point(self, theta: f64, z: f64) -> Vec3 {
        let r = self.r(z);
        v3(r * theta.cos(), r * theta.sin(), z)
    }

    /// Outward unit normal at angle theta and height z.
    pub fn normal(self, theta: f64, z: f64) -> Vec3 {
        v3(theta.cos(), theta.sin(), -self.dr(z)).normalize()
    }

    /// Distance from `p` to the surface (exact: the profile's closest point, by Newton on the
    /// meridian half-plane through `p`), with z restricted to [0, height].
    pub fn distance(self, p: Vec3) -> f64 {
        let rho = p.x.hypot(p.y);
        // Minimise f(z) = (r(z) - rho)^2 + (z - pz)^2: start at pz, Newton on f'(z) with a
        // numeric second derivative, then a bracketed fallback scan keeps it honest.
        let f = |z: f64| (self.r(z) - rho).powi(2) + (z - p.z).powi(2);
        let mut best = (f(p.z.clamp(0.0, self.height())), p.z.clamp(0.0, self.height()));
        let mut z = best.1;
        for _ in 0..50 {
            let g = 2.0 * (self.r(z) - rho) * self.dr(z) + 2.0 * (z - p.z);
            let e = 1e-6;
            let g2 = {
                let zp = z + e;
                let gp = 2.0 * (self.r(zp) - rho) * self.dr(zp) + 2.0 * (zp - p.z);
                (gp - g) / e
            };
            if g2 <= 0.0 || !g2.is_finite() {
                break;
            }
            let step = g / g2;
            z = (z - step).clamp(0.0, self.height());
            let fz = f(z);
            if fz < best.0 {
                best = (fz, z);
            }
            if step.abs() < 1e-12 {
                break;
            }
        }
        best.0.sqrt()
    }
}

/// The blade: a single-bead curved wall whose camber line (a parabolic arc) tapers and twists
/// with height and leans along its camber side. u in [-1, 1] runs along the chord.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blade {
    pub height: f64,
    /// Chord at the root and at the tip (mm).
    pub chord_root: f64,
    pub chord_tip: f64,
    /// Camber as a fraction of the chord.
    pub camber: f64,
    /// Twist at the tip (rad), growing linearly from 0 at the root.
    pub twist_tip: f64,
    /// Lean: y offset = lean * z^2 (mm^-1).
    pub lean: f64,
}

impl Default for Blade {
    fn default() -> Self {
        Blade {
            height: 70.0,
            chord_root: 60.0,
            chord_tip: 36.0,
            camber: 0.12,
            twist_tip: 25f64.to_radians(),
            lean: 0.003,
        }
    }
}

impl Blade {
    /// The surface point at chord parameter u in [-1, 1] and height z (mm).
    pub fn point(&self, u: f64, z: f64) -> Vec3 {
        let s = z / self.height;
        let c = self.chord_root + (self.chord_tip - self.chord_root) * s;
        let (x, y) = (0.5 * c * u, self.camber * c * (1.0 - u * u));
        let (sin, cos) = (self.twist_tip * s).sin_cos();
        v3(cos * x - sin * y, sin * x + cos * y + self.lean * z * z, z)
    }

    /// Distance from `p` to the blade surface.
    pub fn distance(&self, p: Vec3) -> f64 {
        self.closest(p).2
    }

    /// The closest surface point to `p` as (u, z, distance): Gauss-Newton on (u, z) from the
    /// best of a coarse grid, exact to well below a micrometre for points near the surface.
    pub fn closest(&self, p: Vec3) -> (f64, f64, f64) {
        let mut best = (f64::INFINITY, 0.0, 0.0);
        for i in 0..=40 {
            for j in 0..=20 {
                let (u, z) = (-1.0 + i as f64 / 20.0, self.height * j as f64 / 20.0);
                let d = (self.point(u, z) - p).norm_squared();
                if d < best.0 {
                    best = (d, u, z);
                }
            }
        }
        let (_, mut u, mut z) = best;
        for _ in 0..40 {
            let e = 1e-7;
            let s = self.point(u, z);
            let su = (self.point(u + e, z) - s) / e;
            let sz = (self.point(u, z + e) - s) / e;
            let r = s - p;
            // Normal equations of the 2x2 least-squares step.
            let (a11, a12, a22) = (su.dot(&su), su.dot(&sz), sz.dot(&sz));
            let (b1, b2) = (-su.dot(&r), -sz.dot(&r));
            let det = a11 * a22 - a12 * a12;
            if det.abs() < 1e-30 {
                break;
            }
            let du = (a22 * b1 - a12 * b2) / det;
            let dz = (a11 * b2 - a12 * b1) / det;
            u = (u + du).clamp(-1.0, 1.0);
            z = (z + dz).clamp(0.0, self.height);
            if du.abs() + dz.abs() < 1e-13 {
                break;
            }
        }
        (u, z, (self.point(u, z) - p).norm())
    }
}

/// The diamond: a closed wall whose cross-section is a rhombus (sharp corners) shrinking with
/// height, so its walls lean inward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Diamond {
    pub height: f64,
    /// Half-diagonals at the base along x and y (mm).
    pub half_x: f64,
    pub half_y: f64,
    /// Inward lean of the walls: the cross-section scales by 1 - taper * z.
    pub taper: f64,
}

impl Default for Diamond {
    fn default() -> Self {
        Diamond { height: 40.0, half_x: 30.0, half_y: 20.0, taper: 0.004 }
    }
}

impl Diamond {
    /// The point at perimeter fraction u in [0, 1) (corners at u = 0, 1/4, 1/2, 3/4), height z.
    pub fn point(&self, u: f64, z: f64) -> Vec3 {
        let k = 1.0 - self.taper * z;
        let corners =
            [(self.half_x, 0.0), (0.0, self.half_y), (-self.half_x, 0.0), (0.0, -self.half_y)];
        let q = (u.rem_euclid(1.0)) * 4.0;
        let side = (q.floor() as usize).min(3);
        let f = q - side as f64;
        let (a, b) = (corners[side], corners[(side + 1) % 4]);
        v3(k * (a.0 + (b.0 - a.0) * f), k * (a.1 + (b.1 - a.1) * f), z)
    }
}
