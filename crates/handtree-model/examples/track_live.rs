//! Diagnostic: the live path's localisation (the tracker, the centre network's choice among
//! candidates and its refinement, as `handtree live` runs them) on a labelled replay folder in
//! NYU's format (`handtree synth --sequence` writes one), one line per frame: the tracker's
//! state, each candidate's distance from the labelled palm centre (mm; the chosen one marked),
//! the located and the final centre's distances. It tells which step loses a hand.
//!
//!     cargo run --release -p handtree-model --example track_live -- RUN FOLDER [FIRST LAST]

use handtree_core::{Dataset, HandTracker, JointLayout, TrackerParams, distance};
use handtree_data::read_depth;
use handtree_eval::PoseTable;
use handtree_model::Device;
use handtree_model::inference::Predictor;
use handtree_model::model::Engine;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    handtree_model::keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [run, dir, rest @ ..] = &args[..] else {
        return Err("usage: track_live RUN FOLDER [FIRST LAST]".into());
    };
    let dir = std::path::PathBuf::from(dir);
    let labels = PoseTable::read(&dir.join("labels_uvd.txt"), 21)?;
    let first: usize = rest.first().map_or(Ok(0), |a| a.parse())?;
    let last: usize = rest.get(1).map_or(Ok(labels.frames()), |a| a.parse())?;
    let predictor = Predictor::load(std::path::Path::new(run), Device::Cpu, Engine::OnnxRuntimeInt8)?;
    let mut finder = predictor.centre_finder(1)?;
    let camera = Dataset::Synth.camera();
    let mut tracker = HandTracker::new(TrackerParams::default());
    let mut tracked = 0;
    for i in 0..labels.frames().min(last) {
        let joints: Vec<[f64; 3]> = labels.frame(i).iter().map(|&p| camera.uvd_to_xyz(p)).collect();
        let truth = JointLayout::Canonical21.hand().palm_centre(&joints);
        let depth = read_depth(Dataset::Synth, &dir.join(format!("depth_1_{:07}.png", i + 1)))?;
        let mut asked = Vec::new();
        let t = finder.track(&mut tracker, &depth, &camera, &mut |c, k| {
            let each = c
                .iter()
                .enumerate()
                .map(|(j, &p)| format!("{}{:.0}", if j == k { "*" } else { "" }, distance(p, truth)));
            asked.push(each.collect::<Vec<_>>().join(" "));
        });
        let line = match (t.located.centre(), t.refined, t.centre) {
            (Some(c), Some(refined), Some(kept)) => {
                // As `handtree live` counts a frame tracked (its `TRACKED_MM`).
                tracked += usize::from(distance(kept, truth) <= 30.0);
                format!(
                    "{} located {:.0} refined {:.0} kept {:.0}",
                    t.located.name(),
                    distance(c, truth),
                    distance(refined, truth),
                    distance(kept, truth)
                )
            }
            _ => "no hand".to_string(),
        };
        if i >= first {
            println!("{i}: {line}; asked [{}]", asked.join("] ["));
        }
    }
    println!("tracked (final centre within 30 mm): {tracked} of {}", labels.frames().min(last));
    Ok(())
}
