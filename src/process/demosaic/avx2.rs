//! Bilinear GRBG demosaicing, sixteen pixels at a time with AVX2, straight from the mosaic
//! into interleaved RGB. The integer formulas are those of `Bilinear::row`
//! and `RowResponses::interleave`, so the bytes are the same.

use std::arch::x86_64::*;

/// Pixels per block.
const BLOCK: usize = 16;

/// `pshufb` masks that interleave 16 red, 16 green and 16 blue bytes into 48 RGB bytes:
/// `INTERLEAVE[o][plane]` places `plane`'s bytes into output vector `o` (0x80 = zero).
const INTERLEAVE: [[[u8; 16]; 3]; 3] = interleave_masks();

const fn interleave_masks() -> [[[u8; 16]; 3]; 3] {
    let mut masks = [[[0x80u8; 16]; 3]; 3];
    let mut byte = 0;
    while byte < 3 * BLOCK {
        masks[byte / 16][byte % 3][byte % 16] = (byte / 3) as u8;
        byte += 1;
    }
    masks
}

/// Writes RGB for columns `1..width-1` of a row of a GRBG mosaic, given the rows above and
/// below it (mirrored by the caller at the top and bottom). `red_row` is a G R G R… row (its
/// even columns are green), otherwise B G B G…. The first and last columns, whose
/// neighbours are mirrored sideways, are the caller's.
///
/// # Safety
/// The CPU must support AVX2.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn bilinear_row(
    up: &[u8],
    centre: &[u8],
    down: &[u8],
    red_row: bool,
    out: &mut [u8],
) {
    let w = centre.len();
    assert!(up.len() == w && down.len() == w && out.len() == 3 * w && w >= 4);
    out[3..6].copy_from_slice(&pixel(up, centre, down, 1, red_row));
    let mut x = 2;
    // A block reads columns x−1 ..= x+16 and writes x .. x+16, all before the last column.
    while x + BLOCK + 2 <= w {
        // SAFETY: as above, every read and write is inside the rows (x ≥ 2, x + 18 ≤ w).
        unsafe { block(up, centre, down, x, red_row, out) };
        x += BLOCK;
    }
    for x in x..w - 1 {
        out[3 * x..3 * x + 3].copy_from_slice(&pixel(up, centre, down, x, red_row));
    }
}

/// One block of sixteen pixels starting at column `x` (even).
///
/// # Safety
/// Columns `x − 1 ..= x + 16` exist in the three rows and `out` holds them.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn block(up: &[u8], centre: &[u8], down: &[u8], x: usize, red_row: bool, out: &mut [u8]) {
    // SAFETY: the caller guarantees columns x − 1 ..= x + 16; each load reads 16 of them.
    let load = |row: &[u8], at: usize| unsafe {
        _mm256_cvtepu8_epi16(_mm_loadu_si128(row.as_ptr().add(at).cast()))
    };
    let (left, c, right) = (load(centre, x - 1), load(centre, x), load(centre, x + 1));
    let (above, below) = (load(up, x), load(down, x));
    let (above_left, above_right) = (load(up, x - 1), load(up, x + 1));
    let (below_left, below_right) = (load(down, x - 1), load(down, x + 1));
    let two = _mm256_set1_epi16(2);
    let add = _mm256_add_epi16;
    // (a + b + 1) >> 1 is exactly `avg`; the four-term means are (sum + 2) >> 2.
    let along_row = _mm256_avg_epu16(left, right);
    let along_column = _mm256_avg_epu16(above, below);
    let cross = _mm256_srli_epi16::<2>(add(add(left, right), add(add(above, below), two)));
    let diagonal = _mm256_srli_epi16::<2>(add(
        add(above_left, above_right),
        add(add(below_left, below_right), two),
    ));
    let planes = sites(c, along_row, along_column, cross, diagonal, red_row);
    // SAFETY: `out` holds columns x .. x + 16 (the caller's guarantee).
    unsafe { store_interleaved(planes, out, x) };
}

