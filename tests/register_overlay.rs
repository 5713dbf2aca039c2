//! `focusreg register --overlay`: the scene plus every placed instance as one coloured binary
//! PLY that our own reader loads, with the scene grey and each instance in its own colour.

mod common;

use std::collections::BTreeMap;
use std::process::Command;

use common::*;
use focusreg::cloud::{ReadOptions, read_cloud, read_mesh};
use focusreg::eval::PredictionFile;
use focusreg::geometry::transform::{pose_from_row_major, transform_points};
use focusreg::model::{PrepareParams, PreparedModel};
use focusreg::pipeline::overlay::{SCENE_GREY, instance_colour};

/// The `red green blue` of every vertex of a binary little-endian PLY whose vertex record is
/// float x,y,z then uchar red,green,blue (what the overlay writes).
fn colours_of(bytes: &[u8]) -> Vec<[u8; 3]> {
    let end = b"end_header\n";
    let at = bytes.windows(end.len()).position(|w| w == end).expect("end_header") + end.len();
    let header = std::str::from_utf8(&bytes[..at]).unwrap();
    assert!(header.contains("format binary_little_endian 1.0"), "{header}");
    assert!(
        header.contains("property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"),
        "{header}"
    );
    let body = &bytes[at..];
    assert_eq!(body.len() % 15, 0, "records of 15 bytes");
    body.chunks_exact(15).map(|r| [r[12], r[13], r[14]]).collect()
}

#[test]
fn overlay_holds_the_scene_and_every_instance_coloured() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 3);
    let scene = set.scenes().remove(0);
    let (json, ply) = (tmp.path().join("result.json"), tmp.path().join("overlay.ply"));
    let o = Command::new(BIN)
        .arg("register")
        .arg("--model")
        .arg(set.model_path())
        .arg("--scene")
        .arg(set.scene_path(&scene))
        .arg("--out")
        .arg(&json)
        .arg("--overlay")
        .arg(&ply)
        .env("RUST_LOG", "warn")
        .output()
        .expect("run focusreg register");
    assert!(o.status.success(), "focusreg register: {}", String::from_utf8_lossy(&o.stderr));
    let result = PredictionFile::read(&json).unwrap();
    let n = result.instances.len();
    assert!(n >= 1, "no instance found");

    let opts = ReadOptions::default();
    let scan = read_cloud(&set.scene_path(&scene), &opts).unwrap();
    let model =
        PreparedModel::prepare(&read_mesh(&set.model_path(), &opts).unwrap(), &PrepareParams::default())
            .unwrap();
    let m = model.samples.len();
    let overlay = read_cloud(&ply, &opts).expect("the overlay loads with our PLY reader");
    assert_eq!(overlay.len(), scan.len() + n * m, "scene {} + {n} x {m} model points", scan.len());
    assert_eq!(&overlay.points[..scan.len()], &scan.points[..]);
    // Each block is the model moved by that instance's pose.
    for (k, inst) in result.instances.iter().enumerate() {
        let placed = transform_points(&pose_from_row_major(&inst.pose).unwrap(), &model.samples.points);
        let block = &overlay.points[scan.len() + k * m..scan.len() + (k + 1) * m];
        let d = placed.iter().zip(block).map(|(a, b)| (a - b).norm()).fold(0.0f32, f32::max);
        assert!(d < 1e-5, "instance {k}: points off by {d}");
    }

    let colours = colours_of(&std::fs::read(&ply).unwrap());
    assert_eq!(colours.len(), overlay.len());
    assert!(colours[..scan.len()].iter().all(|&c| c == SCENE_GREY), "scene points are grey");
    let mut per_instance = BTreeMap::new();
    for k in 0..n {
        let block = &colours[scan.len() + k * m..scan.len() + (k + 1) * m];
        assert!(block.iter().all(|&c| c == block[0]), "instance {k} has one colour");
        assert_eq!(block[0], instance_colour(k));
        assert_ne!(block[0], SCENE_GREY);
        assert!(per_instance.insert(block[0], k).is_none(), "instance {k} shares a colour");
    }
}
