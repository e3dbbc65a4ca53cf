//! The arithmetic the pose network trains in: fp32 everywhere, or bf16 compute on fp32 master
//! weights (what PyTorch's CPU autocast does, which tch cannot reach: tch's `autocast` is
//! CUDA-only). `auto` picks bf16 where the CPU multiplies bf16 in hardware (AVX512-BF16 or AMX),
//! detected at run time, and fp32 elsewhere.
//!
//! In bf16 the network casts its fp32 parameters to bf16 inside the forward pass (the casts are
//! differentiable, so gradients land in fp32 on the master weights), keeps conv activations in
//! channels_last on the CPU (oneDNN's fast layout for bf16), and hands fp32 outputs to the loss:
//! the loss terms, their custom surrogate gradient (L_app), the optimiser state and every
//! reduction stay fp32. Checkpoints hold the fp32 master weights only.

use serde::{Deserialize, Serialize};
use tch::Device;

/// A run's training precision as configured. One list: [`Precision::ALL`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// bf16 where the CPU has AVX512-BF16 or AMX, fp32 otherwise (and on CUDA, where bf16 is not
    /// yet measured). Resolved once when a run starts; the run folder records the result.
    Auto,
    /// fp32 compute. The default of configurations written before precision was a setting, so
    /// that old runs resume exactly as they were trained.
    #[default]
    Fp32,
    /// bf16 compute on fp32 master weights.
    Bf16,
}

impl Precision {
    /// Every precision.
    pub const ALL: [Precision; 3] = [Precision::Auto, Precision::Fp32, Precision::Bf16];

    /// The name on the command line, in config.toml and in bench.json.
    pub fn name(self) -> &'static str {
        match self {
            Precision::Auto => "auto",
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
        }
    }

    /// The concrete precision on `device` (`Fp32` or `Bf16`) and why, for the run's log.
    pub fn resolve(self, device: Device) -> (Precision, String) {
        match self {
            Precision::Fp32 | Precision::Bf16 => (self, "as configured".into()),
            Precision::Auto if device != Device::Cpu => {
                (Precision::Fp32, "auto: bf16 is not measured on CUDA yet".into())
            }
            Precision::Auto => {
                let f = CpuFeatures::detect();
                if f.bf16() {
                    (Precision::Bf16, format!("auto: this CPU has {}", f.describe()))
                } else {
                    (Precision::Fp32, "auto: this CPU has neither AVX512-BF16 nor AMX-BF16".into())
                }
            }
        }
    }

    /// Whether the network computes in bf16 (after [`Precision::resolve`]).
    pub fn is_bf16(self) -> bool {
        self == Precision::Bf16
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Precision {
    type Err = handtree_core::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        handtree_core::parse_named(s, &Precision::ALL, Precision::name, "precision")
    }
}

/// The memory layout of the pose network's convolutions on the CPU (weights and activations):
/// PyTorch's default NCHW or channels_last (NHWC strides), oneDNN's preferred layout. Speed
/// only: the values computed differ by rounding. One list: [`ConvLayout::ALL`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ConvLayout {
    /// The layout measured faster on the CPU: channels_last, in bf16 and in fp32 alike (fp32
    /// on an AVX2-only AMD EPYC, the cpu preset's step: 223-242 ms against 275-294 ms in
    /// NCHW; PyTorch's fp32 step on a Sapphire Rapids Xeon: 88 ms against 121; see
    /// docs/training.md). NCHW on CUDA.
    #[default]
    Auto,
    /// NCHW.
    Nchw,
    /// channels_last.
    ChannelsLast,
}

impl ConvLayout {
    /// Every layout.
    pub const ALL: [ConvLayout; 3] = [ConvLayout::Auto, ConvLayout::Nchw, ConvLayout::ChannelsLast];

    /// The name on the command line and in config.toml.
    pub fn name(self) -> &'static str {
        match self {
            ConvLayout::Auto => "auto",
            ConvLayout::Nchw => "nchw",
            ConvLayout::ChannelsLast => "channels_last",
        }
    }

    /// The concrete layout (`Nchw` or `ChannelsLast`) the network's convolutions run in on
    /// `device`, in either precision.
    pub fn resolve(self, device: Device) -> ConvLayout {
        match (self, device) {
            (_, d) if d != Device::Cpu => ConvLayout::Nchw,
            (ConvLayout::Nchw, _) => ConvLayout::Nchw,
            (ConvLayout::ChannelsLast | ConvLayout::Auto, _) => ConvLayout::ChannelsLast,
        }
    }
}

impl std::str::FromStr for ConvLayout {
    type Err = handtree_core::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        handtree_core::parse_named(s, &ConvLayout::ALL, ConvLayout::name, "conv layout")
    }
}

