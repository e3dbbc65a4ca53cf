//! Every reader round-trips its writer's output exactly, and bad input gets an error that names
//! the file (and the line) instead of a panic. Includes bounded fuzzing of the `.bin`, label-text
//! and `.mat` readers over random and mutated bytes.

use std::path::Path;

use handtree_core::DepthImage;
use handtree_data::icvl::{self, IcvlLabel};
use handtree_data::mat_v5::{MatArray, mat_bytes, parse_mat};
use handtree_data::{DepthPng, NyuLabels, msra, nyu, read_depth_png, write_depth_png};
use proptest::prelude::*;

/// Depth images with holes, whole-mm depths (what PNGs store) or any non-negative f32 (`.bin`).
fn depth_image(whole_mm: bool) -> impl Strategy<Value = DepthImage> {
    (1usize..40, 1usize..30).prop_flat_map(move |(w, h)| {
        proptest::collection::vec(prop_oneof![Just(0.0f32), 1.0f32..5000.0], w * h).prop_map(move |mut mm| {
            if whole_mm {
                mm.iter_mut().for_each(|d| *d = d.round());
            }
            DepthImage::from_mm(w, h, mm)
        })
    })
}

fn point() -> impl Strategy<Value = [f64; 3]> {
    [-1e3f64..1e3, -1e3f64..1e3, 1.0f64..3e3]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn depth_pngs_round_trip(img in depth_image(true), kind in prop_oneof![Just(DepthPng::NyuRgb8), Just(DepthPng::Gray16)]) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        write_depth_png(&p, &img, kind).unwrap();
        prop_assert_eq!(read_depth_png(&p, kind).unwrap(), img);
    }

    #[test]
    fn msra_bins_round_trip(img in depth_image(false)) {
        let back = msra::parse_bin(&msra::bin_bytes(&img), Path::new("f.bin")).unwrap();
        prop_assert_eq!(back, img);
    }

    #[test]
    fn msra_joints_round_trip(frames in proptest::collection::vec(proptest::array::uniform21(point()), 1..5)) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("joint.txt");
        msra::write_joints(&p, &frames).unwrap();
        prop_assert_eq!(msra::read_joints(&p).unwrap(), frames);
    }

    #[test]
    fn icvl_labels_round_trip(
        labels in proptest::collection::vec(("[a-z0-9_/]{1,20}\\.png", proptest::array::uniform16(point())), 1..5)
    ) {
        let labels: Vec<IcvlLabel> = labels.into_iter().map(|(image, uvd)| IcvlLabel { image, uvd }).collect();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("labels.txt");
        icvl::write_labels(&p, &labels).unwrap();
        prop_assert_eq!(icvl::read_labels(&p).unwrap(), labels);
    }

    #[test]
    fn nyu_labels_round_trip(
        (k, n, j) in (1usize..4, 1usize..6, prop_oneof![Just(21usize), Just(36usize)]),
        seed in any::<u64>(),
        compressed in any::<bool>(),
    ) {
        // Deterministic pseudo-random values from the seed (exact f64 round trip is the point).
        let mut s = seed | 1;
        let mut next = || { s ^= s << 13; s ^= s >> 7; s ^= s << 17; (s % 100_000) as f64 / 7.0 - 5000.0 };
        let uvd: Vec<[f64; 3]> = (0..k * n * j).map(|_| [next(), next(), next()]).collect();
        let xyz: Vec<[f64; 3]> = (0..k * n * j).map(|_| [next(), next(), next()]).collect();
        let labels = NyuLabels::new(k, n, j, uvd, xyz);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("joint_data.mat");
        labels.write(&p, compressed).unwrap();
        prop_assert_eq!(NyuLabels::read(&p).unwrap(), labels);
    }
}

