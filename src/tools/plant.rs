//! `nbv plant export`: a preset written as a mesh file (glTF, OBJ or PLY) in the plant-file
//! convention (see `nbv_sim::plant_file`), to inspect in any 3D tool or to start a lab's own
//! plant from.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use nalgebra::Vector3;

use nbv_sim::plant::PlantModel;

/// Options of `nbv plant`.
#[derive(Args, Debug, Clone)]
pub struct PlantArgs {
    #[command(subcommand)]
    command: PlantCommand,
}

#[derive(Subcommand, Debug, Clone)]
enum PlantCommand {
    /// Write a preset as a mesh file in the format --out names: binary glTF (.glb, y up), OBJ
    /// (.obj, z up) or PLY (.ply, z up), metres, one named object per part with the node
    /// junctions. `nbv run --plant-mesh FILE` runs any of them exactly as the preset.
    Export {
        /// Plant preset, stage1 … stage8.
        #[arg(long, default_value = "stage4")]
        plant: nbv_sim::plant::PresetName,
        /// Seed of the plant's growth (as `nbv run --seed`).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The file to write: .glb, .obj or .ply (other extensions are refused).
        #[arg(long, value_name = "PATH")]
        out: PathBuf,
    },
}

/// Runs `nbv plant`.
pub fn run(args: PlantArgs) -> Result<()> {
    match args.command {
        PlantCommand::Export { plant, seed, out } => {
            let p = plant.preset();
            // In its own frame: stem base at the origin, not turned (the trial places it).
            let model = PlantModel::generate(&p, seed, &Vector3::zeros(), 0.0);
            nbv_sim::plant_file::export_plant(&model, &out).context("cannot export the plant")?;
            println!(
                "{}: {} seed {seed}, {} parts, {} nodes, {} triangles",
                out.display(),
                p.name,
                model.parts.len(),
                model.nodes.len(),
                model.triangle_count()
            );
            Ok(())
        }
    }
}