/// The CPU's vector and matrix hardware, read at run time: what decides the fast recipe
/// (bf16 where AVX512-BF16 or AMX is present, fp32 on AVX2-only hosts), named beside every
/// speed figure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CpuFeatures {
    /// AVX2 (256-bit vectors, FMA): oneDNN's baseline fast kernels.
    pub avx2: bool,
    /// AVX-512 foundation (512-bit vectors).
    pub avx512f: bool,
    /// AVX512-VNNI (int8 dot products in 512-bit vectors).
    pub avx512_vnni: bool,
    /// AVX-VNNI (int8 dot products in 256-bit vectors).
    pub avx_vnni: bool,
    /// AVX512-BF16 (bf16 dot products in vector registers).
    pub avx512_bf16: bool,
    /// AMX-BF16 (bf16 tile multiplies), which oneDNN uses for convolutions and matmuls.
    pub amx_bf16: bool,
    /// AMX-INT8 (int8 tile multiplies).
    pub amx_int8: bool,
}

impl CpuFeatures {
    /// Reads the features of this CPU (all false off x86-64).
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            // AMX detection is not stable in `is_x86_feature_detected!`; CPUID leaf 7, sub-leaf
            // 0, EDX bits 22 (AMX-BF16) and 25 (AMX-INT8). The OS must also enable the tile
            // state; oneDNN checks that itself and falls back to AVX512 when it may not.
            #[allow(unused_unsafe)]
            // SAFETY: CPUID is available on every x86-64 CPU.
            let leaf7 = unsafe { std::arch::x86_64::__cpuid_count(7, 0) };
            Self {
                avx2: std::arch::is_x86_feature_detected!("avx2"),
                avx512f: std::arch::is_x86_feature_detected!("avx512f"),
                avx512_vnni: std::arch::is_x86_feature_detected!("avx512vnni"),
                avx_vnni: std::arch::is_x86_feature_detected!("avxvnni"),
                avx512_bf16: std::arch::is_x86_feature_detected!("avx512bf16"),
                amx_bf16: leaf7.edx & (1 << 22) != 0,
                amx_int8: leaf7.edx & (1 << 25) != 0,
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            Self::default()
        }
    }

    /// Whether bf16 compute runs in hardware.
    pub fn bf16(self) -> bool {
        self.avx512_bf16 || self.amx_bf16
    }

    /// The features present, e.g. "AVX512-BF16, AMX-BF16, AMX-INT8".
    pub fn describe(self) -> String {
        let names =
            [(self.avx512_bf16, "AVX512-BF16"), (self.amx_bf16, "AMX-BF16"), (self.amx_int8, "AMX-INT8")];
        let present: Vec<&str> = names.iter().filter(|(on, _)| *on).map(|(_, n)| *n).collect();
        if present.is_empty() { "no bf16 or int8 hardware".into() } else { present.join(", ") }
    }

    /// Every feature present, in the order of [`CpuFeatures::ALL_NAMES`].
    pub fn names(self) -> Vec<&'static str> {
        let on = [
            self.avx2,
            self.avx512f,
            self.avx512_vnni,
            self.avx_vnni,
            self.avx512_bf16,
            self.amx_bf16,
            self.amx_int8,
        ];
        Self::ALL_NAMES.iter().zip(on).filter(|(_, on)| *on).map(|(n, _)| *n).collect()
    }

    /// The features [`CpuFeatures::names`] can report.
    pub const ALL_NAMES: [&'static str; 7] =
        ["AVX2", "AVX-512", "AVX512-VNNI", "AVX-VNNI", "AVX512-BF16", "AMX-BF16", "AMX-INT8"];
}

/// The CPU's model name as the OS reports it (`/proc/cpuinfo`), or "unknown CPU".
pub fn cpu_model_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_explicit_choices_resolve_to_themselves() {
        for p in Precision::ALL {
            assert_eq!(p.name().parse::<Precision>().unwrap(), p);
        }
        assert_eq!(Precision::Bf16.resolve(Device::Cpu).0, Precision::Bf16);
        assert_eq!(Precision::Fp32.resolve(Device::Cpu).0, Precision::Fp32);
        assert_eq!(Precision::Auto.resolve(Device::Cuda(0)).0, Precision::Fp32);
        let (p, why) = Precision::Auto.resolve(Device::Cpu);
        assert_eq!(p.is_bf16(), CpuFeatures::detect().bf16(), "{why}");
        assert!("bf32".parse::<Precision>().unwrap_err().to_string().contains("auto, fp32, bf16"));
    }
}
