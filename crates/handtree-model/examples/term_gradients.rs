//! How strongly each term of the objective steers a training step of a trained run: the L2 norm
//! of each weighted term's gradient with respect to the network's parameters, and its cosine
//! with the whole objective's gradient, on the run's first training frames (centred on their
//! labels, unaugmented, evaluation mode: no dropout). A diagnostic for the constraints' null
//! result in docs/ablation.md: if L_app and L_dyn are small beside the L2 terms, they barely
//! change the step.
//!
//! Run: `cargo run --release -p handtree-model --example term_gradients -- RUN [FRAMES]`.

use handtree_model::batch::BatchTensors;
use handtree_model::held_out::training_samples;
use handtree_model::loss::loss;
use handtree_model::model::Model;
use handtree_model::optimizer::Sgd;
use handtree_model::run_dir::RunDir;
use tch::{Device, Kind, Tensor};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // As the handtree binary does.
    handtree_model::keep_freed_memory();
    let mut args = std::env::args().skip(1);
    let run = args.next().ok_or("usage: term_gradients RUN [FRAMES]")?;
    let frames: usize = args.next().map_or(Ok(256), |a| a.parse())?;
    let model = Model::load(&RunDir::new(std::path::Path::new(&run)), Device::Cpu)?;
    let set = training_samples(&model, frames)?;
    let params: Vec<Tensor> = model.named_params().into_iter().map(|(_, t)| t).collect();
    let w = model.config.loss.clone();
    // Each term alone (its own weight, the others zero), then the whole objective.
    let only = |k: usize| {
        let mut v = w.clone();
        let weights = [&mut v.local, &mut v.global, &mut v.appearance, &mut v.dynamics, &mut v.viewpoint];
        for (i, x) in weights.into_iter().enumerate() {
            if i != k {
                *x = 0.0;
            }
        }
        v
    };
    let names = ["L_loc", "L_glo", "L_app", "L_dyn", "L_view", "objective"];
    let configs: Vec<_> = (0..5).map(only).chain([w.clone()]).collect();
    // Gradients summed over the batches, flattened per configuration.
    let mut grads: Vec<Option<Tensor>> = configs.iter().map(|_| None).collect();
    for data in &set.batches {
        let bt = BatchTensors::new(data, Device::Cpu, Kind::Float);
        for (g, c) in grads.iter_mut().zip(&configs) {
            Sgd::zero_grad(&params);
            let out = model.net.forward(&bt.input, false);
            let objective = loss(&out, &bt, &model.config.model, c).objective;
            if !objective.requires_grad() {
                continue;
            }
            out.backward(&objective);
            let flat = Tensor::cat(
                &params
                    .iter()
                    .map(|p| {
                        let grad = p.grad();
                        if grad.defined() { grad.flatten(0, -1) } else { p.zeros_like().flatten(0, -1) }
                    })
                    .collect::<Vec<_>>(),
                0,
            );
            *g = Some(match g.take() {
                Some(acc) => acc + flat,
                None => flat,
            });
        }
    }
    let total = grads[5].as_ref().ok_or("no gradient")?.shallow_clone();
    println!(
        "{run}: {} training frames, {} batches, weights {:?}",
        set.len(),
        set.batches.len(),
        [w.local, w.global, w.appearance, w.dynamics, w.viewpoint]
    );
    println!(
        "| term | gradient norm | share of the objective's norm | cosine with the objective's gradient |"
    );
    println!("|---|---|---|---|");
    let tn = total.norm().double_value(&[]);
    for (name, g) in names.iter().zip(&grads) {
        match g {
            Some(g) => {
                let n = g.norm().double_value(&[]);
                let cos = (g * &total).sum(Kind::Double).double_value(&[]) / (n * tn).max(1e-30);
                println!("| {name} | {n:.4e} | {:.3} | {cos:.3} |", n / tn);
            }
            None => println!("| {name} | 0 (weight 0 or no such output) | - | - |"),
        }
    }
    Ok(())
}
