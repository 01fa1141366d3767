//! Plants from mesh files — glTF 2.0 (`.glb`, `.gltf`), Wavefront OBJ (`.obj`) and PLY (`.ply`) —
//! and presets written back out as glTF, so a lab can run the experiments on its own scans.
//!
//! # Naming convention
//! Each object (glTF node or mesh, OBJ object or group) is one plant part, named by what it is:
//! `stem`, `petiole`, `leaflet`, `peduncle`, `fruit`, or a node: `leaf_node.<id>` /
//! `fruit_node.<id>` (the junction of a leaf or truss with the stem, the paper's targets). Any
//! `.<suffix>` after a part name is ignored (`leaflet.003`, as Blender names copies); objects
//! of one node id are merged into that node. Nodes are numbered bottom to top by their ids.
//! PLY files carry the same per face, as the face properties `part_kind` (0 stem, 1 petiole,
//! 2 leaflet, 3 peduncle, 4 fruit, 5 fruit node, 6 leaf node) and `node_id` (−1 for none).
//!
//! PLY faces may also carry `part_id`, which keeps apart parts of one kind (each leaflet its own
//! part, as in an OBJ file's objects).
//!
//! The junction of a node is `extras.junction_m` (`[x, y, z]`, scene coordinates in the file's
//! units and axes) of its glTF node, else that node's origin. OBJ has no place for it but
//! comments, so a line `# junction_m leaf_node.3 x y z` gives it there; PLY gives it as an
//! element `junction` with properties `node_id`, `x`, `y`, `z`. Without them it is the centroid
//! of the node's vertices. The plant stands with its stem base at the origin; it is placed and
//! turned by the trial like a preset.
//!
//! Coordinates are read in the file's units (`m` or `mm`) with z or y up (by default each
//! format's convention: y for glTF, z for OBJ and PLY); they become metres, z up.
//!
//! [`export_plant`] writes the format its path's extension names, in that format's convention
//! (glTF y up, OBJ and PLY z up), metres, with the junctions, and vertices as `f32`. The presets'
//! vertices are `f32` values and junctions are written as `f64`, so reading the file back gives
//! the same plant bit for bit; OBJ and PLY readers number each part's vertices in the order its
//! triangles first use them, so those writers do too.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, Vector3, Vector4};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::plant::{MeshData, NodeTruth, PartKind, PlantModel, PlantPart};
use strum::IntoEnumIterator;

/// The file extensions [`load_plant`] reads (case-insensitive).
pub const PLANT_FILE_EXTENSIONS: [&str; 4] = ["glb", "gltf", "obj", "ply"];

/// The file extensions [`export_plant`] writes (case-insensitive).
pub const PLANT_EXPORT_EXTENSIONS: [&str; 3] = ["glb", "obj", "ply"];

/// Why a plant file cannot be used.
#[derive(Debug, Error)]
pub enum PlantFileError {
    /// The file cannot be read or written. The message states the OS's reason, so it is not
    /// also the error's `source()` (an error chain would print it twice).
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        cause: std::io::Error,
    },
    /// The extension is not one of the supported formats.
    #[error("{0}: unknown mesh format (expected .glb, .gltf, .obj or .ply)")]
    UnknownFormat(PathBuf),
    /// The extension names no format that [`export_plant`] writes.
    #[error("{0}: cannot write this format (export writes .glb, .obj or .ply)")]
    UnwritableFormat(PathBuf),
    /// The file does not parse as its format.
    #[error("{path}: not a valid {format} file: {detail}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The format it claims to be.
        format: &'static str,
        /// What the parser said.
        detail: String,
    },
    /// An object's name is outside the convention.
    #[error("{path}: object {name:?} is not a plant part (name objects stem, petiole, leaflet, peduncle, fruit, leaf_node.<id> or fruit_node.<id>)")]
    UnknownPart {
        /// The file.
        path: PathBuf,
        /// The object's name.
        name: String,
    },
    /// The geometry is unusable.
    #[error("{path}: object {object:?}: {problem}")]
    BadGeometry {
        /// The file.
        path: PathBuf,
        /// The object.
        object: String,
        /// What is wrong.
        problem: String,
    },
    /// No object is a node, so there is nothing to target.
    #[error("{0}: no node in the file (name node objects leaf_node.<id> or fruit_node.<id>)")]
    NoNode(PathBuf),
}

