//! The calibration a Kinect stores in its firmware (protocol sheet §5): the registration
//! block, pad info, const shift, and the zero-plane geometry inside the fixed parameters.
//! Parsing never trusts a length: every reply must have exactly the size libfreenect expects.

use thiserror::Error;

use crate::calib::depth_model::{DepthModel, ZeroPlane};

/// Reply data bytes (after the status word) of each read.
pub const REGISTRATION_BYTES: usize = 116;
pub const PAD_BYTES: usize = 6;
pub const CONST_SHIFT_BYTES: usize = 2;
/// Fixed parameters of a model 1414; 1473 and Kinect for Windows send 332.
pub const FIXED_PARAMS_1414_BYTES: usize = 320;
pub const FIXED_PARAMS_1473_BYTES: usize = 332;
/// Offset of the four zero-plane floats in the fixed parameters (after the status word).
pub const ZERO_PLANE_OFFSET: usize = 92;

/// The registration block's fields in wire order (each a little-endian i32).
pub const REGISTRATION_FIELDS: [&str; 29] = [
    "dx_center",
    "ax",
    "bx",
    "cx",
    "dx",
    "dx_start",
    "ay",
    "by",
    "cy",
    "dy",
    "dy_start",
    "dx_beta_start",
    "dy_beta_start",
    "rollout_blank",
    "rollout_size",
    "dx_beta_inc",
    "dy_beta_inc",
    "dxdx_start",
    "dxdy_start",
    "dydx_start",
    "dydy_start",
    "dxdxdx_start",
    "dydxdx_start",
    "dxdxdy_start",
    "dydxdy_start",
    "back_comp1",
    "dydydx_start",
    "back_comp2",
    "dydydy_start",
];

#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum CalibrationReadError {
    #[error("{item} reply has {got} data bytes, expected {expected}")]
    Size {
        item: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{item} = {value} does not fit the device's 16-bit field")]
    OutOfRange { item: &'static str, value: u32 },
    #[error("zero-plane value {name} = {value} is not a positive finite number")]
    ZeroPlane { name: &'static str, value: String },
}

fn check(item: &'static str, data: &[u8], expected: &[usize]) -> Result<(), CalibrationReadError> {
    if expected.contains(&data.len()) {
        Ok(())
    } else {
        Err(CalibrationReadError::Size {
            item,
            expected: expected[0],
            got: data.len(),
        })
    }
}

/// The registration block, fields in wire order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RegistrationInfo {
    pub values: [i32; 29],
}

impl RegistrationInfo {
    pub fn parse(data: &[u8]) -> Result<RegistrationInfo, CalibrationReadError> {
        check("registration", data, &[REGISTRATION_BYTES])?;
        let mut values = [0i32; 29];
        for (v, b) in values.iter_mut().zip(data.chunks_exact(4)) {
            *v = i32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
        Ok(RegistrationInfo { values })
    }

    /// A field by its name in [`REGISTRATION_FIELDS`].
    pub fn get(&self, name: &str) -> Option<i32> {
        REGISTRATION_FIELDS
            .iter()
            .position(|f| *f == name)
            .map(|i| self.values[i])
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        self.values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }
}

/// Rows the sensor pads or crops.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct PadInfo {
    pub start_lines: u16,
    pub end_lines: u16,
    pub cropping_lines: u16,
}

impl PadInfo {
    pub fn parse(data: &[u8]) -> Result<PadInfo, CalibrationReadError> {
        check("pad info", data, &[PAD_BYTES])?;
        let w = |i: usize| u16::from_le_bytes([data[i], data[i + 1]]);
        Ok(PadInfo {
            start_lines: w(0),
            end_lines: w(2),
            cropping_lines: w(4),
        })
    }
}

/// Reads the const shift reply.
pub fn parse_const_shift(data: &[u8]) -> Result<u16, CalibrationReadError> {
    check("const shift", data, &[CONST_SHIFT_BYTES])?;
    Ok(u16::from_le_bytes([data[0], data[1]]))
}

/// The zero-plane floats of the fixed parameters: emitter distance, IR↔RGB distance,
/// reference distance, reference pixel size, as stored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ZeroPlaneInfo {
    pub emitter_distance_cm: f32,
    pub rgb_distance_cm: f32,
    pub reference_distance_mm: f32,
    pub reference_pixel_size_mm: f32,
}

impl ZeroPlaneInfo {
    pub fn parse_fixed_params(data: &[u8]) -> Result<ZeroPlaneInfo, CalibrationReadError> {
        check(
            "fixed parameters",
            data,
            &[FIXED_PARAMS_1414_BYTES, FIXED_PARAMS_1473_BYTES],
        )?;
        let f = |k: usize| {
            let i = ZERO_PLANE_OFFSET + 4 * k;
            f32::from_le_bytes([data[i], data[i + 1], data[i + 2], data[i + 3]])
        };
        let info = ZeroPlaneInfo {
            emitter_distance_cm: f(0),
            rgb_distance_cm: f(1),
            reference_distance_mm: f(2),
            reference_pixel_size_mm: f(3),
        };
        info.check()?;
        Ok(info)
    }

    /// Every value must be a positive finite number (the depth model divides by them).
    pub fn check(&self) -> Result<(), CalibrationReadError> {
        for (name, value) in [
            ("dcmos_emitter_distance", self.emitter_distance_cm),
            ("dcmos_rcmos_distance", self.rgb_distance_cm),
            ("reference_distance", self.reference_distance_mm),
            ("reference_pixel_size", self.reference_pixel_size_mm),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(CalibrationReadError::ZeroPlane {
                    name,
                    value: value.to_string(),
                });
            }
        }
        Ok(())
    }
}

/// Everything a device told about itself at open.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceCalibration {
    pub registration: RegistrationInfo,
    pub pad: PadInfo,
    pub const_shift: u16,
    pub zero_plane: ZeroPlaneInfo,
}

impl DeviceCalibration {
    /// The per-device raw → metres model (libfreenect's `FREENECT_DEPTH_MM` arithmetic).
    pub fn depth_model(&self) -> DepthModel {
        DepthModel::Device(ZeroPlane {
            emitter_distance_cm: f64::from(self.zero_plane.emitter_distance_cm),
            reference_distance_mm: f64::from(self.zero_plane.reference_distance_mm),
            reference_pixel_size_mm: f64::from(self.zero_plane.reference_pixel_size_mm),
            const_shift: f64::from(self.const_shift),
        })
    }
}