/// Writes RGB for the columns of an interior row from its filter responses (Malvar–He–Cutler
/// or any method with the same four responses), sixteen at a time from column 2 on, and
/// returns the first column left for the portable `interleave` (even, before `width - 2`).
///
/// # Safety
/// The CPU must support AVX2.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn interleave_responses(
    responses: [&[u8]; 4],
    centre: &[u8],
    red_row: bool,
    out: &mut [u8],
) -> usize {
    let w = centre.len();
    let [along_row, along_column, cross, diagonal] = responses;
    assert!(responses.iter().all(|r| r.len() >= w) && out.len() == 3 * w);
    let mut x = 2;
    while x + BLOCK + 2 <= w {
        // SAFETY: columns x .. x + 16 lie inside every row and `out` (x + 18 ≤ w).
        unsafe {
            let load =
                |row: &[u8]| _mm256_cvtepu8_epi16(_mm_loadu_si128(row.as_ptr().add(x).cast()));
            let planes = sites(
                load(centre),
                load(along_row),
                load(along_column),
                load(cross),
                load(diagonal),
                red_row,
            );
            store_interleaved(planes, out, x);
        }
        x += BLOCK;
    }
    x
}

/// Each site keeps its own value and takes the others from the responses, by colour: on a
/// G R G R… row even columns are green, on B G B G… even columns are blue. Returns the R,
/// G and B bytes of the sixteen pixels.
#[inline]
#[target_feature(enable = "avx2")]
fn sites(
    c: __m256i,
    along_row: __m256i,
    along_column: __m256i,
    cross: __m256i,
    diagonal: __m256i,
    red_row: bool,
) -> [__m128i; 3] {
    // Even lanes from the first operand, odd lanes from the second.
    let by_parity = |even: __m256i, odd: __m256i| _mm256_blend_epi16::<0xAA>(even, odd);
    let (r, g, b) = if red_row {
        (
            by_parity(along_row, c),
            by_parity(c, cross),
            by_parity(along_column, diagonal),
        )
    } else {
        (
            by_parity(diagonal, along_column),
            by_parity(cross, c),
            by_parity(c, along_row),
        )
    };
    let bytes = |v: __m256i| {
        _mm256_castsi256_si128(_mm256_permute4x64_epi64::<0x08>(_mm256_packus_epi16(v, v)))
    };
    [bytes(r), bytes(g), bytes(b)]
}

/// Stores sixteen pixels' R, G, B planes as interleaved RGB at column `x`.
///
/// # Safety
/// `out` holds columns `x .. x + 16`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn store_interleaved(planes: [__m128i; 3], out: &mut [u8], x: usize) {
    // SAFETY: column x is in the row, so its first byte is in `out`.
    let dst = unsafe { out.as_mut_ptr().add(3 * x) };
    for (o, masks) in INTERLEAVE.iter().enumerate() {
        // SAFETY: the masks are 16 bytes each; `out` holds columns x .. x + 16, 48 bytes.
        unsafe {
            let mask = |plane: usize| _mm_loadu_si128(masks[plane].as_ptr().cast());
            let v = _mm_or_si128(
                _mm_or_si128(
                    _mm_shuffle_epi8(planes[0], mask(0)),
                    _mm_shuffle_epi8(planes[1], mask(1)),
                ),
                _mm_shuffle_epi8(planes[2], mask(2)),
            );
            _mm_storeu_si128(dst.add(16 * o).cast(), v);
        }
    }
}

/// One pixel with all eight neighbours in the given rows, outside whole blocks.
fn pixel(up: &[u8], centre: &[u8], down: &[u8], x: usize, red_row: bool) -> [u8; 3] {
    let p = |row: &[u8], i: usize| u16::from(row[i]);
    let (h, v) = (p(centre, x - 1) + p(centre, x + 1), p(up, x) + p(down, x));
    let d = p(up, x - 1) + p(up, x + 1) + p(down, x - 1) + p(down, x + 1);
    let (along_row, along_column) = ((h + 1) >> 1, (v + 1) >> 1);
    let (cross, diagonal, c) = ((h + v + 2) >> 2, (d + 2) >> 2, p(centre, x));
    let rgb = match (red_row, x.is_multiple_of(2)) {
        (true, true) => [along_row, c, along_column],
        (true, false) => [c, cross, diagonal],
        (false, true) => [diagonal, cross, c],
        (false, false) => [along_column, c, along_row],
    };
    rgb.map(|v| v as u8)
}
