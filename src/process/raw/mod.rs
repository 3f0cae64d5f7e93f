//! The sensor's packed sample formats: 11-bit and 10-bit MSB-first bit streams (depth and IR),
//! unpacked to one `u16` per pixel, and packed back (for the emulator and exporters).
//!
//! Bit order (protocol sheet §4.1): 8 pixels per 11 bytes, pixel 0 in the top bits of byte 0;
//! 10-bit streams pack 4 pixels per 5 bytes the same way.

#[cfg(target_arch = "x86_64")]
mod avx2;

use thiserror::Error;

use crate::process::kernel::Kernel;

/// Largest 11-bit value; the sensor uses it for "no measurement".
pub const DEPTH_NO_DATA: u16 = 2047;

#[derive(Debug, Error, PartialEq, Eq)]
pub enum RawFormatError {
    #[error("packed buffer has {got} bytes, {pixels} pixels need {expected}")]
    PackedLength {
        pixels: usize,
        expected: usize,
        got: usize,
    },
    #[error("{pixels} pixels cannot be packed in whole {group}-pixel groups")]
    PixelCount { pixels: usize, group: usize },
    #[error("pixel {index} holds {value}, more than {bits} bits")]
    ValueTooLarge { index: usize, value: u16, bits: u32 },
    #[error("unpacked buffer has {got} bytes, expected {expected} (2 bytes per pixel)")]
    UnpackedLength { expected: usize, got: usize },
    #[error("float buffer has {got} bytes, expected {expected} (4 bytes per pixel)")]
    FloatLength { expected: usize, got: usize },
}

fn check_lengths(
    packed_len: usize,
    pixels: usize,
    group_pixels: usize,
    group_bytes: usize,
) -> Result<(), RawFormatError> {
    if !pixels.is_multiple_of(group_pixels) {
        return Err(RawFormatError::PixelCount {
            pixels,
            group: group_pixels,
        });
    }
    let expected = pixels / group_pixels * group_bytes;
    if packed_len != expected {
        return Err(RawFormatError::PackedLength {
            pixels,
            expected,
            got: packed_len,
        });
    }
    Ok(())
}

/// Unpacks an 11-bit stream into `out` (one value per pixel, `out.len()` pixels).
pub fn unpack_11bit(packed: &[u8], out: &mut [u16]) -> Result<(), RawFormatError> {
    unpack_11bit_map(packed, out, |raw| raw)
}

/// Unpacks an 11-bit stream and stores `convert(raw)` per pixel, so a lookup (raw → metres)
/// happens in the same pass without an intermediate frame.
#[inline]
pub fn unpack_11bit_map<T>(
    packed: &[u8],
    out: &mut [T],
    convert: impl Fn(u16) -> T,
) -> Result<(), RawFormatError> {
    check_lengths(packed.len(), out.len(), 8, 11)?;
    for (b, p) in packed.chunks_exact(11).zip(out.chunks_exact_mut(8)) {
        let b: &[u8; 11] = b.try_into().expect("chunks of 11");
        let b = b.map(u16::from);
        p[0] = convert(b[0] << 3 | b[1] >> 5);
        p[1] = convert((b[1] & 0x1F) << 6 | b[2] >> 2);
        p[2] = convert((b[2] & 0x03) << 9 | b[3] << 1 | b[4] >> 7);
        p[3] = convert((b[4] & 0x7F) << 4 | b[5] >> 4);
        p[4] = convert((b[5] & 0x0F) << 7 | b[6] >> 1);
        p[5] = convert((b[6] & 0x01) << 10 | b[7] << 2 | b[8] >> 6);
        p[6] = convert((b[8] & 0x3F) << 5 | b[9] >> 3);
        p[7] = convert((b[9] & 0x07) << 8 | b[10]);
    }
    Ok(())
}

/// Unpacks an 11-bit stream and looks every value up in `table` (raw → metres) with
/// `kernel`'s loops (every kernel gives the same values); a kernel the CPU cannot run falls
/// back to the portable one.
pub fn unpack_11bit_lookup_with(
    kernel: Kernel,
    packed: &[u8],
    table: &[f32; 2048],
    out: &mut [f32],
) -> Result<(), RawFormatError> {
    check_lengths(packed.len(), out.len(), 8, 11)?;
    #[cfg(target_arch = "x86_64")]
    if kernel.has_avx2() {
        // SAFETY: `has_avx2` checked that the CPU has AVX2; lengths were checked.
        unsafe { avx2::unpack_11bit_lookup(packed, table, out) };
        return Ok(());
    }
    unpack_11bit_map(packed, out, |raw| table[usize::from(raw)])
}

