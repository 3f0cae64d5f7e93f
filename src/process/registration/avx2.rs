//! The fused registration pass (projection, z-buffer, bilinear colour, cloud) eight depth
//! pixels at a time with AVX2. Every float operation mirrors `Registration::project` and the
//! portable loop in the same order; the colour blend regroups `blend_2x2`'s integer sum
//! (weights across, then down) to suit byte multiply-adds, which gives the same integers. The
//! output is bit-identical to the portable path.

use std::arch::x86_64::*;

use super::lens::{project_lanes, FloatOps, LensConstants};
use super::Registration;
use crate::frame::pointcloud::PointXyzRgba;

/// Lanes per vector.
const LANES: usize = 8;

impl Registration {
    /// Runs the fused pass over a whole frame; see `register_and_build_cloud`.
    ///
    /// # Safety
    /// The CPU must support AVX2. `rgb`, when given, must hold the whole RGB image
    /// (`rgb_width · rgb_height · 3` bytes): colour taps are gathered without bounds checks.
    /// The depth width must be a multiple of 8 and `metric`, `registered` and `points` must
    /// cover the depth (or RGB) image.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn register_frame_avx2(
        &self,
        metric: &[f32],
        rgb: Option<&[u8]>,
        registered: &mut [f32],
        points: &mut [PointXyzRgba],
        proj: &mut super::RowProjection,
    ) {
        let w = self.depth_width;
        debug_assert!(w.is_multiple_of(LANES));
        let pixels = self.depth_pixels();
        assert!(metric.len() >= pixels && points.len() >= pixels);
        assert!(registered.len() >= self.rgb_width * self.rgb_height);
        // Row offsets come from 16-bit multiplies, byte offsets live in 32-bit lanes.
        assert!(
            self.rgb_width < 1 << 15 && self.rgb_width * self.rgb_height * 3 < i32::MAX as usize
        );
        assert!(self.ray_x.len() >= pixels && self.ray_y.len() >= pixels);
        assert!(proj.nearest.len() >= pixels && proj.z.len() >= pixels);
        assert!(proj.sample.len() >= w && proj.weights.len() >= w);
        if let Some(rgb) = rgb {
            assert!(rgb.len() >= self.rgb_width * self.rgb_height * 3);
        }
        let c = Constants::new(self);
        // Each row in three short loops, as in the AVX-512 pass: projection into the row
        // scratch, colour and cloud records, z-buffer.
        for row in 0..self.depth_height {
            let start = row * w;
            for column in (0..w).step_by(LANES) {
                let k = start + column;
                // SAFETY: k + 8 ≤ pixels, and every slice was checked to hold `pixels`
                // values; column + 8 ≤ w, the row scratch's length.
                unsafe {
                    let z = _mm256_loadu_ps(metric.as_ptr().add(k));
                    let x = _mm256_loadu_ps(self.ray_x.as_ptr().add(k));
                    let y = _mm256_loadu_ps(self.ray_y.as_ptr().add(k));
                    let hit = project(&c, x, y, z);
                    let valid = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_GT_OQ>(z, c.zero));
                    let target = _mm256_blendv_epi8(c.minus_one, hit.nearest, valid);
                    let wanted = _mm256_and_si256(hit.inside, valid);
                    let sample = _mm256_blendv_epi8(c.minus_one, hit.sample, wanted);
                    let weights = bilinear_weights(hit.fx, hit.fy);
                    let at = |v: &mut Vec<i32>| v.as_mut_ptr().add(column).cast::<__m256i>();
                    _mm256_storeu_si256(proj.nearest.as_mut_ptr().add(k).cast(), target);
                    _mm256_storeu_si256(at(&mut proj.sample), sample);
                    _mm256_storeu_si256(proj.weights.as_mut_ptr().add(column).cast(), weights);
                    _mm256_storeu_ps(proj.z.as_mut_ptr().add(k), hit.z);
                }
            }
            for column in (0..w).step_by(LANES) {
                let k = start + column;
                // SAFETY: as above; the colour taps stay inside the RGB image (see
                // `sample_colour`), which is whole.
                unsafe {
                    let colour = match rgb {
                        Some(rgb) => {
                            let sample =
                                _mm256_loadu_si256(proj.sample.as_ptr().add(column).cast());
                            let weights =
                                _mm256_loadu_si256(proj.weights.as_ptr().add(column).cast());
                            sample_colour(&c, rgb, sample, weights)
                        }
                        None => c.zero_i,
                    };
                    let z = _mm256_loadu_ps(metric.as_ptr().add(k));
                    let x = _mm256_loadu_ps(self.ray_x.as_ptr().add(k));
                    let y = _mm256_loadu_ps(self.ray_y.as_ptr().add(k));
                    let valid = _mm256_cmp_ps::<_CMP_GT_OQ>(z, c.zero);
                    let px = _mm256_blendv_ps(c.nan, _mm256_mul_ps(x, z), valid);
                    let py = _mm256_blendv_ps(c.nan, _mm256_mul_ps(y, z), valid);
                    let pz = _mm256_blendv_ps(c.nan, z, valid);
                    store_points(points.as_mut_ptr().add(k), px, py, pz, colour);
                }
            }
            proj.register_row(start, w, registered);
        }
    }
}

