//! Bayer demosaicing for the Kinect's GRBG mosaic (row 0: G R G R…, row 1: B G B G…).
//!
//! Two methods: bilinear (what libfreenect does) and Malvar–He–Cutler, the gradient-corrected
//! linear interpolation of Malvar, He and Cutler (ICASSP 2004), which keeps edges sharper at
//! almost the same cost. Borders use mirror indexing without repeating the edge pixel, which
//! keeps the colour pattern intact, so a flat-colour mosaic demosaics to that colour everywhere.

#[cfg(target_arch = "x86_64")]
mod avx2;

use thiserror::Error;

use crate::process::kernel::Kernel;

/// How Bayer video becomes RGB (`run --demosaic`).
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum DemosaicMethod {
    /// Bilinear interpolation (what libfreenect does).
    Bilinear,
    /// Malvar–He–Cutler gradient-corrected interpolation (sharper edges).
    #[default]
    #[value(name = "mhc")]
    MalvarHeCutler,
}

#[derive(Debug, Error, PartialEq, Eq)]
pub enum DemosaicError {
    #[error("Bayer image {width}x{height} must have even sides, 8..=4096 pixels wide and at least 4 high")]
    Size { width: usize, height: usize },
    #[error("Bayer buffer has {got} bytes, {width}x{height} needs {expected}")]
    InputLength {
        width: usize,
        height: usize,
        expected: usize,
        got: usize,
    },
    #[error("RGB buffer has {got} bytes, {expected} needed")]
    OutputLength { expected: usize, got: usize },
}

/// Widest mosaic handled (the Kinect's largest is 1280); row scratch lives on the stack.
pub const MAX_WIDTH: usize = 4096;

/// The colour a GRBG sensor site records.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Site {
    GreenOnRedRow,
    Red,
    Blue,
    GreenOnBlueRow,
}

fn site(x: usize, y: usize) -> Site {
    match (y & 1, x & 1) {
        (0, 0) => Site::GreenOnRedRow,
        (0, _) => Site::Red,
        (_, 0) => Site::Blue,
        _ => Site::GreenOnBlueRow,
    }
}

/// Demosaics `bayer` (GRBG, `width`×`height`) into interleaved RGB `out`, with the fastest
/// kernel the CPU runs.
pub fn demosaic_grbg(
    bayer: &[u8],
    width: usize,
    height: usize,
    method: DemosaicMethod,
    out: &mut [u8],
) -> Result<(), DemosaicError> {
    demosaic_grbg_with(bayer, width, height, method, Kernel::detect(), out)
}

/// [`demosaic_grbg`] with a chosen kernel (the results are the same; this is for tests and
/// benchmarks). A kernel the CPU cannot run falls back to the portable one.
pub fn demosaic_grbg_with(
    bayer: &[u8],
    width: usize,
    height: usize,
    method: DemosaicMethod,
    kernel: Kernel,
    out: &mut [u8],
) -> Result<(), DemosaicError> {
    let kernel = if kernel.is_available() {
        kernel
    } else {
        Kernel::Portable
    };
    if width < 8
        || height < 4
        || !width.is_multiple_of(2)
        || !height.is_multiple_of(2)
        || width > MAX_WIDTH
    {
        return Err(DemosaicError::Size { width, height });
    }
    if bayer.len() != width * height {
        return Err(DemosaicError::InputLength {
            width,
            height,
            expected: width * height,
            got: bayer.len(),
        });
    }
    if out.len() != width * height * 3 {
        return Err(DemosaicError::OutputLength {
            expected: width * height * 3,
            got: out.len(),
        });
    }
    match method {
        DemosaicMethod::Bilinear => run::<Bilinear>(bayer, width, height, kernel, out),
        DemosaicMethod::MalvarHeCutler => run::<MalvarHeCutler>(bayer, width, height, kernel, out),
    }
    Ok(())
}

