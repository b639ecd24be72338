//! Triangle meshes: reading and writing STL (binary and ASCII), OBJ and PLY, unit scaling and
//! validation. Coordinates are millimetres in the part frame once a mesh is loaded.

use std::collections::HashMap;
use std::io::{BufRead, Cursor, Write};
use std::path::Path;

use crate::error::{Error, MeshProblem, Result};
use crate::vec3::{Vec3, v3};

/// Length unit of a mesh file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Units {
    #[default]
    Mm,
    Inch,
}

impl Units {
    /// Millimetres per file unit.
    pub fn scale_to_mm(self) -> f64 {
        match self {
            Units::Mm => 1.0,
            Units::Inch => 25.4,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Units::Mm => "mm",
            Units::Inch => "in",
        }
    }
}

impl std::str::FromStr for Units {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "mm" => Ok(Units::Mm),
            "in" | "inch" => Ok(Units::Inch),
            other => Err(format!("unknown units {other:?} (expected mm or in)")),
        }
    }
}

/// Mesh file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    StlBinary,
    StlAscii,
    Obj,
    Ply,
}

impl Format {
    /// The format for a file name: `.stl` is binary STL (use [`Format::StlAscii`] explicitly).
    pub fn from_path(path: &Path) -> Result<Self> {
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
        match ext.as_str() {
            "stl" => Ok(Format::StlBinary),
            "obj" => Ok(Format::Obj),
            "ply" => Ok(Format::Ply),
            _ => Err(Error::mesh(path.display().to_string(), MeshProblem::Format(ext))),
        }
    }
}

/// Plausible overall size of a WAAM part (mm): outside it, units are probably wrong.
const PLAUSIBLE_EXTENT_MM: (f64, f64) = (5.0, 5000.0);

