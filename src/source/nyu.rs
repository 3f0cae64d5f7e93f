//! Reads NYU Depth V2 raw dumps (Silberman et al., ECCV 2012): libfreenect recordings of
//! raw 11-bit disparity (`d-*.pgm`, little-endian despite the PGM spec) and RGB
//! (`r-*.ppm`), either as fakenect folders with INDEX.txt or as plain `.pgm`/`.ppm` pairs.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use nalgebra::{Isometry3, Matrix3, Vector3};

use crate::calib::camera::{Distortion, PinholeCamera};
use crate::calib::depth_model::DepthModel;
use crate::calib::KinectCalibration;
use crate::fakenect;
use crate::frame::events::SideEvent;
use crate::frame::{
    Capture, DepthFormat, DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, Resolution, SourceId,
    VideoFormat, VideoMode,
};
use crate::source::fakenect::FakenectSource;
use crate::source::{FrameSource, SourceError};

/// The NYU Depth V2 toolbox's `camera_params.m`: intrinsics, the RGBDemo-style extrinsics as
/// written (R near identity, t = +25.0 mm along x), and z = 351.3 / (1092.5 − d).
// The digits are exactly those of the toolbox file.
#[allow(clippy::excessive_precision)]
pub fn nyu_toolbox_calibration() -> KinectCalibration {
    let rgb = PinholeCamera {
        width: 640,
        height: 480,
        fx: 5.188_579_011_745_018_8e2,
        fy: 5.194_696_111_212_748_5e2,
        cx: 3.255_824_494_111_903_4e2,
        cy: 2.537_361_663_340_046_5e2,
        distortion: Distortion::from_opencv(&[
            2.079_661_531_880_906_1e-1,
            -5.861_382_516_391_178_1e-1,
            7.223_136_313_588_832_9e-4,
            1.047_962_719_576_518_1e-3,
            4.985_698_668_470_510_7e-1,
        ]),
    };
    let depth = PinholeCamera {
        width: 640,
        height: 480,
        fx: 5.826_244_816_773_795_5e2,
        fy: 5.826_910_327_098_863_7e2,
        cx: 3.130_447_587_080_473_1e2,
        cy: 2.384_438_962_662_038_6e2,
        distortion: Distortion::from_opencv(&[
            -9.989_723_655_308_448_1e-2,
            3.906_532_460_276_534_4e-1,
            1.929_059_287_022_927_7e-3,
            -1.942_202_247_597_505_5e-3,
            -5.103_172_505_340_057_8e-1,
        ]),
    };
    // The toolbox's nine values, reshaped column-major as MATLAB does.
    let v = [
        9.999_779_894_082_926_3e-1,
        5.051_841_938_615_744_6e-3,
        4.301_115_201_411_869_3e-3,
        -5.035_991_948_081_098_9e-3,
        9.999_805_186_114_399_9e-1,
        -3.687_978_130_951_421_8e-3,
        -4.319_662_492_306_024_2e-3,
        3.666_236_574_848_479_8e-3,
        9.999_839_494_838_553_8e-1,
    ];
    let r = Matrix3::from_column_slice(&v);
    let t = Vector3::new(
        2.503_187_505_914_130_2e-2,
        6.623_874_700_833_010_2e-4,
        -2.934_231_293_584_641_1e-4,
    );
    let depth_to_rgb = crate::calib::isometry_from_rt(r, t)
        .unwrap_or_else(|_| Isometry3::translation(t.x, t.y, t.z));
    let mut c = KinectCalibration::kinect_v1_default();
    c.depth_camera = depth;
    c.rgb_camera = rgb;
    c.depth_to_rgb = depth_to_rgb;
    c.depth_model = DepthModel::NYU;
    c.origin =
        "NYU Depth V2 toolbox camera_params.m (R, t as written; z = 351.3/(1092.5-d))".to_string();
    c
}

enum Layout {
    Fakenect(Box<FakenectSource>),
    Pairs {
        pairs: std::vec::IntoIter<(PathBuf, PathBuf)>,
        sequence: u64,
    },
}

pub struct NyuSource {
    name: String,
    source: SourceId,
    calibration: KinectCalibration,
    layout: Layout,
    dropped: Vec<String>,
    /// Depth files of a pairs folder in the PGM standard's byte order, read as such.
    big_endian_depth: u64,
}

