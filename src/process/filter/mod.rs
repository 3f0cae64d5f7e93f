//! Depth filters, off by default: decimation, 3×3 median and mean, an edge-preserving
//! spatial filter and a temporal filter in the disparity domain, and 5×5 mode hole filling.
//! They run in the chain on metric depth, in the order given, before registration, so the
//! published and recorded depth, registered depth and clouds are all of the filtered depth;
//! the raw disparity (and a recording's raw frames) stay as the sensor sent them.

pub mod recursive;
pub mod spec;
pub mod window;

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use recursive::{SpatialFilter, TemporalFilter};
pub use spec::{FilterSpec, FilterSpecError};

/// The filters a running daemon applies, which clients may change while it runs (the
/// `/kinectd/filters` parameter); the chain picks a change up at its next frame.
#[derive(Debug, Default)]
pub struct FilterSetting {
    specs: Mutex<Vec<FilterSpec>>,
    /// Bumped by every change, so the chain checks one atomic per frame.
    generation: AtomicU64,
}

impl FilterSetting {
    pub fn new(specs: Vec<FilterSpec>) -> FilterSetting {
        FilterSetting {
            specs: Mutex::new(specs),
            generation: AtomicU64::new(0),
        }
    }

    pub fn get(&self) -> Vec<FilterSpec> {
        self.specs.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    pub fn set(&self, specs: Vec<FilterSpec>) {
        *self.specs.lock().unwrap_or_else(|p| p.into_inner()) = specs;
        self.generation.fetch_add(1, Ordering::Release);
    }

    pub fn generation(&self) -> u64 {
        self.generation.load(Ordering::Acquire)
    }
}

enum Stage {
    Decimation(usize),
    Median3,
    Mean3,
    Spatial(SpatialFilter),
    Temporal(TemporalFilter),
    HoleFill(u8),
}

/// A list of filters with the buffers they work in, allocated on the first frame and reused.
pub struct DepthFilters {
    specs: Vec<FilterSpec>,
    stages: Vec<Stage>,
    /// Where a window filter writes before its output replaces the input.
    output: Vec<f32>,
    /// The window filters' intermediate rows and sums.
    scratch: Vec<f32>,
}

impl DepthFilters {
    pub fn new(specs: &[FilterSpec]) -> DepthFilters {
        let stages = specs
            .iter()
            .map(|spec| match *spec {
                FilterSpec::Decimation { block } => Stage::Decimation(block),
                FilterSpec::Median3 => Stage::Median3,
                FilterSpec::Mean3 => Stage::Mean3,
                FilterSpec::Spatial {
                    alpha,
                    delta,
                    iterations,
                } => Stage::Spatial(SpatialFilter::new(alpha, delta, iterations)),
                FilterSpec::Temporal {
                    alpha,
                    delta,
                    persistence,
                } => Stage::Temporal(TemporalFilter::new(alpha, delta, persistence)),
                FilterSpec::HoleFill { min_neighbours } => Stage::HoleFill(min_neighbours),
            })
            .collect();
        DepthFilters {
            specs: specs.to_vec(),
            stages,
            output: Vec::new(),
            scratch: Vec::new(),
        }
    }

    pub fn specs(&self) -> &[FilterSpec] {
        &self.specs
    }

    pub fn is_empty(&self) -> bool {
        self.stages.is_empty()
    }

