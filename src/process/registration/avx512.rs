//! The fused registration pass (projection, z-buffer, bilinear colour, cloud) sixteen depth
//! pixels at a time with AVX-512 (F and BW). The float operations are `Registration::project`'s
//! in the same order, as in the AVX2 pass, with mask registers instead of blends; the colour
//! blend regroups `blend_2x2`'s integer sum (horizontal then vertical weights) to suit byte
//! multiply-adds, which gives the same integers. The output is bit-identical to the portable
//! path.

use std::arch::x86_64::*;

use super::lens::{project_lanes, FloatOps, LensConstants};
use super::Registration;
use crate::frame::pointcloud::PointXyzRgba;

/// Lanes per vector.
const LANES: usize = 16;

impl Registration {
    /// Runs the fused pass over a whole frame; see `register_and_build_cloud`.
    ///
    /// # Safety
    /// The CPU must support AVX-512 F and BW. `rgb`, when given, must hold the whole RGB
    /// image (`rgb_width · rgb_height · 3` bytes): colour taps are gathered without bounds
    /// checks. The depth width must be a multiple of 16.
    #[target_feature(enable = "avx512f,avx512bw")]
    pub(super) unsafe fn register_frame_avx512(
        &self,
        metric: &[f32],
        rgb: Option<&[u8]>,
        registered: &mut [f32],
        points: &mut [PointXyzRgba],
        proj: &mut super::RowProjection,
    ) {
        debug_assert!(self.depth_width.is_multiple_of(LANES));
        let w = self.depth_width;
        let pixels = self.depth_pixels();
        assert!(proj.nearest.len() >= pixels && proj.z.len() >= pixels);
        assert!(metric.len() >= pixels && points.len() >= pixels);
        assert!(registered.len() >= self.rgb_width * self.rgb_height);
        // Row offsets come from 16-bit multiplies, byte offsets live in 32-bit lanes.
        assert!(
            self.rgb_width < 1 << 15 && self.rgb_width * self.rgb_height * 3 < i32::MAX as usize
        );
        assert!(self.ray_x.len() >= pixels && self.ray_y.len() >= pixels);
        if let Some(rgb) = rgb {
            assert!(rgb.len() >= self.rgb_width * self.rgb_height * 3);
        }
        assert!(proj.sample.len() >= w && proj.weights.len() >= w);
        let c = Constants::new(self);
        // Each row in three short loops rather than one long one: the projection's chain of
        // dependent operations (a division among them) then overlaps across many vectors,
        // where one loop body carrying the colour taps too left the core waiting.
        for row in 0..self.depth_height {
            let start = row * w;
            for column in (0..w).step_by(LANES) {
                let k = start + column;
                // SAFETY: k + 16 ≤ pixels, and every slice was checked to hold `pixels`
                // values; column + 16 ≤ w, the row scratch's length.
                unsafe {
                    let z = _mm512_loadu_ps(metric.as_ptr().add(k));
                    let x = _mm512_loadu_ps(self.ray_x.as_ptr().add(k));
                    let y = _mm512_loadu_ps(self.ray_y.as_ptr().add(k));
                    let hit = project(&c, x, y, z);
                    let valid = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(z, c.zero);
                    let target =
                        _mm512_mask_blend_epi32(valid & hit.on_image, c.minus_one, hit.nearest);
                    let sample =
                        _mm512_mask_blend_epi32(valid & hit.inside, c.minus_one, hit.sample);
                    let at = |v: &mut Vec<i32>| v.as_mut_ptr().add(column).cast::<__m512i>();
                    _mm512_storeu_si512(proj.nearest.as_mut_ptr().add(k).cast(), target);
                    _mm512_storeu_si512(at(&mut proj.sample), sample);
                    _mm512_storeu_si512(
                        proj.weights.as_mut_ptr().add(column).cast(),
                        bilinear_weights(hit.fx, hit.fy),
                    );
                    _mm512_storeu_ps(proj.z.as_mut_ptr().add(k), hit.z);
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
                                _mm512_loadu_si512(proj.sample.as_ptr().add(column).cast());
                            let weights =
                                _mm512_loadu_si512(proj.weights.as_ptr().add(column).cast());
                            sample_colour(&c, rgb, sample, weights)
                        }
                        None => _mm512_setzero_si512(),
                    };
                    let z = _mm512_loadu_ps(metric.as_ptr().add(k));
                    let x = _mm512_loadu_ps(self.ray_x.as_ptr().add(k));
                    let y = _mm512_loadu_ps(self.ray_y.as_ptr().add(k));
                    let valid = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(z, c.zero);
                    let px = _mm512_mask_mul_ps(c.nan, valid, x, z);
                    let py = _mm512_mask_mul_ps(c.nan, valid, y, z);
                    let pz = _mm512_mask_mov_ps(c.nan, valid, z);
                    store_points(points.as_mut_ptr().add(k), px, py, pz, colour);
                }
            }
            proj.register_row(start, w, registered);
        }
    }
}

