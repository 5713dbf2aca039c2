//! The file-level API: `read_path` / `read_mesh` / `read_cloud` on real files, wrong
//! extensions, and the errors that belong to no single format.

use std::path::Path;

use super::test_data::{cloud, cube};
use super::*;

fn opts() -> ReadOptions {
    ReadOptions::default()
}

fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn wrong_extensions_do_not_stop_detected_files() {
    let dir = tempfile::tempdir().unwrap();
    let m = cube(false);
    let mut stl = Vec::new();
    write::stl(&mut stl, &m, StlEncoding::Binary).unwrap();
    let mut pcd = Vec::new();
    write::pcd(&mut pcd, &cloud(10, true), PcdEncoding::BinaryCompressed).unwrap();
    let mut ply = Vec::new();
    write::ply_mesh(&mut ply, &m, PlyEncoding::BinaryLittleEndian).unwrap();
    let mut obj = Vec::new();
    write::obj(&mut obj, &m).unwrap();
    let mut xyz = Vec::new();
    write::xyz(&mut xyz, &cloud(5, false)).unwrap();
    for (name, bytes, n) in [
        ("a.ply", &stl, 8),
        ("b.xyz", &pcd, 10),
        ("c.stl", &ply, 8),
        ("d.pcd", &obj, 8),
        ("e.obj", &xyz, 5),
        ("f", &xyz, 5),
    ] {
        let p = write_file(dir.path(), name, bytes);
        assert_eq!(read_cloud(&p, &opts()).unwrap().len(), n, "{name}");
    }
    let p = write_file(dir.path(), "mesh.pcd", &stl);
    assert_eq!(read_mesh(&p, &opts()).unwrap().faces.len(), 12);
}

#[test]
fn read_mesh_and_read_cloud() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Vec::new();
    write::ply_cloud(&mut b, &cloud(7, false), PlyEncoding::Ascii).unwrap();
    let p = write_file(dir.path(), "cloud.ply", &b);
    assert!(
        matches!(read_mesh(&p, &opts()), Err(CloudError::NotAMesh { path }) if path.ends_with("cloud.ply"))
    );
    assert_eq!(read_cloud(&p, &opts()).unwrap().len(), 7);
    // Mesh vertices (with normals) become cloud points.
    let mut b = Vec::new();
    write::obj(&mut b, &cube(true)).unwrap();
    let p = write_file(dir.path(), "cube.obj", &b);
    let c = read_cloud(&p, &opts()).unwrap();
    assert_eq!(c.len(), 8);
    assert!(c.normals.is_some());
}

#[test]
fn io_empty_and_unknown_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.ply");
    match read_path(&missing, &opts()) {
        Err(e @ CloudError::Io { .. }) => assert!(e.to_string().contains("nope.ply")),
        other => panic!("{other:?}"),
    }
    let p = write_file(dir.path(), "empty.stl", b"");
    assert!(matches!(read_path(&p, &opts()), Err(CloudError::Empty { format: Some(Format::Stl) })));
    let p = write_file(dir.path(), "noise.bin", &[0x00, 0xff, 0x13, 0x37]);
    assert!(matches!(read_path(&p, &opts()), Err(CloudError::UnknownFormat { hint: None })));
    // A file with a header but no points is empty too.
    let mut b = Vec::new();
    write::pcd(&mut b, &PointCloud::default(), PcdEncoding::Binary).unwrap();
    assert!(matches!(read_bytes(&b, None, &opts()), Err(CloudError::Empty { format: Some(Format::Pcd) })));
    assert!(matches!(read_bytes(b"# nothing\n", Some(Format::Xyz), &opts()), Err(CloudError::Empty { .. })));
}

#[test]
fn error_messages_name_format_line_and_problem() {
    let e = read_bytes(b"1 2 3\n4 5\n", None, &opts()).unwrap_err();
    assert_eq!(e.to_string(), "XYZ, line 2: 2 columns, but line 1 has 3");
    let e = CloudError::TooLarge { what: "points", count: 10, limit: 5 };
    assert!(e.to_string().contains("max_points"));
    assert_eq!(CloudError::Empty { format: None }.to_string(), "empty file: no points");
}
