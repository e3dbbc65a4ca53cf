//! Replays the fuzzers' minimised corpora (`fuzz/corpus/<target>/`, kept in the repository)
//! through every target on stable Rust: no input that ever crashed, hung or was kept as
//! interesting panics now. A target without a corpus folder fails: each has one.

use std::path::Path;

#[test]
fn every_corpus_file_parses_or_is_refused_without_a_panic() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus");
    let mut total = 0;
    for target in handtree_fuzz::TARGETS {
        let dir = root.join(target);
        let entries = std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        let mut files = 0;
        for e in entries {
            let path = e.unwrap().path();
            let bytes = std::fs::read(&path).unwrap();
            handtree_fuzz::run(target, &bytes);
            files += 1;
        }
        assert!(files > 0, "{target}: an empty corpus");
        total += files;
    }
    eprintln!("{total} corpus files replayed over {} targets", handtree_fuzz::TARGETS.len());
}