/// Calibration values and constants splatted into vectors once per frame.
struct Constants {
    lens: LensConstants<__m512>,
    zero: __m512,
    nan: __m512,
    minus_one: __m512i,
    rgb_width: __m512i,
    rgb_height: __m512i,
    last_column: __m512i,
    last_row: __m512i,
    /// Bytes per RGB row.
    stride: i32,
    /// Byte shuffles of a gathered tap pair into (left, right) pairs per channel, for the
    /// top row and for the bottom row's read that starts two bytes early.
    top_taps: __m512i,
    bottom_taps: __m512i,
}

impl Constants {
    #[target_feature(enable = "avx512f,avx512bw")]
    fn new(reg: &Registration) -> Constants {
        let s = |v: f32| _mm512_set1_ps(v);
        Constants {
            lens: LensConstants::new(reg, s),
            zero: s(0.0),
            nan: s(f32::NAN),
            minus_one: _mm512_set1_epi32(-1),
            rgb_width: _mm512_set1_epi32(reg.rgb_width as i32),
            rgb_height: _mm512_set1_epi32(reg.rgb_height as i32),
            last_column: _mm512_set1_epi32(reg.rgb_width as i32 - 1),
            last_row: _mm512_set1_epi32(reg.rgb_height as i32 - 1),
            stride: (reg.rgb_width * 3) as i32,
            top_taps: tap_shuffle(0),
            bottom_taps: tap_shuffle(2),
        }
    }
}

/// The byte shuffle that takes, in each 64-bit lane, left and right taps of red, green and
/// blue from a pixel pair starting `skip` bytes in (zero in the last two bytes).
#[target_feature(enable = "avx512f,avx512bw")]
fn tap_shuffle(skip: i8) -> __m512i {
    let lane = |first: i8| {
        let at = |k: i8| first + skip + k;
        [at(0), at(3), at(1), at(4), at(2), at(5), -1, -1]
    };
    let bytes: [i8; 16] = std::array::from_fn(|i| lane(8 * (i / 8) as i8)[i % 8]);
    // SAFETY: `bytes` is sixteen readable bytes.
    let within_lane = unsafe { _mm_loadu_si128(bytes.as_ptr().cast()) };
    _mm512_broadcast_i32x4(within_lane)
}

