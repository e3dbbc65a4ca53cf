//! Reading + cropping one 640x480 NYU frame to 192x192 (one core): file read, PNG decode, crop
//! with a known centre. Also the decode alone, the crop alone and the `png` crate's decode for
//! comparison. Run: `cargo bench -p handtree-data --bench read_crop`.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use handtree_core::{Crop, CropSpec, CropTransform, Dataset, DepthImage, surface_normals};
use handtree_data::{DepthPng, PngScratch, decode_depth_png};

fn bench(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/nyu/samples/depth_1_0000001.png");
    let cam = Dataset::Nyu.camera();
    let centre = cam.uvd_to_xyz([209.73, 269.557, 756.371]); // REN's centre of this frame
    let t = CropTransform::new(cam, centre, CropSpec::default()).unwrap();
    let mut scratch = PngScratch::default();
    let mut depth = DepthImage::zeros(0, 0);
    let bytes = std::fs::read(&path).unwrap();
    decode_depth_png(&bytes, DepthPng::NyuRgb8, &path, &mut depth, &mut scratch).unwrap();
    let mut crop = Crop::new(&depth, t);

    let mut g = c.benchmark_group("nyu_frame");
    g.bench_function("read_decode_crop", |b| {
        b.iter(|| {
            let bytes = std::fs::read(&path).unwrap();
            decode_depth_png(&bytes, DepthPng::NyuRgb8, &path, &mut depth, &mut scratch).unwrap();
            crop.fill(&depth, t);
            black_box(crop.depth()[0])
        })
    });
    g.bench_function("decode", |b| {
        b.iter(|| {
            decode_depth_png(black_box(&bytes), DepthPng::NyuRgb8, &path, &mut depth, &mut scratch).unwrap()
        })
    });
    g.bench_function("crop_192", |b| b.iter(|| crop.fill(black_box(&depth), t)));
    let mut normals = Vec::new();
    g.bench_function("normals_192", |b| b.iter(|| surface_normals(black_box(&crop), &mut normals)));
    g.bench_function("png_crate_decode", |b| {
        b.iter(|| {
            let dec = png::Decoder::new(std::io::Cursor::new(black_box(&bytes)));
            let mut r = dec.read_info().unwrap();
            let mut buf = vec![0u8; r.output_buffer_size().unwrap()];
            r.next_frame(&mut buf).unwrap();
            black_box(buf[0])
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