/// A demosaicing method: the RGB value at one site from its neighbourhood (`apply`, used at
/// the borders), and the same filters over a whole interior row at once (`row`), written as
/// plain loops over contiguous columns so they vectorise.
trait Filter {
    fn apply<F: Fn(isize, isize) -> i32>(p: &F, s: Site) -> [u8; 3];
    /// `rows` are the five rows centred on the one being demosaiced.
    fn row(rows: &[&[u8]; 5], out: &mut RowResponses);
    /// Demosaics the whole mosaic with `kernel`'s vector code, if the method has such code
    /// for this CPU; `false` if it has not (nothing is written then).
    fn frame_simd(
        kernel: Kernel,
        bayer: &[u8],
        width: usize,
        height: usize,
        out: &mut [u8],
    ) -> bool {
        let _ = (kernel, bayer, width, height, out);
        false
    }
}

struct Bilinear;
struct MalvarHeCutler;

fn run<K: Filter>(bayer: &[u8], width: usize, height: usize, kernel: Kernel, out: &mut [u8]) {
    if K::frame_simd(kernel, bayer, width, height, out) {
        return;
    }
    let border = 2;
    let at_border = |x: usize, y: usize, row_out: &mut [u8]| {
        let px = K::apply(
            &|dx, dy| mirrored(bayer, width, height, x, y, dx, dy),
            site(x, y),
        );
        row_out[x * 3..x * 3 + 3].copy_from_slice(&px);
    };
    let mut scratch = RowResponses::new(width);
    for y in 0..height {
        let row_out = &mut out[y * width * 3..(y + 1) * width * 3];
        // Rows beyond the top and bottom are mirrored, as `mirrored` does, so the row
        // filters serve those rows too; only the side columns need the per-site kernels.
        let rows: [&[u8]; 5] = std::array::from_fn(|k| {
            let r = reflect(y as isize + k as isize - 2, height);
            &bayer[r * width..(r + 1) * width]
        });
        let red_row = y % 2 == 0;
        #[cfg(target_arch = "x86_64")]
        if kernel.has_avx2() {
            // SAFETY: `has_avx2` checked that the CPU has AVX2.
            unsafe { interior_row_avx2::<K>(&rows, red_row, &mut scratch, row_out) };
        } else {
            K::row(&rows, &mut scratch);
            scratch.interleave(rows[2], red_row, border, border, row_out);
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            K::row(&rows, &mut scratch);
            scratch.interleave(rows[2], red_row, border, border, row_out);
        }
        for x in (0..border).chain(width - border..width) {
            at_border(x, y, row_out);
        }
    }
}

/// An interior row with the method's row filter compiled for AVX2 (the compiler vectorises
/// it twice as wide; integer code, so the same bytes) and the responses interleaved by the
/// AVX2 kernel.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn interior_row_avx2<K: Filter>(
    rows: &[&[u8]; 5],
    red_row: bool,
    scratch: &mut RowResponses,
    out: &mut [u8],
) {
    K::row(rows, scratch);
    let w = scratch.width;
    let responses = [
        &scratch.along_row[..w],
        &scratch.along_column[..w],
        &scratch.green[..w],
        &scratch.diagonal[..w],
    ];
    // SAFETY: the caller guarantees AVX2.
    let done = unsafe { avx2::interleave_responses(responses, rows[2], red_row, out) };
    scratch.interleave(rows[2], red_row, done, 2, out);
}

/// Per-column filter responses of one interior row, each clamped to 0..=255. A site keeps its
/// own value and takes the others from these, depending on its colour (see `interleave`).
struct RowResponses {
    width: usize,
    /// The colour whose neighbours lie in the same row (at green sites).
    along_row: [u8; MAX_WIDTH],
    /// The colour whose neighbours lie in the same column (at green sites).
    along_column: [u8; MAX_WIDTH],
    /// Green at red and blue sites.
    green: [u8; MAX_WIDTH],
    /// Red at blue sites and blue at red sites (diagonal neighbours).
    diagonal: [u8; MAX_WIDTH],
}

impl RowResponses {
    fn new(width: usize) -> RowResponses {
        RowResponses {
            width,
            along_row: [0; MAX_WIDTH],
            along_column: [0; MAX_WIDTH],
            green: [0; MAX_WIDTH],
            diagonal: [0; MAX_WIDTH],
        }
    }

