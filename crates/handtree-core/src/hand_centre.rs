//! Hand centre estimation when no centres file is given. The field's usual assumption (e.g.
//! DeepPrior's) is that the hand is the nearest sizeable blob; in a scene an object can be
//! nearer, so the blobs are taken nearest first and the first one of a hand's size that is
//! attached to an arm wins: a seen area of 3,000-45,000 mm^2 (a fist to an open hand
//! with its forearm), and pixels where the blob runs on behind its depth band or out of the
//! image (an arm; an object held up in front of the hand is neither). Failing that, the first
//! blob of a hand's size, then the nearest one. A blob that is an arm seen from its shoulder's
//! side (the egocentric view: cut by the image's edge across a forearm's width at its near end,
//! running on behind its band towards the hand) is followed along its connected surface to the
//! hand at its far end.
//!
//! The centre of a blob that holds a hand and some arm starts at its free end (the points within
//! a hand's reach of the blob's point farthest from where the arm leaves it, or, with no arm
//! seen leaving, of the bulkier end of the elongated blob), not at the centre of mass of hand and
//! arm together, and is refined twice only as the centre of mass inside the cube (which slides
//! along an arm); a compact blob's centre is its centre of mass, refined until it settles.

use crate::camera::CameraIntrinsics;
use crate::depth_image::DepthImage;

/// Parameters of the centre estimate (all depths in mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentreParams {
    /// Readings outside `[min_depth, max_depth]` are ignored.
    pub min_depth: f32,
    /// See `min_depth`.
    pub max_depth: f32,
    /// Pixels needed within 20 mm of depth for a depth to count as "the nearest surface"
    /// (so that isolated noisy pixels do not).
    pub min_pixels: usize,
    /// Depth band behind the nearest surface that may belong to the hand.
    pub band_mm: f32,
    /// Largest depth step between neighbouring pixels of one blob.
    pub max_step_mm: f32,
    /// Cube edge used by the refinement: about a hand's size, so that the forearm behind the
    /// wrist stops pulling the centre once it falls outside.
    pub cube_mm: f64,
    /// Most refinement iterations (centre of mass of the points inside the cube); refinement
    /// stops earlier once the centre moves by less than 0.5 mm.
    pub iterations: usize,
}

impl Default for CentreParams {
    fn default() -> Self {
        Self {
            min_depth: 100.0,
            max_depth: 2000.0,
            min_pixels: 30,
            band_mm: 150.0,
            max_step_mm: 30.0,
            cube_mm: 200.0,
            iterations: 10,
        }
    }
}

/// No hand-like surface was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("no hand found: fewer than {min_pixels} depth readings at any depth within range")]
pub struct NoHand {
    /// The pixel count that was required.
    pub min_pixels: usize,
}

/// Estimates the hand centre (camera mm) of `image`.
pub fn estimate_centre(
    image: &DepthImage,
    camera: &CameraIntrinsics,
    p: &CentreParams,
) -> Result<[f64; 3], NoHand> {
    estimate_centre_with(image, camera, p, &mut CentreScratch::default())
}

/// The buffers of [`estimate_centre_with`], kept from frame to frame by a caller that estimates
/// every frame of a stream (the live tracker): the pixels' marks and the depth histogram, a
/// frame's size each, are then neither allocated nor cleared per frame.
#[derive(Debug, Clone, Default)]
pub struct CentreScratch {
    /// Pixels claimed by a blob.
    claimed: Marks,
    /// Pixels of an arm being followed.
    inside: Marks,
    bins: DepthBins,
    /// The cells of [`scene_places_with`].
    grid: SceneGrid,
}

/// [`estimate_centre`] with its buffers in `scratch`: the same centre, bit for bit.
pub fn estimate_centre_with(
    image: &DepthImage,
    camera: &CameraIntrinsics,
    p: &CentreParams,
    scratch: &mut CentreScratch,
) -> Result<[f64; 3], NoHand> {
    let no_hand = NoHand { min_pixels: p.min_pixels };
    let blobs = examine_blobs(image, camera, p, scratch, 1);
    let pick = pick_blob(&blobs).ok_or(no_hand)?;
    blob_centre(image, camera, p, &blobs[pick], &mut scratch.inside).ok_or(no_hand)
}

/// How many places [`hand_candidates_with`] gives a frame: the centres of up to `blobs` of its
/// blobs, then places within those blobs, to `blobs + ends` in all (more than `ends` where the
/// frame has fewer blobs), where a hand that merged with its arm, the body or an object into
/// one blob still shows (the two ends of each blob's main axis and its nearest point, in the
/// blobs' order).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Candidates {
    /// Blob centres, the rules' choice first.
    pub blobs: usize,
    /// Places within those blobs, after their centres.
    pub ends: usize,
}

impl Candidates {
    /// The blob rules' choice alone.
    pub const RULES: Self = Self::blobs(1);

    /// `n` blob centres and no places within them.
    pub const fn blobs(n: usize) -> Self {
        Self { blobs: n, ends: 0 }
    }

    /// The most places given.
    pub const fn total(self) -> usize {
        self.blobs + self.ends
    }
}