/// Calibration values and constants splatted into vectors once per frame.
struct Constants {
    lens: LensConstants<__m256>,
    zero: __m256,
    nan: __m256,
    zero_i: __m256i,
    minus_one: __m256i,
    rgb_width: __m256i,
    rgb_height: __m256i,
    /// Bytes per RGB row.
    stride: i32,
    /// Byte shuffles of a gathered tap pair into (left, right) pairs per channel, for the
    /// top row and for the bottom row's read that starts two bytes early.
    top_taps: __m256i,
    bottom_taps: __m256i,
}

impl Constants {
    #[target_feature(enable = "avx2")]
    fn new(reg: &Registration) -> Constants {
        let s = |v: f32| _mm256_set1_ps(v);
        Constants {
            lens: LensConstants::new(reg, s),
            zero: s(0.0),
            nan: s(f32::NAN),
            zero_i: _mm256_setzero_si256(),
            minus_one: _mm256_set1_epi32(-1),
            rgb_width: _mm256_set1_epi32(reg.rgb_width as i32),
            rgb_height: _mm256_set1_epi32(reg.rgb_height as i32),
            stride: (reg.rgb_width * 3) as i32,
            top_taps: tap_shuffle(0),
            bottom_taps: tap_shuffle(2),
        }
    }
}

/// The byte shuffle that takes, in each 64-bit lane, left and right taps of red, green and
/// blue from a pixel pair starting `skip` bytes in (zero in the last two bytes).
#[target_feature(enable = "avx2")]
fn tap_shuffle(skip: i8) -> __m256i {
    let lane = |first: i8| {
        let at = |k: i8| first + skip + k;
        [at(0), at(3), at(1), at(4), at(2), at(5), -1, -1]
    };
    let bytes: [i8; 16] = std::array::from_fn(|i| lane(8 * (i / 8) as i8)[i % 8]);
    // SAFETY: `bytes` is sixteen readable bytes.
    let within_lane = unsafe { _mm_loadu_si128(bytes.as_ptr().cast()) };
    _mm256_broadcastsi128_si256(within_lane)
}

/// Eight depth pixels projected into the RGB camera (the vector form of `project_row`).
struct Hit {
    /// RGB pixel index (nearest centre), −1 if none.
    nearest: __m256i,
    /// Byte offset of the top-left pixel of the 2×2 colour block.
    sample: __m256i,
    /// All ones where the 2×2 block lies inside the RGB image.
    inside: __m256i,
    /// Bilinear weights in sixteenths.
    fx: __m256i,
    fy: __m256i,
    /// Depth along the RGB camera's axis.
    z: __m256,
}