/// An indexed triangle mesh (mm).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Mesh {
    pub vertices: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Reads, welds bit-identical vertices, scales to mm and validates a mesh file.
    pub fn read(path: impl AsRef<Path>, units: Units) -> Result<Mesh> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let bytes = std::fs::read(path)
            .map_err(|e| Error::Io { path: path.to_path_buf(), message: e.to_string() })?;
        let mesh = Self::parse(&bytes, Format::from_path(path)?, &name)?;
        let mesh = mesh.welded().scaled(units.scale_to_mm());
        mesh.validate(&name, units)?;
        Ok(mesh)
    }

    /// Parses mesh bytes in `format` (file units, not validated). `.stl` bytes may be either
    /// binary or ASCII whatever `format` says.
    pub fn parse(bytes: &[u8], format: Format, name: &str) -> Result<Mesh> {
        let parse_err = |m: String| Error::mesh(name, MeshProblem::Parse(m));
        match format {
            Format::StlBinary | Format::StlAscii => parse_stl(bytes).map_err(parse_err),
            Format::Obj => parse_obj(bytes).map_err(parse_err),
            Format::Ply => parse_ply(bytes).map_err(parse_err),
        }
    }

    /// The mesh (mm) encoded in `format`, in memory (for log attachments).
    pub fn encode(&self, format: Format) -> std::io::Result<Vec<u8>> {
        let mut out = Vec::new();
        match format {
            Format::StlBinary => {
                let tris: Vec<stl_io::Triangle> = self.stl_triangles();
                stl_io::write_stl(&mut out, tris.iter())?;
            }
            Format::StlAscii => self.write_ascii_stl(&mut out)?,
            Format::Obj => self.write_obj(&mut out)?,
            Format::Ply => self.write_ply(&mut out)?,
        }
        Ok(out)
    }

    /// Writes the mesh (mm) in `format`, through a temporary file renamed into place, so a
    /// failed write leaves nothing half-written.
    pub fn write(&self, path: impl AsRef<Path>, format: Format) -> Result<()> {
        let path = path.as_ref();
        let io_err =
            |e: std::io::Error| Error::Io { path: path.to_path_buf(), message: e.to_string() };
        let out = self.encode(format).map_err(io_err)?;
        let tmp = path.with_extension("partial");
        std::fs::write(&tmp, &out).map_err(io_err)?;
        std::fs::rename(&tmp, path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            io_err(e)
        })
    }

    fn stl_triangles(&self) -> Vec<stl_io::Triangle> {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize]);
                let n = (b - a).cross(&(c - a)).try_normalize(0.0).unwrap_or_default();
                stl_io::Triangle {
                    normal: stl_io::Vector::new([n.x as f32, n.y as f32, n.z as f32]),
                    vertices: [a, b, c]
                        .map(|p| stl_io::Vector::new([p.x as f32, p.y as f32, p.z as f32])),
                }
            })
            .collect()
    }

    fn write_ascii_stl(&self, out: &mut Vec<u8>) -> std::io::Result<()> {
        writeln!(out, "solid waam")?;
        for t in self.stl_triangles() {
            let n = t.normal.0;
            writeln!(out, "  facet normal {:e} {:e} {:e}", n[0], n[1], n[2])?;
            writeln!(out, "    outer loop")?;
            for v in t.vertices {
                writeln!(out, "      vertex {:e} {:e} {:e}", v.0[0], v.0[1], v.0[2])?;
            }
            writeln!(out, "    endloop")?;
            writeln!(out, "  endfacet")?;
        }
        writeln!(out, "endsolid waam")
    }

    fn write_obj(&self, out: &mut Vec<u8>) -> std::io::Result<()> {
        writeln!(out, "# waam mesh, mm")?;
        for v in &self.vertices {
            writeln!(out, "v {:?} {:?} {:?}", v.x, v.y, v.z)?;
        }
        for t in &self.triangles {
            writeln!(out, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
        }
        Ok(())
    }

    fn write_ply(&self, out: &mut Vec<u8>) -> std::io::Result<()> {
        use ply_rs_bw::ply::{
            Addable, DefaultElement, ElementDef, Encoding, Ply, Property, PropertyDef,
            PropertyType, ScalarType,
        };
        let mut ply = Ply::<DefaultElement>::new();
        ply.header.encoding = Encoding::BinaryLittleEndian;
        let mut ve = ElementDef::new("vertex".to_string());
        for n in ["x", "y", "z"] {
            ve.properties
                .add(PropertyDef::new(n.to_string(), PropertyType::Scalar(ScalarType::Double)));
        }
        ply.header.elements.add(ve);
        let mut fe = ElementDef::new("face".to_string());
        fe.properties.add(PropertyDef::new(
            "vertex_indices".to_string(),
            PropertyType::List(ScalarType::UChar, ScalarType::UInt),
        ));
        ply.header.elements.add(fe);
        let verts = self
            .vertices
            .iter()
            .map(|v| {
                let mut e = DefaultElement::new();
                e.insert("x".to_string(), Property::Double(v.x));
                e.insert("y".to_string(), Property::Double(v.y));
                e.insert("z".to_string(), Property::Double(v.z));
                e
            })
            .collect();
        let faces = self
            .triangles
            .iter()
            .map(|t| {
                let mut e = DefaultElement::new();
                e.insert("vertex_indices".to_string(), Property::ListUInt(t.to_vec()));
                e
            })
            .collect();
        ply.payload.insert("vertex".to_string(), verts);
        ply.payload.insert("face".to_string(), faces);
        ply_rs_bw::writer::Writer::new().write_ply(out, &mut ply)?;
        Ok(())
    }

    /// The mesh with bit-identical vertices merged (OBJ and PLY exports often repeat them per
    /// face, which would hide the connectivity the slicer needs).
    pub fn welded(&self) -> Mesh {
        let mut index: HashMap<[u64; 3], u32> = HashMap::with_capacity(self.vertices.len());
        let mut vertices = Vec::with_capacity(self.vertices.len());
        let remap: Vec<u32> = self
            .vertices
            .iter()
            .map(|v| {
                // -0.0 and 0.0 are the same point.
                let key = [v.x, v.y, v.z].map(|c| (c + 0.0).to_bits());
                *index.entry(key).or_insert_with(|| {
                    vertices.push(*v);
                    (vertices.len() - 1) as u32
                })
            })
            .collect();
        let triangles = self
            .triangles
            .iter()
            .map(|t| t.map(|i| remap.get(i as usize).copied().unwrap_or(u32::MAX)))
            .collect();
        Mesh { vertices, triangles }
    }

    /// The mesh scaled by `s`.
    pub fn scaled(mut self, s: f64) -> Mesh {
        if s != 1.0 {
            for v in &mut self.vertices {
                *v *= s;
            }
        }
        self
    }

    /// The mesh moved by `d`.
    pub fn translated(mut self, d: Vec3) -> Mesh {
        for v in &mut self.vertices {
            *v += d;
        }
        self
    }

    /// Axis-aligned bounds (min, max); zeros for an empty mesh.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        let mut lo = Vec3::repeat(f64::INFINITY);
        let mut hi = Vec3::repeat(f64::NEG_INFINITY);
        for v in &self.vertices {
            lo = lo.inf(v);
            hi = hi.sup(v);
        }
        if self.vertices.is_empty() { (Vec3::zeros(), Vec3::zeros()) } else { (lo, hi) }
    }

    /// Checks that the mesh can be sliced: not empty, finite, indices in range, no degenerate
    /// or duplicate triangles, manifold edges, a plausible size in `units`.
    pub fn validate(&self, source_name: &str, units: Units) -> Result<()> {
        let err = |p| Err(Error::mesh(source_name, p));
        if self.triangles.is_empty() {
            return err(MeshProblem::Empty);
        }
        for (index, v) in self.vertices.iter().enumerate() {
            if !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()) {
                return err(MeshProblem::NonFinite { index, value: [v.x, v.y, v.z] });
            }
        }
        let count = self.vertices.len();
        for (index, t) in self.triangles.iter().enumerate() {
            if let Some(&vertex) = t.iter().find(|&&i| i as usize >= count) {
                return err(MeshProblem::BadIndex { index, vertex, count });
            }
        }
        let (lo, hi) = self.bounds();
        let extent = (hi - lo).max();
        // Degenerate: repeated vertex or area negligible against the part's size.
        let min_area = (extent * 1e-9).powi(2).max(f64::MIN_POSITIVE);
        for (index, t) in self.triangles.iter().enumerate() {
            let area = self.triangle_area(index);
            if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] || area <= min_area {
                return err(MeshProblem::Degenerate { index, area_mm2: area });
            }
        }
        let mut seen: HashMap<[u32; 3], usize> = HashMap::with_capacity(self.triangles.len());
        for (index, t) in self.triangles.iter().enumerate() {
            let mut key = *t;
            key.sort_unstable();
            if let Some(&first) = seen.get(&key) {
                return err(MeshProblem::Duplicate { first, second: index });
            }
            seen.insert(key, index);
        }
        let edges = self.edge_use();
        let mut bad: Vec<_> = edges.iter().filter(|(_, n)| **n > 2).collect();
        bad.sort();
        if let Some(&(&(a, b), &count)) = bad.first() {
            return err(MeshProblem::NonManifold { a, b, count });
        }
        let (min, max) = PLAUSIBLE_EXTENT_MM;
        if extent < min || extent > max {
            let hint = match (units, extent < min) {
                (Units::Mm, true) => "is the file in inches? use --units in",
                (Units::Inch, false) => "is the file already in mm? use --units mm",
                (_, true) => "is the file in a smaller unit than it says?",
                (_, false) => "is the file in a larger unit than it says (µm)?",
            };
            return err(MeshProblem::Units { extent_mm: extent, units: units.name(), hint });
        }
        Ok(())
    }

    /// How many triangles use each undirected edge (a < b).
    pub fn edge_use(&self) -> HashMap<(u32, u32), usize> {
        let mut edges: HashMap<(u32, u32), usize> =
            HashMap::with_capacity(self.triangles.len() * 2);
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        edges
    }

    /// Area of triangle `i` (mm²).
    pub fn triangle_area(&self, i: usize) -> f64 {
        let [a, b, c] = self.triangles[i].map(|k| self.vertices[k as usize]);
        0.5 * (b - a).cross(&(c - a)).norm()
    }

    /// Area-weighted vertex normals (unit; zero for unused vertices).
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        let mut n = vec![Vec3::zeros(); self.vertices.len()];
        for t in &self.triangles {
            let [a, b, c] = t.map(|k| self.vertices[k as usize]);
            let f = (b - a).cross(&(c - a));
            for &k in t {
                n[k as usize] += f;
            }
        }
        n.iter().map(|v| v.try_normalize(0.0).unwrap_or_default()).collect()
    }
}

