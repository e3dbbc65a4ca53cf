//! One module per CLI verb.

pub mod crop;
pub mod eval;
pub mod synth;