/// Where the hand of `image` may be (camera mm), at most `most.total()` places: the blob rules'
/// choice first (the centre [`estimate_centre_with`] returns, bit for bit), then the centres of
/// the other blobs it examines (up to `most.blobs` of them and [`MAX_CANDIDATES`]), nearest
/// first, each as the estimate would centre it were it the chosen blob; then places within
/// those blobs ([`blob_ends`]) to `most.total()`. A place within [`SAME_CANDIDATE_MM`] of an earlier
/// one is left out. For a chooser that can tell a hand from a body, an arm or an object better
/// than the rules (the centre network's hand score): the rules pick the nearest blob attached to
/// an arm, which in a scene is often a forearm, a table's edge or a ball, and a blob's centre
/// misses a hand that merged with its arm or the body into one blob. Empty where no blob is
/// found.
pub fn hand_candidates_with(
    image: &DepthImage,
    camera: &CameraIntrinsics,
    p: &CentreParams,
    scratch: &mut CentreScratch,
    most: Candidates,
) -> Vec<[f64; 3]> {
    let blobs = examine_blobs(image, camera, p, scratch, most.blobs);
    let Some(pick) = pick_blob(&blobs) else { return Vec::new() };
    let order = std::iter::once(pick).chain((0..blobs.len()).filter(|&k| k != pick));
    let mut centres: Vec<[f64; 3]> = Vec::with_capacity(most.total());
    let new = |centres: &[[f64; 3]], c: [f64; 3]| centres.iter().all(|&k| distance(k, c) > SAME_CANDIDATE_MM);
    // The blobs whose centres were asked for, in that order: the places within them follow.
    let mut asked = Vec::with_capacity(most.blobs);
    for k in order {
        if centres.len() == most.blobs {
            break;
        }
        asked.push(k);
        if let Some(c) = blob_centre(image, camera, p, &blobs[k], &mut scratch.inside)
            && new(&centres, c)
        {
            centres.push(c);
        }
    }
    // A blob's places are found only while more are wanted (the first blob's usually suffice).
    for k in asked.into_iter().filter(|_| most.ends > 0) {
        if centres.len() >= most.total() {
            break;
        }
        for c in blob_ends(image, camera, p, &blobs[k]) {
            if centres.len() >= most.total() {
                break;
            }
            if new(&centres, c) {
                centres.push(c);
            }
        }
    }
    centres
}

/// Places spread over the whole frame (camera mm), for a chooser that found no hand among the
/// blobs' candidates ([`hand_candidates_with`]): the frame's in-range readings (every second
/// pixel of every second row) gathered in cubic cells of `cell_mm` on a grid fixed in the camera
/// frame, each cell holding at least [`SCENE_CELL_READINGS`] of them given as their mean, nearest
/// cells first, at most `most`. A hand lies within about a cell's edge of its cell's mean, so a
/// chooser that recognises a hand that far from its crop's centre (the hand score's `hand_mm`)
/// finds it among them, wherever the blob rules' places are (a hand merged with an arm or a body
/// whose blob's centre and ends miss it). Empty where the frame has no such cell.
pub fn scene_places_with(
    image: &DepthImage,
    camera: &CameraIntrinsics,
    p: &CentreParams,
    scratch: &mut CentreScratch,
    cell_mm: f64,
    most: usize,
) -> Vec<[f64; 3]> {
    let grid = &mut scratch.grid;
    let (w, h) = (image.width(), image.height());
    // The grid spans the frustum between the depth limits: its corner at the frame's corner
    // pixels at the farthest depth, on both sides of the optical axis.
    let far = f64::from(p.max_depth);
    let lo = camera.uvd_to_xyz([0.0, 0.0, far]);
    let hi = camera.uvd_to_xyz([w as f64, h as f64, far]);
    let origin = [lo[0].min(hi[0]), lo[1].min(hi[1]), f64::from(p.min_depth)];
    let size = |k: usize, top: f64| ((top - origin[k]) / cell_mm).floor() as usize + 1;
    let dims = [size(0, lo[0].max(hi[0])), size(1, lo[1].max(hi[1])), size(2, far)];
    grid.reset(dims[0] * dims[1] * dims[2]);
    for v in (0..h).step_by(2) {
        for u in (0..w).step_by(2) {
            let d = image.pixels()[v * w + u];
            if !in_range(d, p) {
                continue;
            }
            let q = camera.uvd_to_xyz([u as f64, v as f64, f64::from(d)]);
            let at = |k: usize| (((q[k] - origin[k]) / cell_mm).max(0.0) as usize).min(dims[k] - 1);
            grid.add((at(2) * dims[1] + at(1)) * dims[0] + at(0), q);
        }
    }
    let mut places: Vec<[f64; 3]> = grid.means(SCENE_CELL_READINGS).collect();
    places.sort_by(|a, b| a[2].total_cmp(&b[2]).then(a[0].total_cmp(&b[0])).then(a[1].total_cmp(&b[1])));
    places.truncate(most);
    places
}

/// Readings a cell of [`scene_places_with`] needs to be a place (of the sampled quarter of the
/// pixels): 80 pixels, a hand's palm at 2 m, an isolated speck of noise not.
pub const SCENE_CELL_READINGS: usize = 20;

/// The cells of [`scene_places_with`]: per cell the sum of its points and their count, and the
/// cells touched since the last reset, so that a frame clears only those.
#[derive(Debug, Clone, Default)]
struct SceneGrid {
    sums: Vec<PointSum>,
    touched: Vec<usize>,
}

impl SceneGrid {
    /// No cell holds a point; `n` cells.
    fn reset(&mut self, n: usize) {
        if self.sums.len() != n {
            self.sums.clear();
            self.sums.resize(n, PointSum::default());
        } else {
            self.touched.iter().for_each(|&i| self.sums[i] = PointSum::default());
        }
        self.touched.clear();
    }

    fn add(&mut self, cell: usize, q: [f64; 3]) {
        if self.sums[cell].count == 0 {
            self.touched.push(cell);
        }
        self.sums[cell].add(q);
    }

    /// The mean point of each cell with at least `min` points, in the order first touched.
    fn means(&self, min: usize) -> impl Iterator<Item = [f64; 3]> + '_ {
        self.touched.iter().filter_map(move |&i| self.sums[i].mean_of_at_least(min))
    }
}

