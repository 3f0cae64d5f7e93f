//! The recursive filters, which work in the disparity domain as librealsense's do: the
//! Kinect's noise and its quantisation are uniform in disparity, not in depth, so one step
//! threshold (`delta`) tells noise from an edge at every range. The domain is inverse depth in
//! the Kinect's raw disparity units (one unit ≈ 3 mm at 1 m, ≈ 12 mm at 2 m).

/// The Kinect's raw disparity changes by one unit per this fraction of an inverse metre
/// (the reciprocal model's slope, 1 / 0.0030711 m⁻¹): disparity = this / depth.
pub const DISPARITY_UNITS_PER_INVERSE_METRE: f32 = 325.616;

fn to_disparity(depth: &[f32], disparity: &mut [f32]) {
    for (z, d) in depth.iter().zip(disparity.iter_mut()) {
        *d = DISPARITY_UNITS_PER_INVERSE_METRE / *z;
    }
}

fn to_depth(disparity: &[f32], depth: &mut [f32]) {
    for (d, z) in disparity.iter().zip(depth.iter_mut()) {
        *z = DISPARITY_UNITS_PER_INVERSE_METRE / *d;
    }
}

/// Rows smoothed side by side in the spatial filter's row passes.
const ROW_BAND: usize = 8;

/// `alpha`-weighted blend of a pixel with its already smoothed neighbour, unless either is a
/// hole or they differ by `delta` or more (an edge). NaN fails the comparison, so holes pass.
#[inline]
fn blend(current: f32, previous: f32, alpha: f32, delta: f32) -> f32 {
    if (current - previous).abs() < delta {
        previous + alpha * (current - previous)
    } else {
        current
    }
}

/// Edge-preserving spatial smoothing: exponential smoothing left→right, right→left,
/// top→bottom and bottom→top, `iterations` times, that stops at holes and at steps of
/// `delta` or more. Holes stay holes.
pub struct SpatialFilter {
    alpha: f32,
    delta: f32,
    iterations: u8,
    disparity: Vec<f32>,
}

impl SpatialFilter {
    pub fn new(alpha: f32, delta: f32, iterations: u8) -> SpatialFilter {
        SpatialFilter {
            alpha,
            delta,
            iterations,
            disparity: Vec::new(),
        }
    }

    pub fn apply(&mut self, depth: &mut [f32], width: usize, height: usize) {
        let (alpha, delta) = (self.alpha, self.delta);
        self.disparity.resize(depth.len(), f32::NAN);
        let d = &mut self.disparity[..];
        to_disparity(depth, d);
        for _ in 0..self.iterations {
            // Rows a band at a time, a column of the band after another: each row is a chain
            // of dependent steps, and interleaving independent rows lets the CPU overlap them.
            for band in d.chunks_mut(width * ROW_BAND) {
                let rows = band.len() / width;
                for u in 1..width {
                    for r in 0..rows {
                        let i = r * width + u;
                        band[i] = blend(band[i], band[i - 1], alpha, delta);
                    }
                }
                for u in (0..width - 1).rev() {
                    for r in 0..rows {
                        let i = r * width + u;
                        band[i] = blend(band[i], band[i + 1], alpha, delta);
                    }
                }
            }
            // Columns a row at a time, so every pass walks memory in order.
            for v in 1..height {
                let (above, rest) = d.split_at_mut(v * width);
                let above = &above[(v - 1) * width..];
                for (z, prev) in rest[..width].iter_mut().zip(above) {
                    *z = blend(*z, *prev, alpha, delta);
                }
            }
            for v in (0..height - 1).rev() {
                let (upper, below) = d.split_at_mut((v + 1) * width);
                let row = &mut upper[v * width..];
                for (z, prev) in row.iter_mut().zip(&below[..width]) {
                    *z = blend(*z, *prev, alpha, delta);
                }
            }
        }
        to_depth(d, depth);
    }
}

/// Exponential smoothing over frames per pixel, restarted at a step of `delta` or more
/// (something moved). With `persistence` N > 0, a hole takes the pixel's last value when the
/// pixel was valid in at least N of the last 8 frames (this one included), so flickering
/// pixels stay filled while real holes open. A break in the frame sequence (dropped frames, a
/// loop, a replugged device) starts the history again.
pub struct TemporalFilter {
    alpha: f32,
    delta: f32,
    persistence: u8,
    /// The last smoothed disparity per pixel (NaN where none has been seen).
    previous: Vec<f32>,
    /// One bit per frame, newest lowest: whether the pixel was valid.
    history: Vec<u8>,
    last_sequence: Option<u64>,
}

impl TemporalFilter {
    pub fn new(alpha: f32, delta: f32, persistence: u8) -> TemporalFilter {
        TemporalFilter {
            alpha,
            delta,
            persistence,
            previous: Vec::new(),
            history: Vec::new(),
            last_sequence: None,
        }
    }