impl NyuSource {
    pub fn open(
        dir: &Path,
        calibration: Option<KinectCalibration>,
    ) -> Result<NyuSource, SourceError> {
        let calibration = calibration.unwrap_or_else(nyu_toolbox_calibration);
        let name = format!("nyu:{}", dir.display());
        let layout = if dir.join("INDEX.txt").is_file() {
            Layout::Fakenect(Box::new(FakenectSource::open(
                dir,
                Some(calibration.clone()),
            )?))
        } else {
            let listing = std::fs::read_dir(dir)
                .map_err(|e| SourceError::Dataset(format!("{}: {e}", dir.display())))?;
            let (mut pgm, mut ppm) = (Vec::new(), Vec::new());
            for entry in listing.filter_map(Result::ok) {
                let path = entry.path();
                match path.extension().and_then(|e| e.to_str()) {
                    Some("pgm") => pgm.push(path),
                    Some("ppm") => ppm.push(path),
                    _ => {}
                }
            }
            pgm.sort();
            ppm.sort();
            if pgm.is_empty() || pgm.len() != ppm.len() {
                return Err(SourceError::Dataset(format!(
                    "{}: an NYU raw folder holds INDEX.txt, or as many .pgm depth as .ppm RGB files (found {} and {})",
                    dir.display(),
                    pgm.len(),
                    ppm.len()
                )));
            }
            Layout::Pairs {
                pairs: pgm.into_iter().zip(ppm).collect::<Vec<_>>().into_iter(),
                sequence: 0,
            }
        };
        Ok(NyuSource {
            source: SourceId::new(&name),
            name,
            calibration,
            layout,
            dropped: Vec::new(),
            big_endian_depth: 0,
        })
    }
}

impl FrameSource for NyuSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn calibration(&self) -> &KinectCalibration {
        &self.calibration
    }

    fn next_capture(&mut self) -> Result<Option<Arc<Capture>>, SourceError> {
        let (pairs, sequence) = match &mut self.layout {
            Layout::Fakenect(f) => return f.next_capture(),
            Layout::Pairs { pairs, sequence } => (pairs, sequence),
        };
        for (pgm, ppm) in pairs.by_ref() {
            let read =
                fakenect::read_depth_file(&pgm).and_then(|d| Ok((d, fakenect::read_rgb(&ppm)?)));
            let (depth_file, (rw, rh, rgb)) = match read {
                Ok(r) => r,
                Err(e) => {
                    self.dropped.push(e.to_string());
                    continue;
                }
            };
            self.big_endian_depth += u64::from(depth_file.big_endian);
            let (dw, dh, raw) = (depth_file.width, depth_file.height, depth_file.raw);
            let info = FrameInfo {
                device_timestamp: 0,
                sequence: *sequence,
                host_monotonic: Duration::from_millis(*sequence * 1000 / 30),
                host_wall: SystemTime::UNIX_EPOCH + Duration::from_millis(*sequence * 1000 / 30),
                host_estimate: None,
                source: self.source.clone(),
            };
            *sequence += 1;
            let depth = RawDepthFrame {
                mode: DepthMode {
                    resolution: Resolution {
                        width: dw as u32,
                        height: dh as u32,
                    },
                    format: DepthFormat::Unpacked11,
                    fps: 30,
                },
                payload: raw.iter().flat_map(|v| v.to_le_bytes()).collect(),
                info: info.clone(),
            };
            let video = RawVideoFrame {
                mode: VideoMode {
                    resolution: Resolution {
                        width: rw as u32,
                        height: rh as u32,
                    },
                    format: VideoFormat::Rgb8,
                    fps: 30,
                },
                payload: rgb,
                info,
            };
            return Ok(Some(Capture::new(Arc::new(depth), Some(Arc::new(video)))));
        }
        Ok(None)
    }

    fn dropped(&self) -> &[String] {
        match &self.layout {
            Layout::Fakenect(f) => f.dropped(),
            Layout::Pairs { .. } => &self.dropped,
        }
    }

    fn side_events(&mut self) -> Vec<SideEvent> {
        match &mut self.layout {
            Layout::Fakenect(f) => f.side_events(),
            Layout::Pairs { .. } => Vec::new(),
        }
    }

    fn statistics(&self) -> Vec<String> {
        match &self.layout {
            Layout::Fakenect(f) => f.statistics(),
            Layout::Pairs { .. } if self.big_endian_depth > 0 => vec![format!(
                "nyu: {} depth files were big-endian (standard PGM, not the dumps' order) and were read as such",
                self.big_endian_depth
            )],
            Layout::Pairs { .. } => Vec::new(),
        }
    }

    fn device_record(&self) -> Option<crate::channels::schema::DeviceCalibrationMessage> {
        match &self.layout {
            Layout::Fakenect(f) => f.device_record(),
            Layout::Pairs { .. } => None,
        }
    }
}
