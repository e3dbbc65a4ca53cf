//! Diagnostic: where the depth path's localisation loses the hand on a camera's own labelled
//! files (`handtree synth --sensor NAME --camera-files` writes them: `camera.toml`,
//! `test/depth_*.png`, `test/labels_uvd.txt`). Per stage, the frames whose place lies within
//! 30 mm of the labelled palm centre: the nearest of the blob candidates the run asks for, the
//! one the hand score chooses, and that one refined by the centre network (the user's path up to
//! the first crop).
//!
//!     cargo run --release -p handtree-model --example locate_stages -- RUN FOLDER...

use handtree_core::{CentreParams, CentreScratch, JointLayout, distance, hand_candidates_with};
use handtree_data::Sensor;
use handtree_data::frames::read_camera_depth;
use handtree_eval::PoseTable;
use handtree_model::Device;
use handtree_model::inference::Predictor;
use handtree_model::model::Engine;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    handtree_model::keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [run, folders @ ..] = &args[..] else {
        return Err("usage: locate_stages RUN FOLDER...".into());
    };
    let predictor = Predictor::load(std::path::Path::new(run), Device::Cpu, Engine::OnnxRuntime)?;
    let net = predictor.model().centre.as_ref().ok_or("the run has no centre network")?;
    let p = CentreParams::default();
    let mut scratch = CentreScratch::default();
    for folder in folders {
        let dir = std::path::PathBuf::from(folder);
        let sensor = Sensor::read(&dir.join("camera.toml"))?;
        let camera = sensor.camera().y_up();
        let labels = PoseTable::read(&dir.join("test/labels_uvd.txt"), 21)?;
        // Frames; no candidate; within 30 mm: the nearest candidate, the chosen one, refined.
        let mut n = [0usize; 5];
        for i in 0..labels.frames() {
            let joints: Vec<[f64; 3]> = labels.frame(i).iter().map(|&q| camera.uvd_to_xyz(q)).collect();
            let truth = JointLayout::Canonical21.hand().palm_centre(&joints);
            let path = dir.join(format!("test/depth_{i:06}.png"));
            let depth = read_camera_depth(&path, &sensor, "the camera")?;
            n[0] += 1;
            let blobs = hand_candidates_with(&depth, &camera, &p, &mut scratch, net.config().candidates());
            if blobs.is_empty() {
                n[1] += 1;
                continue;
            }
            let near = blobs.iter().map(|&c| distance(c, truth)).fold(f64::INFINITY, f64::min);
            n[2] += usize::from(near <= 30.0);
            let chosen = blobs[net.choose(&[(&depth, &blobs[..])], &camera)[0]];
            n[3] += usize::from(distance(chosen, truth) <= 30.0);
            n[4] += usize::from(distance(net.refine(&[(&depth, chosen)], &camera)[0], truth) <= 30.0);
        }
        println!(
            "{folder}: {} frames, no candidate in {}; within 30 mm: the nearest candidate {}, the chosen {}, refined {}",
            n[0], n[1], n[2], n[3], n[4]
        );
    }
    Ok(())
}