fn parse_stl(bytes: &[u8]) -> std::result::Result<Mesh, String> {
    let mut data = bytes.to_vec();
    if data.starts_with(b"solid") {
        let binary_size = data
            .get(80..84)
            .map(|n| 84 + 50 * u32::from_le_bytes([n[0], n[1], n[2], n[3]]) as usize);
        if binary_size == Some(data.len()) && !data.starts_with(b"solid ") {
            // A binary file whose header begins with "solid": blank the header.
            data[..5].fill(b' ');
        } else if binary_size == Some(data.len()) {
            data[..6].fill(b' ');
        } else if data.get(5).is_some_and(|c| c.is_ascii_whitespace() && *c != b' ') {
            // `solid` with no name: stl_io wants "solid " to detect ASCII.
            data.splice(5..5, [b' ']);
        }
    }
    let mesh = stl_io::read_stl(&mut Cursor::new(data)).map_err(|e| format!("STL: {e}"))?;
    Ok(Mesh {
        vertices: mesh
            .vertices
            .iter()
            .map(|v| v3(v.0[0].into(), v.0[1].into(), v.0[2].into()))
            .collect(),
        triangles: mesh
            .faces
            .iter()
            .map(|f| f.vertices.map(|i| u32::try_from(i).unwrap_or(u32::MAX)))
            .collect(),
    })
}