/// Places within `blob` (camera mm) where a hand may be that its centre misses: the points
/// within [`HAND_REACH_MM`] of each end of its main axis and of its nearest point, each mean
/// refined [`FREE_END_REFINEMENTS`] times as the centre of mass inside the cube. Within one
/// blob, a hand merged with its forearm, the body or an object lies at an end or in front.
/// On 1000 realistic frames (`cargo run --release -p handtree-data --example candidates -- 1000
/// 4 2`), four blob centres and such places to six in all put some candidate within 60 mm of the
/// palm centre in 884 frames, where four blob centres reach 817 and eight 821.
fn blob_ends(image: &DepthImage, camera: &CameraIntrinsics, p: &CentreParams, blob: &Blob) -> Vec<[f64; 3]> {
    let points = blob_points(image, camera, &blob.pixels);
    let Some((lo, hi, _)) = axis_ends(&points) else { return Vec::new() };
    let nearest = points.iter().min_by(|a, b| a[2].total_cmp(&b[2]));
    [Some(lo), Some(hi), nearest]
        .into_iter()
        .flatten()
        .filter_map(|&end| {
            let mut c = mean(points.iter().copied().filter(|q| distance(*q, end) <= HAND_REACH_MM))?;
            for _ in 0..FREE_END_REFINEMENTS {
                let Some(next) = mean_inside_cube(image, camera, c, p) else { break };
                c = next;
            }
            Some(c)
        })
        .collect()
}

/// The camera points (mm) of a blob's `pixels`.
fn blob_points(image: &DepthImage, camera: &CameraIntrinsics, pixels: &[usize]) -> Vec<[f64; 3]> {
    pixels
        .iter()
        .map(|&i| {
            let (u, v) = (i % image.width(), i / image.width());
            camera.uvd_to_xyz([u as f64, v as f64, image.pixels()[i] as f64])
        })
        .collect()
}

/// Candidate centres nearer each other than this are one place (mm): a quarter of a hand.
pub const SAME_CANDIDATE_MM: f64 = 40.0;

/// The centre (camera mm) the estimate gives `blob`: an arm seen from its shoulder's side is
/// followed to its far end first; then the free end's hand, refined
/// [`FREE_END_REFINEMENTS`] times, or a compact blob's centre of mass, refined until it settles.
fn blob_centre(
    image: &DepthImage,
    camera: &CameraIntrinsics,
    p: &CentreParams,
    blob: &Blob,
    inside: &mut Marks,
) -> Option<[f64; 3]> {
    let mut points = blob_points(image, camera, &blob.pixels);
    let mut arm = blob.arm;
    if let Some(cut) = blob.cut
        && let Some(grown) = follow_arm(image, camera, p, blob, cut, inside)
    {
        points.extend(blob_points(image, camera, &grown));
        arm = Some(cut);
    }
    let (mut centre, iterations) = match free_end(&points, arm) {
        Some(end) => {
            let start = mean(points.iter().copied().filter(|q| distance(*q, end) <= HAND_REACH_MM));
            (start?, FREE_END_REFINEMENTS)
        }
        None => (mean(points.iter().copied())?, p.iterations),
    };
    for _ in 0..iterations {
        let Some(next) = mean_inside_cube(image, camera, centre, p) else { break };
        let moved = distance(next, centre);
        centre = next;
        if moved < 0.5 {
            break;
        }
    }
    Some(centre)
}

/// The free end of a blob that holds a hand and some arm (camera mm): the point farthest from
/// where the arm leaves it; with no arm seen leaving, the end of an elongated blob (along its
/// main axis) with more of the blob within a hand's reach, the hand being bulkier than a
/// forearm. `None` for a compact blob (no longer than [`ELONGATED_MM`] along its main axis):
/// the hand alone.
fn free_end(points: &[[f64; 3]], arm: Option<[f64; 3]>) -> Option<[f64; 3]> {
    if let Some(arm) = arm {
        return points.iter().copied().max_by(|a, b| distance(*a, arm).total_cmp(&distance(*b, arm)));
    }
    let (lo, hi, length) = axis_ends(points)?;
    if length <= ELONGATED_MM {
        return None;
    }
    // The hand's end holds more of the blob within a hand's reach than a forearm's does.
    let mass = |end: &[f64; 3]| points.iter().filter(|q| distance(**q, *end) <= HAND_REACH_MM).count();
    Some(if mass(lo) >= mass(hi) { *lo } else { *hi })
}

/// The two extreme points of `points` along their main axis, and the distance between them
/// along it (mm). `None` without points.
fn axis_ends(points: &[[f64; 3]]) -> Option<(&[f64; 3], &[f64; 3], f64)> {
    let mut moments = Moments::default();
    points.iter().for_each(|&q| moments.add(q));
    let m = moments.mean()?;
    let axis = moments.main_axis();
    let along = |q: &[f64; 3]| (0..3).map(|k| (q[k] - m[k]) * axis[k]).sum::<f64>();
    let lo = points.iter().min_by(|a, b| along(a).total_cmp(&along(b)))?;
    let hi = points.iter().max_by(|a, b| along(a).total_cmp(&along(b)))?;
    Some((lo, hi, along(hi) - along(lo)))
}

/// The 4-connected neighbours of pixel `i` of a `w` x `h` image.
fn neighbours(i: usize, w: usize, h: usize) -> impl Iterator<Item = usize> {
    let (u, v) = (i % w, i / w);
    [
        (u > 0).then(|| i - 1),
        (u + 1 < w).then_some(i + 1),
        (v > 0).then(|| i - w),
        (v + 1 < h).then_some(i + w),
    ]
    .into_iter()
    .flatten()
}

fn in_range(d: f32, p: &CentreParams) -> bool {
    d >= p.min_depth && d <= p.max_depth
}