#[inline]
#[target_feature(enable = "avx2")]
fn project(c: &Constants, x: __m256, y: __m256, z: __m256) -> Hit {
    let ops = FloatOps {
        add: |a, b| _mm256_add_ps(a, b),
        mul: |a, b| _mm256_mul_ps(a, b),
        div: |a, b| _mm256_div_ps(a, b),
    };
    let (qz, u, v) = project_lanes(&c.lens, &ops, x, y, z);
    // The intrinsics carry the 1/256-pixel scale (exact: a power of two), and the conversion
    // rounds half to even as the portable code does; lanes too far off or NaN become
    // i32::MIN, which the tests below put outside the image.
    let u256 = _mm256_cvtps_epi32(u);
    let v256 = _mm256_cvtps_epi32(v);

    let in_front = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_GT_OQ>(qz, c.zero));
    let (and, gt) = (_mm256_and_si256, _mm256_cmpgt_epi32);
    let within = |px: __m256i, py: __m256i, margin: i32| {
        let w = _mm256_sub_epi32(c.rgb_width, _mm256_set1_epi32(margin));
        let h = _mm256_sub_epi32(c.rgb_height, _mm256_set1_epi32(margin));
        and(
            and(gt(px, c.minus_one), gt(py, c.minus_one)),
            and(gt(w, px), gt(h, py)),
        )
    };
    // Row times width in one 16-bit multiply-add: exact for rows inside the image (the only
    // lanes whose index is used); the width sits in the low half of each lane.
    let row_start = |row: __m256i| _mm256_madd_epi16(row, c.rgb_width);
    let half = _mm256_set1_epi32(128);
    // Wrapping add: a lane near i32::MAX wraps negative, still outside.
    let nu = _mm256_srai_epi32::<8>(_mm256_add_epi32(u256, half));
    let nv = _mm256_srai_epi32::<8>(_mm256_add_epi32(v256, half));
    let on_image = and(in_front, within(nu, nv, 0));
    let index = _mm256_add_epi32(row_start(nv), nu);
    let nearest = _mm256_blendv_epi8(c.minus_one, index, on_image);

    let x0 = _mm256_srai_epi32::<8>(u256);
    let y0 = _mm256_srai_epi32::<8>(v256);
    // The last column and row have no right/lower neighbour to blend with.
    let inside = and(in_front, within(x0, y0, 1));
    let block = _mm256_add_epi32(row_start(y0), x0);
    let sample = _mm256_add_epi32(_mm256_add_epi32(block, block), block);
    let fifteen = _mm256_set1_epi32(15);
    Hit {
        nearest,
        sample,
        inside,
        fx: and(_mm256_srai_epi32::<4>(u256), fifteen),
        fy: and(_mm256_srai_epi32::<4>(v256), fifteen),
        z: qz,
    }
}

/// Per pixel, the bytes (16 − fx, fx) in the low word and 16 − fy in the high word: the
/// colour blend's weights across and down.
#[inline]
#[target_feature(enable = "avx2")]
fn bilinear_weights(fx: __m256i, fy: __m256i) -> __m256i {
    let sixteen = _mm256_set1_epi32(16);
    let across = _mm256_add_epi32(_mm256_sub_epi32(_mm256_slli_epi32::<8>(fx), fx), sixteen);
    _mm256_or_si256(
        across,
        _mm256_slli_epi32::<16>(_mm256_sub_epi32(sixteen, fy)),
    )
}

