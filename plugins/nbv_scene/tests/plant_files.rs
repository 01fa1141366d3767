//! Plants from mesh files: every format, the exact glTF round trip of the presets, and every
//! kind of bad file with the error it gets.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use nbv_scene::plant::{preset, PartKind, PlantModel};
use nbv_scene::plant_file::{export_glb, export_plant, load_plant, MeshFrame, MeshUnits, MeshUp, PlantFileError};

fn example_obj() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/plants/example.obj")
}

/// A fresh directory for one test's files, removed when the test passes (kept when it fails,
/// so the files can be looked at).
struct Scratch(PathBuf);

impl Scratch {
    fn new(test: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("nbv-plant-files-{}-{test}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    /// The path of a file `name` in the directory.
    fn file(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

const Z_UP: MeshFrame = MeshFrame { units: MeshUnits::M, up: MeshUp::Z };
const Y_UP: MeshFrame = MeshFrame { units: MeshUnits::M, up: MeshUp::Auto };

#[test]
fn the_readme_example_loads_with_its_nodes() {
    let m = load_plant(&example_obj(), Z_UP).unwrap();
    let kinds: Vec<PartKind> = m.parts.iter().map(|p| p.kind).collect();
    assert_eq!(kinds, [PartKind::Stem, PartKind::LeafNode, PartKind::Leaflet, PartKind::FruitNode, PartKind::Fruit]);
    assert_eq!(m.nodes.len(), 2);
    assert_eq!(m.nodes[0].class, nbv_core::class::NodeClass::Leaf);
    assert_eq!(m.nodes[1].class, nbv_core::class::NodeClass::Fruit);
    // OBJ has no origins: the junction is the centroid of the node's box.
    assert!((m.nodes[0].position_m - Vector3::new(0.0, 0.0, 0.8)).norm() < 1e-6, "{:?}", m.nodes[0].position_m);
    assert!((m.nodes[1].position_m - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-6);
    assert_eq!(m.parts[1].node, Some(0));
    assert_eq!(m.nodes[1].part_ids, vec![3]);
    // Quads are split into triangles.
    assert_eq!(m.parts[0].mesh.triangles.len(), 8);
}

#[test]
fn units_and_up_axis_convert_to_metres_z_up() {
    let dir = Scratch::new("units_and_up_axis_convert_to_metres_z_up");
    let text = std::fs::read_to_string(example_obj()).unwrap();
    // The same plant in millimetres with y up: (x, y, z) here is (x, z, −y) · 1000 there.
    let converted: String = text
        .lines()
        .map(|l| match l.strip_prefix("v ") {
            Some(rest) => {
                let c: Vec<f64> = rest.split_whitespace().map(|x| x.parse().unwrap()).collect();
                format!("v {} {} {}\n", c[0] * 1000.0, c[2] * 1000.0, -c[1] * 1000.0)
            }
            None => format!("{l}\n"),
        })
        .collect();
    let path = dir.file("mm-yup.obj");
    std::fs::write(&path, converted).unwrap();
    let a = load_plant(&example_obj(), Z_UP).unwrap();
    let b = load_plant(&path, MeshFrame { units: MeshUnits::Mm, up: MeshUp::Y }).unwrap();
    for (pa, pb) in a.parts.iter().zip(&b.parts) {
        for (va, vb) in pa.mesh.vertices.iter().zip(&pb.mesh.vertices) {
            assert!((va - vb).norm() < 1e-6, "{va:?} vs {vb:?}");
        }
    }
}

#[test]
fn presets_round_trip_through_glb_exactly() {
    let dir = Scratch::new("presets_round_trip_through_glb_exactly");
    for (name, seed) in [("stage2", 0), ("stage5", 3), ("stage8", 1)] {
        let p = preset(name).unwrap();
        let grown = PlantModel::generate(&p, seed, &Vector3::zeros(), 0.0);
        let path = dir.file(&format!("{name}.glb"));
        export_glb(&grown, &path).unwrap();
        let read = load_plant(&path, Y_UP).unwrap();
        assert_eq!(read.parts, grown.parts, "{name}: parts");
        assert_eq!(read.nodes, grown.nodes, "{name}: nodes");
        // Placed like the preset, it is the same plant as the preset grown in place.
        let (base, yaw) = (Vector3::new(0.65, 0.04, -0.02), 1.3);
        let mut placed = read;
        placed.place(&base, yaw);
        let in_place = PlantModel::generate(&p, seed, &base, yaw);
        assert_eq!(placed.parts, in_place.parts, "{name}: placed parts");
        assert_eq!(placed.nodes, in_place.nodes, "{name}: placed nodes");
    }
}

/// One part's id, node and triangles as corner coordinates.
type PartCorners = (u32, Option<u32>, Vec<[Vector3<f64>; 3]>);

/// Each part's triangles as corner coordinates: the geometry, whatever the vertex numbering.
fn corner_coordinates(model: &PlantModel) -> Vec<PartCorners> {
    model
        .parts
        .iter()
        .map(|p| (p.id, p.node, p.mesh.triangles.iter().map(|t| t.map(|i| p.mesh.vertices[i as usize])).collect()))
        .collect()
}

#[test]
fn presets_round_trip_through_obj_and_ply_exactly() {
    let dir = Scratch::new("presets_round_trip_through_obj_and_ply_exactly");
    for (name, seed) in [("stage2", 0), ("stage5", 3), ("stage8", 1)] {
        let grown = PlantModel::generate(&preset(name).unwrap(), seed, &Vector3::zeros(), 0.0);
        for ext in ["obj", "ply", "OBJ"] {
            let path = dir.file(&format!("{name}-{seed}.{ext}"));
            export_plant(&grown, &path).unwrap();
            let read = load_plant(&path, Z_UP).unwrap();
            assert_eq!(read.nodes, grown.nodes, "{name}.{ext}: nodes, junctions bit for bit");
            let kinds = |m: &PlantModel| m.parts.iter().map(|p| p.kind).collect::<Vec<_>>();
            assert_eq!(kinds(&read), kinds(&grown), "{name}.{ext}: one part per part, in order");
            assert_eq!(corner_coordinates(&read), corner_coordinates(&grown), "{name}.{ext}: geometry");
            // Written again, the file read back is the same file: the writer is stable.
            let again = dir.file(&format!("{name}-{seed}-again.{ext}"));
            export_plant(&read, &again).unwrap();
            assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&path).unwrap(), "{name}.{ext}: stable");
        }
    }
}

#[test]
fn export_refuses_a_format_it_does_not_write() {
    let dir = Scratch::new("export_refuses_a_format_it_does_not_write");
    let grown = PlantModel::generate(&preset("stage2").unwrap(), 0, &Vector3::zeros(), 0.0);
    for ext in ["stl", "gltf", "txt"] {
        let path = dir.file(&format!("refused.{ext}"));
        let err = export_plant(&grown, &path).unwrap_err();
        assert!(matches!(err, PlantFileError::UnwritableFormat(_)), "{ext}: {err}");
        assert!(!path.exists(), "{ext}: nothing written");
    }
}

/// The exported .glb as a .gltf with its buffer in a separate .bin file, or embedded as base64.
fn gltf_variants(dir: &Scratch, glb: &Path) -> (PathBuf, PathBuf) {
    use base64::Engine;
    let bytes = std::fs::read(glb).unwrap();
    let parsed = gltf::binary::Glb::from_slice(&bytes).unwrap();
    let mut json: serde_json::Value = serde_json::from_slice(&parsed.json).unwrap();
    let bin = parsed.bin.unwrap().into_owned();
    let separate = dir.file("separate.gltf");
    std::fs::write(dir.file("separate.bin"), &bin).unwrap();
    json["buffers"][0]["uri"] = "separate.bin".into();
    std::fs::write(&separate, serde_json::to_vec(&json).unwrap()).unwrap();
    let embedded = dir.file("embedded.gltf");
    let uri =
        format!("data:application/octet-stream;base64,{}", base64::engine::general_purpose::STANDARD.encode(&bin));
    json["buffers"][0]["uri"] = uri.into();
    std::fs::write(&embedded, serde_json::to_vec(&json).unwrap()).unwrap();
    (separate, embedded)
}

#[test]
fn gltf_with_separate_or_embedded_buffers_reads_like_glb() {
    let dir = Scratch::new("gltf_with_separate_or_embedded_buffers_reads_like_glb");
    let grown = PlantModel::generate(&preset("stage3").unwrap(), 2, &Vector3::zeros(), 0.0);
    let glb = dir.file("stage3.glb");
    export_glb(&grown, &glb).unwrap();
    let (separate, embedded) = gltf_variants(&dir, &glb);
    for path in [separate, embedded] {
        let read = load_plant(&path, Y_UP).unwrap();
        assert_eq!(read.parts, grown.parts, "{}", path.display());
        assert_eq!(read.nodes, grown.nodes, "{}", path.display());
    }
}

#[test]
fn ply_with_per_face_parts_reads_like_the_obj() {
    let dir = Scratch::new("ply_with_per_face_parts_reads_like_the_obj");
    let obj = load_plant(&example_obj(), Z_UP).unwrap();
    // Write the OBJ's plant as ASCII PLY with part_kind and node_id per face.
    let mut vertices = String::new();
    let mut faces = String::new();
    let (mut nv, mut nf) = (0u32, 0);
    for part in &obj.parts {
        let base = nv;
        for v in &part.mesh.vertices {
            vertices.push_str(&format!("{} {} {}\n", v.x, v.y, v.z));
            nv += 1;
        }
        let node = part.node.map_or(-1, |n| n as i64);
        for t in &part.mesh.triangles {
            faces.push_str(&format!(
                "3 {} {} {} {} {node}\n",
                t[0] + base,
                t[1] + base,
                t[2] + base,
                part.kind as usize
            ));
            nf += 1;
        }
    }
    let header = format!(
        "ply\nformat ascii 1.0\nelement vertex {nv}\nproperty double x\nproperty double y\nproperty double z\n\
         element face {nf}\nproperty list uchar int vertex_indices\nproperty uchar part_kind\nproperty int node_id\n\
         end_header\n"
    );
    let path = dir.file("example.ply");
    std::fs::write(&path, header + &vertices + &faces).unwrap();
    let ply = load_plant(&path, Z_UP).unwrap();
    assert_eq!(ply.parts.len(), obj.parts.len());
    for (a, b) in ply.parts.iter().zip(&obj.parts) {
        assert_eq!((a.kind, a.node, a.mesh.triangles.len()), (b.kind, b.node, b.mesh.triangles.len()));
    }
    for (a, b) in ply.nodes.iter().zip(&obj.nodes) {
        assert!((a.position_m - b.position_m).norm() < 1e-9);
        assert_eq!(a.class, b.class);
    }
}

/// The example OBJ with `edit` applied to its text, written as `name`.
fn edited_example(dir: &Scratch, name: &str, edit: impl Fn(&str) -> String) -> PathBuf {
    let path = dir.file(name);
    std::fs::write(&path, edit(&std::fs::read_to_string(example_obj()).unwrap())).unwrap();
    path
}

#[test]
fn bad_files_get_an_error_that_names_the_problem() {
    let dir = Scratch::new("bad_files_get_an_error_that_names_the_problem");
    let missing = dir.file("does-not-exist.glb");
    assert!(matches!(load_plant(&missing, Y_UP), Err(PlantFileError::Io { .. })));
    let missing_obj = dir.file("does-not-exist.obj");
    assert!(matches!(load_plant(&missing_obj, Z_UP), Err(PlantFileError::Io { .. })));

    let stl = dir.file("plant.stl");
    std::fs::write(&stl, "solid x\nendsolid x\n").unwrap();
    assert!(matches!(load_plant(&stl, Z_UP), Err(PlantFileError::UnknownFormat(_))));

    let corrupt = dir.file("corrupt.glb");
    std::fs::write(&corrupt, b"glTF\x02\x00\x00\x00garbage").unwrap();
    assert!(matches!(load_plant(&corrupt, Y_UP), Err(PlantFileError::Corrupt { format: "glTF", .. })));
    let corrupt_ply = dir.file("corrupt.ply");
    std::fs::write(&corrupt_ply, "ply\nformat ascii 1.0\nelement vertex two\n").unwrap();
    assert!(matches!(load_plant(&corrupt_ply, Z_UP), Err(PlantFileError::Corrupt { format: "PLY", .. })));

    let no_node = edited_example(&dir, "no-node.obj", |t| {
        t.replace("o leaf_node.0", "o leaflet").replace("o fruit_node.1", "o fruit")
    });
    assert!(matches!(load_plant(&no_node, Z_UP), Err(PlantFileError::NoNode(_))));

    let unknown = edited_example(&dir, "unknown.obj", |t| t.replace("o leaflet", "o Cube.001"));
    let err = load_plant(&unknown, Z_UP).unwrap_err();
    assert!(matches!(err, PlantFileError::UnknownPart { ref name, .. } if name == "Cube.001"), "{err}");

    let nan = edited_example(&dir, "nan.obj", |t| t.replace("v 0.20 -0.05 0.78", "v NaN -0.05 0.78"));
    let err = load_plant(&nan, Z_UP).unwrap_err();
    assert!(err.to_string().contains("\"leaflet\": has a non-finite vertex"), "{err}");

    let flat = edited_example(&dir, "degenerate.obj", |t| t.replace("v 0.09 0.0 0.97", "v 0.05 0.0 0.97"));
    let err = load_plant(&flat, Z_UP).unwrap_err();
    assert!(err.to_string().contains("\"fruit\": triangle 2 is degenerate"), "{err}");

    let mixed = edited_example(&dir, "mixed.obj", |t| t.replace("o fruit_node.1", "o fruit_node.0"));
    let err = load_plant(&mixed, Z_UP).unwrap_err();
    assert!(err.to_string().contains("both a leaf node and a fruit node"), "{err}");
}