/// Most blobs examined, nearest first, before the estimate settles for what it has.
const MAX_CANDIDATES: usize = 8;
/// Seen area of a hand-sized blob (mm^2): an edge-on fist to an open hand with its forearm.
const HAND_AREA_MM2: [f64; 2] = [3_000.0, 45_000.0];
/// Pixels of a blob that must run on behind its band or out of the image for it to count as
/// attached to an arm.
const ATTACHED_PIXELS: usize = 8;
/// How far behind the first hand-sized blob an attached one may be and still be taken for the
/// hand behind a nearer object (mm): objects are held in front, bodies stand farther back.
const MAX_BEHIND_MM: f32 = 300.0;
/// Spread across its flattest axis under which a wide blob is a patch of a plane (mm): a wall or
/// a table seen through the depth band, not a hand (whose fingers and palm curve by more).
const FLAT_MM: f64 = 6.0;
/// Length along its main axis beyond which a blob holds more than a hand (mm): a hand is
/// about 190 mm long.
const ELONGATED_MM: f64 = 250.0;
/// Refinements of a free end's centre: the centre of mass inside the cube slides along an arm
/// step by step, so a centre started at the hand's end takes only a few steps, towards the palm.
/// (0-3 steps place the realistic scenes' centres alike, within 60 mm of the palm centre in
/// 0.60-0.63 of frames, and today's in 0.84-0.87; on the real NYU frame 0-3 steps put it 41, 26,
/// 20 and 16 mm from REN's centre.)
pub(crate) const FREE_END_REFINEMENTS: usize = 2;
/// Narrowest crossing of the image's edge by a forearm (mm): wider than two fingers.
const FOREARM_WIDTH_MM: f64 = 45.0;
/// How far behind a blob's nearest surface the end of an arm coming from the camera's side
/// may lie where the image's edge cuts it (mm).
const NEAR_END_MM: f64 = 45.0;
/// Reach of a hand from its free end (mm): fingertip to wrist.
const HAND_REACH_MM: f64 = 170.0;

/// The distance between two points (camera mm).
pub fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

/// A blob found by [`examine_blobs`]: its pixels and, when attached to an arm, where the arm
/// leaves it (the mean of those pixels' points, camera mm).
struct Blob {
    pixels: Vec<usize>,
    near: f32,
    hand_sized: bool,
    arm: Option<[f64; 3]>,
    /// Where the image's edge cuts the blob (the mean of those points, camera mm), when it is an
    /// arm seen from its shoulder's side: it leaves the image at its near end and runs on behind
    /// its band elsewhere, towards a hand that lies beyond the band.
    cut: Option<[f64; 3]>,
}

/// The blobs of a frame, nearest first (each the pixels within `band_mm` behind its nearest
/// surface and connected to it), up to [`MAX_CANDIDATES`]; none more once a hand-sized one
/// attached to an arm was found (the rules' choice, [`pick_blob`], is then known) and there
/// are `at_least` of them.
fn examine_blobs(
    image: &DepthImage,
    camera: &CameraIntrinsics,
    p: &CentreParams,
    scratch: &mut CentreScratch,
    at_least: usize,
) -> Vec<Blob> {
    let CentreScratch { claimed, bins, .. } = scratch;
    claimed.clear(image.pixels().len());
    bins.fill(image, p);
    let mut blobs: Vec<Blob> = Vec::new();
    let mut settled = false;
    // Each search claims at least `min_pixels` pixels, so this ends; the bound keeps a frame of
    // scattered noise from costing more than a few passes.
    for _ in 0..4 * MAX_CANDIDATES {
        if blobs.len() == MAX_CANDIDATES {
            break;
        }
        let Some(near) = bins.nearest_surface(p.min_pixels) else { break };
        let pixels = nearest_blob(image, p, near, claimed, bins);
        if pixels.len() < p.min_pixels {
            continue;
        }
        let blob = describe(image, camera, p, near, pixels);
        settled |= blob.hand_sized && blob.arm.is_some();
        blobs.push(blob);
        if settled && blobs.len() >= at_least {
            break;
        }
    }
    blobs
}

/// The blob rules' choice among `blobs` (nearest first): the first hand-sized one attached to
/// an arm, unless it lies more than [`MAX_BEHIND_MM`] behind the first hand-sized one (a body,
/// not the hand behind an object); else the first hand-sized one; else the nearest. `None`
/// without blobs.
fn pick_blob(blobs: &[Blob]) -> Option<usize> {
    let first_sized = blobs.iter().position(|b| b.hand_sized);
    let near_enough = |b: &Blob| first_sized.is_none_or(|f| b.near <= blobs[f].near + MAX_BEHIND_MM);
    let pick = blobs
        .iter()
        .position(|b| b.hand_sized && b.arm.is_some() && near_enough(b))
        .or(first_sized)
        .unwrap_or(0);
    (pick < blobs.len()).then_some(pick)
}

/// How far behind its nearest surface an arm from the camera's side is followed towards its
/// hand (mm of depth): a forearm and a hand, sloping away from the camera.
const ARM_FOLLOW_MM: f32 = 600.0;
/// How far from where the image's edge cuts it an arm is followed (mm): an upper arm's end, a
/// forearm and a hand.
const ARM_REACH_MM: f64 = 650.0;
/// Largest seen area of an arm followed from the image's edge with its hand (mm^2); a surface
/// that grows larger has run on into a body, a table or a wall.
const ARM_AREA_MM2: f64 = 60_000.0;

/// The pixels that grow a blob that is an arm seen from its shoulder's side along its
/// connected surface beyond its band (neighbour steps of at most `max_step_mm`, to
/// [`ARM_FOLLOW_MM`] behind its nearest surface and [`ARM_REACH_MM`] from the image's edge's
/// `cut`), so that the hand at the arm's far end is part of it. `None` where the surface grows
/// larger than an arm ([`ARM_AREA_MM2`]): the blob is then taken as it is.
fn follow_arm(
    image: &DepthImage,
    cam: &CameraIntrinsics,
    p: &CentreParams,
    blob: &Blob,
    cut: [f64; 3],
    inside: &mut Marks,
) -> Option<Vec<usize>> {
    let (w, h) = (image.width(), image.height());
    let px = image.pixels();
    let limit = blob.near + ARM_FOLLOW_MM;
    let pixel_area = |d: f32| f64::from(d).powi(2) / (cam.fx * cam.fy).abs();
    let mut area: f64 = blob.pixels.iter().map(|&i| pixel_area(px[i])).sum();
    inside.clear(w * h);
    blob.pixels.iter().for_each(|&i| inside.set(i));
    let mut stack = blob.pixels.clone();
    let mut grown = Vec::new();
    while let Some(i) = stack.pop() {
        for n in neighbours(i, w, h) {
            let d = px[n];
            if inside.get(n) || !in_range(d, p) || d > limit || (d - px[i]).abs() > p.max_step_mm {
                continue;
            }
            inside.set(n);
            let q = cam.uvd_to_xyz([(n % w) as f64, (n / w) as f64, f64::from(d)]);
            if distance(q, cut) > ARM_REACH_MM {
                continue;
            }
            area += pixel_area(d);
            if area > ARM_AREA_MM2 {
                return None;
            }
            grown.push(n);
            stack.push(n);
        }
    }
    Some(grown)
}