    /// Filters one `width`×`height` depth image in place; `sequence` is its frame number,
    /// which tells the temporal filter when frames were skipped.
    pub fn apply(&mut self, depth: &mut [f32], width: usize, height: usize, sequence: u64) {
        debug_assert_eq!(depth.len(), width * height);
        if width == 0 || height == 0 {
            return;
        }
        let output = &mut self.output;
        output.resize(depth.len(), f32::NAN);
        for stage in &mut self.stages {
            match stage {
                Stage::Decimation(block) => {
                    window::decimate_block_median(depth, width, height, *block)
                }
                Stage::Median3 => {
                    window::median3(depth, width, height, output, &mut self.scratch);
                    depth.copy_from_slice(output);
                }
                Stage::Mean3 => {
                    window::mean3(depth, width, height, output, &mut self.scratch);
                    depth.copy_from_slice(output);
                }
                Stage::Spatial(filter) => filter.apply(depth, width, height),
                Stage::Temporal(filter) => filter.apply(depth, sequence),
                Stage::HoleFill(min) => {
                    window::fill_holes_mode5(depth, width, height, *min, output);
                    depth.copy_from_slice(output);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::KinectCalibration;
    use crate::scene::render::Renderer;
    use crate::scene::Scene;
    use std::path::Path;

    /// Whether pixel `i`'s 5×5 neighbourhood of true depth is one smooth surface (no step
    /// of more than 2 % of the depth).
    fn on_a_smooth_surface(truth: &[f32], i: usize) -> bool {
        let (u, v) = ((i % 640) as isize, (i / 640) as isize);
        let z = truth[i];
        (-2..=2).all(|dv| {
            (-2..=2).all(|du| {
                let (x, y) = (u + du, v + dv);
                (0..640).contains(&x)
                    && (0..480).contains(&y)
                    && (truth[(y * 640 + x) as usize] - z).abs() < 0.02 * z
            })
        })
    }

    /// Depth error (rms, metres) against the simulator's truth over pixels valid in both,
    /// on smooth surfaces and at edges, and the share of the truth's pixels that have depth.
    fn error_against_truth(depth: &[f32], truth: &[f32]) -> (f64, f64, f64) {
        let (mut sums, mut counts, mut surfaces, mut covered) = ([0f64; 2], [0usize; 2], 0, 0);
        for (i, (z, t)) in depth.iter().zip(truth).enumerate() {
            if t.is_finite() {
                surfaces += 1;
                if z.is_finite() {
                    covered += 1;
                    let k = usize::from(!on_a_smooth_surface(truth, i));
                    sums[k] += f64::from(z - t).powi(2);
                    counts[k] += 1;
                }
            }
        }
        let rms = |k: usize| (sums[k] / counts[k] as f64).sqrt();
        (rms(0), rms(1), covered as f64 / surfaces as f64)
    }

    fn desk_frames() -> (Renderer, KinectCalibration) {
        let scene = Scene::parse(Path::new("desk.toml"), crate::scene::DESK_SCENE).unwrap();
        let calib = KinectCalibration::kinect_v1_default();
        (Renderer::new(&scene, &calib).unwrap(), calib)
    }

    fn metric(renderer: &Renderer, calib: &KinectCalibration, index: u64) -> (Vec<f32>, Vec<f32>) {
        let frame = renderer.render(index);
        let lut = calib.depth_model.lut(calib.depth_range).unwrap();
        let mut depth = vec![0f32; frame.raw_depth.len()];
        lut.apply(&frame.raw_depth, &mut depth);
        (depth, frame.true_depth)
    }

    #[test]
    fn no_filters_leave_depth_bit_identical() {
        let (renderer, calib) = desk_frames();
        let (depth, _) = metric(&renderer, &calib, 0);
        let mut filtered = depth.clone();
        DepthFilters::new(&[]).apply(&mut filtered, 640, 480, 0);
        assert!(filtered
            .iter()
            .zip(&depth)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    /// Each smoothing filter brings the simulated desk's depth closer to its true geometry
    /// (the figures are in docs/filters.md); hole filling covers more of the surfaces.
    #[test]
    fn every_filter_moves_the_desk_scene_towards_its_truth() {
        let (renderer, calib) = desk_frames();
        let (raw_depth, truth) = metric(&renderer, &calib, 0);
        let (raw_error, raw_edges, raw_cover) = error_against_truth(&raw_depth, &truth);
        println!(
            "none: rms {:.2} mm on smooth surfaces, {:.1} mm at edges, coverage {:.2} %",
            raw_error * 1e3,
            raw_edges * 1e3,
            raw_cover * 100.0
        );
        for text in ["median3", "mean3", "spatial", "temporal", "hole-fill"] {
            let mut filters = DepthFilters::new(&spec::parse_list(text).unwrap());
            let mut depth = Vec::new();
            for index in 0..8 {
                depth = metric(&renderer, &calib, index).0;
                filters.apply(&mut depth, 640, 480, index);
            }
            let (error, edges, cover) = error_against_truth(&depth, &truth);
            println!(
                "{text}: rms {:.2} mm on smooth surfaces, {:.1} mm at edges, coverage {:.2} %",
                error * 1e3,
                edges * 1e3,
                cover * 100.0
            );
            if text == "hole-fill" {
                assert!(cover > raw_cover + 0.005, "{text}: {raw_cover} -> {cover}");
                assert!(error < raw_error * 1.1, "{text}: {raw_error} -> {error}");
            } else {
                assert!(error < raw_error * 0.8, "{text}: {raw_error} -> {error}");
                assert!(cover >= raw_cover - 1e-9, "{text} opened holes");
            }
        }
    }
}
