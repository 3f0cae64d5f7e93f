//! The window filters on metric depth (NaN = no measurement): 3×3 median and mean, 5×5 mode
//! hole filling, and block-median decimation. Windows are clipped at the image's borders;
//! each reads its input and writes a separate output, so no pixel sees an already filtered
//! neighbour.

/// Median of the valid pixels in each valid pixel's 3×3 window; holes stay holes. With an
/// even count the lower middle is taken, so every output is a value the sensor measured.
/// Where all nine are valid (most of a frame) the median comes from each column's three
/// sorted once and shared by the three windows that hold the column; `columns` holds them.
pub fn median3(
    input: &[f32],
    width: usize,
    height: usize,
    out: &mut [f32],
    columns: &mut Vec<f32>,
) {
    columns.clear();
    columns.resize(3 * width, f32::NAN);
    let (lows, rest) = columns.split_at_mut(width);
    let (mids, highs) = rest.split_at_mut(width);
    for v in 0..height {
        let interior = v > 0 && v + 1 < height;
        if interior {
            let (above, here, below) = (
                &input[(v - 1) * width..v * width],
                &input[v * width..(v + 1) * width],
                &input[(v + 1) * width..(v + 2) * width],
            );
            for u in 0..width {
                let (a, b, c) = (above[u], here[u], below[u]);
                // min and max pass NaN over; a hole makes the column's low NaN through the
                // sum instead, which sends its windows to the slow path.
                let (lo, hi) = (a.min(b), a.max(b));
                lows[u] = lo.min(c) + 0.0 * (a + b + c);
                highs[u] = hi.max(c);
                mids[u] = lo.max(hi.min(c));
            }
        }
        for u in 0..width {
            let i = v * width + u;
            if !input[i].is_finite() {
                out[i] = f32::NAN;
                continue;
            }
            let complete = interior
                && u > 0
                && u + 1 < width
                && (lows[u - 1] + lows[u] + lows[u + 1]).is_finite();
            if complete {
                let low = lows[u - 1].max(lows[u]).max(lows[u + 1]);
                let high = highs[u - 1].min(highs[u]).min(highs[u + 1]);
                let mid = median_of_three(mids[u - 1], mids[u], mids[u + 1]);
                out[i] = median_of_three(low, mid, high);
                continue;
            }
            out[i] = median_of_valid(input, width, height, u, v);
        }
    }
}

fn median_of_three(a: f32, b: f32, c: f32) -> f32 {
    a.min(b).max(a.max(b).min(c))
}

/// The median of the valid pixels of (u, v)'s 3×3 window, clipped at the borders.
fn median_of_valid(input: &[f32], width: usize, height: usize, u: usize, v: usize) -> f32 {
    let mut window = [0f32; 9];
    let mut n = 0;
    let cols = u.saturating_sub(1)..(u + 2).min(width);
    for r in v.saturating_sub(1)..(v + 2).min(height) {
        for &z in &input[r * width + cols.start..r * width + cols.end] {
            if z.is_finite() {
                window[n] = z;
                n += 1;
            }
        }
    }
    let values = &mut window[..n];
    insertion_sort(values);
    values[(n - 1) / 2]
}

/// Mean of the valid pixels in each valid pixel's 3×3 window; holes stay holes. Sums and
/// counts of valid pixels are taken along rows first, then down columns; `sums` holds the
/// row sums and counts.
pub fn mean3(input: &[f32], width: usize, height: usize, out: &mut [f32], sums: &mut Vec<f32>) {
    let n = width * height;
    sums.clear();
    sums.resize(2 * n, 0.0);
    let (row_sums, row_counts) = sums.split_at_mut(n);
    for v in 0..height {
        let row = &input[v * width..(v + 1) * width];
        let (s, c) = (
            &mut row_sums[v * width..(v + 1) * width],
            &mut row_counts[v * width..(v + 1) * width],
        );
        let value = |u: usize| if row[u].is_finite() { row[u] } else { 0.0 };
        let count = |u: usize| f32::from(u8::from(row[u].is_finite()));
        for u in 0..width {
            let (lo, hi) = (u.saturating_sub(1), (u + 1).min(width - 1));
            let mut sum = value(u);
            let mut k = count(u);
            if lo < u {
                sum += value(lo);
                k += count(lo);
            }
            if hi > u {
                sum += value(hi);
                k += count(hi);
            }
            s[u] = sum;
            c[u] = k;
        }
    }
    for v in 0..height {
        let (top, bottom) = (v.saturating_sub(1), (v + 1).min(height - 1));
        for u in 0..width {
            let i = v * width + u;
            let mut sum = row_sums[i];
            let mut k = row_counts[i];
            if top < v {
                sum += row_sums[top * width + u];
                k += row_counts[top * width + u];
            }
            if bottom > v {
                sum += row_sums[bottom * width + u];
                k += row_counts[bottom * width + u];
            }
            out[i] = if input[i].is_finite() {
                sum / k
            } else {
                f32::NAN
            };
        }
    }
}