/// The count of a frame's unclaimed in-range readings per whole millimetre of depth, made in one
/// pass and kept up to date as blobs claim pixels, so that each candidate search finds the next
/// nearest surface without another pass over the frame; and the in-range pixels ordered by that
/// millimetre (a counting sort), so that it finds the seeds of its blob among the pixels of the
/// surface's 20 mm alone.
#[derive(Debug, Clone, Default)]
struct DepthBins {
    min_depth: f32,
    /// Unclaimed readings per bucket.
    left: Vec<usize>,
    /// In-range pixels, by bucket and, within one, in raster order.
    order: Vec<u32>,
    /// Where each bucket's pixels start in `order` (one more entry than buckets).
    start: Vec<usize>,
    /// Scratch: where each bucket's next pixel goes while `order` is filled.
    next: Vec<usize>,
}

/// Marks on a frame's pixels, cleared in O(1): a pixel is marked where its stamp is the current
/// one.
#[derive(Debug, Clone, Default)]
struct Marks {
    stamps: Vec<u32>,
    now: u32,
}

impl Marks {
    /// No pixel of an `n`-pixel frame marked.
    fn clear(&mut self, n: usize) {
        self.now = self.now.wrapping_add(1);
        if self.stamps.len() != n || self.now == 0 {
            self.stamps.clear();
            self.stamps.resize(n, 0);
            self.now = 1;
        }
    }

    #[inline]
    fn get(&self, i: usize) -> bool {
        self.stamps[i] == self.now
    }

    #[inline]
    fn set(&mut self, i: usize) {
        self.stamps[i] = self.now;
    }
}

impl DepthBins {
    /// The bins of `image`, in this one's buffers.
    fn fill(&mut self, image: &DepthImage, p: &CentreParams) {
        let buckets = (p.max_depth - p.min_depth).ceil() as usize + 1;
        self.min_depth = p.min_depth;
        let left = &mut self.left;
        left.clear();
        left.resize(buckets, 0);
        let bucket = |d: f32| (d - p.min_depth) as usize;
        for &d in image.pixels() {
            if in_range(d, p) {
                left[bucket(d)] += 1;
            }
        }
        let start = &mut self.start;
        start.clear();
        start.push(0);
        for &n in left.iter() {
            start.push(start.last().copied().unwrap_or(0) + n);
        }
        let next = &mut self.next;
        next.clear();
        next.extend_from_slice(&start[..buckets]);
        // Every entry is written below: what a longer frame left there needs no clearing.
        self.order.resize(start[buckets], 0);
        for (i, &d) in image.pixels().iter().enumerate() {
            if in_range(d, p) {
                let b = bucket(d);
                self.order[next[b]] = i as u32;
                next[b] += 1;
            }
        }
    }

    /// The in-range pixels of depths [near, near + 20 mm], in raster order (the seeds of the
    /// blob at `near`), claimed or not.
    fn surface_pixels(&self, near: f32) -> Vec<usize> {
        let first = (near - self.min_depth) as usize;
        let last = (first + 20).min(self.left.len() - 1);
        let mut pixels: Vec<usize> =
            self.order[self.start[first]..self.start[last + 1]].iter().map(|&i| i as usize).collect();
        pixels.sort_unstable();
        pixels
    }

    /// The smallest depth d with at least `min_pixels` unclaimed readings in [d, d + 20 mm].
    fn nearest_surface(&self, min_pixels: usize) -> Option<f32> {
        const WINDOW: usize = 20;
        let bins = self.left.len();
        let mut count: usize = self.left.iter().take(WINDOW).sum();
        for start in 0..bins {
            if count >= min_pixels {
                // The first non-empty bin of the window is the surface.
                let first = (start..bins).find(|&b| self.left[b] > 0)?;
                return Some(self.min_depth + first as f32);
            }
            count -= self.left[start];
            if start + WINDOW < bins {
                count += self.left[start + WINDOW];
            }
        }
        None
    }

    /// Marks a reading of depth `d` claimed.
    fn claim(&mut self, d: f32) {
        self.left[(d - self.min_depth) as usize] -= 1;
    }
}