/// Length unit of a mesh file's coordinates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum MeshUnits {
    /// Metres.
    #[default]
    M,
    /// Millimetres.
    Mm,
}

/// The axis that points up in a mesh file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum MeshUp {
    /// Each format's own convention: y for glTF (its specification), z for OBJ and PLY.
    #[default]
    Auto,
    /// z up (this project's frame).
    Z,
    /// y up (glTF's convention): (x, y, z) in the file is (x, −z, y) here.
    Y,
}

/// How to read a mesh file's coordinates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshFrame {
    /// Length unit.
    pub units: MeshUnits,
    /// Up axis.
    pub up: MeshUp,
}

impl MeshFrame {
    /// A point of the file in metres, z up.
    fn to_world(self, p: [f64; 3]) -> Vector3<f64> {
        let s = match self.units {
            MeshUnits::M => 1.0,
            MeshUnits::Mm => 1e-3,
        };
        match self.up {
            MeshUp::Z | MeshUp::Auto => Vector3::new(p[0], p[1], p[2]) * s,
            MeshUp::Y => Vector3::new(p[0], -p[2], p[1]) * s,
        }
    }
}

/// One named object read from a file, before it is sorted into parts and nodes.
struct RawObject {
    name: String,
    mesh: MeshData,
    /// The object's junction when the file gives one (glTF extras or origin), world frame.
    junction: Option<Vector3<f64>>,
}

/// What a name says an object is: its kind and, for nodes, the node id in the file.
fn parse_name(name: &str) -> Option<(PartKind, Option<u64>)> {
    let (head, tail) = name.split_once('.').map_or((name, None), |(h, t)| (h, Some(t)));
    let kind = PartKind::iter().filter(|k| k.is_plant_part()).find(|k| k.name() == head)?;
    if kind.node_class().is_some() {
        // A node's id is the number after the dot (a further `.suffix` is a copy's name).
        let id = tail?.split('.').next()?.parse().ok()?;
        Some((kind, Some(id)))
    } else {
        Some((kind, None))
    }
}

/// Loads a plant from a mesh file (format by extension) with its node ground truth.
pub fn load_plant(path: &Path, frame: MeshFrame) -> Result<PlantModel, PlantFileError> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let resolved = |auto: MeshUp| MeshFrame { up: if frame.up == MeshUp::Auto { auto } else { frame.up }, ..frame };
    let objects = match ext.as_deref() {
        Some("glb") | Some("gltf") => read_gltf(path, resolved(MeshUp::Y))?,
        Some("obj") => read_obj(path, frame)?,
        Some("ply") => read_ply(path, frame)?,
        _ => return Err(PlantFileError::UnknownFormat(path.to_path_buf())),
    };
    assemble(path, objects)
}

