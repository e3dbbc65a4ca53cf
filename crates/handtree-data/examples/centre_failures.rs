//! Diagnostic: renders realistic scenes, estimates the hand centre from the depth alone, and
//! writes the frames whose estimate misses the palm centre by more than 100 mm (NYU PNGs) with
//! a list of true and estimated centres (uvd), to look at.
//! `cargo run --release -p handtree-data --example centre_failures -- OUT [N]`

use handtree_core::{CentreParams, estimate_centre, palm_centre};
use handtree_data::synth::{SynthConfig, Synthesizer};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let out = std::path::PathBuf::from(args.get(1).map_or("out/centre_failures", |s| s.as_str()));
    let n: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(100);
    std::fs::create_dir_all(&out).expect("create the output folder");
    let config = SynthConfig::realistic();
    let camera = config.camera;
    let mut s = Synthesizer::new(config);
    let mut list = String::new();
    for i in 0..n {
        let sample = s.generate(21, i);
        let truth = palm_centre(&sample.joints);
        let est = estimate_centre(s.depth(), &camera, &CentreParams::default()).ok();
        let err =
            est.map_or(f64::INFINITY, |c| (0..3).map(|k| (c[k] - truth[k]).powi(2)).sum::<f64>().sqrt());
        if err > 100.0 {
            let path = out.join(format!("frame_{i:04}.png"));
            handtree_data::write_depth_png(&path, s.depth(), handtree_data::DepthPng::NyuRgb8)
                .expect("write");
            let t = camera.xyz_to_uvd(truth);
            let e = est.map(|c| camera.xyz_to_uvd(c)).unwrap_or([0.0; 3]);
            list += &format!(
                "frame_{i:04}.png {:.0} {:.0} {:.0} {:.0} {:.0} {:.0} {err:.0}\n",
                t[0], t[1], t[2], e[0], e[1], e[2]
            );
        }
    }
    std::fs::write(out.join("failures.txt"), list).expect("write the list");
}