/// Whether a blob (nearest surface `near`) is of a hand's size, and where an arm leaves it:
/// its pixels on the image's edge or next to a surface that runs on behind its band.
fn describe(
    image: &DepthImage,
    cam: &CameraIntrinsics,
    p: &CentreParams,
    near: f32,
    pixels: Vec<usize>,
) -> Blob {
    let (w, h) = (image.width(), image.height());
    let px = image.pixels();
    let (fx, fy) = (cam.fx.abs(), cam.fy.abs());
    let area: f64 = pixels.iter().map(|&i| (px[i] as f64).powi(2)).sum::<f64>() / (fx * fy);
    if !(HAND_AREA_MM2[0]..=HAND_AREA_MM2[1]).contains(&area) {
        // Not a hand whatever its shape: no need to look closer.
        return Blob { pixels, near, hand_sized: false, arm: None, cut: None };
    }
    // Where the blob leaves the image, and where it runs on behind its band: sums of the points
    // and their count.
    let (mut edge, mut runs) = (PointSum::default(), PointSum::default());
    let mut moments = Moments::default();
    for &i in &pixels {
        let (u, v) = (i % w, i / w);
        let q = cam.uvd_to_xyz([u as f64, v as f64, px[i] as f64]);
        moments.add(q);
        let on_edge = u == 0 || v == 0 || u + 1 == w || v + 1 == h;
        let runs_on = neighbours(i, w, h).any(|n| {
            in_range(px[n], p) && px[n] > near + p.band_mm && (px[n] - px[i]).abs() <= p.max_step_mm
        });
        if on_edge {
            edge.add(q);
        } else if runs_on {
            runs.add(q);
        }
    }
    // The near end of an arm coming from the camera's side is cut by the image's edge across a
    // forearm's width (fingertips leaving the image are narrower), at the blob's nearest
    // surface, and well in front of where the blob runs on behind its band towards the hand.
    let cut = edge.mean_of_at_least(ATTACHED_PIXELS).filter(|e| {
        runs.mean_of_at_least(ATTACHED_PIXELS).is_some_and(|r| {
            let crossing_mm = edge.count as f64 * e[2] / fx.max(fy);
            crossing_mm >= FOREARM_WIDTH_MM
                && e[2] <= f64::from(near) + NEAR_END_MM
                && e[2] + 0.5 * f64::from(p.band_mm) < r[2]
        })
    });
    let arm = edge.merge(&runs).mean_of_at_least(ATTACHED_PIXELS);
    // A patch of a wall or table is flat and wide; a hand with its arm is neither.
    let spread = moments.spread();
    let flat = spread[0] < FLAT_MM && spread[1] > 60.0;
    Blob { pixels, near, hand_sized: !flat, arm, cut }
}

/// The running sum and count of points (camera mm), for their mean: where a blob leaves the
/// image or its band, what lies in a cube.
#[derive(Debug, Default, Clone, Copy)]
struct PointSum {
    sum: [f64; 3],
    count: usize,
}

impl PointSum {
    fn of(points: impl Iterator<Item = [f64; 3]>) -> Self {
        let mut s = Self::default();
        points.for_each(|q| s.add(q));
        s
    }

    fn add(&mut self, q: [f64; 3]) {
        (0..3).for_each(|k| self.sum[k] += q[k]);
        self.count += 1;
    }

    fn merge(&self, other: &Self) -> Self {
        Self { sum: [0, 1, 2].map(|k| self.sum[k] + other.sum[k]), count: self.count + other.count }
    }

    /// The mean of the points, if there are at least `n` of them (and one).
    fn mean_of_at_least(&self, n: usize) -> Option<[f64; 3]> {
        (self.count >= n.max(1)).then(|| self.sum.map(|x| x / self.count as f64))
    }
}

/// Running sums of points for their covariance.
#[derive(Default)]
struct Moments {
    n: f64,
    sum: [f64; 3],
    outer: [[f64; 3]; 3],
}

impl Moments {
    fn add(&mut self, q: [f64; 3]) {
        self.n += 1.0;
        for r in 0..3 {
            self.sum[r] += q[r];
            for c in 0..3 {
                self.outer[r][c] += q[r] * q[c];
            }
        }
    }

    /// The centre of mass, if any point was added.
    fn mean(&self) -> Option<[f64; 3]> {
        (self.n > 0.0).then(|| self.sum.map(|x| x / self.n))
    }

    /// The covariance (mm^2).
    fn covariance(&self) -> nalgebra::Matrix3<f64> {
        let n = self.n.max(1.0);
        nalgebra::Matrix3::from_fn(|r, c| self.outer[r][c] / n - self.sum[r] * self.sum[c] / (n * n))
    }

    /// The unit direction of largest spread.
    fn main_axis(&self) -> [f64; 3] {
        let eigen = self.covariance().symmetric_eigen();
        let v = eigen.eigenvectors.column(eigen.eigenvalues.imax());
        [v[0], v[1], v[2]]
    }

    /// The standard deviations along the principal axes, smallest first (mm).
    fn spread(&self) -> [f64; 3] {
        let mut e = self.covariance().symmetric_eigenvalues().map(|x| x.max(0.0).sqrt());
        e.as_mut_slice().sort_by(f64::total_cmp);
        [e[0], e[1], e[2]]
    }
}

/// The largest 4-connected blob of unclaimed pixels within `band_mm` behind `near`, grown from
/// the pixels of the nearest 20 mm, with neighbour depth steps of at most `max_step_mm`. Every
/// blob grown from those seeds is claimed (so that the next search looks behind them).
fn nearest_blob(
    image: &DepthImage,
    p: &CentreParams,
    near: f32,
    seen: &mut Marks,
    bins: &mut DepthBins,
) -> Vec<usize> {
    let (w, h) = (image.width(), image.height());
    let px = image.pixels();
    let in_band = |d: f32| in_range(d, p) && d >= near && d <= near + p.band_mm;
    let mut best: Vec<usize> = Vec::new();
    let mut stack = Vec::new();
    for seed in bins.surface_pixels(near) {
        if seen.get(seed) || !(in_band(px[seed]) && px[seed] <= near + 20.0) {
            continue;
        }
        let mut blob = Vec::new();
        seen.set(seed);
        bins.claim(px[seed]);
        stack.push(seed);
        while let Some(i) = stack.pop() {
            blob.push(i);
            for n in neighbours(i, w, h) {
                if !seen.get(n) && in_band(px[n]) && (px[n] - px[i]).abs() <= p.max_step_mm {
                    seen.set(n);
                    bins.claim(px[n]);
                    stack.push(n);
                }
            }
        }
        if blob.len() > best.len() {
            best = blob;
        }
    }
    best
}

