//! Which implementation of the per-pixel loops runs: the portable Rust code, or the AVX2
//! versions of the hottest ones, chosen at run time from what the CPU reports.
//!
//! The AVX2 code performs the same IEEE operations in the same order as the portable code
//! (no fused multiply-add, exact division), so both give the same bytes: a recording digested
//! on one machine digests the same on another. Tests check that equality frame by frame.

/// An implementation of the per-pixel loops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// Plain Rust, vectorised by the compiler for the build's baseline target.
    Portable,
    /// Hand-written AVX2 (x86-64 only).
    Avx2,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub fn detect() -> Kernel {
        if Kernel::Avx2.is_available() {
            Kernel::Avx2
        } else {
            Kernel::Portable
        }
    }

    /// Whether this CPU can run the kernel.
    pub fn is_available(self) -> bool {
        match self {
            Kernel::Portable => true,
            Kernel::Avx2 => avx2_available(),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Kernel::Portable => "portable",
            Kernel::Avx2 => "avx2",
        }
    }
}

#[cfg(target_arch = "x86_64")]
fn avx2_available() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

#[cfg(not(target_arch = "x86_64"))]
fn avx2_available() -> bool {
    false
}
