//! The viewer's HTTP side without a browser: the embedded page and scripts under `/ui`, a ready
//! model's sample points, and scene files of every format decoded to packed float32 xyz, with
//! the service's error kinds for bad input.

mod common;

use common::*;
use focusreg::cloud::{PcdEncoding, PointCloud, ReadOptions, read_cloud, read_mesh, write};
use focusreg::model::{PrepareParams, PreparedModel};
use focusreg::service::scene_input::pack_xyz_f32;

#[test]
fn ui_assets_are_served_from_the_binary() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start(&tmp.path().join("data"), &[]);
    for (path, ty, needle) in [
        ("/ui", "text/html", "<script type=\"importmap\">"),
        ("/ui/", "text/html", "/ui/app.js"),
        ("/ui/app.js", "text/javascript", "OrbitControls"),
        ("/ui/style.css", "text/css", "#instances"),
        ("/ui/vendor/three/three.module.min.js", "text/javascript", "three.core.min.js"),
        ("/ui/vendor/three/three.core.min.js", "text/javascript", "WebGL"),
        ("/ui/vendor/three/OrbitControls.js", "text/javascript", "class OrbitControls"),
        ("/ui/vendor/three/LICENSE", "text/plain", "MIT"),
    ] {
        let r = http_get(server.http, path).unwrap();
        assert_eq!(r.status, 200, "{path}");
        assert!(r.header("content-type").unwrap().starts_with(ty), "{path}: {:?}", r.header("content-type"));
        assert!(r.text().contains(needle), "{path} lacks {needle:?}");
    }
    for path in ["/ui/nope.js", "/ui/../Cargo.toml", "/ui/vendor/three/"] {
        assert_eq!(http_get(server.http, path).unwrap().status, 404, "{path}");
    }
}

#[test]
fn model_points_and_scene_decoding() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 11);
    let scene = set.scenes().remove(0);
    let server = Server::start_ready(&tmp.path().join("data"), &["--max-scene-points", "200000"]);

    let r = http_get(server.http, "/v1/models/nut/points").unwrap();
    assert_eq!((r.status, r.error_kind().as_str()), (404, "not_found"), "{}", r.text());
    upload_ready(server.http, "nut", &set.model_bytes());
    // The served samples are the model's prepared samples (preparation is deterministic).
    let r = http_get(server.http, "/v1/models/nut/points").unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.header("content-type"), Some("application/octet-stream"));
    let opts = ReadOptions::default();
    let model =
        PreparedModel::prepare(&read_mesh(&set.model_path(), &opts).unwrap(), &PrepareParams::default())
            .unwrap();
    assert_eq!(r.header("x-point-count"), Some(model.samples.len().to_string().as_str()));
    assert_eq!(r.body, pack_xyz_f32(&model.samples.points));

    // Every scene format decodes to the same packed points.
    let cloud = read_cloud(&set.scene_path(&scene), &opts).unwrap();
    let want = pack_xyz_f32(&cloud.points);
    let mut pcd = Vec::new();
    write::pcd(&mut pcd, &cloud, PcdEncoding::BinaryCompressed).unwrap();
    let mut xyz = Vec::new();
    write::xyz(&mut xyz, &cloud).unwrap();
    for (what, file) in [("ply", set.scene_file(&scene)), ("pcd", pcd), ("xyz", xyz)] {
        let r = http_request(server.http, "POST", "/v1/scenes/decode", &[], &file).unwrap();
        assert_eq!(r.status, 200, "{what}: {}", r.text());
        assert_eq!(r.header("x-point-count"), Some(cloud.len().to_string().as_str()), "{what}");
        assert!(r.body == want, "{what}: decoded points differ");
    }

    // Bad input: the register endpoint's error kinds.
    for (what, path, body, status, kind) in [
        ("empty", "/v1/scenes/decode", b"".to_vec(), 400, "invalid_argument"),
        (
            "garbage",
            "/v1/scenes/decode",
            b"ply\nformat ascii 1.0\nelement vertex 2\n".to_vec(),
            400,
            "invalid_argument",
        ),
        ("nan", "/v1/scenes/decode?non_finite=reject", b"0 0 1\nnan 0 1\n".to_vec(), 400, "invalid_argument"),
    ] {
        let r = http_request(server.http, "POST", path, &[], &body).unwrap();
        assert_eq!((r.status, r.error_kind().as_str()), (status, kind), "{what}: {}", r.text());
    }
    // NaN points are dropped by default, as a registration drops them.
    let r = http_request(server.http, "POST", "/v1/scenes/decode", &[], b"0 0 1\nnan 0 1\n").unwrap();
    assert_eq!((r.status, r.header("x-point-count")), (200, Some("1")), "{}", r.text());
    let big = PointCloud::new(vec![nalgebra::Point3::new(0.0, 0.0, 1.0); 200_001]);
    let mut ply = Vec::new();
    write::ply_cloud(&mut ply, &big, focusreg::cloud::PlyEncoding::BinaryLittleEndian).unwrap();
    let r = http_request(server.http, "POST", "/v1/scenes/decode", &[], &ply).unwrap();
    assert_eq!((r.status, r.error_kind().as_str()), (413, "too_large"), "{}", r.text());
}

#[test]
fn scene_bodies_over_the_request_limit_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start(&tmp.path().join("data"), &["--max-request-bytes", "1000"]);
    let r = http_request(server.http, "POST", "/v1/scenes/decode", &[], &vec![b'1'; 5000]).unwrap();
    assert_eq!((r.status, r.error_kind().as_str()), (413, "too_large"), "{}", r.text());
}