/// Sorts named objects into parts and nodes, checking the geometry.
fn assemble(path: &Path, objects: Vec<RawObject>) -> Result<PlantModel, PlantFileError> {
    let bad = |object: &str, problem: String| PlantFileError::BadGeometry {
        path: path.to_path_buf(),
        object: object.to_string(),
        problem,
    };
    let mut parts: Vec<PlantPart> = Vec::new();
    // Node id in the file → (index of its part, the junction the file gives).
    let mut node_parts: BTreeMap<u64, (usize, Option<Vector3<f64>>)> = BTreeMap::new();
    for obj in objects {
        let (kind, node) = parse_name(&obj.name)
            .ok_or_else(|| PlantFileError::UnknownPart { path: path.to_path_buf(), name: obj.name.clone() })?;
        if obj.mesh.triangles.is_empty() {
            return Err(bad(&obj.name, "has no triangles".into()));
        }
        if let Some(v) = obj.mesh.vertices.iter().find(|v| !v.iter().all(|x| x.is_finite())) {
            return Err(bad(&obj.name, format!("has a non-finite vertex {v:?}")));
        }
        let n = obj.mesh.vertices.len() as u32;
        if let Some(t) = obj.mesh.triangles.iter().position(|t| t.iter().any(|&i| i >= n)) {
            return Err(bad(&obj.name, format!("triangle {t} refers to a vertex that does not exist")));
        }
        if let Some(t) = obj.mesh.triangles.iter().position(|t| {
            let [a, b, c] = t.map(|i| obj.mesh.vertices[i as usize]);
            (b - a).cross(&(c - a)).norm() == 0.0
        }) {
            return Err(bad(&obj.name, format!("triangle {t} is degenerate (zero area)")));
        }
        match node {
            Some(id) => match node_parts.get(&id) {
                Some(&(index, _)) if parts[index].kind != kind => {
                    return Err(bad(&obj.name, format!("node {id} is named both a leaf node and a fruit node")));
                }
                Some(&(index, _)) => parts[index].mesh.append(&obj.mesh),
                None => {
                    node_parts.insert(id, (parts.len(), obj.junction));
                    parts.push(PlantPart { id: parts.len() as u32, kind, node: None, mesh: obj.mesh });
                }
            },
            None => parts.push(PlantPart { id: parts.len() as u32, kind, node: None, mesh: obj.mesh }),
        }
    }
    if node_parts.is_empty() {
        return Err(PlantFileError::NoNode(path.to_path_buf()));
    }
    let nodes: Vec<NodeTruth> = node_parts
        .values()
        .enumerate()
        .map(|(node_id, &(index, junction))| {
            let part = &mut parts[index];
            part.node = Some(node_id as u32);
            let position = junction
                .unwrap_or_else(|| part.mesh.vertices.iter().sum::<Vector3<f64>>() / part.mesh.vertices.len() as f64);
            NodeTruth {
                id: node_id as u32,
                class: part.kind.node_class().expect("node parts have a class"),
                position_m: position,
                branch_start_m: position,
                part_ids: vec![part.id],
            }
        })
        .collect();
    Ok(PlantModel::from_parts(parts, nodes))
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> PlantFileError + '_ {
    move |cause| PlantFileError::Io { path: path.to_path_buf(), cause }
}