/// Sixteen depth pixels projected into the RGB camera.
struct Hit {
    /// RGB pixel index (nearest centre), meaningful where `on_image`.
    nearest: __m512i,
    on_image: __mmask16,
    /// Byte offset of the top-left pixel of the 2×2 colour block, meaningful where `inside`.
    sample: __m512i,
    inside: __mmask16,
    /// Bilinear weights in sixteenths.
    fx: __m512i,
    fy: __m512i,
    /// Depth along the RGB camera's axis.
    z: __m512,
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
fn project(c: &Constants, x: __m512, y: __m512, z: __m512) -> Hit {
    let ops = FloatOps {
        add: |a, b| _mm512_add_ps(a, b),
        mul: |a, b| _mm512_mul_ps(a, b),
        div: |a, b| _mm512_div_ps(a, b),
    };
    let (qz, u, v) = project_lanes(&c.lens, &ops, x, y, z);
    // The intrinsics carry the 1/256-pixel scale (exact: a power of two), and the conversion
    // rounds half to even as the portable code does; lanes too far off or NaN become
    // i32::MIN, which every test below puts outside the image.
    let u256 = _mm512_cvtps_epi32(u);
    let v256 = _mm512_cvtps_epi32(v);

    let in_front = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(qz, c.zero);
    // Unsigned comparisons: a negative coordinate is a huge unsigned one.
    let within = |k: __mmask16, px: __m512i, py: __m512i, w: __m512i, h: __m512i| {
        _mm512_mask_cmplt_epu32_mask(_mm512_mask_cmplt_epu32_mask(k, px, w), py, h)
    };
    let half = _mm512_set1_epi32(128);
    // Wrapping add: a lane near i32::MAX wraps negative, still outside.
    let nu = _mm512_srai_epi32::<8>(_mm512_add_epi32(u256, half));
    let nv = _mm512_srai_epi32::<8>(_mm512_add_epi32(v256, half));
    let x0 = _mm512_srai_epi32::<8>(u256);
    let y0 = _mm512_srai_epi32::<8>(v256);
    // Row times width in one 16-bit multiply-add: exact for rows inside the image (the only
    // lanes whose index is used); the width sits in the low half of each lane.
    let row_start = |row: __m512i| _mm512_madd_epi16(row, c.rgb_width);
    let block = _mm512_add_epi32(row_start(y0), x0);
    let fifteen = _mm512_set1_epi32(15);
    Hit {
        nearest: _mm512_add_epi32(row_start(nv), nu),
        on_image: within(in_front, nu, nv, c.rgb_width, c.rgb_height),
        sample: _mm512_add_epi32(_mm512_add_epi32(block, block), block),
        // The last column and row have no right/lower neighbour to blend with.
        inside: within(in_front, x0, y0, c.last_column, c.last_row),
        fx: _mm512_and_si512(_mm512_srai_epi32::<4>(u256), fifteen),
        fy: _mm512_and_si512(_mm512_srai_epi32::<4>(v256), fifteen),
        z: qz,
    }
}

/// Bilinear colour of sixteen pixels, RGBA with alpha 255, zero in lanes not in `want`.
///
/// Each pixel's top pair of taps is one eight-byte gather (the pixel and its right
/// neighbour, with two bytes of the next pixel that a following row guarantees exist); the
/// bottom pair starts two bytes early (a preceding row exists), so the image's last block
/// ends its read at the image's last byte. A byte shuffle puts each channel's left and right
/// taps side by side, one multiply-add of bytes weighs them horizontally, a 16-bit multiply
/// vertically: `((L·gx + R·fx)·gy + (L'·gx + R'·fx)·fy + 128) >> 8`, the same integer as
/// `blend_2x2`'s sum of four products.
///
/// `sample` is each pixel's block offset, −1 where it has no colour; `weights` are
/// `bilinear_weights`.
///
/// # Safety
/// `rgb` holds the whole RGB image and every non-negative `sample` is the offset of a 2×2
/// block inside it.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn sample_colour(c: &Constants, rgb: &[u8], sample: __m512i, weights: __m512i) -> __m512i {
    let want = _mm512_cmpgt_epi32_mask(sample, c.minus_one);
    let top_row = rgb.as_ptr().cast::<i64>();
    let bottom_row = rgb
        .as_ptr()
        .wrapping_add(c.stride as usize - 2)
        .cast::<i64>();
    let halves = [
        _mm512_castsi512_si256(sample),
        _mm512_extracti64x4_epi64::<1>(sample),
    ];
    let masks = [want as u8, (want >> 8) as u8];
    let zero = _mm512_setzero_si512();
    let sixteen_words = _mm512_set1_epi16(16);
    let rounding = _mm512_set1_epi16(128);
    let blend_half = |half: usize, top: __m512i, bottom: __m512i| {
        // Word 2p of `weights` is pixel p's horizontal pair, word 2p + 1 its 16 − fy;
        // each spread over the four words of the pixel's 64-bit lane.
        let first = 16 * half as i16;
        let spread = |odd: i16| {
            let w = |p: i16| first + 2 * p + odd;
            _mm512_set_epi16(
                w(7),
                w(7),
                w(7),
                w(7),
                w(6),
                w(6),
                w(6),
                w(6),
                w(5),
                w(5),
                w(5),
                w(5),
                w(4),
                w(4),
                w(4),
                w(4),
                w(3),
                w(3),
                w(3),
                w(3),
                w(2),
                w(2),
                w(2),
                w(2),
                w(1),
                w(1),
                w(1),
                w(1),
                w(0),
                w(0),
                w(0),
                w(0),
            )
        };
        let across = _mm512_permutexvar_epi16(spread(0), weights);
        let gy = _mm512_permutexvar_epi16(spread(1), weights);
        let fy = _mm512_sub_epi16(sixteen_words, gy);
        let upper = _mm512_maddubs_epi16(_mm512_shuffle_epi8(top, c.top_taps), across);
        let lower = _mm512_maddubs_epi16(_mm512_shuffle_epi8(bottom, c.bottom_taps), across);
        let sum = _mm512_add_epi16(
            _mm512_add_epi16(_mm512_mullo_epi16(upper, gy), _mm512_mullo_epi16(lower, fy)),
            rounding,
        );
        // At most 16·4080 + 128 < 2¹⁶: unsigned 16-bit lanes hold it.
        _mm512_srli_epi16::<8>(sum)
    };
    // SAFETY: for lanes in `want`, the 2×2 block lies inside the image (x0 < width − 1,
    // y0 < height − 1), so each eight-byte read covers bytes of the image only; other lanes
    // are masked and read nothing.
    let blended = unsafe {
        let gather = |half: usize, row: *const i64| {
            _mm512_mask_i32gather_epi64::<1>(zero, masks[half], halves[half], row)
        };
        [0, 1].map(|half| blend_half(half, gather(half, top_row), gather(half, bottom_row)))
    };
    // Words to bytes: each 128-bit lane then holds pixels 2j, 2j + 1, 8 + 2j, 8 + 2j + 1.
    let packed = _mm512_packus_epi16(blended[0], blended[1]);
    let in_order = _mm512_permutexvar_epi32(
        _mm512_setr_epi32(0, 1, 4, 5, 8, 9, 12, 13, 2, 3, 6, 7, 10, 11, 14, 15),
        packed,
    );
    _mm512_maskz_or_epi32(want, in_order, _mm512_set1_epi32(0xFF00_0000_u32 as i32))
}