/// Holes whose 5×5 window holds at least `min_neighbours` valid pixels take the window's
/// statistical mode, counted in whole millimetres (the Kinect's depth steps are a millimetre
/// or more beyond 0.6 m, so equal disparities share a bin); a tie goes to the nearer depth.
/// The filled value is one the sensor measured. Valid pixels are copied unchanged.
pub fn fill_holes_mode5(
    input: &[f32],
    width: usize,
    height: usize,
    min_neighbours: u8,
    out: &mut [f32],
) {
    let mut window = [(0i32, 0f32); 25];
    for v in 0..height {
        let rows = v.saturating_sub(2)..(v + 3).min(height);
        for u in 0..width {
            let i = v * width + u;
            if input[i].is_finite() {
                out[i] = input[i];
                continue;
            }
            let cols = u.saturating_sub(2)..(u + 3).min(width);
            let mut n = 0;
            for r in rows.clone() {
                for &z in &input[r * width + cols.start..r * width + cols.end] {
                    if z.is_finite() {
                        window[n] = ((z * 1000.0).round() as i32, z);
                        n += 1;
                    }
                }
            }
            out[i] = if n >= usize::from(min_neighbours) && n > 0 {
                mode_of(&mut window[..n])
            } else {
                f32::NAN
            };
        }
    }
}

/// The value of the most common millimetre bin (nearest bin on a tie), sorting in place.
fn mode_of(values: &mut [(i32, f32)]) -> f32 {
    for k in 1..values.len() {
        let mut j = k;
        while j > 0 && values[j - 1].0 > values[j].0 {
            values.swap(j - 1, j);
            j -= 1;
        }
    }
    let (mut best, mut best_run) = (values[0].1, 0);
    let mut start = 0;
    while start < values.len() {
        let bin = values[start].0;
        let end = start + values[start..].iter().take_while(|v| v.0 == bin).count();
        // Strictly greater: bins come nearest first, so the nearer bin keeps a tie.
        if end - start > best_run {
            best_run = end - start;
            best = values[start].1;
        }
        start = end;
    }
    best
}

/// Every `block`×`block` tile (the last row and column of tiles clipped) takes the median of
/// its valid pixels, the lower middle for an even count; a tile with none stays empty. The
/// image keeps its size, so calibration and registration hold as they are; the tiles are
/// what a decimated image would hold, and a cloud taken every `block`-th pixel keeps one
/// point per tile.
pub fn decimate_block_median(depth: &mut [f32], width: usize, height: usize, block: usize) {
    let block = block.clamp(1, MAX_DECIMATION_BLOCK);
    let mut tile = [0f32; MAX_DECIMATION_BLOCK * MAX_DECIMATION_BLOCK];
    for top in (0..height).step_by(block) {
        let rows = top..(top + block).min(height);
        for left in (0..width).step_by(block) {
            let cols = left..(left + block).min(width);
            let mut n = 0;
            for r in rows.clone() {
                for &z in &depth[r * width + cols.start..r * width + cols.end] {
                    if z.is_finite() {
                        tile[n] = z;
                        n += 1;
                    }
                }
            }
            let value = match n {
                0 => f32::NAN,
                _ => {
                    insertion_sort(&mut tile[..n]);
                    tile[(n - 1) / 2]
                }
            };
            for r in rows.clone() {
                depth[r * width + cols.start..r * width + cols.end].fill(value);
            }
        }
    }
}

/// The largest decimation tile's side.
pub const MAX_DECIMATION_BLOCK: usize = 8;

