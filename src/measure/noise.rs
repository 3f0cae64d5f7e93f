//! The Kinect v1's depth noise, for the uncertainty of what is measured from its points: a
//! single pixel's depth scatters by σ = 1.4·10⁻³·Z² m (Khoshelham and Elberink 2012, the
//! simulator's default), and disparity steps of 0.00307·Z² m quantise it further (the
//! reciprocal model's slope; uniform over a step: step/√12).

/// One disparity step, in depth, is this times Z² (metres).
pub const DISPARITY_STEP_PER_Z2: f64 = 0.003_071_1;

/// Both terms grow with Z², so one pixel's 1σ is this times Z²:
/// √((1.4·10⁻³)² + (0.0030711/√12)²).
pub const PIXEL_SIGMA_PER_Z2: f64 = 1.657_097e-3;

/// The depth noise of one pixel at depth `z` (metres), 1σ.
pub fn pixel_depth_sigma(z: f64) -> f64 {
    PIXEL_SIGMA_PER_Z2 * z * z
}

/// How well the distance of a plane at depth `z` is known from `points` points that fit it
/// with `rms_m` scatter: the larger of the observed and the modelled scatter, over √points.
pub fn plane_depth_sigma(z: f64, rms_m: f64, points: usize) -> f64 {
    rms_m.max(pixel_depth_sigma(z)) / (points.max(1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_per_z2_constant_combines_scatter_and_quantisation() {
        let scatter: f64 = 1.4e-3;
        let quantisation = DISPARITY_STEP_PER_Z2 / 12f64.sqrt();
        let combined = (scatter * scatter + quantisation * quantisation).sqrt();
        assert!((PIXEL_SIGMA_PER_Z2 - combined).abs() < 1e-9, "{combined}");
    }

    #[test]
    fn depth_noise_grows_with_the_square_of_depth() {
        let (one, two) = (pixel_depth_sigma(1.0), pixel_depth_sigma(2.0));
        assert!((two / one - 4.0).abs() < 1e-12);
        assert!((one - 1.65e-3).abs() < 0.05e-3, "{one}");
        assert!(plane_depth_sigma(1.0, 0.0, 100) < one / 9.9);
    }
}
