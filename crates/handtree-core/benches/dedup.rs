//! Redundancy removal of 218,000 poses of 21 joints (the size of NYU's training set with all
//! cameras), threshold 10 mm, on video-like random walks (200-frame sequences).
//! Run: `cargo bench -p handtree-core --bench dedup`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use handtree_core::{Rng, remove_redundant};

fn walks(frames: usize, joints: usize) -> Vec<[f64; 3]> {
    let mut rng = Rng::new(7);
    let mut pose = vec![[0.0; 3]; joints];
    let mut out = Vec::with_capacity(frames * joints);
    for f in 0..frames {
        if f % 200 == 0 {
            let (x, y, z) =
                (rng.uniform(-150.0, 150.0), rng.uniform(-100.0, 100.0), rng.uniform(500.0, 900.0));
            pose.iter_mut().for_each(|p| {
                *p =
                    [x + rng.uniform(-90.0, 90.0), y + rng.uniform(-90.0, 90.0), z + rng.uniform(-40.0, 40.0)]
            });
        }
        for p in pose.iter_mut() {
            for x in p.iter_mut() {
                *x += rng.normal() * 2.0;
            }
        }
        out.extend_from_slice(&pose);
    }
    out
}

fn bench(c: &mut Criterion) {
    let poses = walks(218_000, 21);
    let kept = remove_redundant(&poses, 21, 10.0).len();
    eprintln!("218000 poses: {kept} remain at 10 mm");
    let mut g = c.benchmark_group("dedup");
    g.sample_size(10);
    g.bench_function("218k_poses_21_joints_10mm", |b| {
        b.iter(|| black_box(remove_redundant(&poses, 21, 10.0)))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