/// Packs 11-bit values into the sensor's bit stream; values above 2047 are refused.
pub fn pack_11bit(values: &[u16], out: &mut [u8]) -> Result<(), RawFormatError> {
    check_lengths(out.len(), values.len(), 8, 11)?;
    check_range(values, 11)?;
    for (p, b) in values.chunks_exact(8).zip(out.chunks_exact_mut(11)) {
        b[0] = (p[0] >> 3) as u8;
        b[1] = ((p[0] & 0x07) << 5 | p[1] >> 6) as u8;
        b[2] = ((p[1] & 0x3F) << 2 | p[2] >> 9) as u8;
        b[3] = (p[2] >> 1) as u8;
        b[4] = ((p[2] & 0x01) << 7 | p[3] >> 4) as u8;
        b[5] = ((p[3] & 0x0F) << 4 | p[4] >> 7) as u8;
        b[6] = ((p[4] & 0x7F) << 1 | p[5] >> 10) as u8;
        b[7] = (p[5] >> 2) as u8;
        b[8] = ((p[5] & 0x03) << 6 | p[6] >> 5) as u8;
        b[9] = ((p[6] & 0x1F) << 3 | p[7] >> 8) as u8;
        b[10] = p[7] as u8;
    }
    Ok(())
}

/// Unpacks a 10-bit stream (depth format 2, or IR) into `out`.
pub fn unpack_10bit(packed: &[u8], out: &mut [u16]) -> Result<(), RawFormatError> {
    check_lengths(packed.len(), out.len(), 4, 5)?;
    for (b, p) in packed.chunks_exact(5).zip(out.chunks_exact_mut(4)) {
        let b: &[u8; 5] = b.try_into().expect("chunks of 5");
        let b = b.map(u16::from);
        p[0] = b[0] << 2 | b[1] >> 6;
        p[1] = (b[1] & 0x3F) << 4 | b[2] >> 4;
        p[2] = (b[2] & 0x0F) << 6 | b[3] >> 2;
        p[3] = (b[3] & 0x03) << 8 | b[4];
    }
    Ok(())
}

/// Packs 10-bit values; values above 1023 are refused.
pub fn pack_10bit(values: &[u16], out: &mut [u8]) -> Result<(), RawFormatError> {
    check_lengths(out.len(), values.len(), 4, 5)?;
    check_range(values, 10)?;
    for (p, b) in values.chunks_exact(4).zip(out.chunks_exact_mut(5)) {
        b[0] = (p[0] >> 2) as u8;
        b[1] = ((p[0] & 0x03) << 6 | p[1] >> 4) as u8;
        b[2] = ((p[1] & 0x0F) << 4 | p[2] >> 6) as u8;
        b[3] = ((p[2] & 0x3F) << 2 | p[3] >> 8) as u8;
        b[4] = p[3] as u8;
    }
    Ok(())
}

fn check_range(values: &[u16], bits: u32) -> Result<(), RawFormatError> {
    let max = (1u16 << bits) - 1;
    match values.iter().position(|&v| v > max) {
        Some(index) => Err(RawFormatError::ValueTooLarge {
            index,
            value: values[index],
            bits,
        }),
        None => Ok(()),
    }
}

/// Reads libfreenect's unpacked 11-bit layout (little-endian u16 per pixel).
pub fn read_unpacked_le(bytes: &[u8], out: &mut [u16]) -> Result<(), RawFormatError> {
    if bytes.len() != out.len() * 2 {
        return Err(RawFormatError::UnpackedLength {
            expected: out.len() * 2,
            got: bytes.len(),
        });
    }
    for (b, v) in bytes.chunks_exact(2).zip(out.iter_mut()) {
        *v = u16::from_le_bytes([b[0], b[1]]);
    }
    Ok(())
}