/// Where a hand followed from the last frame now is, without the blob rules: the centre of mass
/// of the readings inside the hand-sized cube (`p.cube_mm`) around `start`, taken `steps` times,
/// each around the last. `None` when fewer than `p.min_pixels` readings lie in the cube (the
/// hand has left it). The blob rules would take the nearest hand-sized blob near `start`, which
/// is the forearm wherever the arm comes from the camera's side.
pub(crate) fn recentre(
    image: &DepthImage,
    cam: &CameraIntrinsics,
    start: [f64; 3],
    p: &CentreParams,
    steps: usize,
) -> Option<[f64; 3]> {
    let mut centre = start;
    for _ in 0..steps {
        let (next, count) = mean_and_count_inside_cube(image, cam, centre, p);
        centre = next.filter(|_| count >= p.min_pixels)?;
    }
    Some(centre)
}

/// Centre of mass of the readings whose 3D points lie inside the cube around `centre`.
fn mean_inside_cube(
    image: &DepthImage,
    cam: &CameraIntrinsics,
    centre: [f64; 3],
    p: &CentreParams,
) -> Option<[f64; 3]> {
    mean_and_count_inside_cube(image, cam, centre, p).0
}

/// [`mean_inside_cube`] and the number of readings it averaged.
fn mean_and_count_inside_cube(
    image: &DepthImage,
    cam: &CameraIntrinsics,
    centre: [f64; 3],
    p: &CentreParams,
) -> (Option<[f64; 3]>, usize) {
    let half = p.cube_mm / 2.0;
    // The cube's image footprint at its nearest depth bounds the pixels to visit.
    let z_near = (centre[2] - half).max(1.0);
    let [cu, cv, _] = cam.xyz_to_uvd(centre);
    let (ru, rv) = (half * cam.fx.abs() / z_near, half * cam.fy.abs() / z_near);
    let clamp = |x: f64, n: usize| x.clamp(0.0, n as f64 - 1.0) as usize;
    let (u0, u1) = (clamp((cu - ru).floor(), image.width()), clamp((cu + ru).ceil(), image.width()));
    let (v0, v1) = (clamp((cv - rv).floor(), image.height()), clamp((cv + rv).ceil(), image.height()));
    let mut inside = PointSum::default();
    for v in v0..=v1 {
        for u in u0..=u1 {
            let d = image.at(u, v);
            if !in_range(d, p) {
                continue;
            }
            let q = cam.uvd_to_xyz([u as f64, v as f64, d as f64]);
            if (0..3).all(|k| (q[k] - centre[k]).abs() <= half) {
                inside.add(q);
            }
        }
    }
    (inside.mean_of_at_least(1), inside.count)
}

