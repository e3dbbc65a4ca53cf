//! Each conv shape of a preset's tree timed in NCHW and in channels_last, fp32: forward and
//! backward of one 3x3 conv (+ ReLU + 2x2 max-pool, as the blocks run) at the training batch,
//! the input laid out as the layout says. What `train.conv_layout = "auto"` rests on
//! (docs/training.md).
//!
//! Run: `cargo run --release -p handtree-model --example conv_layouts -- [cpu|paper] [REPEATS]`

use std::time::Instant;

use handtree_model::benchmark::median;
use handtree_model::network::channels_last;
use handtree_model::{Preset, RunConfig};
use tch::{Device, Kind, Tensor};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // As the handtree binary does.
    handtree_model::keep_freed_memory();
    let mut args = std::env::args().skip(1);
    let preset: Preset = args.next().unwrap_or_else(|| "cpu".into()).parse()?;
    let repeats: usize = args.next().map_or(Ok(20), |a| a.parse())?;
    tch::set_num_threads(2);
    let config = RunConfig::preset(preset);
    let batch = config.train.batch as i64;
    // Each block conv: (input channels, output channels, input side), in tree order.
    let mut shapes: Vec<(i64, i64, i64)> = Vec::new();
    let mut out_of: Vec<(String, i64, i64)> = Vec::new(); // node, channels, side after it
    for node in &config.model.tree {
        let (mut c, mut s) = match out_of.iter().find(|(n, _, _)| *n == node.parent) {
            Some((_, c, s)) => (*c, *s),
            None => (1, config.model.input_size as i64),
        };
        for &o in &node.channels {
            shapes.push((c, o, s));
            (c, s) = (o, s / 2);
        }
        out_of.push((node.name.clone(), c, s));
    }
    shapes.dedup();
    println!("{preset:?} preset, batch {batch}, fp32, fwd+bwd ms (median of {repeats}):");
    let (mut total_nchw, mut total_cl) = (0.0, 0.0);
    for &(cin, cout, side) in &shapes {
        let time = |cl: bool| {
            let mut x = Tensor::randn([batch, cin, side, side], (Kind::Float, Device::Cpu));
            let mut w = Tensor::randn([cout, cin, 3, 3], (Kind::Float, Device::Cpu)) * 0.1;
            if cl {
                (x, w) = (channels_last(&x), channels_last(&w));
            }
            let w = w.set_requires_grad(true);
            let x = x.set_requires_grad(true);
            let mut times = Vec::with_capacity(repeats);
            for i in 0..repeats + 3 {
                let t = Instant::now();
                let y = x.conv2d(&w, None::<Tensor>, [1, 1], [1, 1], [1, 1], 1).relu().max_pool2d_default(2);
                y.sum(Kind::Float).backward();
                if i >= 3 {
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
            median(&times)
        };
        let (a, b) = (time(false), time(true));
        total_nchw += a;
        total_cl += b;
        println!(
            "  {cin:>3} -> {cout:>3} at {side:>3}x{side:<3}  NCHW {a:7.2}  channels_last {b:7.2}  ({:.2}x)",
            a / b
        );
    }
    println!(
        "  all block convs        NCHW {total_nchw:7.2}  channels_last {total_cl:7.2}  ({:.2}x)",
        total_nchw / total_cl
    );

    Ok(())
}