fn read_gltf(path: &Path, frame: MeshFrame) -> Result<Vec<RawObject>, PlantFileError> {
    let corrupt = |detail: String| PlantFileError::Corrupt { path: path.to_path_buf(), format: "glTF", detail };
    let bytes = std::fs::read(path).map_err(io_error(path))?;
    let gltf = gltf::Gltf::from_slice(&bytes).map_err(|e| corrupt(e.to_string()))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut buffers: Vec<Vec<u8>> = Vec::new();
    for buffer in gltf.buffers() {
        let data = match buffer.source() {
            gltf::buffer::Source::Bin => gltf.blob.clone().ok_or_else(|| corrupt("no binary chunk".into()))?,
            gltf::buffer::Source::Uri(uri) => {
                if let Some(rest) = uri.strip_prefix("data:") {
                    let (_, encoded) =
                        rest.split_once(";base64,").ok_or_else(|| corrupt("a data URI that is not base64".into()))?;
                    use base64::Engine;
                    base64::engine::general_purpose::STANDARD
                        .decode(encoded)
                        .map_err(|e| corrupt(format!("buffer {}: {e}", buffer.index())))?
                } else {
                    let file = dir.join(uri);
                    std::fs::read(&file).map_err(io_error(&file))?
                }
            }
        };
        if data.len() < buffer.length() {
            return Err(corrupt(format!("buffer {} is shorter than declared", buffer.index())));
        }
        buffers.push(data);
    }
    let scene = gltf.default_scene().or_else(|| gltf.scenes().next()).ok_or_else(|| corrupt("no scene".into()))?;
    let mut objects = Vec::new();
    let mut stack: Vec<(gltf::Node, Matrix4<f64>)> = scene.nodes().map(|n| (n, Matrix4::identity())).collect();
    stack.reverse();
    while let Some((node, parent)) = stack.pop() {
        let local = Matrix4::from_fn(|r, c| node.transform().matrix()[c][r] as f64);
        let world = if local == Matrix4::identity() { parent } else { parent * local };
        // Untransformed nodes keep their coordinates bit for bit (the exact round trip).
        let untransformed = world == Matrix4::identity();
        let apply = |p: [f32; 3]| {
            let p = [p[0] as f64, p[1] as f64, p[2] as f64];
            if untransformed {
                p
            } else {
                let q = world * Vector4::new(p[0], p[1], p[2], 1.0);
                [q.x, q.y, q.z]
            }
        };
        if let Some(mesh) = node.mesh() {
            let name = node.name().or(mesh.name()).unwrap_or("").to_string();
            let mut data = MeshData::default();
            for primitive in mesh.primitives() {
                if primitive.mode() != gltf::mesh::Mode::Triangles {
                    return Err(corrupt(format!("object {name:?}: only triangle primitives are supported")));
                }
                let reader = primitive.reader(|b| buffers.get(b.index()).map(|d| d.as_slice()));
                let positions: Vec<Vector3<f64>> = reader
                    .read_positions()
                    .ok_or_else(|| corrupt(format!("object {name:?} has no positions")))?
                    .map(|p| frame.to_world(apply(p)))
                    .collect();
                let base = data.vertices.len() as u32;
                let indices: Vec<u32> = match reader.read_indices() {
                    Some(i) => i.into_u32().collect(),
                    None => (0..positions.len() as u32).collect(),
                };
                if !indices.len().is_multiple_of(3) {
                    return Err(corrupt(format!("object {name:?}: index count is not a multiple of 3")));
                }
                data.vertices.extend(positions);
                data.triangles.extend(indices.chunks(3).map(|t| [t[0] + base, t[1] + base, t[2] + base]));
            }
            let junction =
                match node.extras().as_ref().and_then(|raw| {
                    serde_json::from_str::<serde_json::Value>(raw.get()).ok()?.get("junction_m").cloned()
                }) {
                    Some(value) => {
                        let p: [f64; 3] = serde_json::from_value(value)
                            .map_err(|e| corrupt(format!("object {name:?}: extras.junction_m: {e}")))?;
                        Some(frame.to_world(p))
                    }
                    None => {
                        let o = world.column(3);
                        Some(frame.to_world([o[0], o[1], o[2]]))
                    }
                };
            objects.push(RawObject { name, mesh: data, junction });
        }
        let mut children: Vec<_> = node.children().map(|c| (c, world)).collect();
        children.reverse();
        stack.extend(children);
    }
    Ok(objects)
}

fn read_obj(path: &Path, frame: MeshFrame) -> Result<Vec<RawObject>, PlantFileError> {
    if !path.exists() {
        return Err(PlantFileError::Io { path: path.to_path_buf(), cause: std::io::ErrorKind::NotFound.into() });
    }
    let options = tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() };
    let corrupt = |detail: String| PlantFileError::Corrupt { path: path.to_path_buf(), format: "OBJ", detail };
    let (models, _) = tobj::load_obj(path, &options).map_err(|e| corrupt(e.to_string()))?;
    // tobj skips comments, so the junction lines are read from the text here.
    let text = std::fs::read_to_string(path).map_err(io_error(path))?;
    let mut junctions: BTreeMap<String, Vector3<f64>> = BTreeMap::new();
    for (line_number, line) in text.lines().enumerate() {
        let Some(rest) = line.trim_start().strip_prefix('#').map(str::trim_start) else { continue };
        let Some(rest) = rest.strip_prefix(OBJ_JUNCTION_TAG) else { continue };
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let bad = || corrupt(format!("line {}: expected `# {OBJ_JUNCTION_TAG} <node object> x y z`", line_number + 1));
        let [name, x, y, z] = fields[..] else { return Err(bad()) };
        let coordinate = |v: &str| v.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(bad);
        junctions.insert(name.to_string(), frame.to_world([coordinate(x)?, coordinate(y)?, coordinate(z)?]));
    }
    Ok(models
        .into_iter()
        .map(|m| {
            let vertices =
                m.mesh.positions.chunks(3).map(|p| frame.to_world([p[0] as f64, p[1] as f64, p[2] as f64])).collect();
            let triangles = m.mesh.indices.chunks(3).map(|t| [t[0], t[1], t[2]]).collect();
            let junction = junctions.get(&m.name).copied();
            RawObject { name: m.name, mesh: MeshData { vertices, triangles }, junction }
        })
        .collect())
}

