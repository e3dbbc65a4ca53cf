//! One augmentation of a synthetic hand crop on one core: non-rigid (kinematic deformation +
//! TPS warp + z-buffer + hole closing) at the paper's 192x192 and the cpu preset's 96x96, and
//! the standard (rigid) set. Run: `cargo bench -p handtree-data --bench augment`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use handtree_core::{Crop, CropSpec, CropTransform, JointLayout, Rng, palm_centre};
use handtree_data::augment::{AugmentConfig, AugmentMode, augment};
use handtree_data::{SynthConfig, Synthesizer};

fn bench(c: &mut Criterion) {
    let mut s = Synthesizer::new(SynthConfig::default());
    let g0 = s.generate(1, 0);
    let mut group = c.benchmark_group("augment");
    for (name, size, mode) in [
        ("non_rigid_192", 192, AugmentMode::NonRigid),
        ("non_rigid_96", 96, AugmentMode::NonRigid),
        ("standard_192", 192, AugmentMode::Standard),
    ] {
        let spec = CropSpec { cube_mm: 300.0, size };
        let crop = Crop::new(
            s.depth(),
            CropTransform::new(s.config().camera, palm_centre(&g0.joints), spec).unwrap(),
        );
        let config = AugmentConfig { mode, ..AugmentConfig::default() };
        let mut i = 0u64;
        let (mut work, mut joints) = (crop.clone(), g0.joints);
        group.bench_function(name, |b| {
            b.iter(|| {
                work.clone_from(&crop);
                joints = g0.joints;
                i += 1;
                black_box(augment(
                    &config,
                    &mut work,
                    JointLayout::Canonical21.hand(),
                    &mut joints,
                    &mut Rng::stream(3, i),
                ))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
