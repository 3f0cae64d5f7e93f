//! 11-bit unpacking fused with the raw → metres lookup, eight pixels (one 11-byte group) at a
//! time with AVX2: each pixel's bytes are shuffled into a 32-bit lane most significant byte
//! first, shifted by a per-lane amount, masked, and looked up with a gather.

use std::arch::x86_64::*;

/// Bytes per group of eight pixels.
const GROUP: usize = 11;

/// For pixel i of a group: the first byte holding its bits (⌊11i/8⌋) ...
const FIRST_BYTE: [u8; 8] = [0, 1, 2, 4, 5, 6, 8, 9];
/// ... and how far its 11 bits sit from the bottom of the four bytes from there.
const SHIFT: [i32; 8] = [21, 18, 15, 20, 17, 14, 19, 16];

/// `pshufb` mask putting bytes first..first+3 of each pixel into its lane, big-endian.
const fn lane_bytes() -> [u8; 32] {
    let mut mask = [0u8; 32];
    let mut pixel = 0;
    while pixel < 8 {
        // Both 128-bit halves of the register hold the group's first 16 bytes (pshufb
        // indexes within a half): pixels 0..4 are built in the lower, 4..8 in the upper.
        let mut k = 0;
        while k < 4 {
            mask[4 * pixel + k] = FIRST_BYTE[pixel] + 3 - k as u8;
            k += 1;
        }
        pixel += 1;
    }
    mask
}

const LANE_BYTES: [u8; 32] = lane_bytes();

/// # Safety
/// The CPU must support AVX2; `packed.len() / 11 * 8 == out.len()` (checked by the caller).
#[target_feature(enable = "avx2")]
pub(super) unsafe fn unpack_11bit_lookup(packed: &[u8], table: &[f32; 2048], out: &mut [f32]) {
    let groups = out.len() / 8;
    assert_eq!(packed.len(), groups * GROUP);
    // SAFETY: reading constant arrays of 32 bytes and 8 lanes.
    let (mask, shift) = unsafe {
        (
            _mm256_loadu_si256(LANE_BYTES.as_ptr().cast()),
            _mm256_loadu_si256(SHIFT.as_ptr().cast()),
        )
    };
    let eleven_bits = _mm256_set1_epi32(0x7FF);
    // A group reads 16 bytes from its start, 5 past its end: the last group or two go the
    // scalar way.
    let vector_groups = match packed.len().checked_sub(16) {
        Some(spare) => (spare / GROUP + 1).min(groups),
        None => 0,
    };
    for g in 0..vector_groups {
        // SAFETY: 11g + 16 ≤ packed.len() for g < vector_groups; the raw value is masked to
        // 11 bits, so the gather reads inside the 2048-entry table; out holds 8 values at 8g.
        unsafe {
            let bytes =
                _mm256_broadcastsi128_si256(_mm_loadu_si128(packed.as_ptr().add(g * GROUP).cast()));
            let lanes = _mm256_shuffle_epi8(bytes, mask);
            let raw = _mm256_and_si256(_mm256_srlv_epi32(lanes, shift), eleven_bits);
            let metres = _mm256_i32gather_ps::<4>(table.as_ptr(), raw);
            _mm256_storeu_ps(out.as_mut_ptr().add(8 * g), metres);
        }
    }
    let rest = vector_groups * GROUP;
    super::unpack_11bit_map(&packed[rest..], &mut out[vector_groups * 8..], |raw| {
        table[usize::from(raw)]
    })
    .expect("whole groups remain");
}
