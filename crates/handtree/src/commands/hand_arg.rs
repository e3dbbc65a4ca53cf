//! `--hand`: which hand the frames show, for every verb that predicts on a user's frames
//! (`predict`, `test`, `live`).

use clap::Args;
use handtree_core::Hand;

/// The hand in the frames.
#[derive(Args, Debug, Clone, Copy)]
pub struct HandArg {
    /// The hand in the frames: `right` (the datasets' hands, the ones the networks learn) or
    /// `left` (predicted as the right hand of the frame mirrored left to right, its joints
    /// mirrored back).
    #[arg(long, default_value = "right")]
    pub hand: Hand,
}