fn header(w: i32, h: i32, l: i32, t: i32, r: i32, b: i32) -> Vec<u8> {
    [w, h, l, t, r, b].iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[test]
fn bad_bins_are_named_errors() {
    let p = Path::new("000001_depth.bin");
    let err = |bytes: &[u8]| msra::parse_bin(bytes, p).unwrap_err().to_string();
    assert!(err(&[1, 2, 3]).contains("truncated"));
    let mut ok = header(320, 240, 10, 20, 12, 21);
    ok.extend_from_slice(&[0u8; 8]);
    assert!(msra::parse_bin(&ok, p).is_ok());
    let e = err(&ok[..ok.len() - 1]);
    assert!(
        e.starts_with("000001_depth.bin: header promises a 2x1 box (32 bytes), the file has 31 bytes"),
        "{e}"
    );
    let mut big = ok.clone();
    big.extend_from_slice(&[0u8; 4]);
    assert!(err(&big).contains("the file has 36 bytes"));
    assert!(err(&header(320, 240, 12, 20, 10, 21)).contains("empty or outside"));
    assert!(err(&header(320, 240, 10, 20, 10, 21)).contains("empty or outside"));
    assert!(err(&header(320, 240, -3, 20, 10, 21)).contains("empty or outside"));
    assert!(err(&header(320, 240, 0, 0, 400, 10)).contains("empty or outside"));
    assert!(err(&header(-320, 240, 0, 0, 1, 1)).contains("image size"));
    let mut nan = header(320, 240, 0, 0, 1, 1);
    nan.extend_from_slice(&f32::NAN.to_le_bytes());
    assert!(err(&nan).contains("is not a distance"));
}

#[test]
fn bad_label_lines_name_file_and_line() {
    let p = Path::new("joint.txt");
    let line = vec!["1.5"; 63].join(" ");
    assert!(msra::parse_joints(&format!("1\n{line}\n"), p).is_ok());
    let e =
        msra::parse_joints(&format!("2\n{line}\n{}\n", vec!["1"; 62].join(" ")), p).unwrap_err().to_string();
    assert_eq!(e, "joint.txt:3: expected 63 values, found 62");
    let e =
        msra::parse_joints(&format!("1\n{}\n", line.replacen("1.5", "NaN", 1)), p).unwrap_err().to_string();
    assert_eq!(e, "joint.txt:2: value 1 is NaN (must be finite)");
    let e = msra::parse_joints(&format!("3\n{line}\n"), p).unwrap_err().to_string();
    assert_eq!(e, "joint.txt: line 1 announces 3 frames, the file has 1");
    let e = msra::parse_joints("x\n", p).unwrap_err().to_string();
    assert!(e.starts_with("joint.txt:1: expected the frame count"), "{e}");

    let p = Path::new("test_seq_1.txt");
    let good = format!("a/b.png {}\n", vec!["2"; 48].join(" "));
    assert!(icvl::parse_labels(&good, p).is_ok());
    let e = icvl::parse_labels(&format!("{good}a/c.png {}\n", vec!["2"; 47].join(" ")), p)
        .unwrap_err()
        .to_string();
    assert_eq!(e, "test_seq_1.txt:2: expected 48 values, found 47");
    let e =
        icvl::parse_labels(&format!("a/c.png {} inf\n", vec!["2"; 47].join(" ")), p).unwrap_err().to_string();
    assert_eq!(e, "test_seq_1.txt:1: value 48 is inf (must be finite)");
}

#[test]
fn missing_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope");
    for e in [
        msra::read_bin(&missing).unwrap_err().to_string(),
        msra::read_joints(&missing).unwrap_err().to_string(),
        icvl::read_labels(&missing).unwrap_err().to_string(),
        nyu::read_depth(&missing).unwrap_err().to_string(),
        NyuLabels::read(&missing).unwrap_err().to_string(),
    ] {
        assert!(e.contains("nope"), "{e}");
    }
}

