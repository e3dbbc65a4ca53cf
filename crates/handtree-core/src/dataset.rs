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
    /// HANDS2017 (Yuan et al., BigHand2.2M's frames): SR300, 640x480 16-bit PNGs in mm, 21 joints.
    Hands2017,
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

/// The field's short labels of NYU's 14 evaluated joints (per-joint figures), in file order.
const NYU_14_SHORT: [&str; 14] =
    ["P1", "P2", "R1", "R2", "M1", "M2", "I1", "I2", "T1", "T2", "T3", "W1", "W2", "C"];

/// ICVL's short labels: palm, then thumb, index, middle, ring, pinky (root, mid, tip).
const ICVL_16_SHORT: [&str; 16] =
    ["Palm", "T1", "T2", "T3", "I1", "I2", "I3", "M1", "M2", "M3", "R1", "R2", "R3", "P1", "P2", "P3"];

/// MSRA's short labels: wrist, then index, middle, ring, little, thumb (MCP, PIP, DIP, TIP).
const MSRA_21_SHORT: [&str; 21] = [
    "W", "I1", "I2", "I3", "I4", "M1", "M2", "M3", "M4", "R1", "R2", "R3", "R4", "P1", "P2", "P3", "P4",
    "T1", "T2", "T3", "T4",
];

/// HANDS2017's short labels: wrist, the five MCPs (thumb first), then per finger PIP, DIP, TIP.
const HANDS_21_SHORT: [&str; 21] = [
    "W", "T1", "I1", "M1", "R1", "P1", "T2", "T3", "T4", "I2", "I3", "I4", "M2", "M3", "M4", "R2", "R3",
    "R4", "P2", "P3", "P4",
];

/// The canonical hand's short labels: wrist, then thumb, index, middle, ring, pinky (4 each).
const SYNTH_21_SHORT: [&str; 21] = [
    "W", "T1", "T2", "T3", "T4", "I1", "I2", "I3", "I4", "M1", "M2", "M3", "M4", "R1", "R2", "R3", "R4",
    "P1", "P2", "P3", "P4",
];

/// The paper's 11 NYU joints (section "Comparison with state of the art": "11 joints most
/// similar to [Tompson] out of our 20"), as indices into [`Dataset::Nyu`]'s 14. Our reading:
/// the finger joints (tips, PIPs, thumb IP and MCP); the two wrist-side points and the palm
/// point of NYU have no counterpart in a 20/21-joint wrist + fingers hand model.
pub const NYU_PAPER_11: [usize; 11] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10];

impl Dataset {
    /// All known datasets.
    pub const ALL: [Dataset; 5] =
        [Dataset::Nyu, Dataset::Icvl, Dataset::Msra, Dataset::Hands2017, Dataset::Synth];

