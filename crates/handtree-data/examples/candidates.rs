//! Diagnostic: how often the depth-only estimate's candidate blobs hold the hand, on realistic
//! scenes (a stream the training never draws: seed 0x0C4D). Per frame, the blob rules' choice
//! (`estimate_centre`) and the best of `hand_candidates_with` (the candidate nearest the labelled
//! palm centre: what a perfect chooser among them would take, a ceiling, not a result); then the
//! counts within 60 mm and the candidates' ranks.
//! `cargo run --release -p handtree-data --example candidates -- [N] [BLOBS] [ENDS]`: BLOBS blob
//! centres (8), then ENDS places within the blobs (0; new runs score 4 + 2).

use handtree_core::{Candidates, CentreParams, CentreScratch, hand_candidates_with, palm_centre};
use handtree_data::synth::{SynthConfig, Synthesizer};

fn main() {
    let n: u64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(500);
    let blobs: usize = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(8);
    let ends: usize = std::env::args().nth(3).and_then(|s| s.parse().ok()).unwrap_or(0);
    let most = Candidates { blobs, ends };
    let config = SynthConfig::realistic();
    let camera = config.camera;
    let mut s = Synthesizer::new(config);
    let mut scratch = CentreScratch::default();
    let (mut rules, mut best, mut none) = (0, 0, 0);
    let (mut rules150, mut best150) = (0, 0);
    let mut ranks = [0usize; 9];
    let mut counts = [0usize; 9];
    let t0 = std::time::Instant::now();
    let mut search = std::time::Duration::ZERO;
    for i in 0..n {
        let sample = s.generate(21, 0x0C4D_0000 + i);
        let truth = palm_centre(&sample.joints);
        let t = std::time::Instant::now();
        let cands = hand_candidates_with(s.depth(), &camera, &CentreParams::default(), &mut scratch, most);
        search += t.elapsed();
        counts[cands.len().min(8)] += 1;
        let err = |c: &[f64; 3]| (0..3).map(|k| (c[k] - truth[k]).powi(2)).sum::<f64>().sqrt();
        if cands.is_empty() {
            none += 1;
            continue;
        }
        rules += usize::from(err(&cands[0]) <= 60.0);
        if let Some(r) = cands.iter().position(|c| err(c) <= 60.0) {
            best += 1;
            ranks[r.min(8)] += 1;
        }
        rules150 += usize::from(err(&cands[0]) <= 150.0);
        best150 += usize::from(cands.iter().any(|c| err(c) <= 150.0));
    }
    println!(
        "{n} realistic frames ({:.1} s; candidates {:.2} ms a frame)",
        t0.elapsed().as_secs_f64(),
        search.as_secs_f64() * 1e3 / n as f64
    );
    println!("the rules' choice within 60 mm of the palm centre: {rules}");
    println!("some candidate within 60 mm (a ceiling): {best}; no blob: {none}");
    println!("within 150 mm (inside the coarse cube): the rules' {rules150}, some candidate {best150}");
    println!("rank of the first candidate within 60 mm: {ranks:?}");
    println!("candidates per frame (0..8): {counts:?}");
}