#[test]
fn mat_without_the_nyu_fields_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("joint_data.mat");
    let other = MatArray { dims: vec![2, 2], data: vec![1.0; 4] };
    std::fs::write(&p, mat_bytes(&[("something_else", &other)], true)).unwrap();
    let e = NyuLabels::read(&p).unwrap_err().to_string();
    assert!(e.ends_with("joint_data.mat: no numeric array `joint_uvd` (not an NYU joint_data.mat?)"), "{e}");
    let uvd = MatArray { dims: vec![1, 2, 36], data: vec![0.0; 72] };
    std::fs::write(&p, mat_bytes(&[("joint_uvd", &uvd), ("joint_xyz", &uvd)], false)).unwrap();
    let e = NyuLabels::read(&p).unwrap_err().to_string();
    assert!(e.contains("joint_uvd has dimensions [1, 2, 36]"), "{e}");
}

/// Applies `n` seeded random mutations (byte overwrites, truncation, insertion) to `bytes`.
fn mutate(bytes: &[u8], seed: u64, n: usize) -> Vec<u8> {
    let mut out = bytes.to_vec();
    let mut s = seed | 1;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    for _ in 0..n {
        let r = next();
        let at = (next() as usize) % out.len().max(1);
        match r % 4 {
            0 | 1 if !out.is_empty() => out[at] = next() as u8,
            2 => out.truncate(at),
            _ => out.insert(at.min(out.len()), next() as u8),
        }
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 600, ..ProptestConfig::default() })]

    /// Fuzz: no input makes the `.bin` reader panic.
    #[test]
    fn fuzz_bin(seed in any::<u64>(), n in 1usize..8, random in proptest::collection::vec(any::<u8>(), 0..64)) {
        let mut valid = header(320, 240, 100, 100, 104, 103);
        valid.extend((0..12).flat_map(|i| (400.0f32 + i as f32).to_le_bytes()));
        let _ = msra::parse_bin(&mutate(&valid, seed, n), Path::new("f.bin"));
        let _ = msra::parse_bin(&random, Path::new("f.bin"));
    }

    /// Fuzz: no input makes the label-text readers panic.
    #[test]
    fn fuzz_label_text(seed in any::<u64>(), n in 1usize..12, random in "\\PC{0,200}") {
        let msra_text = format!("2\n{}\n{}\n", vec!["-12.5"; 63].join(" "), vec!["3e2"; 63].join(" "));
        let icvl_text = format!("a.png {}\n", vec!["7.25"; 48].join(" "));
        for text in [msra_text, icvl_text] {
            let bytes = mutate(text.as_bytes(), seed, n);
            let text = String::from_utf8_lossy(&bytes);
            let _ = msra::parse_joints(&text, Path::new("joint.txt"));
            let _ = icvl::parse_labels(&text, Path::new("labels.txt"));
        }
        let _ = msra::parse_joints(&random, Path::new("joint.txt"));
        let _ = icvl::parse_labels(&random, Path::new("labels.txt"));
    }

    /// Fuzz: no input makes the `.mat` reader panic (plain and compressed files, mutated).
    #[test]
    fn fuzz_mat(seed in any::<u64>(), n in 1usize..6, compressed in any::<bool>()) {
        let a = MatArray { dims: vec![1, 2, 21, 3], data: (0..126).map(|i| i as f64).collect() };
        let valid = mat_bytes(&[("joint_uvd", &a), ("joint_xyz", &a)], compressed);
        let _ = parse_mat(&mutate(&valid, seed, n), Path::new("joint_data.mat"));
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    /// Fuzz: no input makes the depth PNG decoder panic.
    #[test]
    fn fuzz_png(seed in any::<u64>(), n in 1usize..6) {
        let img = DepthImage::from_mm(9, 7, (0..63).map(|i| (i * 31 % 900) as f32).collect());
        let dir = tempfile::tempdir().unwrap();
        for kind in [DepthPng::NyuRgb8, DepthPng::Gray16] {
            let p = dir.path().join("f.png");
            write_depth_png(&p, &img, kind).unwrap();
            let bytes = mutate(&std::fs::read(&p).unwrap(), seed, n);
            let mut out = DepthImage::zeros(0, 0);
            let _ = handtree_data::decode_depth_png(&bytes, kind, &p, &mut out, &mut Default::default());
        }
    }
}
