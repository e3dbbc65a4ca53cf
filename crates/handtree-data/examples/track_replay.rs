//! Diagnostic: the depth-only estimate (`estimate_centre`, the blob rules the live tracker
//! detects with; no centre network) on every frame of a labelled replay folder in NYU's format
//! (`handtree synth --sequence` writes one), one line per frame: the distance of its centre from
//! the labelled palm centre (mm), and both centres (u v in pixels, d in mm); then the count of
//! frames within 30 mm. Beside it, the same for `HandTracker` fed its own centres (the live
//! tracker without the centre network's refinement), with its state per frame. It tells the
//! rules' and the tracker's failures from the centre network's, which `handtree live` applies
//! after them.
//!
//!     cargo run --release -p handtree-data --example track_replay -- out/seq-scene/test

use handtree_core::{CentreParams, Dataset, HandTracker, JointLayout, TrackerParams, estimate_centre};
use handtree_data::read_depth;
use handtree_eval::PoseTable;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).ok_or("usage: track_replay FOLDER")?);
    let labels = PoseTable::read(&dir.join("labels_uvd.txt"), 21)?;
    let camera = Dataset::Synth.camera();
    let (mut within, mut tracked, mut frames) = (0, 0, 0);
    let mut tracker = HandTracker::new(TrackerParams::default());
    let error = |c: [f64; 3], t: [f64; 3]| (0..3).map(|k| (c[k] - t[k]).powi(2)).sum::<f64>().sqrt();
    for i in 0..labels.frames() {
        let joints: Vec<[f64; 3]> = labels.frame(i).iter().map(|&p| camera.uvd_to_xyz(p)).collect();
        let truth = JointLayout::Canonical21.hand().palm_centre(&joints);
        let depth = read_depth(Dataset::Synth, &dir.join(format!("depth_1_{:07}.png", i + 1)))?;
        let t = camera.xyz_to_uvd(truth);
        frames += 1;
        let located = tracker.locate(&depth, &camera);
        let track = match located.centre() {
            Some(c) => {
                let e = error(c, truth);
                tracked += usize::from(e <= 30.0);
                format!("tracker {} {e:.0} mm", located.name())
            }
            None => "tracker: no hand".to_string(),
        };
        match estimate_centre(&depth, &camera, &CentreParams::default()) {
            Ok(c) => {
                let e = error(c, truth);
                within += usize::from(e <= 30.0);
                let u = camera.xyz_to_uvd(c);
                println!(
                    "{i}: {e:.0} mm, at {:.0} {:.0} {:.0}, labels {:.0} {:.0} {:.0}; {track}",
                    u[0], u[1], u[2], t[0], t[1], t[2]
                );
            }
            Err(_) => println!("{i}: no hand, labels {:.0} {:.0} {:.0}; {track}", t[0], t[1], t[2]),
        }
    }
    println!("within 30 mm of the labelled palm centre: {within} of {frames} frames");
    println!("the tracker on its own centres: {tracked} of {frames} frames");
    Ok(())
}