fn parse_obj(bytes: &[u8]) -> std::result::Result<Mesh, String> {
    let opts = tobj::LoadOptions { triangulate: true, single_index: false, ..Default::default() };
    let mut reader: &mut dyn BufRead = &mut Cursor::new(bytes);
    let (models, _) =
        tobj::load_obj_buf(&mut reader, &opts, |_| Err(tobj::LoadError::OpenFileFailed))
            .map_err(|e| format!("OBJ: {e}"))?;
    let mut mesh = Mesh::default();
    for m in models {
        let base = mesh.vertices.len() as u32;
        mesh.vertices.extend(
            m.mesh.positions.chunks_exact(3).map(|p| v3(p[0].into(), p[1].into(), p[2].into())),
        );
        mesh.triangles.extend(
            m.mesh.indices.chunks_exact(3).map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
    }
    Ok(mesh)
}

fn parse_ply(bytes: &[u8]) -> std::result::Result<Mesh, String> {
    use ply_rs_bw::ply::{DefaultElement, Property};
    let ply = ply_rs_bw::parser::Parser::<DefaultElement>::new()
        .read_ply(&mut Cursor::new(bytes))
        .map_err(|e| format!("PLY: {e}"))?;
    let num = |p: Option<&Property>, what: &str| -> std::result::Result<f64, String> {
        match p {
            Some(Property::Double(d)) => Ok(*d),
            Some(Property::Float(f)) => Ok(f64::from(*f)),
            Some(other) => other
                .to_f32_lossy()
                .map(f64::from)
                .ok_or_else(|| format!("PLY: vertex {what} is not a number")),
            None => Err(format!("PLY: vertex has no property {what}")),
        }
    };
    let mut mesh = Mesh::default();
    for e in ply.payload.get("vertex").map(Vec::as_slice).unwrap_or(&[]) {
        mesh.vertices.push(v3(num(e.get("x"), "x")?, num(e.get("y"), "y")?, num(e.get("z"), "z")?));
    }
    for (i, e) in ply.payload.get("face").map(Vec::as_slice).unwrap_or(&[]).iter().enumerate() {
        let idx = e
            .get("vertex_indices")
            .or_else(|| e.get("vertex_index"))
            .and_then(Property::to_u32_list)
            .ok_or_else(|| format!("PLY: face {i} has no vertex_indices list"))?;
        // Fan-triangulate polygons.
        for k in 1..idx.len().saturating_sub(1) {
            mesh.triangles.push([idx[0], idx[k], idx[k + 1]]);
        }
    }
    Ok(mesh)
}