    /// Writes RGB for columns `from..width-border` (`from` even) of a row (`red_row`:
    /// G R G R…).
    fn interleave(&self, centre: &[u8], red_row: bool, from: usize, border: usize, out: &mut [u8]) {
        let w = self.width;
        let (ar, ac, g, d) = (
            &self.along_row[..w],
            &self.along_column[..w],
            &self.green[..w],
            &self.diagonal[..w],
        );
        let pairs = out[from * 3..(w - border) * 3].chunks_exact_mut(6);
        for (pair, x) in pairs.zip((from..w - border).step_by(2)) {
            let px: [u8; 6] = if red_row {
                // G (red along the row) then R.
                [ar[x], centre[x], ac[x], centre[x + 1], g[x + 1], d[x + 1]]
            } else {
                // B then G (blue along the row).
                [d[x], g[x], centre[x], ac[x + 1], centre[x + 1], ar[x + 1]]
            };
            pair.copy_from_slice(&px);
        }
    }
}

/// Mirror index without repeating the edge: -1 → 1, n → n-2.
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let r = if i < 0 {
        -i
    } else if i >= n {
        2 * (n - 1) - i
    } else {
        i
    };
    r as usize
}

fn mirrored(
    bayer: &[u8],
    width: usize,
    height: usize,
    x: usize,
    y: usize,
    dx: isize,
    dy: isize,
) -> i32 {
    let xx = reflect(x as isize + dx, width);
    let yy = reflect(y as isize + dy, height);
    i32::from(bayer[yy * width + xx])
}

