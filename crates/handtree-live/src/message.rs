//! What the page receives. First, once, a text message ([`hello`]): the skeleton's bones and
//! each joint's finger. Then per frame a binary message ([`encode_frame`]): a little-endian u32
//! with the length of a JSON header, the header, a grey preview of the depth frame (one byte a
//! pixel, nearer brighter) and, when a hand was found, the crop as the network saw it.

use handtree_core::{Crop, DepthImage, JointLayout};
use serde::Serialize;

use crate::stats::StageTimes;

/// Widest preview sent (pixels): the frame is subsampled by a whole step to fit.
const PREVIEW_WIDTH: usize = 320;

/// The first message of a connection.
pub fn hello(layout: JointLayout, source: &str, model: &str, engine: &str) -> String {
    let hand = layout.hand();
    let fingers: Vec<i64> = (0..hand.len()).map(|j| hand.finger_of(j).map_or(-1, |f| f as i64)).collect();
    serde_json::json!({
        "kind": "hello", "layout": layout.name(), "bones": hand.bones(), "fingers": fingers,
        "source": source, "model": model, "engine": engine,
    })
    .to_string()
}

/// A frame's header.
#[derive(Debug, Clone, Serialize)]
pub struct FrameHeader {
    /// The source's frame number.
    pub index: u64,
    /// The tracker's state (`tracking`, `detected`, `no hand`).
    pub state: &'static str,
    /// Frames handled per second over the last second.
    pub fps: f64,
    /// Median milliseconds per stage over the last frames.
    pub stages: StageTimes,
    /// Frames the source dropped (the path was late) and viewers skipped, so far.
    pub dropped: u64,
    /// See `dropped`.
    pub skipped: u64,
    /// Unreadable frames skipped so far.
    pub unreadable: u64,
    /// Preview width, height and the step it was subsampled by.
    pub preview: [usize; 3],
    /// The crop's side (0: no hand).
    pub crop_size: usize,
    /// The crop square's corners in the depth frame (pixels).
    pub crop_box: Vec<[f64; 2]>,
    /// The predicted joints in the crop (pixels).
    pub joints_2d: Vec<[f64; 2]>,
    /// The predicted joints relative to the hand centre (camera mm).
    pub joints_3d: Vec<[f64; 3]>,
    /// The hand centre (camera mm).
    pub centre: Option<[f64; 3]>,
    /// Mean 3D error of this frame against its labels (mm), where the source has them.
    pub error_mm: Option<f64>,
    /// Mean 3D error over the frames so far (mm).
    pub mean_error_mm: Option<f64>,
}

/// A frame with its prediction, as bytes for the page. `near_mm` is the depth drawn brightest
/// (the hand centre's, less half the cube), `far_mm` the darkest.
pub fn encode_frame(
    header: &FrameHeader,
    depth: &DepthImage,
    near_far_mm: (f32, f32),
    crop: Option<&Crop>,
    out: &mut Vec<u8>,
) {
    out.clear();
    let json = serde_json::to_vec(header).expect("JSON");
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    let [w, h, step] = header.preview;
    let (near, far) = near_far_mm;
    let span = (far - near).max(1.0);
    for v in (0..h).map(|v| v * step) {
        let row = depth.row(v);
        out.extend((0..w).map(|u| {
            let d = row[u * step];
            if d <= 0.0 { 0 } else { (255.0 - 235.0 * ((d - near) / span).clamp(0.0, 1.0)) as u8 }
        }));
    }
    if let Some(crop) = crop {
        // Hand pixels by depth relative to the centre (nearer brighter), background dark.
        let half = (crop.transform().spec().cube_mm / 2.0) as f32;
        out.extend(crop.depth().iter().zip(crop.hand_mask()).map(|(&d, &hand)| {
            if hand { (40.0 + 215.0 * ((half - d) / (2.0 * half)).clamp(0.0, 1.0)) as u8 } else { 0 }
        }));
    }
}

/// The preview's size for a frame of `width` x `height`: [w, h, step].
pub fn preview_size(width: usize, height: usize) -> [usize; 3] {
    let step = width.div_ceil(PREVIEW_WIDTH).max(1);
    [width / step, height / step, step]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_is_its_header_length_header_preview_and_crop() {
        let mut depth = DepthImage::zeros(640, 480);
        depth.pixels_mut()[0] = 500.0;
        let header = FrameHeader {
            index: 7,
            state: "no hand",
            fps: 30.0,
            stages: StageTimes::default(),
            dropped: 0,
            skipped: 0,
            unreadable: 0,
            preview: preview_size(640, 480),
            crop_size: 0,
            crop_box: Vec::new(),
            joints_2d: Vec::new(),
            joints_3d: Vec::new(),
            centre: None,
            error_mm: None,
            mean_error_mm: None,
        };
        assert_eq!(header.preview, [320, 240, 2]);
        let mut out = Vec::new();
        encode_frame(&header, &depth, (400.0, 1000.0), None, &mut out);
        let n = u32::from_le_bytes(out[..4].try_into().unwrap()) as usize;
        let json: serde_json::Value = serde_json::from_slice(&out[4..4 + n]).unwrap();
        assert_eq!(json["index"], 7);
        let preview = &out[4 + n..];
        assert_eq!(preview.len(), 320 * 240);
        assert!(preview[0] > 200 && preview[1] == 0);
        let hi: serde_json::Value =
            serde_json::from_str(&hello(JointLayout::Canonical21, "s", "m", "e")).unwrap();
        assert_eq!(hi["fingers"].as_array().unwrap().len(), 21);
        assert!(!hi["bones"].as_array().unwrap().is_empty());
    }
}
