//! Where a training step's time goes: the medians of its phases (forward, loss, zeroing the
//! gradients, backward, optimiser) for the step `handtree bench` times against PyTorch (cpu
//! preset, batch 32, squared error of the global pose, pre-made synthetic batches). The
//! counterpart on the PyTorch side is `scripts/reference_pytorch.py --phases`, on the structure
//! this example writes; run them alternately in one quiet window (docs/training.md, "Why
//! handtree's bf16 step trailed PyTorch's autocast").
//!
//! Run: `cargo run --release -p handtree-model --example step_phases -- bf16|fp32 [REPEATS]
//! [STRUCTURE.json]`, then `.venv/bin/python scripts/reference_pytorch.py --structure
//! STRUCTURE.json --precision bf16 --phases`.

use std::time::Instant;

use handtree_model::batch::BatchTensors;
use handtree_model::benchmark::{median, sample_batches};
use handtree_model::network::TreeNet;
use handtree_model::optimizer::Sgd;
use handtree_model::{Precision, Preset, RunConfig};
use tch::{Device, Kind, nn};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let precision: Precision = args.next().unwrap_or_else(|| "bf16".into()).parse()?;
    let repeats: usize = args.next().map_or(Ok(30), |a| a.parse())?;
    let structure = args.next();
    tch::set_num_threads(2);
    let mut config = RunConfig::preset(Preset::Cpu);
    config.train.precision = precision;
    let device = Device::Cpu;
    let batches: Vec<BatchTensors> =
        sample_batches(&config, 4).iter().map(|b| BatchTensors::new(b, device, Kind::Float)).collect();
    let vs = nn::VarStore::new(device);
    let mut net = TreeNet::new(&vs.root(), &config.model)?;
    let resolved = precision.resolve(device).0;
    net.set_precision(resolved, device);
    if let Some(path) = structure {
        handtree_core::write_atomic(std::path::Path::new(&path), net.describe().to_string().as_bytes())?;
    }
    let named: Vec<(String, tch::Tensor)> = vs.variables().into_iter().collect();
    let params: Vec<tch::Tensor> = named.iter().map(|(_, t)| t.shallow_clone()).collect();
    let t = &config.train;
    let mut sgd = Sgd::for_named(&named, t.momentum, t.weight_decay, t.decay_biases);
    const PHASES: [&str; 6] = ["forward", "loss", "zero", "backward", "step", "total"];
    let mut ms: [Vec<f64>; 6] = Default::default();
    for i in 0..repeats + 3 {
        let b = &batches[i % batches.len()];
        let mut marks = [Instant::now(); 6];
        let out = net.forward(&b.input, true);
        let g = out.global.as_ref().ok_or("the cpu preset has a global pose")?;
        let _ = g.double_value(&[0, 0]);
        marks[1] = Instant::now();
        let objective =
            (g - b.joints.flatten(1, -1) / b.half_cube).square().sum(Kind::Float) / b.joints.size()[0] as f64;
        let _ = objective.double_value(&[]);
        marks[2] = Instant::now();
        Sgd::zero_grad(&params);
        marks[3] = Instant::now();
        objective.backward();
        marks[4] = Instant::now();
        sgd.step(&params, 1e-4, 1.0);
        marks[5] = Instant::now();
        if i >= 3 {
            for k in 0..5 {
                ms[k].push((marks[k + 1] - marks[k]).as_secs_f64() * 1e3);
            }
            ms[5].push((marks[5] - marks[0]).as_secs_f64() * 1e3);
        }
    }
    let line: Vec<String> = PHASES.iter().zip(&ms).map(|(p, v)| format!("{p} {:.2}", median(v))).collect();
    println!("handtree {resolved}: {} ms", line.join(", "));
    Ok(())
}