/// Per pixel, the bytes (16 − fx, fx) in the low word and 16 − fy in the high word: the
/// colour blend's weights across and down.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
fn bilinear_weights(fx: __m512i, fy: __m512i) -> __m512i {
    let sixteen = _mm512_set1_epi32(16);
    let across = _mm512_add_epi32(_mm512_sub_epi32(_mm512_slli_epi32::<8>(fx), fx), sixteen);
    _mm512_or_si512(
        across,
        _mm512_slli_epi32::<16>(_mm512_sub_epi32(sixteen, fy)),
    )
}

/// Writes sixteen points (x, y, z, rgba columns) as 16-byte records.
///
/// # Safety
/// `out` points at sixteen writable `PointXyzRgba`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn store_points(out: *mut PointXyzRgba, x: __m512, y: __m512, z: __m512, rgba: __m512i) {
    let c = _mm512_castsi512_ps(rgba);
    // Two rounds of two-source permutes: pairs (x, y) and (z, rgba) of eight points each,
    // then the pairs of four points into each record block.
    let first_pairs = _mm512_setr_epi32(0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
    let last_pairs =
        _mm512_setr_epi32(8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
    let xy = [
        _mm512_permutex2var_ps(x, first_pairs, y),
        _mm512_permutex2var_ps(x, last_pairs, y),
    ];
    let zc = [
        _mm512_permutex2var_ps(z, first_pairs, c),
        _mm512_permutex2var_ps(z, last_pairs, c),
    ];
    let first_records = _mm512_setr_epi64(0, 8, 1, 9, 2, 10, 3, 11);
    let last_records = _mm512_setr_epi64(4, 12, 5, 13, 6, 14, 7, 15);
    let records = |half: usize, order: __m512i| {
        _mm512_castpd_ps(_mm512_permutex2var_pd(
            _mm512_castps_pd(xy[half]),
            order,
            _mm512_castps_pd(zc[half]),
        ))
    };
    let out = out.cast::<f32>();
    // SAFETY: the caller guarantees sixteen points (64 floats) are writable at `out`;
    // `PointXyzRgba` is `repr(C)` x, y, z, rgba with no padding.
    unsafe {
        _mm512_storeu_ps(out, records(0, first_records));
        _mm512_storeu_ps(out.add(16), records(0, last_records));
        _mm512_storeu_ps(out.add(32), records(1, first_records));
        _mm512_storeu_ps(out.add(48), records(1, last_records));
    }
}
