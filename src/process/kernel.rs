//! Which implementation of the per-pixel loops runs: the portable Rust code, or the AVX2 or
//! AVX-512 versions of the hottest ones, chosen at run time from what the CPU reports.
//!
//! The vector code performs the same IEEE operations in the same order as the portable code
//! (no fused multiply-add, exact division), so both give the same bytes: a recording digested
//! on one machine digests the same on another. Tests check that equality frame by frame.

/// An implementation of the per-pixel loops: `Portable` is plain Rust, vectorised by the
/// compiler for the build's baseline target; `Avx2` hand-written AVX2; `Avx512` hand-written
/// AVX-512 (F and BW) where it pays (the fused registration pass) and AVX2 for the other loops
/// (every AVX-512 CPU has AVX2). The vector ones are x86-64 only. (`bench --kernel`'s help
/// says what they are, so the variants carry no doc comments of their own for clap to list.)
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Kernel {
    Portable,
    Avx2,
    Avx512,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub fn detect() -> Kernel {
        [Kernel::Avx512, Kernel::Avx2]
            .into_iter()
            .find(|k| k.is_available())
            .unwrap_or(Kernel::Portable)
    }

    /// Whether the AVX2 loops may run (AVX2 itself, or AVX-512, which implies it).
    pub fn has_avx2(self) -> bool {
        matches!(self, Kernel::Avx2 | Kernel::Avx512) && self.is_available()
    }

    /// Whether this CPU can run the kernel.
    pub fn is_available(self) -> bool {
        match self {
            Kernel::Portable => true,
            Kernel::Avx2 => avx2_available(),
            Kernel::Avx512 => avx512_available(),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Kernel::Portable => "portable",
            Kernel::Avx2 => "avx2",
            Kernel::Avx512 => "avx512",
        }
    }
}

#[cfg(target_arch = "x86_64")]
fn avx2_available() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

#[cfg(target_arch = "x86_64")]
fn avx512_available() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bw")
        && avx2_available()
}

#[cfg(not(target_arch = "x86_64"))]
fn avx2_available() -> bool {
    false
}

#[cfg(not(target_arch = "x86_64"))]
fn avx512_available() -> bool {
    false
}