/// The comment tag of an OBJ node's junction line.
const OBJ_JUNCTION_TAG: &str = "junction_m";

fn read_ply(path: &Path, frame: MeshFrame) -> Result<Vec<RawObject>, PlantFileError> {
    use ply_rs_bw::ply::Property;
    let corrupt = |detail: String| PlantFileError::Corrupt { path: path.to_path_buf(), format: "PLY", detail };
    let mut file = std::fs::File::open(path).map_err(io_error(path))?;
    let ply = ply_rs_bw::parser::Parser::<ply_rs_bw::ply::DefaultElement>::new()
        .read_ply(&mut file)
        .map_err(|e| corrupt(e.to_string()))?;
    let scalar = |p: &Property| -> Option<f64> {
        Some(match *p {
            Property::Char(x) => x as f64,
            Property::UChar(x) => x as f64,
            Property::Short(x) => x as f64,
            Property::UShort(x) => x as f64,
            Property::Int(x) => x as f64,
            Property::UInt(x) => x as f64,
            Property::Float(x) => x as f64,
            Property::Double(x) => x,
            _ => return None,
        })
    };
    let list = |p: &Property| -> Option<Vec<u32>> {
        match p {
            Property::ListInt(v) => v.iter().map(|&i| u32::try_from(i).ok()).collect(),
            Property::ListUInt(v) => Some(v.clone()),
            Property::ListUChar(v) => Some(v.iter().map(|&i| i as u32).collect()),
            Property::ListUShort(v) => Some(v.iter().map(|&i| i as u32).collect()),
            Property::ListShort(v) => v.iter().map(|&i| u32::try_from(i).ok()).collect(),
            _ => None,
        }
    };
    let vertices: Vec<Vector3<f64>> = ply
        .payload
        .get("vertex")
        .ok_or_else(|| corrupt("no vertex element".into()))?
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let c = |k: &str| v.get(k).and_then(scalar).ok_or_else(|| corrupt(format!("vertex {i} has no {k}")));
            Ok(frame.to_world([c("x")?, c("y")?, c("z")?]))
        })
        .collect::<Result<_, PlantFileError>>()?;
    // Faces grouped by (kind, node id) in order of first appearance, re-indexed per object.
    // Each object: its name, mesh, file vertex → object vertex, and node id (−1 for none).
    let mut objects: Vec<(String, MeshData, BTreeMap<u32, u32>, i64)> = Vec::new();
    let mut index_of: BTreeMap<(i64, i64, i64), usize> = BTreeMap::new();
    for (f, face) in ply.payload.get("face").ok_or_else(|| corrupt("no face element".into()))?.iter().enumerate() {
        let corners = face
            .get("vertex_indices")
            .or_else(|| face.get("vertex_index"))
            .and_then(list)
            .ok_or_else(|| corrupt(format!("face {f} has no vertex_indices")))?;
        let kind =
            face.get("part_kind").and_then(scalar).ok_or_else(|| corrupt(format!("face {f} has no part_kind")))? as i64;
        let node = face.get("node_id").and_then(scalar).unwrap_or(-1.0) as i64;
        let part = face.get("part_id").and_then(scalar).unwrap_or(-1.0) as i64;
        // `part_kind` is the kind's declaration index, and the plant parts are declared first.
        let name = match usize::try_from(kind).ok().and_then(|k| PartKind::iter().nth(k)).filter(|k| k.is_plant_part())
        {
            Some(k) if k.node_class().is_some() => format!("{}.{node}", k.name()),
            Some(k) => k.name().to_string(),
            None => format!("part_kind {kind}"),
        };
        let slot = *index_of.entry((kind, node, part)).or_insert_with(|| {
            objects.push((name, MeshData::default(), BTreeMap::new(), node));
            objects.len() - 1
        });
        let (_, mesh, remap, _) = &mut objects[slot];
        let mut local = Vec::with_capacity(corners.len());
        for &c in &corners {
            let v = *vertices.get(c as usize).ok_or_else(|| corrupt(format!("face {f} refers to vertex {c}")))?;
            local.push(*remap.entry(c).or_insert_with(|| {
                mesh.vertices.push(v);
                mesh.vertices.len() as u32 - 1
            }));
        }
        // A polygon as a fan of triangles.
        for k in 1..local.len().saturating_sub(1) {
            mesh.triangles.push([local[0], local[k], local[k + 1]]);
        }
    }
    let mut junctions: BTreeMap<i64, Vector3<f64>> = BTreeMap::new();
    for (j, element) in ply.payload.get("junction").map_or(&[][..], |v| v.as_slice()).iter().enumerate() {
        let c = |k: &str| element.get(k).and_then(scalar).ok_or_else(|| corrupt(format!("junction {j} has no {k}")));
        junctions.insert(c("node_id")? as i64, frame.to_world([c("x")?, c("y")?, c("z")?]));
    }
    Ok(objects
        .into_iter()
        .map(|(name, mesh, _, node)| RawObject { name, mesh, junction: junctions.get(&node).copied() })
        .collect())
}