/// Bilinear colour of eight pixels, RGBA with alpha 255, zero in lanes without colour.
///
/// As in the AVX-512 pass: each pixel's top pair of taps is one eight-byte gather (the pixel
/// and its right neighbour, with two bytes of the next pixel that a following row guarantees
/// exist), the bottom pair starts two bytes early (a preceding row exists), so the image's
/// last block ends its read at the image's last byte; a byte shuffle pairs each channel's
/// left and right taps, a byte multiply-add weighs them across and a 16-bit multiply down:
/// `((L·gx + R·fx)·gy + (L'·gx + R'·fx)·fy + 128) >> 8`, `blend_2x2`'s integer.
///
/// `sample` is each pixel's block offset, −1 where it has no colour; `weights` are
/// `bilinear_weights`.
///
/// # Safety
/// `rgb` holds the whole RGB image and every non-negative `sample` is the offset of a 2×2
/// block inside it.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn sample_colour(c: &Constants, rgb: &[u8], sample: __m256i, weights: __m256i) -> __m256i {
    let want = _mm256_cmpgt_epi32(sample, c.minus_one);
    let top_row = rgb.as_ptr().cast::<i64>();
    let bottom_row = rgb
        .as_ptr()
        .wrapping_add(c.stride as usize - 2)
        .cast::<i64>();
    let halves = [
        _mm256_castsi256_si128(sample),
        _mm256_extracti128_si256::<1>(sample),
    ];
    let masks = [
        _mm256_cvtepi32_epi64(_mm256_castsi256_si128(want)),
        _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(want)),
    ];
    let pixel_weights = [
        _mm256_cvtepu32_epi64(_mm256_castsi256_si128(weights)),
        _mm256_cvtepu32_epi64(_mm256_extracti128_si256::<1>(weights)),
    ];
    // Within each 64-bit lane: the low word four times, the next word four times.
    let spread_across = _mm256_setr_epi8(
        0, 1, 0, 1, 0, 1, 0, 1, 8, 9, 8, 9, 8, 9, 8, 9, 0, 1, 0, 1, 0, 1, 0, 1, 8, 9, 8, 9, 8, 9,
        8, 9,
    );
    let spread_down = _mm256_setr_epi8(
        2, 3, 2, 3, 2, 3, 2, 3, 10, 11, 10, 11, 10, 11, 10, 11, 2, 3, 2, 3, 2, 3, 2, 3, 10, 11, 10,
        11, 10, 11, 10, 11,
    );
    let sixteen_words = _mm256_set1_epi16(16);
    let rounding = _mm256_set1_epi16(128);
    let blend_half = |half: usize, top: __m256i, bottom: __m256i| {
        let across = _mm256_shuffle_epi8(pixel_weights[half], spread_across);
        let gy = _mm256_shuffle_epi8(pixel_weights[half], spread_down);
        let fy = _mm256_sub_epi16(sixteen_words, gy);
        let upper = _mm256_maddubs_epi16(_mm256_shuffle_epi8(top, c.top_taps), across);
        let lower = _mm256_maddubs_epi16(_mm256_shuffle_epi8(bottom, c.bottom_taps), across);
        let sum = _mm256_add_epi16(
            _mm256_add_epi16(_mm256_mullo_epi16(upper, gy), _mm256_mullo_epi16(lower, fy)),
            rounding,
        );
        // At most 16·4080 + 128 < 2¹⁶: unsigned 16-bit lanes hold it.
        _mm256_srli_epi16::<8>(sum)
    };
    // SAFETY: for lanes in `want`, the 2×2 block lies inside the image (x0 < width − 1,
    // y0 < height − 1), so each eight-byte read covers bytes of the image only; other lanes
    // are masked and read nothing.
    let blended = unsafe {
        let gather = |half: usize, row: *const i64| {
            _mm256_mask_i32gather_epi64::<1>(c.zero_i, row, halves[half], masks[half])
        };
        [0, 1].map(|half| blend_half(half, gather(half, top_row), gather(half, bottom_row)))
    };
    // Words to bytes: 128-bit lane j then holds pixels 2j, 2j + 1, 4 + 2j, 4 + 2j + 1.
    let packed = _mm256_packus_epi16(blended[0], blended[1]);
    let in_order = _mm256_permute4x64_epi64::<0xD8>(packed);
    let alpha = _mm256_set1_epi32(0xFF00_0000_u32 as i32);
    _mm256_and_si256(_mm256_or_si256(in_order, alpha), want)
}