    pub fn apply(&mut self, depth: &mut [f32], sequence: u64) {
        let consecutive = self.last_sequence.and_then(|s| s.checked_add(1)) == Some(sequence);
        if !consecutive || self.previous.len() != depth.len() {
            self.previous.clear();
            self.previous.resize(depth.len(), f32::NAN);
            self.history.clear();
            self.history.resize(depth.len(), 0);
        }
        self.last_sequence = Some(sequence);
        let (alpha, delta, persistence) = (self.alpha, self.delta, u32::from(self.persistence));
        for ((z, previous), history) in depth
            .iter_mut()
            .zip(self.previous.iter_mut())
            .zip(self.history.iter_mut())
        {
            let current = DISPARITY_UNITS_PER_INVERSE_METRE / *z;
            let valid = current.is_finite();
            *history = (*history << 1) | u8::from(valid);
            if valid && (current - *previous).abs() < delta {
                *previous += alpha * (current - *previous);
                *z = DISPARITY_UNITS_PER_INVERSE_METRE / *previous;
            } else if valid {
                // A new value (or the first): kept exactly as measured.
                *previous = current;
            } else if persistence > 0 && previous.is_finite() && history.count_ones() >= persistence
            {
                *z = DISPARITY_UNITS_PER_INVERSE_METRE / *previous;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::rng::SimRng;

    const W: usize = 64;
    const H: usize = 48;

    /// A wall at 2 m on the left half and one at 1 m on the right, with disparity noise of
    /// `sigma` units.
    fn two_walls(sigma: f32, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut rng = SimRng::new(seed);
        let truth: Vec<f32> = (0..W * H)
            .map(|i| if i % W < W / 2 { 2.0 } else { 1.0 })
            .collect();
        let noisy = truth
            .iter()
            .map(|z| {
                let d = DISPARITY_UNITS_PER_INVERSE_METRE / z + sigma * rng.normal() as f32;
                DISPARITY_UNITS_PER_INVERSE_METRE / d
            })
            .collect();
        (truth, noisy)
    }

    fn rms_error(a: &[f32], truth: &[f32]) -> f32 {
        let n = a.len() as f32;
        (a.iter()
            .zip(truth)
            .map(|(z, t)| (z - t) * (z - t))
            .sum::<f32>()
            / n)
            .sqrt()
    }

    #[test]
    fn spatial_smoothing_cuts_noise_and_keeps_the_edge_between_walls() {
        let (truth, mut depth) = two_walls(1.0, 7);
        let before = rms_error(&depth, &truth);
        SpatialFilter::new(0.5, 8.0, 2).apply(&mut depth, W, H);
        let after = rms_error(&depth, &truth);
        assert!(after < before / 2.0, "rms {before} -> {after}");
        for v in 0..H {
            let left = depth[v * W + W / 2 - 1];
            let right = depth[v * W + W / 2];
            assert!((left - 2.0).abs() < 0.02, "row {v}: {left}");
            assert!((right - 1.0).abs() < 0.01, "row {v}: {right}");
        }
    }

    #[test]
    fn spatial_smoothing_leaves_holes_and_does_not_blend_across_them() {
        let mut depth = vec![1.0f32; W * H];
        for v in 0..H {
            depth[v * W + 10] = f32::NAN;
            for z in depth[v * W + 11..v * W + W].iter_mut() {
                *z = 1.01;
            }
        }
        SpatialFilter::new(0.5, 8.0, 2).apply(&mut depth, W, H);
        assert!(depth[10].is_nan());
        assert!((depth[9] - 1.0).abs() < 1e-5 && (depth[11] - 1.01).abs() < 1e-5);
    }

    #[test]
    fn temporal_smoothing_converges_on_a_still_scene() {
        let mut filter = TemporalFilter::new(0.4, 8.0, 0);
        let (truth, first) = two_walls(1.0, 1);
        let single = rms_error(&first, &truth);
        let mut depth = first;
        for frame in 0..20 {
            depth = two_walls(1.0, 100 + frame).1;
            filter.apply(&mut depth, frame);
        }
        let smoothed = rms_error(&depth, &truth);
        assert!(smoothed < single / 1.6, "rms {single} -> {smoothed}");
    }

    #[test]
    fn temporal_smoothing_follows_a_move_at_once() {
        let mut filter = TemporalFilter::new(0.4, 8.0, 0);
        let mut near = vec![1.0f32; 4];
        filter.apply(&mut near, 0);
        let mut far = vec![2.0f32; 4];
        filter.apply(&mut far, 1);
        assert_eq!(far, vec![2.0; 4]);
    }

    #[test]
    fn persistence_fills_flicker_but_not_a_hole_that_stays_open() {
        let mut filter = TemporalFilter::new(0.4, 8.0, 3);
        for s in 0..4 {
            filter.apply(&mut [1.5f32], s);
        }
        let mut flicker = [f32::NAN];
        filter.apply(&mut flicker, 4);
        assert!((flicker[0] - 1.5).abs() < 1e-6, "{}", flicker[0]);
        let mut open = [f32::NAN];
        for s in 5..10 {
            open[0] = f32::NAN;
            filter.apply(&mut open, s);
        }
        assert!(open[0].is_nan(), "valid in 0 of the last 8 frames");
        let mut plain = TemporalFilter::new(0.4, 8.0, 0);
        plain.apply(&mut [1.5f32], 0);
        let mut hole = [f32::NAN];
        plain.apply(&mut hole, 1);
        assert!(hole[0].is_nan(), "persistence off keeps holes");
    }

    #[test]
    fn a_break_in_the_sequence_restarts_the_history() {
        let mut filter = TemporalFilter::new(0.4, 8.0, 3);
        for s in 0..4 {
            filter.apply(&mut [1.5f32], s);
        }
        let mut after_gap = [1.505f32];
        filter.apply(&mut after_gap, 9);
        assert_eq!(
            after_gap[0], 1.505,
            "not blended with frames before the gap"
        );
        let mut hole = [f32::NAN];
        filter.apply(&mut hole, 10);
        assert!(hole[0].is_nan(), "one valid frame since the gap is below 3");
    }
}