/// Writes `model` as binary glTF (y up, metres): one named glTF node per part in part order,
/// node parts with their junction as `extras.junction_m`.
pub fn export_glb(model: &PlantModel, path: &Path) -> Result<(), PlantFileError> {
    use gltf_json as json;
    use json::validation::Checked::Valid;
    use json::validation::USize64;
    let yup = |v: &Vector3<f64>| [v.x as f32, v.z as f32, (-v.y) as f32];
    let mut root = json::Root::default();
    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    // Positions then indices of every part, in one buffer.
    for part in &model.parts {
        let start = bin.len();
        let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
        for v in &part.mesh.vertices {
            let p = yup(v);
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
            p.iter().for_each(|x| bin.extend_from_slice(&x.to_le_bytes()));
        }
        let index_start = bin.len();
        part.mesh.triangles.iter().flatten().for_each(|i| bin.extend_from_slice(&i.to_le_bytes()));
        views.push((start, index_start, bin.len(), lo, hi));
    }
    let buffer = root.push(json::Buffer {
        byte_length: USize64::from(bin.len()),
        extensions: None,
        extras: Default::default(),
        name: None,
        uri: None,
    });
    let mut scene_nodes = Vec::new();
    for (part, &(start, index_start, end, lo, hi)) in model.parts.iter().zip(&views) {
        let view = |offset: usize, length: usize, target| json::buffer::View {
            buffer,
            byte_length: USize64::from(length),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            extensions: None,
            extras: Default::default(),
            name: None,
            target: Some(Valid(target)),
        };
        let positions_view = root.push(view(start, index_start - start, json::buffer::Target::ArrayBuffer));
        let indices_view = root.push(view(index_start, end - index_start, json::buffer::Target::ElementArrayBuffer));
        let accessor = |view, count: usize, component, type_, bounds: Option<([f32; 3], [f32; 3])>| json::Accessor {
            buffer_view: Some(view),
            byte_offset: Some(USize64(0)),
            count: USize64::from(count),
            component_type: Valid(json::accessor::GenericComponentType(component)),
            extensions: None,
            extras: Default::default(),
            type_: Valid(type_),
            min: bounds.map(|b| json::Value::from(b.0.to_vec())),
            max: bounds.map(|b| json::Value::from(b.1.to_vec())),
            name: None,
            normalized: false,
            sparse: None,
        };
        let positions = root.push(accessor(
            positions_view,
            part.mesh.vertices.len(),
            json::accessor::ComponentType::F32,
            json::accessor::Type::Vec3,
            Some((lo, hi)),
        ));
        let indices = root.push(accessor(
            indices_view,
            3 * part.mesh.triangles.len(),
            json::accessor::ComponentType::U32,
            json::accessor::Type::Scalar,
            None,
        ));
        let mesh = root.push(json::Mesh {
            extensions: None,
            extras: Default::default(),
            name: None,
            primitives: vec![json::mesh::Primitive {
                attributes: [(Valid(json::mesh::Semantic::Positions), positions)].into_iter().collect(),
                extensions: None,
                extras: Default::default(),
                indices: Some(indices),
                material: None,
                mode: Valid(json::mesh::Mode::Triangles),
                targets: None,
            }],
            weights: None,
        });
        let (name, extras) = match part.node.map(|n| &model.nodes[n as usize]) {
            Some(node) => {
                let j = node.position_m;
                let raw = serde_json::json!({ "junction_m": [j.x, j.z, -j.y] }).to_string();
                (
                    format!("{}.{}", part.kind.name(), node.id),
                    Some(serde_json::value::RawValue::from_string(raw).expect("valid JSON")),
                )
            }
            None => (part.kind.name().to_string(), None),
        };
        scene_nodes.push(root.push(json::Node { mesh: Some(mesh), name: Some(name), extras, ..Default::default() }));
    }
    let scene = root.push(json::Scene { extensions: None, extras: Default::default(), name: None, nodes: scene_nodes });
    root.scene = Some(scene);
    let json_text = json::serialize::to_vec(&root).map_err(|e| PlantFileError::Corrupt {
        path: path.to_path_buf(),
        format: "glTF",
        detail: e.to_string(),
    })?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: std::borrow::Cow::Owned(json_text),
        bin: Some(std::borrow::Cow::Owned(bin)),
    };
    let file = std::fs::File::create(path).map_err(io_error(path))?;
    glb.to_writer(std::io::BufWriter::new(file)).map_err(|e| PlantFileError::Corrupt {
        path: path.to_path_buf(),
        format: "glTF",
        detail: e.to_string(),
    })
}

