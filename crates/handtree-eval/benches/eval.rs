//! Scoring all twelve published NYU result files (8252 frames x 14 joints each), with and
//! without the figures. Run: `cargo bench -p handtree-eval --bench eval`.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use handtree_core::Dataset;
use handtree_eval::{JointSubset, Prediction, evaluate};

fn nyu_inputs() -> (std::path::PathBuf, Vec<Prediction>) {
    let nyu = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/nyu");
    let mut files: Vec<_> =
        std::fs::read_dir(nyu.join("results")).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    let preds = files.iter().map(|p| Prediction::from_arg(&p.to_string_lossy())).collect();
    (nyu.join("nyu_test_groundtruth_label.txt"), preds)
}

fn bench(c: &mut Criterion) {
    let (gt, preds) = nyu_inputs();
    assert_eq!(preds.len(), 12);
    let out = std::env::temp_dir().join(format!("handtree-bench-eval-{}", std::process::id()));
    let mut g = c.benchmark_group("nyu_12_methods");
    g.sample_size(20);
    g.bench_function("score", |b| {
        b.iter(|| black_box(evaluate(Dataset::Nyu, &gt, &preds, JointSubset::All).unwrap()))
    });
    g.bench_function("score_and_report", |b| {
        b.iter(|| {
            let eval = evaluate(Dataset::Nyu, &gt, &preds, JointSubset::All).unwrap();
            black_box(eval.write_report(&out).unwrap())
        })
    });
    g.finish();
    let _ = std::fs::remove_dir_all(&out);
}

criterion_group!(benches, bench);
criterion_main!(benches);
