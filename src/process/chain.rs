//! The per-frame chain: unpack → metres → demosaic → registration → coloured point cloud,
//! on buffers that are reused frame after frame and handed on as `Arc`.

use std::sync::Arc;

use thiserror::Error;

use crate::calib::depth_model::{DepthLut, DepthModelError};
use crate::calib::KinectCalibration;
use crate::frame::image::{DepthImage, RgbImage};
use crate::frame::pointcloud::{DecimatedPoints, PointCloud, WireCloud};
use crate::frame::{Capture, DepthFormat, RawDepthFrame, RawVideoFrame, Resolution, VideoFormat};
use crate::pool::{Lease, Pool};
use crate::process::demand::Demand;
use crate::process::demosaic::{demosaic_grbg_with, DemosaicError, DemosaicMethod};
use crate::process::filter::{DepthFilters, FilterSetting, FilterSpec};
use crate::process::kernel::Kernel;
use crate::process::raw::{self, RawFormatError};
use crate::process::registration::table::{TableOutputs, TableRegistration};
use crate::process::registration::{Registration, RowProjection};

#[derive(Debug, Error)]
pub enum ProcessError {
    #[error("depth frame: {0}")]
    DepthPayload(RawFormatError),
    #[error("video frame: {0}")]
    VideoPayload(RawFormatError),
    #[error("video frame: {0}")]
    Demosaic(#[from] DemosaicError),
    #[error("depth model: {0}")]
    DepthModel(#[from] DepthModelError),
    #[error("{stream} frame is {got}, the calibration is for {expected}")]
    Resolution {
        stream: &'static str,
        expected: Resolution,
        got: Resolution,
    },
    #[error("{format:?} video cannot colour a point cloud")]
    NotColour { format: VideoFormat },
    #[error("10-bit depth has no calibrated disparity model; use the 11-bit mode")]
    TenBitDepth,
    #[error("this CPU cannot run the {} kernels", kernel.name())]
    KernelUnavailable { kernel: Kernel },
}

/// Metric depth beyond this is no measurement any Kinect made (its range ends near 10 m).
pub const MAX_METRIC_DEPTH_M: f32 = 100.0;

/// What one pass of the chain produced.
#[derive(Clone, Debug)]
pub struct ChainOutput {
    pub metric_depth: Arc<DepthImage>,
    pub registered_depth: Arc<DepthImage>,
    pub rgb: Option<Arc<RgbImage>>,
    pub cloud: Arc<PointCloud>,
    /// The cloud's valid points in their wire layout.
    pub points: Arc<WireCloud>,
}

/// What one pass produced for a demand.
struct DemandedOutput {
    metric_depth: Arc<DepthImage>,
    rgb: Option<Arc<RgbImage>>,
    registration: RegistrationProducts,
}

/// What the registration pass wrote, as demanded.
#[derive(Default)]
struct RegistrationProducts {
    registered_depth: Option<Arc<DepthImage>>,
    cloud: Option<Arc<PointCloud>>,
    points: Option<Arc<WireCloud>>,
    decimated_points: Option<Arc<DecimatedPoints>>,
}

/// How depth is registered to colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RegistrationMethod {
    /// The device's stored tables (a device's own calibration).
    DeviceTables,
    /// The calibration's pinhole cameras and extrinsics.
    Pinhole,
}

impl RegistrationMethod {
    pub fn name(self) -> &'static str {
        match self {
            RegistrationMethod::DeviceTables => "the device's registration tables",
            RegistrationMethod::Pinhole => "the calibration's pinhole cameras",
        }
    }
}

/// The processing chain for one calibration.
pub struct Chain {
    calib: KinectCalibration,
    lut: DepthLut,
    registration: Registration,
    /// Set when the calibration is a device's own: registration by its tables.
    tables: Option<TableRegistration>,
    demosaic: DemosaicMethod,
    depth_resolution: Resolution,
    rgb_resolution: Resolution,
    /// Unpacked raw values, for payloads that arrive as u16 per pixel.
    raw: Vec<u16>,
    projection: RowProjection,
    filters: DepthFilters,
    /// A setting that changes while the chain runs, and the change last applied.
    followed_filters: Option<(Arc<FilterSetting>, u64)>,
    metric: Pool<DepthImage>,
    registered: Pool<DepthImage>,
    rgb: Pool<RgbImage>,
    cloud: Pool<PointCloud>,
    points: Pool<WireCloud>,
    decimated: Pool<DecimatedPoints>,
}