/// Writes `model` in the format `path`'s extension names (`.glb`, `.obj` or `.ply`, any case);
/// any other extension is refused before anything is written.
pub fn export_plant(model: &PlantModel, path: &Path) -> Result<(), PlantFileError> {
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("glb") => export_glb(model, path),
        Some("obj") => export_obj(model, path),
        Some("ply") => export_ply(model, path),
        _ => Err(PlantFileError::UnwritableFormat(path.to_path_buf())),
    }
}

/// A part's vertices in the order its triangles first use them, and its triangles renumbered
/// to match: the order the OBJ and PLY readers give back.
fn first_use_order(mesh: &MeshData) -> (Vec<u32>, Vec<[u32; 3]>) {
    let mut new_index = vec![u32::MAX; mesh.vertices.len()];
    let mut order = Vec::with_capacity(mesh.vertices.len());
    let triangles = mesh
        .triangles
        .iter()
        .map(|t| {
            t.map(|i| {
                let slot = &mut new_index[i as usize];
                if *slot == u32::MAX {
                    *slot = order.len() as u32;
                    order.push(i);
                }
                *slot
            })
        })
        .collect();
    (order, triangles)
}

/// The convention's object name of a part: its kind, and its node's id for node parts.
fn object_name(model: &PlantModel, part: &PlantPart) -> String {
    match part.node {
        Some(n) => format!("{}.{}", part.kind.name(), model.nodes[n as usize].id),
        None => part.kind.name().to_string(),
    }
}

/// Writes `model` as Wavefront OBJ (z up, metres): one `o` object per part in part order, node
/// junctions as `# junction_m` comment lines.
pub fn export_obj(model: &PlantModel, path: &Path) -> Result<(), PlantFileError> {
    use std::fmt::Write as _;
    let mut text = String::from("# A plant in gradient-nbv-rs's plant-file convention: z up, metres.\n");
    // OBJ indices are 1-based and global over the file.
    let mut base = 1usize;
    for part in &model.parts {
        let name = object_name(model, part);
        if let Some(n) = part.node {
            let j = model.nodes[n as usize].position_m;
            let _ = writeln!(text, "# {OBJ_JUNCTION_TAG} {name} {} {} {}", j.x, j.y, j.z);
        }
        let _ = writeln!(text, "o {name}");
        let (order, triangles) = first_use_order(&part.mesh);
        for &i in &order {
            let v = part.mesh.vertices[i as usize];
            // `{}` of an f32 is its shortest exact decimal, so the reader gets the same bits.
            let _ = writeln!(text, "v {} {} {}", v.x as f32, v.y as f32, v.z as f32);
        }
        for t in &triangles {
            let _ = writeln!(text, "f {} {} {}", t[0] as usize + base, t[1] as usize + base, t[2] as usize + base);
        }
        base += order.len();
    }
    std::fs::write(path, text).map_err(io_error(path))
}

