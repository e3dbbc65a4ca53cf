//! Hand localisation for a stream of frames: the hand-sized blob `hand_centre` finds, followed
//! from frame to frame. Every frame asks the whole-frame estimate first; while a hand is tracked,
//! an estimate within a hand's move of the last centre (the refined one, where the caller
//! refines it) is the hand's new centre. An estimate elsewhere (an object passing in front, a
//! body, the forearm) does not take the hand's place: the centre is then the centre of mass of
//! what lies in a hand-sized cube around the last centre, within a depth window around it. A
//! cube left empty, or a centre that jumps further than a hand moves between frames, makes the
//! tracker re-detect (take the whole-frame estimate wherever it is). No hand anywhere is a
//! state ([`Located::NoHand`]), not an error.
//!
//! Given a chooser (the centre network's hand score, [`HandTracker::locate_choosing`]), a
//! detection takes the candidate blob it prefers, and a tracker whose rules' choice lies
//! elsewhere weighs the hand it follows against the frame's candidates, so that a followed
//! forearm or body gives way to the hand. The chooser is told which it is offered
//! ([`Offered`]), so that a followed hand it still takes for a hand is not given up for a
//! candidate that scores higher (a ball or a second blob of the arm, for frames on end).
//!
//! (Following the cube's centre of mass alone, the tracker slid along arms that come from the
//! camera's side, frame after frame: `tests/scenes.rs` in handtree-data measures both.)

use crate::camera::CameraIntrinsics;
use crate::depth_image::DepthImage;
use crate::hand_centre::{
    Candidates, CentreParams, CentreScratch, FREE_END_REFINEMENTS, SAME_CANDIDATE_MM, distance,
    hand_candidates_with, recentre,
};

/// How the tracker searches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerParams {
    /// The whole-frame estimate's parameters.
    pub centre: CentreParams,
    /// Half the depth window around the last centre searched while tracking (mm).
    pub window_mm: f32,
    /// Largest move of the centre between consecutive frames still taken as the same hand (mm).
    pub max_jump_mm: f64,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self { centre: CentreParams::default(), window_mm: 150.0, max_jump_mm: 80.0 }
    }
}

/// Where the hand of a frame is (camera mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Located {
    /// Found near the last frame's centre (by the whole-frame estimate, or the cube's centre of
    /// mass where the estimate lies elsewhere).
    Tracked([f64; 3]),
    /// Found on the whole frame (the first frame, after a loss, or after a jump).
    Detected([f64; 3]),
    /// No hand-like surface in view.
    NoHand,
}

impl Located {
    /// The centre, if a hand was found.
    pub fn centre(&self) -> Option<[f64; 3]> {
        match *self {
            Located::Tracked(c) | Located::Detected(c) => Some(c),
            Located::NoHand => None,
        }
    }

    /// The state's name, as the live page shows it.
    pub fn name(&self) -> &'static str {
        match self {
            Located::Tracked(_) => "tracking",
            Located::Detected(_) => "detected",
            Located::NoHand => "no hand",
        }
    }
}

/// What a chooser is offered ([`HandTracker::locate_choosing`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offered {
    /// A frame's candidates, to detect the hand among.
    Detecting,
    /// The followed hand first, then (where the rules' choice lies elsewhere) the frame's
    /// candidates: a chooser may keep the followed hand where it still tells it for a hand.
    Following,
}

/// Follows one hand through a stream.
#[derive(Debug, Clone)]
pub struct HandTracker {
    params: TrackerParams,
    last: Option<[f64; 3]>,
    /// Whether the last frame located was tracked (not detected).
    tracking: bool,
    /// The whole-frame estimate's buffers, kept from frame to frame.
    scratch: CentreScratch,
}

impl HandTracker {
    /// A tracker that has seen no hand yet.
    pub fn new(params: TrackerParams) -> Self {
        Self { params, last: None, tracking: false, scratch: CentreScratch::default() }
    }

    /// How this tracker searches.
    pub fn params(&self) -> &TrackerParams {
        &self.params
    }

    /// Locates the hand of the next frame by the blob rules alone.
    pub fn locate(&mut self, image: &DepthImage, camera: &CameraIntrinsics) -> Located {
        self.locate_choosing(image, camera, Candidates::RULES, &mut |_, _| 0)
    }