impl Chain {
    /// The chain for `calib`, running the fastest kernels the CPU has.
    pub fn new(calib: &KinectCalibration, demosaic: DemosaicMethod) -> Result<Chain, ProcessError> {
        Chain::with_kernel(calib, demosaic, Kernel::detect())
    }

    /// The chain with chosen per-pixel kernels (the products are the same whichever runs).
    pub fn with_kernel(
        calib: &KinectCalibration,
        demosaic: DemosaicMethod,
        kernel: Kernel,
    ) -> Result<Chain, ProcessError> {
        let lut = calib.depth_model.lut(calib.depth_range)?;
        let tables = match TableRegistration::new(calib) {
            Some(t) => Some(
                t.with_kernel(kernel)
                    .ok_or(ProcessError::KernelUnavailable { kernel })?,
            ),
            None => None,
        };
        let registration = Registration::new(calib)
            .with_kernel(kernel)
            .ok_or(ProcessError::KernelUnavailable { kernel })?;
        let projection = registration.row_projection();
        let (dw, dh) = (registration.depth_width, registration.depth_height);
        let (rw, rh) = (registration.rgb_width, registration.rgb_height);
        Ok(Chain {
            calib: calib.clone(),
            lut,
            registration,
            tables,
            demosaic,
            depth_resolution: Resolution {
                width: dw as u32,
                height: dh as u32,
            },
            rgb_resolution: Resolution {
                width: rw as u32,
                height: rh as u32,
            },
            raw: vec![0; dw * dh],
            projection,
            filters: DepthFilters::new(&[]),
            followed_filters: None,
            metric: Pool::new(move || DepthImage::new(dw, dh)),
            registered: Pool::new(move || DepthImage::new(rw, rh)),
            rgb: Pool::new(move || RgbImage::new(rw, rh)),
            cloud: Pool::new(move || PointCloud::organized(dw, dh)),
            points: Pool::new(move || WireCloud::with_capacity(dw * dh)),
            decimated: Pool::new(DecimatedPoints::default),
        })
    }

    /// The per-pixel kernels this chain runs.
    pub fn kernel(&self) -> Kernel {
        self.registration.kernel()
    }

    /// The calibration the chain applies.
    pub fn calibration(&self) -> &KinectCalibration {
        &self.calib
    }

    pub fn registration(&self) -> &Registration {
        &self.registration
    }

    /// Which registration this chain runs: the device's tables for a device's own
    /// calibration (at 640×480 colour), the pinhole cameras otherwise.
    pub fn registration_method(&self) -> RegistrationMethod {
        match self.tables {
            Some(_) => RegistrationMethod::DeviceTables,
            None => RegistrationMethod::Pinhole,
        }
    }

    pub fn lut(&self) -> &DepthLut {
        &self.lut
    }

    /// Filters metric depth with `filters`, in order, from the next frame on.
    pub fn set_filters(&mut self, filters: &[FilterSpec]) {
        self.filters = DepthFilters::new(filters);
        self.followed_filters = None;
    }

    /// Filters metric depth with what `setting` holds at each frame.
    pub fn follow_filters(&mut self, setting: Arc<FilterSetting>) {
        self.filters = DepthFilters::new(&setting.get());
        self.followed_filters = Some((setting.clone(), setting.generation()));
    }

    /// The depth filters the chain applies.
    pub fn filters(&self) -> &[FilterSpec] {
        self.filters.specs()
    }

    /// Buffers allocated so far (stays constant in steady state).
    pub fn allocations(&self) -> usize {
        self.metric.allocations()
            + self.registered.allocations()
            + self.rgb.allocations()
            + self.cloud.allocations()
            + self.points.allocations()
            + self.decimated.allocations()
    }

    /// Runs the whole chain and attaches its products to the capture.
    pub fn attach(&mut self, capture: &Capture) -> Result<(), ProcessError> {
        self.attach_for(capture, Demand::EVERYTHING)
    }

    /// Runs what `demand` asks for (metric depth always) and attaches it to the capture.
    pub fn attach_for(&mut self, capture: &Capture, demand: Demand) -> Result<(), ProcessError> {
        let out = self.run(&capture.depth, capture.video.as_deref(), demand)?;
        let products = &capture.products;
        // A capture is processed once; if a product was already attached it stays.
        let _ = products.metric_depth.set(out.metric_depth);
        if let Some(rgb) = out.rgb {
            let _ = products.rgb.set(rgb);
        }
        let r = out.registration;
        if let Some(registered) = r.registered_depth {
            let _ = products.registered_depth.set(registered);
        }
        if let Some(cloud) = r.cloud {
            let _ = products.cloud.set(cloud);
        }
        if let Some(points) = r.points {
            let _ = products.points.set(points);
        }
        if let Some(decimated) = r.decimated_points {
            let _ = products.decimated_points.set(decimated);
        }
        Ok(())
    }

