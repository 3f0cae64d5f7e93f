//! Arbitrary bytes as camera replies and commands: parsing must never panic or trust a length.
//! Bytes long enough to be a whole stored calibration (registration block, zero plane, const
//! shift, pad) also go through what a device's own calibration drives: the derived cameras,
//! the registration tables and one registration pass, which must refuse or survive any
//! values a damaged or hostile device (or recording) holds.
#![no_main]

use kinectd::calib::device::{PadInfo, RegistrationInfo, ZeroPlaneInfo};
use kinectd::calib::KinectCalibration;
use kinectd::frame::pointcloud::PointCloud;
use kinectd::process::registration::table::TableRegistration;
use kinectd::usb::protocol::{parse_command, parse_reply};
use libfuzzer_sys::fuzz_target;

/// Registration block, four zero-plane floats, const shift, pad lines.
const STORED: usize = 116 + 16 + 2 + 6;

fuzz_target!(|data: &[u8]| {
    if let Ok(reply) = parse_reply(data, 0x16, 0) {
        let _ = RegistrationInfo::parse(&reply.data);
        let _ = PadInfo::parse(&reply.data);
        let _ = ZeroPlaneInfo::parse_fixed_params(&reply.data);
    }
    if let Ok((header, body)) = parse_command(data) {
        assert_eq!(usize::from(header.words) * 2, body.len());
    }
    if data.len() >= STORED {
        let f = |k: usize| f32::from_le_bytes(data[116 + 4 * k..120 + 4 * k].try_into().unwrap());
        let u = |at: usize| u32::from(u16::from_le_bytes([data[at], data[at + 1]]));
        let record = kinectd::channels::schema::DeviceCalibrationMessage {
            registration_info: data[..116].to_vec(),
            emitter_distance_cm: f(0),
            rgb_distance_cm: f(1),
            reference_distance_mm: f(2),
            reference_pixel_size_mm: f(3),
            const_shift: u(132),
            pad_start_lines: u(134),
            pad_end_lines: u(136),
            pad_cropping_lines: u(138),
            ..Default::default()
        };
        let Ok(device) = record.device_calibration() else {
            return;
        };
        let Ok(calib) = KinectCalibration::from_device(&device, "fuzz") else {
            return;
        };
        let mut tables = TableRegistration::new(&calib).expect("a device calibration is 640x480");
        let metric = vec![1.5f32; 640 * 480];
        let rgb = vec![128u8; 640 * 480 * 3];
        let mut registered = vec![0f32; 640 * 480];
        let mut cloud = PointCloud::organized(640, 480);
        tables.register_and_build_cloud(&metric, Some(&rgb), &mut registered, &mut cloud);
    }
});
