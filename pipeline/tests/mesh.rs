//! Mesh formats round-trip; every kind of bad mesh gives a clear error naming the file.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use waam_pipeline::mesh::{Format, Mesh, Units};
use waam_pipeline::parts::Part;
use waam_pipeline::vec3::v3;
use waam_pipeline::{Error, MeshProblem};

#[test]
fn every_format_round_trips_the_cup() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = Part::Cup.mesh();
    for (name, format, tol) in [
        ("cup.stl", Format::StlBinary, 1e-5),
        ("cup_ascii.stl", Format::StlAscii, 1e-5),
        ("cup.obj", Format::Obj, 1e-5),
        ("cup.ply", Format::Ply, 0.0),
    ] {
        let path = dir.path().join(name);
        mesh.write(&path, format).unwrap();
        let back = Mesh::read(&path, Units::Mm).unwrap();
        assert_eq!(back.triangles.len(), mesh.triangles.len(), "{name}");
        assert_eq!(back.vertices.len(), mesh.vertices.len(), "{name}: vertices welded");
        // Same triangles over the same points (STL reorders vertices: compare positions).
        for (ta, tb) in mesh.triangles.iter().zip(&back.triangles) {
            for k in 0..3 {
                let (a, b) = (mesh.vertices[ta[k] as usize], back.vertices[tb[k] as usize]);
                assert!((a - b).norm() <= tol * a.norm().max(1.0), "{name}: {a} vs {b}");
            }
        }
    }
}

#[test]
fn inches_are_scaled_and_wrong_units_are_caught() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("blade_in.stl");
    let blade = Part::Blade.mesh();
    blade.clone().scaled(1.0 / 25.4).write(&path, Format::StlBinary).unwrap();
    let err = Mesh::read(&path, Units::Mm).unwrap_err();
    assert!(matches!(err, Error::Mesh { problem: MeshProblem::Units { .. }, .. }), "{err}");
    assert!(err.to_string().contains("blade_in.stl") && err.to_string().contains("--units in"));
    let mm = Mesh::read(&path, Units::Inch).unwrap();
    let (lo, hi) = mm.bounds();
    assert!((hi.z - lo.z - 70.0).abs() < 1e-4, "height {}", hi.z - lo.z);
}

fn tri() -> Mesh {
    Mesh {
        vertices: vec![
            v3(0.0, 0.0, 0.0),
            v3(10.0, 0.0, 0.0),
            v3(0.0, 10.0, 0.0),
            v3(0.0, 0.0, 10.0),
        ],
        triangles: vec![[0, 1, 2], [0, 1, 3]],
    }
}

fn problem(m: &Mesh) -> MeshProblem {
    match m.validate("part.stl", Units::Mm).unwrap_err() {
        Error::Mesh { source_name, problem } => {
            assert_eq!(source_name, "part.stl");
            problem
        }
        other => panic!("{other}"),
    }
}

#[test]
fn bad_meshes_give_clear_errors() {
    assert!(tri().validate("ok", Units::Mm).is_ok());
    assert_eq!(problem(&Mesh::default()), MeshProblem::Empty);
    let mut m = tri();
    m.vertices[2].y = f64::NAN;
    assert!(matches!(problem(&m), MeshProblem::NonFinite { index: 2, .. }));
    let mut m = tri();
    m.vertices[3].z = f64::INFINITY;
    assert!(matches!(problem(&m), MeshProblem::NonFinite { index: 3, .. }));
    let mut m = tri();
    m.triangles.push([0, 1, 7]);
    assert!(matches!(problem(&m), MeshProblem::BadIndex { index: 2, vertex: 7, .. }));
    let mut m = tri();
    m.triangles.push([1, 1, 2]);
    assert!(matches!(problem(&m), MeshProblem::Degenerate { index: 2, .. }));
    let mut m = tri();
    m.vertices.push(v3(5.0, 5.0, 0.0)); // on the edge 1-2: a zero-area triangle
    m.triangles.push([1, 2, 4]);
    assert!(matches!(problem(&m), MeshProblem::Degenerate { index: 2, .. }));
    let mut m = tri();
    m.triangles.push([2, 1, 0]);
    assert_eq!(problem(&m), MeshProblem::Duplicate { first: 0, second: 2 });
    let mut m = tri();
    m.vertices.push(v3(0.0, -10.0, 0.0));
    m.triangles.push([0, 1, 4]);
    assert_eq!(problem(&m), MeshProblem::NonManifold { a: 0, b: 1, count: 3 });
    let small = tri().scaled(0.1);
    assert!(matches!(problem(&small), MeshProblem::Units { .. }));
}

#[test]
fn unreadable_files_name_the_file_and_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &[u8]); 6] = [
        ("garbage.stl", b"this is not a mesh at all"),
        ("truncated.stl", &[0u8; 90]),
        ("bad.obj", b"v 1 2\nf 1 2 3\n"),
        ("bad.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nend_header\n"),
        ("empty.obj", b""),
        ("part.step", b"ISO-10303-21;"),
    ];
    for (name, bytes) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let err = Mesh::read(&path, Units::Mm).expect_err(name);
        assert!(err.to_string().contains(name), "{name}: {err}");
    }
    let missing = dir.path().join("missing.stl");
    assert!(Mesh::read(&missing, Units::Mm).unwrap_err().to_string().contains("missing.stl"));
}

#[test]
fn failed_writes_leave_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no_such_dir").join("cup.stl");
    assert!(Part::Cup.mesh().write(&path, Format::StlBinary).is_err());
    assert!(!path.exists());
}
