//! Diagnostic: the hand score's choice frame by frame (no tracker) on labelled replay folders in
//! NYU's format (`handtree synth --sequence` writes them), among three sets of places: the blob
//! candidates the run asks for (`CentreNet::choose`), the scene's places alone
//! (`handtree_core::scene_places_with`, cells of the run's `centre.score.search_mm`, or 120 mm
//! where it does not search), and the run's own rule (`CentreNet::choose_searching`: the scene's
//! places only where no blob candidate scores as a hand). For each, the frames whose chosen place,
//! refined by the centre network, lies within 30 mm of the labelled palm centre.
//!
//!     cargo run --release -p handtree-model --example dense_candidates -- RUN FOLDER...

use handtree_core::{CentreParams, CentreScratch, Dataset, DepthImage, JointLayout, distance};
use handtree_core::{hand_candidates_with, scene_places_with};
use handtree_data::read_depth;
use handtree_eval::PoseTable;
use handtree_model::Device;
use handtree_model::centre_net::SEARCH_PLACES;
use handtree_model::inference::Predictor;
use handtree_model::model::Engine;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    handtree_model::keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [run, folders @ ..] = &args[..] else {
        return Err("usage: dense_candidates RUN FOLDER...".into());
    };
    let predictor = Predictor::load(std::path::Path::new(run), Device::Cpu, Engine::OnnxRuntimeInt8)?;
    let net = predictor.model().centre.as_ref().ok_or("the run has no centre network")?;
    let search = net.config().score.as_ref().map_or(0.0, |s| s.search_mm);
    let cell = if search > 0.0 { search } else { 120.0 };
    let camera = Dataset::Synth.camera();
    let p = CentreParams::default();
    let mut scratch = CentreScratch::default();
    // Frames; within 30 mm after refinement: the blobs' choice, the scene's, the run's rule;
    // frames where the run's rule took a scene place.
    let mut all = [0usize; 5];
    for folder in folders {
        let dir = std::path::PathBuf::from(folder);
        let labels = PoseTable::read(&dir.join("labels_uvd.txt"), 21)?;
        let mut n = [0usize; 5];
        for i in 0..labels.frames() {
            let joints: Vec<[f64; 3]> = labels.frame(i).iter().map(|&q| camera.uvd_to_xyz(q)).collect();
            let truth = JointLayout::Canonical21.hand().palm_centre(&joints);
            let depth = read_depth(Dataset::Synth, &dir.join(format!("depth_1_{:07}.png", i + 1)))?;
            let hit =
                |c: [f64; 3]| usize::from(distance(net.refine(&[(&depth, c)], &camera)[0], truth) <= 30.0);
            n[0] += 1;
            let blobs = hand_candidates_with(&depth, &camera, &p, &mut scratch, net.config().candidates());
            if !blobs.is_empty() {
                n[1] += hit(blobs[net.choose(&[(&depth, &blobs[..])], &camera)[0]]);
                let mut frame: [(&DepthImage, Vec<[f64; 3]>); 1] = [(&depth, blobs.clone())];
                let k = net.choose_searching(&mut frame, &camera, &p, &mut scratch, false)[0];
                n[3] += hit(frame[0].1[k]);
                n[4] += usize::from(k >= blobs.len().min(net.config().candidates().total()));
            }
            let places = scene_places_with(&depth, &camera, &p, &mut scratch, cell, SEARCH_PLACES);
            if !places.is_empty() {
                let s = net.score_each(&[(&depth, &places[..])], &camera).remove(0);
                n[2] += hit(places[(0..s.len()).fold(0, |b, k| if s[k] > s[b] { k } else { b })]);
            }
        }
        println!(
            "{folder}: {} frames, refined within 30 mm: the blobs' choice {}, the scene's {}, the run's rule {} (a scene place in {})",
            n[0], n[1], n[2], n[3], n[4]
        );
        (0..5).for_each(|k| all[k] += n[k]);
    }
    println!(
        "all: {} frames, refined within 30 mm: the blobs' choice {}, the scene's ({cell} mm cells) {}, the run's rule {} (a scene place in {})",
        all[0], all[1], all[2], all[3], all[4]
    );
    Ok(())
}
