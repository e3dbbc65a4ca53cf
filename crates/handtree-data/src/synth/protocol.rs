//! Evaluation protocols on the renderer: how the training stream and the held-out stream
//! differ. The paper's biggest claims (the constraints against overfitting, the non-rigid
//! augmentation) are about generalising to hands the training set does not span, which a
//! held-out set drawn from the training distribution cannot test.
//!
//! - `standard`: both streams from one distribution (every shape, pose style and view).
//! - `cross-subject`, built as NYU is (one training subject, other test subjects): training
//!   hands of one narrow shape (palm and fingers 0.97-1.00, one thickness), uniform poses and
//!   grasps only, views within roll ±40°, pitch ±25°, yaw ±40°; held-out hands of other
//!   proportions (a broad palm 1.05-1.15 with short fingers 0.85-0.93, thinner), mostly named
//!   gestures (a pose style training never draws), and views beyond training (roll ±70°, pitch
//!   ±45°, yaw ±70°).
//! - `synthetichand`, as the paper's third dataset: one subject (a fixed shape) in poses from
//!   every viewpoint, in training and held-out alike.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::SynthConfig;
use super::pose_sampler::{PoseMix, ShapeRange, ViewRange, WristRange};

/// A protocol. One list: [`Protocol::ALL`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Protocol {
    /// Training and held-out hands from one distribution.
    #[default]
    Standard,
    /// Held-out hands of shapes, pose styles and views the training hands do not span.
    CrossSubject,
    /// One subject, every viewpoint.
    #[serde(rename = "synthetichand")]
    SyntheticHand,
}

impl Protocol {
    /// Every protocol, in the order the CLI lists them.
    pub const ALL: [Protocol; 3] = [Protocol::Standard, Protocol::CrossSubject, Protocol::SyntheticHand];

    /// The name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Standard => "standard",
            Protocol::CrossSubject => "cross-subject",
            Protocol::SyntheticHand => "synthetichand",
        }
    }

    /// The (training, held-out) distributions of this protocol, from `base` (camera, image,
    /// distances and sensor are kept).
    pub fn distributions(self, base: &SynthConfig) -> (SynthConfig, SynthConfig) {
        let with = |shape: ShapeRange, pose: PoseMix, view: ViewRange| SynthConfig {
            shape,
            pose,
            view,
            ..base.clone()
        };
        let around = |roll_deg, pitch_deg, yaw_deg| ViewRange::Around { roll_deg, pitch_deg, yaw_deg };
        match self {
            Protocol::Standard => (base.clone(), base.clone()),
            Protocol::CrossSubject => {
                let subject = ShapeRange {
                    palm: [0.97, 1.0],
                    fingers: [0.97, 1.0],
                    finger_jitter: 0.01,
                    thickness: [1.0, 1.0],
                    wrist_deg: WristRange::Symmetric(20.0),
                };
                let others = ShapeRange {
                    palm: [1.05, 1.15],
                    fingers: [0.85, 0.93],
                    finger_jitter: 0.04,
                    thickness: [0.9, 0.95],
                    wrist_deg: WristRange::Symmetric(30.0),
                };
                let train_poses = PoseMix { uniform: 0.5, grasp: 0.5, gesture: 0.0, ..base.pose };
                let test_poses = PoseMix { uniform: 0.15, grasp: 0.15, gesture: 0.7, ..base.pose };
                (
                    with(subject, train_poses, around(40.0, 25.0, 40.0)),
                    with(others, test_poses, around(70.0, 45.0, 70.0)),
                )
            }
            Protocol::SyntheticHand => {
                let one = ShapeRange {
                    palm: [1.0, 1.0],
                    fingers: [1.0, 1.0],
                    finger_jitter: 0.0,
                    thickness: [1.0, 1.0],
                    wrist_deg: WristRange::Symmetric(20.0),
                };
                let c = with(one, base.pose, ViewRange::Sphere);
                (c.clone(), c)
            }
        }
    }
}

impl fmt::Display for Protocol {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Protocol {
    type Err = handtree_core::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        handtree_core::parse_named(s, &Self::ALL, Self::name, "protocol")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::Synthesizer;

    /// Cross-subject held-out hands lie outside the training hands' proportions; both streams
    /// render hands.
    #[test]
    fn cross_subject_streams_do_not_overlap_in_shape() {
        let (train, test) = Protocol::CrossSubject.distributions(&SynthConfig::default());
        let (mut a, mut b) = (Synthesizer::new(train), Synthesizer::new(test));
        for i in 0..20 {
            let (s, t) = (a.generate(1, i).shape, b.generate(1, i).shape);
            assert!(s.palm <= 1.0 && t.palm >= 1.05, "palm {} vs {}", s.palm, t.palm);
            assert!(s.fingers.iter().all(|&f| f >= 0.97) && t.fingers.iter().all(|&f| f <= 0.93));
            assert!(
                a.depth().pixels().iter().any(|&d| d > 0.0) && b.depth().pixels().iter().any(|&d| d > 0.0)
            );
        }
        for p in Protocol::ALL {
            assert_eq!(p.name().parse::<Protocol>().unwrap(), p);
        }
        assert!("nyu".parse::<Protocol>().unwrap_err().to_string().contains("cross-subject"));
    }
}
