//! The public datasets handtree knows, with their cameras and evaluation joints.
//!
//! Evaluation joints are in the order of the field's result files (one line per frame,
//! J x (u v d)). The canonical 21-joint hand and the full dataset mappings live in the skeleton.

use std::fmt;
use std::str::FromStr;

use crate::camera::CameraIntrinsics;
use crate::joint_layout::JointLayout;
use crate::skeleton::Finger;

/// A public depth hand-pose dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dataset {
    /// NYU hand pose (Tompson et al. 2014): Kinect, 640x480, 14 evaluation joints.
    Nyu,
    /// ICVL (Tang et al. 2014): Intel Creative, 320x240, 16 joints.
    Icvl,
    /// MSRA 2015 (Sun et al.): 320x240, 21 joints.
    Msra,
    /// handtree's synthetic hands: NYU's camera and file format, the canonical 21 joints.
    Synth,
}

/// One joint of a dataset's evaluation layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EvalJoint {
    /// Descriptive name, e.g. `pinky_tip`.
    pub name: &'static str,
    /// The short label of the field's per-joint figures, e.g. `P1`.
    pub short: &'static str,
    /// The finger the joint is on (`None`: wrist or palm), for colouring drawings.
    pub finger: Option<Finger>,
}

/// An evaluation joint; its finger is read off its name's prefix.
const fn j(name: &'static str, short: &'static str) -> EvalJoint {
    let b = name.as_bytes();
    let finger = match (b[0], b[1]) {
        (b't', _) => Some(Finger::Thumb),
        (b'i', _) => Some(Finger::Index),
        (b'm', _) => Some(Finger::Middle),
        (b'r', _) => Some(Finger::Ring),
        (b'p', b'i') => Some(Finger::Pinky),
        _ => None,
    };
    EvalJoint { name, short, finger }
}

/// NYU's 14 evaluation joints: NYU 36-joint ids [0,3,6,9,12,15,18,21,24,25,27,30,31,32]
/// (per finger KNU3_A = tip and KNU2_B = PIP; thumb tip, IP, MCP; both wrist sides; palm).
const NYU_14: [EvalJoint; 14] = [
    j("pinky_tip", "P1"),
    j("pinky_pip", "P2"),
    j("ring_tip", "R1"),
    j("ring_pip", "R2"),
    j("middle_tip", "M1"),
    j("middle_pip", "M2"),
    j("index_tip", "I1"),
    j("index_pip", "I2"),
    j("thumb_tip", "T1"),
    j("thumb_ip", "T2"),
    j("thumb_mcp", "T3"),
    j("wrist_ulnar", "W1"),
    j("wrist_radial", "W2"),
    j("palm", "C"),
];

/// ICVL's 16 joints: palm, then thumb, index, middle, ring, pinky (root, mid, tip each).
const ICVL_16: [EvalJoint; 16] = [
    j("palm", "Palm"),
    j("thumb_root", "T1"),
    j("thumb_mid", "T2"),
    j("thumb_tip", "T3"),
    j("index_root", "I1"),
    j("index_mid", "I2"),
    j("index_tip", "I3"),
    j("middle_root", "M1"),
    j("middle_mid", "M2"),
    j("middle_tip", "M3"),
    j("ring_root", "R1"),
    j("ring_mid", "R2"),
    j("ring_tip", "R3"),
    j("pinky_root", "P1"),
    j("pinky_mid", "P2"),
    j("pinky_tip", "P3"),
];

/// MSRA 2015's 21 joints: wrist, then index, middle, ring, little, thumb (MCP, PIP, DIP, TIP).
const MSRA_21: [EvalJoint; 21] = [
    j("wrist", "W"),
    j("index_mcp", "I1"),
    j("index_pip", "I2"),
    j("index_dip", "I3"),
    j("index_tip", "I4"),
    j("middle_mcp", "M1"),
    j("middle_pip", "M2"),
    j("middle_dip", "M3"),
    j("middle_tip", "M4"),
    j("ring_mcp", "R1"),
    j("ring_pip", "R2"),
    j("ring_dip", "R3"),
    j("ring_tip", "R4"),
    j("pinky_mcp", "P1"),
    j("pinky_pip", "P2"),
    j("pinky_dip", "P3"),
    j("pinky_tip", "P4"),
    j("thumb_mcp", "T1"),
    j("thumb_pip", "T2"),
    j("thumb_dip", "T3"),
    j("thumb_tip", "T4"),
];

/// The canonical 21 joints (see `Skeleton`), as the synthetic dataset labels them.
const SYNTH_21: [EvalJoint; 21] = [
    j("wrist", "W"),
    j("thumb_cmc", "T1"),
    j("thumb_mcp", "T2"),
    j("thumb_ip", "T3"),
    j("thumb_tip", "T4"),
    j("index_mcp", "I1"),
    j("index_pip", "I2"),
    j("index_dip", "I3"),
    j("index_tip", "I4"),
    j("middle_mcp", "M1"),
    j("middle_pip", "M2"),
    j("middle_dip", "M3"),
    j("middle_tip", "M4"),
    j("ring_mcp", "R1"),
    j("ring_pip", "R2"),
    j("ring_dip", "R3"),
    j("ring_tip", "R4"),
    j("pinky_mcp", "P1"),
    j("pinky_pip", "P2"),
    j("pinky_dip", "P3"),
    j("pinky_tip", "P4"),
];