fn mean(points: impl Iterator<Item = [f64; 3]>) -> Option<[f64; 3]> {
    PointSum::of(points).mean_of_at_least(1)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A ball of radius 40 mm at 500 mm in front of a wall at 900 mm: the estimate lands at the
    /// ball's visible-surface centroid, a little in front of its centre.
    #[test]
    fn finds_the_nearest_blob_not_the_wall() {
        let cam = CameraIntrinsics::MSRA;
        let mut img = DepthImage::from_mm(320, 240, vec![900.0; 320 * 240]);
        let (bx, by, bz, r) = (30.0f64, -20.0f64, 500.0f64, 40.0f64);
        for v in 0..240 {
            for u in 0..320 {
                // Intersect the ray with the sphere.
                let d = [(u as f64 - cam.cx) / cam.fx, (v as f64 - cam.cy) / cam.fy, 1.0];
                let (a, b, c) = (
                    d[0] * d[0] + d[1] * d[1] + 1.0,
                    -2.0 * (d[0] * bx + d[1] * by + bz),
                    bx * bx + by * by + bz * bz - r * r,
                );
                let disc = b * b - 4.0 * a * c;
                if disc >= 0.0 {
                    img.pixels_mut()[v * 320 + u] = ((-b - disc.sqrt()) / (2.0 * a)) as f32;
                }
            }
        }
        // Some sensor noise: isolated near pixels must not capture the estimate.
        img.pixels_mut()[5] = 150.0;
        img.pixels_mut()[700] = 160.0;
        let c = estimate_centre(&img, &cam, &CentreParams::default()).unwrap();
        assert!((c[0] - bx).abs() < 3.0 && (c[1] - by).abs() < 3.0, "{c:?}");
        // The visible cap's centroid sits in front of the centre, by less than r/2 or so.
        assert!(c[2] > bz - r && c[2] < bz, "{c:?}");
    }

    /// An arm and a square hand in a 320 x 240 frame: the forearm a 30 px strip from the bottom
    /// edge (v = 239) to the wrist (v = 121), its depth running linearly from `edge_mm` to
    /// `wrist_mm`, and the hand a 36 x 70 px block above it (v 51-120) at `wrist_mm` + 10. Returns
    /// the frame and the hand's centre (camera mm).
    pub(crate) fn arm_and_hand(
        cam: &CameraIntrinsics,
        edge_mm: f32,
        wrist_mm: f32,
    ) -> (DepthImage, [f64; 3]) {
        let mut img = DepthImage::zeros(320, 240);
        for v in 121..240 {
            let t = (239 - v) as f32 / 118.0;
            let axis = edge_mm + t * (wrist_mm - edge_mm);
            for u in 145..175 {
                // A round forearm (radius 32 mm), not a flat ramp, which the rules take for a
                // patch of a table.
                let x = (u as f32 - 159.5) * axis / cam.fx as f32;
                img.pixels_mut()[v * 320 + u] = axis + 32.0 - (32.0f32.powi(2) - x * x).max(0.0).sqrt();
            }
        }
        for v in 51..=120 {
            for u in 142..178 {
                img.pixels_mut()[v * 320 + u] = wrist_mm + 10.0;
            }
        }
        (img, cam.uvd_to_xyz([159.5, 85.5, f64::from(wrist_mm + 10.0)]))
    }

    /// An arm seen from its shoulder's side (the egocentric view): the forearm leaves the
    /// image's bottom 300 mm nearer the camera than the hand, and the nearest hand-sized blob
    /// is its near stretch. The estimate follows the arm to the hand at its far end (without
    /// that, it lands on the forearm, 360 mm off). The usual view (the hand nearest, the arm
    /// running away to the image's edge) still finds the hand.
    #[test]
    fn an_arm_from_the_cameras_side_is_followed_to_its_hand() {
        let cam = CameraIntrinsics::MSRA;
        for (edge, wrist) in [(450.0, 750.0), (760.0, 450.0)] {
            let (img, hand) = arm_and_hand(&cam, edge, wrist);
            let c = estimate_centre(&img, &cam, &CentreParams::default()).unwrap();
            assert!(distance(c, hand) < 30.0, "arm from {edge} to {wrist} mm: {c:?}, hand at {hand:?}");
        }
    }

    /// A surface from the image's edge that runs on into something larger than an arm (a wall
    /// where the hand would be) is not followed onto it: the estimate stays near the blob.
    #[test]
    fn an_arm_is_not_followed_onto_a_wall() {
        let cam = CameraIntrinsics::MSRA;
        let (mut img, _) = arm_and_hand(&cam, 450.0, 750.0);
        for v in 0..=120 {
            for u in 0..320 {
                img.pixels_mut()[v * 320 + u] = 760.0;
            }
        }
        let c = estimate_centre(&img, &cam, &CentreParams::default()).unwrap();
        assert!(c[2] < 700.0, "{c:?}");
    }

    /// The candidates start with the estimate, bit for bit, and hold the other blobs: an arm and
    /// hand with two squares of a hand's size farther back, one on each side. A candidate is
    /// each blob's centre as the estimate would give it; `most` bounds them.
    #[test]
    fn the_candidates_are_the_estimate_then_the_other_blobs() {
        let cam = CameraIntrinsics::MSRA;
        let (mut img, hand) = arm_and_hand(&cam, 760.0, 450.0);
        let square = |img: &mut DepthImage, u0: usize, d: f32| {
            for v in 80..130 {
                for u in u0..u0 + 45 {
                    img.pixels_mut()[v * 320 + u] = d;
                }
            }
        };
        square(&mut img, 20, 900.0);
        square(&mut img, 250, 1000.0);
        let p = CentreParams::default();
        let mut scratch = CentreScratch::default();
        let estimate = estimate_centre(&img, &cam, &p).unwrap();
        assert!(distance(estimate, hand) < 30.0, "{estimate:?}");
        let all = hand_candidates_with(&img, &cam, &p, &mut scratch, Candidates::blobs(8));
        assert_eq!(all[0], estimate);
        // The forearm's far stretches (beyond the hand's depth band, 150 mm each) are blobs of
        // their own, then come the squares, nearest first.
        let at = |u: f64, d: f64| cam.uvd_to_xyz([u, 104.5, d]);
        assert_eq!(all.len(), 5, "{all:?}");
        for arm in &all[1..3] {
            assert!(arm[1] > hand[1] + 150.0 && arm[2] > 600.0, "the forearm below the hand: {arm:?}");
        }
        for (k, square) in [(3, at(42.0, 900.0)), (4, at(272.0, 1000.0))] {
            assert!(distance(all[k], square) < 15.0, "candidate {k}: {:?}, square at {square:?}", all[k]);
        }
        assert!(
            all.iter()
                .enumerate()
                .all(|(k, a)| all[..k].iter().all(|b| distance(*a, *b) > SAME_CANDIDATE_MM))
        );
        assert_eq!(hand_candidates_with(&img, &cam, &p, &mut scratch, Candidates::blobs(2)), all[..2]);
        assert_eq!(hand_candidates_with(&img, &cam, &p, &mut scratch, Candidates::RULES), vec![estimate]);
        assert!(
            hand_candidates_with(&DepthImage::zeros(64, 48), &cam, &p, &mut scratch, Candidates::blobs(4))
                .is_empty()
        );
    }

    /// The scene's places cover every surface in range, nearest first: a square of a hand's
    /// size in front of a wall gives a place within a cell of its centre, ahead of the wall's;
    /// `most` bounds them, a frame with nothing in range has none, and a reused scratch gives
    /// the same places.
    #[test]
    fn the_scene_places_cover_every_surface_nearest_first() {
        let cam = CameraIntrinsics::MSRA;
        let mut img = DepthImage::zeros(320, 240);
        img.pixels_mut().iter_mut().for_each(|d| *d = 1500.0);
        for v in 100..140 {
            for u in 60..100 {
                img.pixels_mut()[v * 320 + u] = 600.0;
            }
        }
        let square = cam.uvd_to_xyz([79.5, 119.5, 600.0]);
        let p = CentreParams::default();
        let mut scratch = CentreScratch::default();
        let all = scene_places_with(&img, &cam, &p, &mut scratch, 120.0, 1000);
        assert!(all.len() > 20, "the wall's cells: {}", all.len());
        assert!(distance(all[0], square) < 120.0, "{:?} for the square at {square:?}", all[0]);
        assert!(all.windows(2).all(|w| w[0][2] <= w[1][2]), "nearest first");
        assert!(
            all.iter().skip_while(|q| q[2] < 700.0).all(|q| (q[2] - 1500.0).abs() < 1.0),
            "then the wall"
        );
        assert_eq!(scene_places_with(&img, &cam, &p, &mut scratch, 120.0, 5), all[..5]);
        assert!(scene_places_with(&DepthImage::zeros(320, 240), &cam, &p, &mut scratch, 120.0, 8).is_empty());
        assert_eq!(scene_places_with(&img, &cam, &p, &mut scratch, 120.0, 1000), all);
    }

    #[test]
    fn empty_image_has_no_hand() {
        let img = DepthImage::zeros(64, 48);
        assert!(estimate_centre(&img, &CameraIntrinsics::MSRA, &CentreParams::default()).is_err());
    }
}