fn clamp8(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

impl Filter for Bilinear {
    #[inline(always)]
    fn apply<F: Fn(isize, isize) -> i32>(p: &F, s: Site) -> [u8; 3] {
        let c = p(0, 0);
        let cross = || (p(-1, 0) + p(1, 0) + p(0, -1) + p(0, 1) + 2) >> 2;
        let diag = || (p(-1, -1) + p(1, -1) + p(-1, 1) + p(1, 1) + 2) >> 2;
        let horiz = || (p(-1, 0) + p(1, 0) + 1) >> 1;
        let vert = || (p(0, -1) + p(0, 1) + 1) >> 1;
        let (r, g, b) = match s {
            Site::Red => (c, cross(), diag()),
            Site::Blue => (diag(), cross(), c),
            Site::GreenOnRedRow => (horiz(), c, vert()),
            Site::GreenOnBlueRow => (vert(), c, horiz()),
        };
        [r as u8, g as u8, b as u8]
    }

    fn frame_simd(
        kernel: Kernel,
        bayer: &[u8],
        width: usize,
        height: usize,
        out: &mut [u8],
    ) -> bool {
        #[cfg(target_arch = "x86_64")]
        if kernel.has_avx2() {
            let row = |r: usize| &bayer[r * width..(r + 1) * width];
            for y in 0..height {
                // The top and bottom rows see their neighbours mirrored, as `mirrored` does.
                let up = reflect(y as isize - 1, height);
                let down = reflect(y as isize + 1, height);
                let row_out = &mut out[y * width * 3..(y + 1) * width * 3];
                // SAFETY: `has_avx2` checked that the CPU has AVX2.
                unsafe { avx2::bilinear_row(row(up), row(y), row(down), y % 2 == 0, row_out) };
                for x in [0, width - 1] {
                    let fetch = |dx, dy| mirrored(bayer, width, height, x, y, dx, dy);
                    row_out[3 * x..3 * x + 3].copy_from_slice(&Bilinear::apply(&fetch, site(x, y)));
                }
            }
            return true;
        }
        let _ = (kernel, bayer, width, height, out);
        false
    }

    // Inlined so that `interior_row_avx2` compiles it with AVX2.
    #[inline(always)]
    fn row(rows: &[&[u8]; 5], out: &mut RowResponses) {
        let w = out.width;
        let (up, c, down) = (&rows[1][..w], &rows[2][..w], &rows[3][..w]);
        let (ar, ac) = (&mut out.along_row[..w], &mut out.along_column[..w]);
        let (g, d) = (&mut out.green[..w], &mut out.diagonal[..w]);
        for x in 1..w - 1 {
            let h = u16::from(c[x - 1]) + u16::from(c[x + 1]);
            let v = u16::from(up[x]) + u16::from(down[x]);
            let diag = u16::from(up[x - 1])
                + u16::from(up[x + 1])
                + u16::from(down[x - 1])
                + u16::from(down[x + 1]);
            ar[x] = ((h + 1) >> 1) as u8;
            ac[x] = ((v + 1) >> 1) as u8;
            g[x] = ((h + v + 2) >> 2) as u8;
            d[x] = ((diag + 2) >> 2) as u8;
        }
    }
}

impl Filter for MalvarHeCutler {
    #[inline(always)]
    fn apply<F: Fn(isize, isize) -> i32>(p: &F, s: Site) -> [u8; 3] {
        let c = p(0, 0);
        // All sums are scaled by 16 (the published kernels are in eighths, with halves).
        let cross1 = || p(-1, 0) + p(1, 0) + p(0, -1) + p(0, 1);
        let cross2 = || p(-2, 0) + p(2, 0) + p(0, -2) + p(0, 2);
        let diag = || p(-1, -1) + p(1, -1) + p(-1, 1) + p(1, 1);
        let green_at_rb = || clamp8((8 * c + 4 * cross1() - 2 * cross2() + 8) >> 4);
        let rb_at_rb = || clamp8((12 * c + 4 * diag() - 3 * cross2() + 8) >> 4);
        // Colour whose neighbours lie in the same row as this green site.
        let along_row = || {
            let v = 10 * c + 8 * (p(-1, 0) + p(1, 0)) - 2 * (p(-2, 0) + p(2, 0)) - 2 * diag()
                + (p(0, -2) + p(0, 2));
            clamp8((v + 8) >> 4)
        };
        let along_column = || {
            let v = 10 * c + 8 * (p(0, -1) + p(0, 1)) - 2 * (p(0, -2) + p(0, 2)) - 2 * diag()
                + (p(-2, 0) + p(2, 0));
            clamp8((v + 8) >> 4)
        };
        let c8 = c as u8;
        match s {
            Site::Red => [c8, green_at_rb(), rb_at_rb()],
            Site::Blue => [rb_at_rb(), green_at_rb(), c8],
            Site::GreenOnRedRow => [along_row(), c8, along_column()],
            Site::GreenOnBlueRow => [along_column(), c8, along_row()],
        }
    }

    // Inlined so that `interior_row_avx2` compiles it with AVX2.
    #[inline(always)]
    fn row(rows: &[&[u8]; 5], out: &mut RowResponses) {
        let w = out.width;
        let [r0, r1, r2, r3, r4] = rows.map(|r| &r[..w]);
        let (ar, ac) = (&mut out.along_row[..w], &mut out.along_column[..w]);
        let (g, d) = (&mut out.green[..w], &mut out.diagonal[..w]);
        let clamp = |v: i16| ((v + 8) >> 4).clamp(0, 255) as u8;
        for x in 2..w - 2 {
            let c = i16::from(r2[x]);
            let h1 = i16::from(r2[x - 1]) + i16::from(r2[x + 1]);
            let v1 = i16::from(r1[x]) + i16::from(r3[x]);
            let h2 = i16::from(r2[x - 2]) + i16::from(r2[x + 2]);
            let v2 = i16::from(r0[x]) + i16::from(r4[x]);
            let diag = i16::from(r1[x - 1])
                + i16::from(r1[x + 1])
                + i16::from(r3[x - 1])
                + i16::from(r3[x + 1]);
            // Scaled by 16, as in `apply`; the largest magnitude, 7140, fits i16.
            g[x] = clamp(8 * c + 4 * (h1 + v1) - 2 * (h2 + v2));
            d[x] = clamp(12 * c + 4 * diag - 3 * (h2 + v2));
            ar[x] = clamp(10 * c + 8 * h1 - 2 * h2 - 2 * diag + v2);
            ac[x] = clamp(10 * c + 8 * v1 - 2 * v2 - 2 * diag + h2);
        }
    }
}

/// Builds a GRBG mosaic of an RGB image (the inverse sampling; used by the simulator and tests).
pub fn mosaic_grbg(rgb: &[u8], width: usize, height: usize, out: &mut [u8]) {
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            let channel = match site(x, y) {
                Site::Red => 0,
                Site::Blue => 2,
                Site::GreenOnRedRow | Site::GreenOnBlueRow => 1,
            };
            out[i] = rgb[i * 3 + channel];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(width: usize, height: usize, colour: [u8; 3]) -> Vec<u8> {
        let rgb: Vec<u8> = (0..width * height).flat_map(|_| colour).collect();
        let mut bayer = vec![0; width * height];
        mosaic_grbg(&rgb, width, height, &mut bayer);
        bayer
    }

    #[test]
    fn flat_colour_mosaic_returns_that_colour_with_both_methods() {
        for method in [DemosaicMethod::Bilinear, DemosaicMethod::MalvarHeCutler] {
            for colour in [[200, 30, 90], [0, 255, 0], [17, 17, 250]] {
                let bayer = flat(16, 12, colour);
                let mut out = vec![0; 16 * 12 * 3];
                demosaic_grbg(&bayer, 16, 12, method, &mut out).unwrap();
                for px in out.chunks_exact(3) {
                    assert_eq!(px, colour, "{method:?}");
                }
            }
        }
    }

    #[test]
    fn row_filters_equal_the_per_site_kernels_on_random_mosaics() {
        // 64 and 38 columns: whole 16-pixel blocks and columns left after them.
        for (w, h) in [(64, 24), (38, 10), (8, 4)] {
            for kernel in [Kernel::Portable, Kernel::Avx2] {
                if kernel.is_available() {
                    row_filters_match_per_site_kernels(w, h, kernel);
                }
            }
        }
    }

    fn row_filters_match_per_site_kernels(w: usize, h: usize, kernel: Kernel) {
        let mut state = 12345u32;
        let bayer: Vec<u8> = (0..w * h)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (state >> 24) as u8
            })
            .collect();
        for method in [DemosaicMethod::Bilinear, DemosaicMethod::MalvarHeCutler] {
            let mut out = vec![0; w * h * 3];
            demosaic_grbg_with(&bayer, w, h, method, kernel, &mut out).unwrap();
            for y in 0..h {
                for x in 0..w {
                    let fetch = |dx, dy| mirrored(&bayer, w, h, x, y, dx, dy);
                    let expected = match method {
                        DemosaicMethod::Bilinear => Bilinear::apply(&fetch, site(x, y)),
                        DemosaicMethod::MalvarHeCutler => MalvarHeCutler::apply(&fetch, site(x, y)),
                    };
                    assert_eq!(
                        &out[(y * w + x) * 3..(y * w + x) * 3 + 3],
                        &expected,
                        "{method:?} {kernel:?} {w}x{h} ({x}, {y})"
                    );
                }
            }
        }
    }

    #[test]
    fn first_row_is_green_red_and_second_blue_green() {
        let bayer = flat(4, 4, [10, 20, 30]);
        assert_eq!(&bayer[0..4], &[20, 10, 20, 10]);
        assert_eq!(&bayer[4..8], &[30, 20, 30, 20]);
    }

    #[test]
    fn odd_sizes_and_short_buffers_are_errors() {
        let mut out = vec![0; 5 * 4 * 3];
        assert_eq!(
            demosaic_grbg(&[0; 20], 5, 4, DemosaicMethod::Bilinear, &mut out),
            Err(DemosaicError::Size {
                width: 5,
                height: 4
            })
        );
        let mut out = vec![0; 8 * 4 * 3];
        assert!(matches!(
            demosaic_grbg(&[0; 15], 8, 4, DemosaicMethod::Bilinear, &mut out),
            Err(DemosaicError::InputLength { got: 15, .. })
        ));
    }
}