/// The paper's 11 NYU joints (section "Comparison with state of the art": "11 joints most
/// similar to [Tompson] out of our 20"), as indices into [`Dataset::Nyu`]'s 14. Our reading:
/// the finger joints (tips, PIPs, thumb IP and MCP); the two wrist-side points and the palm
/// point of NYU have no counterpart in a 20/21-joint wrist + fingers hand model.
pub const NYU_PAPER_11: [usize; 11] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10];

impl Dataset {
    /// All known datasets.
    pub const ALL: [Dataset; 4] = [Dataset::Nyu, Dataset::Icvl, Dataset::Msra, Dataset::Synth];

    /// The lower-case name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Dataset::Nyu => "nyu",
            Dataset::Icvl => "icvl",
            Dataset::Msra => "msra",
            Dataset::Synth => "synth",
        }
    }

    /// The camera the field's evaluation scripts use to turn uvd result files into mm.
    pub fn eval_camera(self) -> CameraIntrinsics {
        match self {
            Dataset::Nyu => CameraIntrinsics::NYU_EVAL,
            Dataset::Icvl => CameraIntrinsics::ICVL,
            Dataset::Msra => CameraIntrinsics::MSRA,
            Dataset::Synth => CameraIntrinsics::NYU,
        }
    }

    /// The dataset's own camera, for reading and cropping its frames, in the convention of its
    /// xyz labels: NYU and MSRA label y up (negative `fy`), ICVL labels uvd only (y down).
    pub fn camera(self) -> CameraIntrinsics {
        match self {
            Dataset::Nyu | Dataset::Synth => CameraIntrinsics::NYU,
            Dataset::Icvl => CameraIntrinsics::ICVL,
            Dataset::Msra => CameraIntrinsics { fy: -CameraIntrinsics::MSRA.fy, ..CameraIntrinsics::MSRA },
        }
    }

    /// Image size (width, height) of the dataset's frames.
    pub fn image_size(self) -> (usize, usize) {
        match self {
            Dataset::Nyu | Dataset::Synth => (640, 480),
            Dataset::Icvl | Dataset::Msra => (320, 240),
        }
    }

    /// The cube (mm) the field usually crops this dataset with (DeepPrior++ and successors).
    pub fn default_cube_mm(self) -> f64 {
        match self {
            Dataset::Nyu | Dataset::Synth => 300.0,
            Dataset::Icvl | Dataset::Msra => 200.0,
        }
    }

    /// The joint layout of the dataset's label files (what a run trains on by default):
    /// NYU's 36, ICVL's 16, MSRA's 21, the canonical 21.
    pub fn label_layout(self) -> JointLayout {
        match self {
            Dataset::Nyu => JointLayout::Nyu36,
            Dataset::Icvl => JointLayout::Icvl16,
            Dataset::Msra => JointLayout::Msra21,
            Dataset::Synth => JointLayout::Canonical21,
        }
    }

    /// The joint layout of the dataset's result files (the evaluated joints).
    pub fn eval_layout(self) -> JointLayout {
        match self {
            Dataset::Nyu => JointLayout::Nyu14,
            Dataset::Icvl => JointLayout::Icvl16,
            Dataset::Msra => JointLayout::Msra21,
            Dataset::Synth => JointLayout::Canonical21,
        }
    }

    /// The joints of the dataset's result files, in file order.
    pub fn eval_joints(self) -> &'static [EvalJoint] {
        match self {
            Dataset::Nyu => &NYU_14,
            Dataset::Icvl => &ICVL_16,
            Dataset::Msra => &MSRA_21,
            Dataset::Synth => &SYNTH_21,
        }
    }
}

impl fmt::Display for Dataset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A dataset name that handtree does not know.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown dataset {0:?} (known: nyu, icvl, msra, synth)")]
pub struct UnknownDataset(pub String);

impl FromStr for Dataset {
    type Err = UnknownDataset;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Dataset::ALL
            .into_iter()
            .find(|d| d.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| UnknownDataset(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for d in Dataset::ALL {
            assert_eq!(d.name().parse::<Dataset>().unwrap(), d);
        }
        assert_eq!("NYU".parse::<Dataset>().unwrap(), Dataset::Nyu);
        let err = "hands17".parse::<Dataset>().unwrap_err();
        assert!(err.to_string().contains("hands17"));
    }

    #[test]
    fn joint_counts_match_the_field() {
        assert_eq!(Dataset::Nyu.eval_joints().len(), 14);
        assert_eq!(Dataset::Icvl.eval_joints().len(), 16);
        assert_eq!(Dataset::Msra.eval_joints().len(), 21);
        assert!(NYU_PAPER_11.iter().all(|&i| i < 14));
        assert_eq!(NYU_14[0].finger, Some(Finger::Pinky));
        assert_eq!(NYU_14[13].finger, None);
        assert_eq!(ICVL_16[0].finger, None);
        assert_eq!(MSRA_21[20].finger, Some(Finger::Thumb));
        // The synthetic layout is the canonical skeleton itself.
        let names: Vec<&str> = SYNTH_21.iter().map(|j| j.name).collect();
        assert_eq!(names, crate::skeleton::Skeleton::names().to_vec());
        for d in Dataset::ALL {
            // The result files' joints are the evaluation layout's, finger by finger.
            let layout = d.eval_layout().hand();
            assert_eq!(d.eval_joints().len(), layout.len(), "{d}");
            for (j, e) in d.eval_joints().iter().enumerate() {
                assert_eq!(e.finger, layout.finger_of(j), "{d}: {}", e.name);
            }
        }
    }
}
