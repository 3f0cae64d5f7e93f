//! Plain image containers used as processing products: metric depth and 8-bit RGB.

/// Depth in metres, row-major; `NaN` marks pixels without a measurement (REP 118 style).
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    pub width: usize,
    pub height: usize,
    pub metres: Vec<f32>,
}

impl DepthImage {
    pub fn new(width: usize, height: usize) -> DepthImage {
        DepthImage {
            width,
            height,
            metres: vec![f32::NAN; width * height],
        }
    }

    pub fn at(&self, u: usize, v: usize) -> f32 {
        self.metres[v * self.width + u]
    }

    /// Number of pixels that hold a measurement.
    pub fn valid_count(&self) -> usize {
        self.metres.iter().filter(|z| z.is_finite()).count()
    }
}

/// 8-bit RGB, interleaved, row-major (`rgb8` in ROS / Foxglove terms).
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    pub fn new(width: usize, height: usize) -> RgbImage {
        RgbImage {
            width,
            height,
            data: vec![0; width * height * 3],
        }
    }

    pub fn pixel(&self, u: usize, v: usize) -> [u8; 3] {
        let i = (v * self.width + u) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
}

/// 8- or 16-bit single-channel image (IR).
#[derive(Clone, Debug, PartialEq)]
pub struct MonoImage<T> {
    pub width: usize,
    pub height: usize,
    pub data: Vec<T>,
}