/// Writes `model` as binary little-endian PLY (z up, metres): faces with `part_kind`, `node_id`
/// and `part_id`, node junctions as the `junction` element.
pub fn export_ply(model: &PlantModel, path: &Path) -> Result<(), PlantFileError> {
    use ply_rs_bw::ply::{
        Addable, DefaultElement, ElementDef, Encoding, Ply, Property, PropertyDef, PropertyType, ScalarType,
    };
    let mut ply = Ply::<DefaultElement>::new();
    ply.header.encoding = Encoding::BinaryLittleEndian;
    ply.header.comments.push("A plant in gradient-nbv-rs's plant-file convention: z up, metres.".into());
    let element = |name: &str, properties: &[(&str, PropertyType)]| {
        let mut e = ElementDef::new(name.to_string());
        for (p, t) in properties {
            e.properties.add(PropertyDef::new(p.to_string(), t.clone()));
        }
        e
    };
    let float = PropertyType::Scalar(ScalarType::Float);
    let double = PropertyType::Scalar(ScalarType::Double);
    let int = PropertyType::Scalar(ScalarType::Int);
    ply.header.elements.add(element("vertex", &[("x", float.clone()), ("y", float.clone()), ("z", float)]));
    ply.header.elements.add(element(
        "face",
        &[
            ("vertex_indices", PropertyType::List(ScalarType::UChar, ScalarType::UInt)),
            ("part_kind", PropertyType::Scalar(ScalarType::UChar)),
            ("node_id", int.clone()),
            ("part_id", PropertyType::Scalar(ScalarType::UInt)),
        ],
    ));
    ply.header
        .elements
        .add(element("junction", &[("node_id", int), ("x", double.clone()), ("y", double.clone()), ("z", double)]));
    let (mut vertices, mut faces, mut junctions) = (Vec::new(), Vec::new(), Vec::new());
    for part in &model.parts {
        let kind = part.kind as u8;
        let node_id = part.node.map_or(-1, |n| model.nodes[n as usize].id as i32);
        let (order, triangles) = first_use_order(&part.mesh);
        let base = vertices.len() as u32;
        for &i in &order {
            let v = part.mesh.vertices[i as usize];
            let mut e = DefaultElement::new();
            e.insert("x".into(), Property::Float(v.x as f32));
            e.insert("y".into(), Property::Float(v.y as f32));
            e.insert("z".into(), Property::Float(v.z as f32));
            vertices.push(e);
        }
        for t in &triangles {
            let mut e = DefaultElement::new();
            e.insert("vertex_indices".into(), Property::ListUInt(t.iter().map(|i| i + base).collect()));
            e.insert("part_kind".into(), Property::UChar(kind));
            e.insert("node_id".into(), Property::Int(node_id));
            e.insert("part_id".into(), Property::UInt(part.id));
            faces.push(e);
        }
        if let Some(n) = part.node {
            let j = model.nodes[n as usize].position_m;
            let mut e = DefaultElement::new();
            e.insert("node_id".into(), Property::Int(node_id));
            e.insert("x".into(), Property::Double(j.x));
            e.insert("y".into(), Property::Double(j.y));
            e.insert("z".into(), Property::Double(j.z));
            junctions.push(e);
        }
    }
    ply.payload.insert("vertex".into(), vertices);
    ply.payload.insert("face".into(), faces);
    ply.payload.insert("junction".into(), junctions);
    let file = std::fs::File::create(path).map_err(io_error(path))?;
    let mut out = std::io::BufWriter::new(file);
    ply_rs_bw::writer::Writer::new().write_ply(&mut out, &mut ply).map_err(io_error(path))?;
    use std::io::Write as _;
    out.flush().map_err(io_error(path))
}