    /// Processes a depth frame and, optionally, the video frame paired with it: every
    /// product.
    pub fn process(
        &mut self,
        depth: &RawDepthFrame,
        video: Option<&RawVideoFrame>,
    ) -> Result<ChainOutput, ProcessError> {
        let out = self.run(depth, video, Demand::EVERYTHING)?;
        let r = out.registration;
        let cloud = r.cloud.expect("demanded");
        let points = r.points.unwrap_or_else(|| {
            let mut points = self.points.lease();
            points.fill_from(&cloud);
            points.share()
        });
        Ok(ChainOutput {
            metric_depth: out.metric_depth,
            registered_depth: r.registered_depth.expect("demanded"),
            rgb: out.rgb,
            cloud,
            points,
        })
    }

    fn run(
        &mut self,
        depth: &RawDepthFrame,
        video: Option<&RawVideoFrame>,
        demand: Demand,
    ) -> Result<DemandedOutput, ProcessError> {
        if depth.mode.resolution != self.depth_resolution {
            return Err(ProcessError::Resolution {
                stream: "depth",
                expected: self.depth_resolution,
                got: depth.mode.resolution,
            });
        }
        // IR frames (the IR modes) are kept raw; they colour nothing.
        let rgb = match video {
            Some(frame) if frame.mode.format.is_colour() && demand.rgb => {
                let _span = tracing::trace_span!("demosaic").entered();
                Some(self.colour_image(frame)?)
            }
            _ => None,
        };
        if let Some((setting, applied)) = &mut self.followed_filters {
            let generation = setting.generation();
            if generation != *applied {
                *applied = generation;
                self.filters = DepthFilters::new(&setting.get());
                tracing::info!(
                    "depth filters now: {}",
                    match self.filters.is_empty() {
                        true => "none".to_string(),
                        false => crate::process::filter::spec::list_text(self.filters.specs()),
                    }
                );
            }
        }
        let metres_span = tracing::trace_span!("metres").entered();
        let (kernel, lut, raw) = (self.kernel(), &self.lut, &mut self.raw);
        let filters = &mut self.filters;
        let (width, height) = (
            self.depth_resolution.width as usize,
            self.depth_resolution.height as usize,
        );
        let format = depth.mode.format;
        let metric = self.metric.fill(|m: &mut DepthImage| {
            match format {
                DepthFormat::Packed11 => raw::unpack_11bit_lookup_with(
                    kernel,
                    &depth.payload,
                    lut.table(),
                    &mut m.metres,
                ),
                DepthFormat::Unpacked11 => raw::read_unpacked_le(&depth.payload, raw).map(|()| {
                    lut.apply(raw, &mut m.metres);
                }),
                DepthFormat::Packed10 | DepthFormat::Unpacked10 => {
                    return Err(ProcessError::TenBitDepth)
                }
                DepthFormat::MetricU16 { units_per_metre } => {
                    raw::read_unpacked_le(&depth.payload, raw).map(|()| {
                        metric_from_units(raw, units_per_metre, &mut m.metres);
                    })
                }
                DepthFormat::MetricF32 => {
                    raw::read_f32_le(&depth.payload, &mut m.metres).map(|()| {
                        for z in m.metres.iter_mut() {
                            // Written so that NaN fails too: no depth, infinite or absurd
                            // depth (a damaged or hostile image) is no depth.
                            if !(*z > 0.0 && *z <= MAX_METRIC_DEPTH_M) {
                                *z = f32::NAN;
                            }
                        }
                    })
                }
            }
            .map_err(ProcessError::DepthPayload)?;
            if !filters.is_empty() {
                let _span = tracing::trace_span!("filters").entered();
                filters.apply(&mut m.metres, width, height, depth.info.sequence);
            }
            Ok(())
        })?;
        drop(metres_span);
        if !demand.registration() {
            return Ok(DemandedOutput {
                metric_depth: metric,
                rgb,
                registration: RegistrationProducts::default(),
            });
        }
        let _span = tracing::trace_span!("registration").entered();
        let rgb_pixels = rgb.as_deref().map(|i| i.data.as_slice());
        let registration = match &mut self.tables {
            Some(tables) => {
                // Only what is demanded is written: a points subscriber alone costs neither
                // the z-buffer nor the organized cloud.
                let mut registered = demand.registered_depth.then(|| self.registered.lease());
                let mut organized = demand.organized_cloud.then(|| self.cloud.lease());
                let mut points = demand.points.then(|| self.points.lease());
                let decimation = usize::from(demand.decimated_points);
                let mut decimated = (decimation > 1).then(|| self.decimated.lease());
                tables.register(
                    &metric.metres,
                    rgb_pixels,
                    TableOutputs {
                        registered: registered.as_mut().map(|r| r.metres.as_mut_slice()),
                        organized: organized.as_deref_mut(),
                        points: points.as_deref_mut(),
                        decimated: decimated.as_deref_mut().map(|d| {
                            d.decimation = decimation;
                            (&mut d.points, decimation)
                        }),
                    },
                );
                RegistrationProducts {
                    registered_depth: registered.map(Lease::share),
                    cloud: organized.map(Lease::share),
                    points: points.map(Lease::share),
                    decimated_points: decimated.map(Lease::share),
                }
            }
            None => {
                // The pinhole pass makes the registered image and the organized cloud
                // together (its occlusion test is the z-buffer). The points are left to
                // whoever sends them to take from the organized cloud, off this thread.
                let mut registered = self.registered.lease();
                let mut organized = self.cloud.lease();
                self.registration.register_and_build_cloud(
                    &metric.metres,
                    rgb_pixels,
                    &mut registered.metres,
                    &mut organized,
                    &mut self.projection,
                );
                RegistrationProducts {
                    registered_depth: demand.registered_depth.then(|| registered.share()),
                    cloud: (demand.organized_cloud || demand.points || demand.decimated_points > 0)
                        .then(|| organized.share()),
                    points: None,
                    decimated_points: None,
                }
            }
        };
        Ok(DemandedOutput {
            metric_depth: metric,
            rgb,
            registration,
        })
    }