    /// The lower-case name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Dataset::Nyu => "nyu",
            Dataset::Icvl => "icvl",
            Dataset::Msra => "msra",
            Dataset::Hands2017 => "hands2017",
            Dataset::Synth => "synth",
        }
    }

    /// The camera the field's evaluation scripts use to turn uvd result files into mm.
    pub fn eval_camera(self) -> CameraIntrinsics {
        match self {
            Dataset::Nyu => CameraIntrinsics::NYU_EVAL,
            Dataset::Icvl => CameraIntrinsics::ICVL,
            Dataset::Msra => CameraIntrinsics::MSRA,
            Dataset::Hands2017 => CameraIntrinsics::HANDS2017,
            Dataset::Synth => CameraIntrinsics::NYU,
        }
    }

    /// The dataset's own camera, for reading and cropping its frames, in the convention of its
    /// xyz labels: NYU and MSRA label y up (negative `fy`), ICVL labels uvd only (y down),
    /// HANDS2017 labels xyz with y down.
    pub fn camera(self) -> CameraIntrinsics {
        match self {
            Dataset::Nyu | Dataset::Synth => CameraIntrinsics::NYU,
            Dataset::Icvl => CameraIntrinsics::ICVL,
            Dataset::Msra => CameraIntrinsics { fy: -CameraIntrinsics::MSRA.fy, ..CameraIntrinsics::MSRA },
            Dataset::Hands2017 => CameraIntrinsics::HANDS2017,
        }
    }

    /// Image size (width, height) of the dataset's frames.
    pub fn image_size(self) -> (usize, usize) {
        match self {
            Dataset::Nyu | Dataset::Synth | Dataset::Hands2017 => (640, 480),
            Dataset::Icvl | Dataset::Msra => (320, 240),
        }
    }

    /// The cube (mm) the field usually crops this dataset with (DeepPrior++ and successors).
    pub fn default_cube_mm(self) -> f64 {
        match self {
            Dataset::Nyu | Dataset::Synth | Dataset::Hands2017 => 300.0,
            Dataset::Icvl | Dataset::Msra => 200.0,
        }
    }

    /// The joint layout of the dataset's label files (what a run trains on by default):
    /// NYU's 36, ICVL's 16, MSRA's 21, HANDS2017's 21, the canonical 21.
    pub fn label_layout(self) -> JointLayout {
        match self {
            Dataset::Nyu => JointLayout::Nyu36,
            Dataset::Icvl => JointLayout::Icvl16,
            Dataset::Msra => JointLayout::Msra21,
            Dataset::Hands2017 => JointLayout::Hands21,
            Dataset::Synth => JointLayout::Canonical21,
        }
    }

    /// The joint layout of the dataset's result files (the evaluated joints).
    pub fn eval_layout(self) -> JointLayout {
        match self {
            Dataset::Nyu => JointLayout::Nyu14,
            Dataset::Icvl => JointLayout::Icvl16,
            Dataset::Msra => JointLayout::Msra21,
            Dataset::Hands2017 => JointLayout::Hands21,
            Dataset::Synth => JointLayout::Canonical21,
        }
    }

    /// The joints of the dataset's result files, in file order: the names and fingers of its
    /// evaluation layout ([`Dataset::eval_layout`]) with the field's short labels.
    pub fn eval_joints(self) -> Vec<EvalJoint> {
        let short: &[&'static str] = match self {
            Dataset::Nyu => &NYU_14_SHORT,
            Dataset::Icvl => &ICVL_16_SHORT,
            Dataset::Msra => &MSRA_21_SHORT,
            Dataset::Hands2017 => &HANDS_21_SHORT,
            Dataset::Synth => &SYNTH_21_SHORT,
        };
        let layout = self.eval_layout().hand();
        (0..layout.len())
            .map(|j| EvalJoint { name: layout.names[j], short: short[j], finger: layout.finger_of(j) })
            .collect()
    }
}

impl fmt::Display for Dataset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A dataset name that handtree does not know.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown dataset {0:?} (known: nyu, icvl, msra, hands2017, synth)")]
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
        assert_eq!("HANDS2017".parse::<Dataset>().unwrap(), Dataset::Hands2017);
    }

    #[test]
    fn joint_counts_match_the_field() {
        assert_eq!(Dataset::Nyu.eval_joints().len(), 14);
        assert_eq!(Dataset::Icvl.eval_joints().len(), 16);
        assert_eq!(Dataset::Msra.eval_joints().len(), 21);
        assert_eq!(Dataset::Hands2017.eval_joints()[1].name, "thumb_mcp");
        assert!(NYU_PAPER_11.iter().all(|&i| i < 14));
        let nyu = Dataset::Nyu.eval_joints();
        assert_eq!((nyu[0].name, nyu[0].finger), ("pinky_tip", Some(Finger::Pinky)));
        assert_eq!((nyu[13].name, nyu[13].finger), ("palm", None));
        assert_eq!(Dataset::Msra.eval_joints()[20].finger, Some(Finger::Thumb));
        let names: Vec<&str> = Dataset::Synth.eval_joints().iter().map(|j| j.name).collect();
        assert_eq!(names, crate::skeleton::Skeleton::names().to_vec());
        // Every short label names the joint's finger (W, C and Palm: none).
        for d in Dataset::ALL {
            for e in d.eval_joints() {
                let want = match e.short {
                    "Palm" | "W" | "W1" | "W2" | "C" => None,
                    s => Some(
                        ["T", "I", "M", "R", "P"].iter().position(|f| s.starts_with(f)).expect("a finger"),
                    ),
                };
                assert_eq!(e.finger.map(|f| f as usize), want, "{d}: {} {}", e.name, e.short);
            }
        }
    }
}