/// Little-endian f32 samples into `out` (metric depth payloads).
pub fn read_f32_le(bytes: &[u8], out: &mut [f32]) -> Result<(), RawFormatError> {
    if bytes.len() != out.len() * 4 {
        return Err(RawFormatError::FloatLength {
            expected: out.len() * 4,
            got: bytes.len(),
        });
    }
    for (b, v) in bytes.chunks_exact(4).zip(out.iter_mut()) {
        *v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    }
    Ok(())
}

/// 10-bit IR samples to 8-bit by keeping the top 8 bits (libfreenect's `FREENECT_VIDEO_IR_8BIT`).
pub fn ir10_to_mono8(ir10: &[u16], out: &mut [u8]) {
    for (v, o) in ir10.iter().zip(out.iter_mut()) {
        *o = (v >> 2).min(255) as u8;
    }
}

/// 10-bit IR samples scaled to the full 16-bit range (`mono16` images that viewers display well).
pub fn ir10_to_mono16(ir10: &[u16], out: &mut [u16]) {
    for (v, o) in ir10.iter().zip(out.iter_mut()) {
        let v = (*v).min(1023);
        *o = v << 6 | v >> 4;
    }
}

/// UYVY 4:2:2 (U0 Y0 V0 Y1 per pixel pair) to RGB with BT.601 limited-range coefficients,
/// as libfreenect converts it.
pub fn uyvy_to_rgb(uyvy: &[u8], out: &mut [u8]) {
    for (quad, px) in uyvy.chunks_exact(4).zip(out.chunks_exact_mut(6)) {
        let u = f32::from(quad[0]) - 128.0;
        let v = f32::from(quad[2]) - 128.0;
        for (k, y) in [quad[1], quad[3]].into_iter().enumerate() {
            let y = 1.164 * (f32::from(y) - 16.0);
            let rgb = [y + 1.596 * v, y - 0.813 * v - 0.391 * u, y + 2.018 * u];
            for (c, value) in rgb.into_iter().enumerate() {
                px[k * 3 + c] = (value + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_bit_pattern_unpacks_msb_first() {
        // Pixel 0 = 0b111_1111_1111 (all ones), the rest zero: the first 11 bits are set.
        let packed = [0xFF, 0xE0, 0, 0, 0, 0, 0, 0, 0, 0, 0];
        let mut out = [0u16; 8];
        unpack_11bit(&packed, &mut out).unwrap();
        assert_eq!(out, [2047, 0, 0, 0, 0, 0, 0, 0]);
        // Pixel 7 is the low 11 bits of the group.
        let packed = [0, 0, 0, 0, 0, 0, 0, 0, 0, 0x01, 0x23];
        unpack_11bit(&packed, &mut out).unwrap();
        assert_eq!(out[7], 0x123);
    }

    #[test]
    fn wrong_length_is_an_error_naming_both_sizes() {
        let mut out = [0u16; 16];
        let err = unpack_11bit(&[0; 21], &mut out).unwrap_err();
        assert_eq!(
            err,
            RawFormatError::PackedLength {
                pixels: 16,
                expected: 22,
                got: 21
            }
        );
    }

    #[test]
    fn packing_refuses_values_wider_than_the_format() {
        let values = [0, 2048, 0, 0, 0, 0, 0, 0];
        let err = pack_11bit(&values, &mut [0; 11]).unwrap_err();
        assert_eq!(
            err,
            RawFormatError::ValueTooLarge {
                index: 1,
                value: 2048,
                bits: 11
            }
        );
    }

    #[test]
    fn uyvy_grey_stays_grey_and_limits_map_to_black_and_white() {
        let mut rgb = [0u8; 6];
        uyvy_to_rgb(&[128, 16, 128, 235], &mut rgb);
        assert_eq!(rgb, [0, 0, 0, 255, 255, 255]);
    }

    #[test]
    fn ir_to_mono_keeps_the_top_bits() {
        let mut m8 = [0u8; 3];
        ir10_to_mono8(&[0, 512, 1023], &mut m8);
        assert_eq!(m8, [0, 128, 255]);
        let mut m16 = [0u16; 2];
        ir10_to_mono16(&[0, 1023], &mut m16);
        assert_eq!(m16, [0, 65535]);
    }
}