    /// Locates the hand of the next frame, with `choose` telling a hand among candidate centres
    /// (camera mm; it returns the index of the one it takes, and may append places of its own
    /// to choose among; it is told whether the first is the followed hand, [`Offered`]): the
    /// centre network's hand score where the run has one, which keeps a followed hand that
    /// still scores as a hand. Detection takes
    /// the chosen one of the frame's `most` candidates (the blob rules' choice first) instead of
    /// the rules' choice. While a hand is tracked, `choose` is offered the followed hand first:
    /// alone where the rules' choice agrees with it, else against the frame's candidates, so
    /// that a followed forearm, body or object loses to the hand elsewhere, which is then
    /// detected there. A chooser that keeps the first it is offered (as the hand score does
    /// where it has one candidate and no scene search) is the rules' tracker on the first
    /// candidates; with [`Candidates::RULES`] and such a chooser, this is [`Self::locate`].
    pub fn locate_choosing(
        &mut self,
        image: &DepthImage,
        camera: &CameraIntrinsics,
        most: Candidates,
        choose: &mut dyn FnMut(&mut Vec<[f64; 3]>, Offered) -> usize,
    ) -> Located {
        // The rules' choice first; the other candidates only where a choice is to be made (a
        // second search, which most frames of a tracked hand do not need).
        let p = self.params.centre;
        let mut candidates = hand_candidates_with(image, camera, &p, &mut self.scratch, Candidates::RULES);
        let all = |candidates: &mut Vec<[f64; 3]>, scratch: &mut CentreScratch| {
            if most.total() > 1 && !candidates.is_empty() {
                *candidates = hand_candidates_with(image, camera, &p, scratch, most);
            }
        };
        if let Some(last) = self.last {
            if let Some(&c) = candidates.first().filter(|c| distance(**c, last) <= self.params.max_jump_mm) {
                // The rules' choice alone: the followed hand, offered by itself.
                return self.kept_or_chosen(c, candidates, choose);
            }
            let mut window = self.params.centre;
            window.min_depth = window.min_depth.max(last[2] as f32 - self.params.window_mm);
            window.max_depth = window.max_depth.min(last[2] as f32 + self.params.window_mm);
            if let Some(c) = recentre(image, camera, last, &window, FREE_END_REFINEMENTS)
                && distance(c, last) <= self.params.max_jump_mm
            {
                all(&mut candidates, &mut self.scratch);
                // The frame's candidates beside the followed hand, unless they are it alone.
                let only_c = candidates.len() <= 1
                    && candidates.first().is_none_or(|&w| distance(w, c) <= SAME_CANDIDATE_MM);
                if only_c {
                    candidates.clear();
                }
                candidates.insert(0, c);
                return self.kept_or_chosen(c, candidates, choose);
            }
        }
        all(&mut candidates, &mut self.scratch);
        self.found(match candidates.len() {
            0 => Located::NoHand,
            _ => {
                let k = choose(&mut candidates, Offered::Detecting);
                Located::Detected(candidates[k.min(candidates.len() - 1)])
            }
        })
    }

    /// The followed hand `c` tracked, unless `choose` takes another of `offered` (`c` first),
    /// which is then detected.
    fn kept_or_chosen(
        &mut self,
        c: [f64; 3],
        mut offered: Vec<[f64; 3]>,
        choose: &mut dyn FnMut(&mut Vec<[f64; 3]>, Offered) -> usize,
    ) -> Located {
        match choose(&mut offered, Offered::Following) {
            0 => self.found(Located::Tracked(c)),
            k => self.found(Located::Detected(offered[k.min(offered.len() - 1)])),
        }
    }

    /// `located`, now the hand followed (none after [`Located::NoHand`]).
    fn found(&mut self, located: Located) -> Located {
        self.last = located.centre();
        self.tracking = matches!(located, Located::Tracked(_));
        located
    }

