//! Where a training step's time goes: the medians of its phases (forward, loss, zeroing the
//! gradients, backward, optimiser) for the step `handtree bench` times against PyTorch (cpu
//! preset, batch 32, squared error of the global pose, pre-made synthetic batches; see
//! `benchmark::train_step_phases`). The counterpart on the PyTorch side is
//! `scripts/reference_pytorch.py --phases`, on the structure this example writes; run them
//! alternately in one quiet window (docs/training.md, "Why handtree's bf16 step trailed
//! PyTorch's autocast").
//!
//! Run: `cargo run --release -p handtree-model --example step_phases -- bf16|fp32[:nchw|:channels_last]
//! [REPEATS] [STRUCTURE.json]` (the layout: `train.conv_layout`, auto by default), then `.venv/bin/python scripts/reference_pytorch.py --structure
//! STRUCTURE.json --precision bf16 --phases`.

use handtree_model::benchmark::{STEP_PHASES, median, train_step_phases};
use handtree_model::network::TreeNet;
use handtree_model::{ConvLayout, Device, Precision, Preset, RunConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // As the handtree binary does.
    handtree_model::keep_freed_memory();
    let mut args = std::env::args().skip(1);
    let arithmetic = args.next().unwrap_or_else(|| "bf16".into());
    let (precision, layout) = arithmetic.split_once(':').unwrap_or((&arithmetic, "auto"));
    let (precision, layout): (Precision, ConvLayout) = (precision.parse()?, layout.parse()?);
    let repeats: usize = args.next().map_or(Ok(30), |a| a.parse())?;
    tch::set_num_threads(2);
    let mut config = RunConfig::preset(Preset::Cpu);
    config.train.precision = precision;
    config.train.conv_layout = layout;
    if let Some(path) = args.next() {
        // The structure the PyTorch module is built from (the weights do not matter).
        let vs = tch::nn::VarStore::new(Device::Cpu);
        let net = TreeNet::new(&vs.root(), &config.model)?;
        handtree_core::write_atomic(std::path::Path::new(&path), net.describe().to_string().as_bytes())?;
    }
    let (phases, totals) = train_step_phases(&config, Device::Cpu, repeats);
    let line: Vec<String> =
        STEP_PHASES.iter().zip(&phases).map(|(p, v)| format!("{p} {:.2}", median(v))).collect();
    let resolved = precision.resolve(Device::Cpu).0;
    let layout = layout.resolve(Device::Cpu).name();
    println!("handtree {resolved} {layout}: {}, total {:.2} ms", line.join(", "), median(&totals));
    Ok(())
}