/// Writes eight points (x, y, z, rgba columns) as 16-byte records.
///
/// # Safety
/// `out` points at eight writable `PointXyzRgba`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn store_points(out: *mut PointXyzRgba, x: __m256, y: __m256, z: __m256, rgba: __m256i) {
    let c = _mm256_castsi256_ps(rgba);
    let xy_lo = _mm256_unpacklo_ps(x, y);
    let xy_hi = _mm256_unpackhi_ps(x, y);
    let zc_lo = _mm256_unpacklo_ps(z, c);
    let zc_hi = _mm256_unpackhi_ps(z, c);
    // Points (0, 4), (1, 5), (2, 6), (3, 7): one per 128-bit half.
    let p04 = _mm256_shuffle_ps::<0x44>(xy_lo, zc_lo);
    let p15 = _mm256_shuffle_ps::<0xEE>(xy_lo, zc_lo);
    let p26 = _mm256_shuffle_ps::<0x44>(xy_hi, zc_hi);
    let p37 = _mm256_shuffle_ps::<0xEE>(xy_hi, zc_hi);
    let out = out.cast::<f32>();
    // SAFETY: the caller guarantees eight points (32 floats) are writable at `out`;
    // `PointXyzRgba` is `repr(C)` x, y, z, rgba with no padding.
    unsafe {
        _mm256_storeu_ps(out, _mm256_permute2f128_ps::<0x20>(p04, p15));
        _mm256_storeu_ps(out.add(8), _mm256_permute2f128_ps::<0x20>(p26, p37));
        _mm256_storeu_ps(out.add(16), _mm256_permute2f128_ps::<0x31>(p04, p15));
        _mm256_storeu_ps(out.add(24), _mm256_permute2f128_ps::<0x31>(p26, p37));
    }
}

/// The occlusion pass eight points at a time: gathers the registered depth at each point's
/// RGB pixel and takes the colour off the points a nearer surface hides (see
/// `super::occluded`, whose expression this computes in the same order). Returns how many
/// leading points it handled (a multiple of 8); the caller does the rest.
///
/// # Safety
/// The CPU must support AVX2.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn uncolour_occluded_avx2(
    target: &[i32],
    z: &[f32],
    registered: &[f32],
    points: &mut [PointXyzRgba],
) -> usize {
    let n = target.len().min(z.len()).min(points.len());
    let whole = n - n % LANES;
    // Targets are i32 lanes: a registered image beyond i32::MAX pixels cannot be gathered.
    assert!(registered.len() < i32::MAX as usize);
    let size = _mm256_set1_epi32(registered.len() as i32);
    let minus_one = _mm256_set1_epi32(-1);
    let keep = _mm256_set1_ps(super::OCCLUSION_KEEP);
    let margin = _mm256_set1_ps(super::OCCLUSION_MARGIN_M);
    for c in (0..whole).step_by(LANES) {
        // SAFETY: c + 8 ≤ n, the length of `target` and `z`; the gather is masked to
        // targets in 0..registered.len(), so it reads nothing outside `registered`.
        let hidden = unsafe {
            let j = _mm256_loadu_si256(target.as_ptr().add(c).cast());
            let inside = _mm256_and_si256(
                _mm256_cmpgt_epi32(j, minus_one),
                _mm256_cmpgt_epi32(size, j),
            );
            let nearest = _mm256_mask_i32gather_ps::<4>(
                _mm256_set1_ps(f32::INFINITY),
                registered.as_ptr(),
                j,
                _mm256_castsi256_ps(inside),
            );
            let depth = _mm256_loadu_ps(z.as_ptr().add(c));
            let limit = _mm256_sub_ps(_mm256_mul_ps(depth, keep), margin);
            _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(nearest, limit)) as u32
        };
        let mut bits = hidden;
        while bits != 0 {
            points[c + bits.trailing_zeros() as usize].rgba = [0; 4];
            bits &= bits - 1;
        }
    }
    whole
}