/// Sorts a window's few values; faster than a general sort at this size.
fn insertion_sort(values: &mut [f32]) {
    for k in 1..values.len() {
        let x = values[k];
        let mut j = k;
        while j > 0 && values[j - 1] > x {
            values[j] = values[j - 1];
            j -= 1;
        }
        values[j] = x;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 8;
    const H: usize = 6;

    fn plane(z: f32) -> Vec<f32> {
        vec![z; W * H]
    }

    #[test]
    fn median3_removes_a_single_outlier_and_keeps_a_step_edge_exact() {
        let mut input = plane(1.0);
        for v in 0..H {
            for u in 4..W {
                input[v * W + u] = 2.0;
            }
        }
        input[2 * W + 1] = 5.0;
        let mut out = vec![0.0; W * H];
        median3(&input, W, H, &mut out, &mut Vec::new());
        assert_eq!(out[2 * W + 1], 1.0);
        for v in 0..H {
            assert_eq!(out[v * W + 3], 1.0, "left of the edge, row {v}");
            assert_eq!(out[v * W + 4], 2.0, "right of the edge, row {v}");
        }
    }

    #[test]
    fn median3_shared_column_path_agrees_with_sorting_every_window() {
        let mut rng = crate::scene::rng::SimRng::new(3);
        let (w, h) = (37, 23);
        let input: Vec<f32> = (0..w * h)
            .map(|_| match rng.normal() > 1.5 {
                true => f32::NAN,
                false => (1.0 + 0.1 * rng.normal()) as f32,
            })
            .collect();
        let mut out = vec![0.0; w * h];
        median3(&input, w, h, &mut out, &mut Vec::new());
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                match input[i].is_finite() {
                    true => assert_eq!(out[i], median_of_valid(&input, w, h, u, v), "({u},{v})"),
                    false => assert!(out[i].is_nan()),
                }
            }
        }
    }

    #[test]
    fn median3_and_mean3_leave_holes_empty_and_ignore_them_in_windows() {
        let mut input = plane(1.0);
        input[W + 1] = f32::NAN;
        input[W + 2] = 1.3;
        let (mut median, mut mean) = (vec![0.0; W * H], vec![0.0; W * H]);
        median3(&input, W, H, &mut median, &mut Vec::new());
        mean3(&input, W, H, &mut mean, &mut Vec::new());
        assert!(median[W + 1].is_nan() && mean[W + 1].is_nan());
        // (2,2)'s window: the hole, 1.3 and seven 1.0s.
        assert!((mean[2 * W + 2] - (7.0 + 1.3) / 8.0).abs() < 1e-6);
        assert_eq!(median[2 * W + 2], 1.0);
    }

    #[test]
    fn mean3_averages_the_window_at_the_border_too() {
        let mut input = plane(0.0);
        for (i, z) in input.iter_mut().enumerate() {
            *z = (i % W) as f32;
        }
        let mut out = vec![0.0; W * H];
        mean3(&input, W, H, &mut out, &mut Vec::new());
        assert_eq!(out[0], 0.5);
        assert_eq!(out[W + 3], 3.0);
    }

    #[test]
    fn hole_fill_takes_the_most_common_depth_and_the_nearer_on_a_tie() {
        let mut input = plane(2.0);
        for z in input[..3 * W].iter_mut() {
            *z = 1.5;
        }
        input[2 * W + 3] = f32::NAN;
        let mut out = vec![0.0; W * H];
        fill_holes_mode5(&input, W, H, 3, &mut out);
        // Window rows 0..5: rows 0-2 hold 1.5 (14 valid), rows 3-4 hold 2.0 (10).
        assert_eq!(out[2 * W + 3], 1.5);
        let mut below = plane(2.0);
        for z in below[..3 * W].iter_mut() {
            *z = 1.5;
        }
        below[3 * W + 3] = f32::NAN;
        fill_holes_mode5(&below, W, H, 3, &mut out);
        // Rows 1..6 around row 3: 1.5 in rows 1-2 (10), 2.0 in rows 4-5 and row 3 (14).
        assert_eq!(out[3 * W + 3], 2.0);
        let mut even = plane(2.0);
        for z in even[..W * 3].iter_mut() {
            *z = 1.5;
        }
        for u in 0..W {
            even[3 * W + u] = f32::NAN;
        }
        // Row 3 empty: rows 1-2 of 1.5 and rows 4-5 of 2.0 tie at 10; the nearer wins.
        fill_holes_mode5(&even, W, H, 3, &mut out);
        assert_eq!(out[3 * W + 3], 1.5);
        assert_eq!(out[4 * W + 3], 2.0, "valid pixels are kept");
    }

    #[test]
    fn hole_fill_leaves_holes_with_too_few_valid_neighbours() {
        let mut input = vec![f32::NAN; W * H];
        input[0] = 1.0;
        input[1] = 1.0;
        let mut out = vec![0.0; W * H];
        fill_holes_mode5(&input, W, H, 3, &mut out);
        assert!(out[W].is_nan());
        fill_holes_mode5(&input, W, H, 2, &mut out);
        assert_eq!(out[W], 1.0);
        assert!(
            out[W + 4].is_nan(),
            "outside the 5x5 window of any valid pixel"
        );
    }

    #[test]
    fn decimation_gives_each_tile_its_median_and_keeps_empty_tiles_empty() {
        let mut depth = plane(f32::NAN);
        // Tile (0,0): 1.0, 1.2, 5.0 valid → median 1.2. Tile (2,0) has none: stays empty.
        depth[0] = 1.0;
        depth[1] = 5.0;
        depth[W] = 1.2;
        // One valid pixel in the bottom-right tile: the whole tile takes it.
        depth[5 * W + 7] = 3.0;
        decimate_block_median(&mut depth, W, H, 2);
        for i in [0, 1, W, W + 1] {
            assert_eq!(depth[i], 1.2);
        }
        assert!(depth[2].is_nan());
        assert_eq!(depth[4 * W + 6], 3.0);
        let mut odd = plane(1.0);
        decimate_block_median(&mut odd, W, H, 5);
        assert!(
            odd.iter().all(|z| *z == 1.0),
            "clipped tiles keep their value"
        );
    }
}