    /// The RGB image of a video frame: demosaiced, converted or copied.
    fn colour_image(&mut self, frame: &RawVideoFrame) -> Result<Arc<RgbImage>, ProcessError> {
        if frame.mode.resolution != self.rgb_resolution {
            return Err(ProcessError::Resolution {
                stream: "video",
                expected: self.rgb_resolution,
                got: frame.mode.resolution,
            });
        }
        let (w, h) = (
            self.rgb_resolution.width as usize,
            self.rgb_resolution.height as usize,
        );
        let (method, kernel) = (self.demosaic, self.kernel());
        let format = frame.mode.format;
        let expected = format.frame_bytes(frame.mode.resolution);
        if frame.payload.len() != expected {
            return Err(ProcessError::VideoPayload(RawFormatError::PackedLength {
                pixels: w * h,
                expected,
                got: frame.payload.len(),
            }));
        }
        self.rgb.fill(|img: &mut RgbImage| match format {
            VideoFormat::BayerGrbg => {
                demosaic_grbg_with(&frame.payload, w, h, method, kernel, &mut img.data)
                    .map_err(Into::into)
            }
            VideoFormat::Rgb8 => {
                img.data.copy_from_slice(&frame.payload);
                Ok(())
            }
            VideoFormat::Uyvy => {
                raw::uyvy_to_rgb(&frame.payload, &mut img.data);
                Ok(())
            }
            VideoFormat::Ir8 | VideoFormat::Ir10Packed => Err(ProcessError::NotColour { format }),
        })
    }
}

/// The chain run only for the products a conversion records (`kinectd sim`, `import`): no
/// chain at all when it records none. A capture the chain cannot process keeps its raw
/// frames only (its products are absent, which the recording's message counts show).
pub struct ProductsPass {
    chain: Option<Chain>,
}

impl ProductsPass {
    /// A pass that computes the products when `wanted` (a conversion records some).
    pub fn new(wanted: bool, calib: &KinectCalibration) -> Result<ProductsPass, ProcessError> {
        Ok(ProductsPass {
            chain: match wanted {
                true => Some(Chain::new(calib, DemosaicMethod::default())?),
                false => None,
            },
        })
    }

    pub fn attach(&mut self, capture: &Capture) {
        if let Some(chain) = self.chain.as_mut() {
            if let Err(e) = chain.attach(capture) {
                tracing::warn!("capture {}: no products: {e}", capture.depth.info.sequence);
            }
        }
    }
}

/// Metric depth from integer units; 0 (the datasets' "no depth") becomes NaN.
fn metric_from_units(units: &[u16], units_per_metre: u32, out: &mut [f32]) {
    let scale = 1.0 / units_per_metre.max(1) as f32;
    for (u, z) in units.iter().zip(out.iter_mut()) {
        *z = if *u == 0 {
            f32::NAN
        } else {
            f32::from(*u) * scale
        };
    }
}
