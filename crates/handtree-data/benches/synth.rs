//! Synthetic hands rendered per second (640x480 NYU camera), on all cores with one synthesizer
//! per thread: the hand alone (its box only) with and without sensor effects, and the realistic
//! scenes (the whole frame: arm, body, planes, objects; with the default sensor, and without any
//! sensor effect: the ray casting alone), with the depth-only hand centre of each
//! frame as training computes it (made afresh, and with its buffers kept from frame to frame as
//! the live tracker keeps them), and the first four candidate centres a hand score chooses among; and both distributions rendered only inside each frame's
//! training crop, as the training pipeline renders them.
//! Run: `cargo bench -p handtree-data --bench synth`.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use handtree_core::{
    Candidates, CentreParams, CentreScratch, CropSpec, CropTransform, estimate_centre, estimate_centre_with,
    hand_candidates_with, palm_centre,
};
use handtree_data::{SynthConfig, Synthesizer};
use rayon::prelude::*;

const FRAMES: usize = 256;

/// Renders 256 frames of `config` (stream `seed`), each whole, or with `crop` only inside the
/// crop a training sample reads (that cube around the palm centre).
fn render_batch(config: &SynthConfig, seed: u64, crop: Option<CropSpec>) -> f32 {
    let (camera, (w, h)) = (config.camera, (config.width, config.height));
    (0..FRAMES)
        .into_par_iter()
        .map_init(
            || Synthesizer::new(config.clone()),
            |s, i| {
                let sample = s.generate_within(seed, i as u64, &mut |sample| {
                    let t = CropTransform::new(camera, palm_centre(&sample.joints), crop?).ok()?;
                    Some(t.image_box(w, h))
                });
                sample.joints[0][2] as f32 + s.depth().at(0, 0)
            },
        )
        .sum()
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("synth");
    g.throughput(Throughput::Elements(FRAMES as u64));
    g.sample_size(20);
    let with_sensor = SynthConfig::default();
    let exact =
        SynthConfig { sensor: handtree_data::synth::render::SensorEffects::NONE, ..SynthConfig::default() };
    let crop = Some(CropSpec { cube_mm: 300.0, size: 96 });
    g.bench_function("render_256_sensor", |b| b.iter(|| black_box(render_batch(&with_sensor, 1, None))));
    g.bench_function("render_256_exact", |b| b.iter(|| black_box(render_batch(&exact, 1, None))));
    let realistic = SynthConfig::realistic();
    g.bench_function("render_256_realistic", |b| b.iter(|| black_box(render_batch(&realistic, 1, None))));
    let realistic_exact =
        SynthConfig { sensor: handtree_data::synth::render::SensorEffects::NONE, ..realistic.clone() };
    g.bench_function("render_256_realistic_exact", |b| {
        b.iter(|| black_box(render_batch(&realistic_exact, 1, None)))
    });
    g.bench_function("render_256_realistic_crop", |b| {
        b.iter(|| black_box(render_batch(&realistic, 1, crop)))
    });
    g.bench_function("render_256_sensor_crop", |b| b.iter(|| black_box(render_batch(&with_sensor, 1, crop))));
    for (name, config) in
        [("centre_256_hand_only", SynthConfig::default()), ("centre_256_realistic", realistic)]
    {
        let frames: Vec<_> = (0..FRAMES)
            .map(|i| {
                let mut s = Synthesizer::new(config.clone());
                s.generate(1, i as u64);
                s.depth().clone()
            })
            .collect();
        let camera = config.camera;
        g.bench_function(name, |b| {
            b.iter(|| {
                frames
                    .par_iter()
                    .map(|d| estimate_centre(d, &camera, &CentreParams::default()).map_or(0.0, |c| c[2]))
                    .sum::<f64>()
            })
        });
        // As the live tracker estimates: its buffers kept from frame to frame.
        g.bench_function(format!("{name}_reused"), |b| {
            b.iter(|| {
                frames
                    .par_iter()
                    .map_init(CentreScratch::default, |scratch, d| {
                        estimate_centre_with(d, &camera, &CentreParams::default(), scratch)
                            .map_or(0.0, |c| c[2])
                    })
                    .sum::<f64>()
            })
        });
        // The candidates a hand score chooses among (four blob centres, the default of runs
        // from 2026-12-20; and two places within the blobs after them, since 2026-12-23), as the
        // live tracker asks for them where it chooses.
        for (label, most) in
            [("candidates4", Candidates::blobs(4)), ("candidates4+2", Candidates { blobs: 4, ends: 2 })]
        {
            g.bench_function(format!("{name}_{label}"), |b| {
                b.iter(|| {
                    frames
                        .par_iter()
                        .map_init(CentreScratch::default, |scratch, d| {
                            hand_candidates_with(d, &camera, &CentreParams::default(), scratch, most).len()
                        })
                        .sum::<usize>()
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
