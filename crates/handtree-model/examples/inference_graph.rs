//! Batch-1 latency of the inference graph (`Heads::Pose`) against the whole graph
//! (`Heads::All`) in ONNX Runtime, fp32 and int8, for the cpu and paper presets, measured
//! alternately in one run so that both see the same load:
//!
//!   cargo run --release -p handtree-model --example inference_graph [REPEATS] [THREADS]
//!
//! `handtree bench` reports the same pair among its figures.

use handtree_model::benchmark::{median, ort_inference_latency};
use handtree_model::config::{Preset, RunConfig};
use handtree_model::network::Heads;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // As the handtree binary does.
    handtree_model::keep_freed_memory();
    let mut args = std::env::args().skip(1);
    let repeats: usize = args.next().map_or(Ok(200), |a| a.parse())?;
    let threads: usize = args.next().map_or(Ok(2), |a| a.parse())?;
    for preset in [Preset::Cpu, Preset::Paper] {
        let c = RunConfig::preset(preset);
        for (int8, kind) in [(false, "fp32"), (true, "int8")] {
            let (mut pose, mut whole) = (Vec::new(), Vec::new());
            for _ in 0..5 {
                pose.extend(ort_inference_latency(&c, threads, repeats / 5, int8, Heads::Pose)?);
                whole.extend(ort_inference_latency(&c, threads, repeats / 5, int8, Heads::All)?);
            }
            let (p, w) = (median(&pose), median(&whole));
            println!(
                "{} {kind}: whole graph {w:.2} ms, inference graph {p:.2} ms ({:.2}x), medians of {repeats}",
                preset.name(),
                w / p
            );
        }
    }
    Ok(())
}