    /// The centre of the frame just located, given its refinement (the centre network's, camera
    /// mm), and followed from now on. A detected hand takes the refinement, which corrects the
    /// whole-frame estimate by up to its coarse cube. A tracked one takes it only within a hand's
    /// move between frames (`max_jump_mm`) of the located centre, which already follows the
    /// hand: a refinement that throws the centre further is the network misreading the crop (an
    /// arm coming from the image's edge reads to it like the estimate's usual error), and the
    /// located centre is kept.
    pub fn follow(&mut self, refined: [f64; 3]) -> [f64; 3] {
        let centre = match self.last {
            Some(located) if self.tracking && distance(refined, located) > self.params.max_jump_mm => located,
            _ => refined,
        };
        self.last = Some(centre);
        centre
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAM: CameraIntrinsics = CameraIntrinsics { fx: 500.0, fy: 500.0, cx: 80.0, cy: 60.0 };

    /// A 160 x 120 frame with square blobs (centre pixel, half side px, depth mm).
    fn frame(blobs: &[(usize, usize, usize, f32)]) -> DepthImage {
        let mut img = DepthImage::zeros(160, 120);
        for &(cu, cv, r, d) in blobs {
            for v in cv - r..=cv + r {
                for u in cu - r..=cu + r {
                    img.pixels_mut()[v * 160 + u] = d;
                }
            }
        }
        img
    }

    /// A detected hand takes its refinement wherever it lies; a tracked one only within a
    /// hand's move of where it was located.
    #[test]
    fn a_tracked_hand_refuses_a_refinement_that_throws_it_away() {
        let mut t = HandTracker::new(TrackerParams::default());
        let hand = |u| (u, 60, 8, 600.0f32);
        let Located::Detected(c) = t.locate(&frame(&[hand(70)]), &CAM) else { panic!("detected") };
        let far = [c[0] + 150.0, c[1], c[2]];
        assert_eq!(t.follow(far), far, "a detection takes the centre network's correction");
        let Located::Detected(c) = t.locate(&frame(&[hand(70)]), &CAM) else { panic!("re-detected") };
        assert_eq!(t.follow(c), c);
        let Located::Tracked(c) = t.locate(&frame(&[hand(74)]), &CAM) else { panic!("tracked") };
        let near = [c[0] + 40.0, c[1], c[2]];
        assert_eq!(t.follow(near), near, "a refinement within a hand's move is taken");
        let Located::Tracked(c) = t.locate(&frame(&[hand(78)]), &CAM) else { panic!("tracked") };
        assert_eq!(t.follow([c[0], c[1], c[2] + 300.0]), c, "the located centre is kept");
    }

    /// A chooser that tells the hand (here: the blob at 600 mm) among the candidates detects it
    /// behind a nearer object the rules take, and moves a tracker that follows the object to it;
    /// a chooser taking the first candidate, or one candidate, is the rules' tracker.
    #[test]
    fn a_chooser_detects_the_hand_and_moves_a_tracker_off_another_blob() {
        let hand = |u| (u, 60, 8, 600.0f32);
        let object = |u| (u, 30, 9, 450.0f32);
        let mut prefer_600 = |c: &mut Vec<[f64; 3]>, _: Offered| {
            (0..c.len()).min_by(|&a, &b| (c[a][2] - 600.0).abs().total_cmp(&(c[b][2] - 600.0).abs())).unwrap()
        };
        // Detection: the rules take the nearer object, the chooser the hand.
        let mut rules = HandTracker::new(TrackerParams::default());
        let Located::Detected(c) = rules.locate(&frame(&[hand(70), object(120)]), &CAM) else { panic!() };
        assert!((c[2] - 450.0).abs() < 20.0, "{c:?}");
        let mut chosen = HandTracker::new(TrackerParams::default());
        let Located::Detected(c) = chosen.locate_choosing(
            &frame(&[hand(70), object(120)]),
            &CAM,
            Candidates::blobs(4),
            &mut prefer_600,
        ) else {
            panic!()
        };
        assert!((c[2] - 600.0).abs() < 5.0, "{c:?}");
        // Tracking the object (the rules' detection) while a nearer surface takes the rules'
        // choice elsewhere: the rules' tracker keeps the object, the chooser moves to the hand.
        let intruder = (20, 100, 9, 300.0f32);
        let scene = frame(&[hand(70), object(122), intruder]);
        for (most, expect_mm) in [(Candidates::RULES, 450.0), (Candidates::blobs(4), 600.0)] {
            let mut t = HandTracker::new(TrackerParams::default());
            t.locate(&frame(&[hand(70), object(120)]), &CAM);
            let c = t.locate_choosing(&scene, &CAM, most, &mut prefer_600).centre().unwrap();
            assert!((c[2] - expect_mm).abs() < 20.0, "most {most:?}: {c:?}");
        }
        // A chooser that keeps the first is the rules' tracker, frame for frame.
        let frames = [frame(&[hand(70), object(120)]), scene.clone(), frame(&[hand(72)]), frame(&[])];
        let (mut a, mut b) =
            (HandTracker::new(TrackerParams::default()), HandTracker::new(TrackerParams::default()));
        for f in &frames {
            assert_eq!(a.locate(f, &CAM), b.locate_choosing(f, &CAM, Candidates::blobs(4), &mut |_, _| 0));
        }
        // A chooser may add a place of its own and take it: detected there, and the tracker
        // follows it.
        let place = [1.0, 2.0, 610.0];
        let mut t = HandTracker::new(TrackerParams::default());
        let mut add = |c: &mut Vec<[f64; 3]>, _: Offered| {
            c.push(place);
            c.len() - 1
        };
        let f = frame(&[hand(70), object(120)]);
        assert_eq!(t.locate_choosing(&f, &CAM, Candidates::blobs(4), &mut add), Located::Detected(place));
        assert_eq!(t.follow(place), place);
    }

    /// The chooser is told what it is offered: a detection's candidates, or the followed hand
    /// first; a chooser that keeps the followed hand keeps the tracker on it.
    #[test]
    fn the_chooser_is_told_a_followed_hand_from_a_detection() {
        let hand = |u| (u, 60, 8, 600.0f32);
        let object = |u| (u, 30, 9, 450.0f32);
        let mut seen = Vec::new();
        let mut t = HandTracker::new(TrackerParams::default());
        let mut prefer_600 = |c: &mut Vec<[f64; 3]>, offered: Offered| {
            seen.push((offered, c.len()));
            match offered {
                Offered::Following => 0,
                Offered::Detecting => (0..c.len())
                    .min_by(|&a, &b| (c[a][2] - 600.0).abs().total_cmp(&(c[b][2] - 600.0).abs()))
                    .unwrap(),
            }
        };
        let f = frame(&[hand(70), object(120)]);
        assert!(matches!(
            t.locate_choosing(&f, &CAM, Candidates::blobs(4), &mut prefer_600),
            Located::Detected(_)
        ));
        let next = frame(&[hand(72), object(121)]);
        let Located::Tracked(c) = t.locate_choosing(&next, &CAM, Candidates::blobs(4), &mut prefer_600)
        else {
            panic!("tracked")
        };
        assert!((c[2] - 600.0).abs() < 5.0, "{c:?}");
        assert_eq!(seen[0], (Offered::Detecting, 2), "{seen:?}");
        assert_eq!(seen[1].0, Offered::Following, "{seen:?}");
    }

    #[test]
    fn a_hand_is_detected_tracked_kept_against_a_nearer_object_and_lost() {
        let mut t = HandTracker::new(TrackerParams::default());
        let hand = |u| (u, 60, 8, 600.0f32);
        assert!(matches!(t.locate(&frame(&[hand(70)]), &CAM), Located::Detected(_)));
        let Located::Tracked(c) = t.locate(&frame(&[hand(74)]), &CAM) else { panic!("tracked") };
        assert!((c[0] - CAM.uvd_to_xyz([74.0, 60.0, 600.0])[0]).abs() < 1.0);
        // A nearer object outside the window: the nearest-blob estimate alone would take it.
        let intruder = (20, 20, 10, 300.0f32);
        let Located::Tracked(c) = t.locate(&frame(&[hand(76), intruder]), &CAM) else { panic!("kept") };
        assert!(c[2] > 550.0, "{c:?}");
        // A nearer surface inside the depth window but outside the hand's cube (a forearm
        // coming from the camera's side): the nearest-blob rules would take it, the tracker
        // keeps the hand.
        let forearm = (120, 60, 10, 470.0f32);
        let Located::Tracked(c) = t.locate(&frame(&[hand(76), forearm]), &CAM) else { panic!("kept") };
        assert!((c[2] - 600.0).abs() < 1.0, "{c:?}");
        // The hand leaves the window (a jump): re-detected where it now is.
        assert!(matches!(t.locate(&frame(&[(120, 60, 8, 1000.0)]), &CAM), Located::Detected(_)));
        assert_eq!(t.locate(&frame(&[]), &CAM), Located::NoHand);
        assert!(matches!(t.locate(&frame(&[hand(70)]), &CAM), Located::Detected(_)));
    }
}
