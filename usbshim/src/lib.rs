//! A stand-in for libusb-1.0, loaded with `LD_PRELOAD`, that puts kinectd's emulated Kinect
//! (camera and model 1414 motor) where programs built on libfreenect look for a real one.
//! It exports the subset of libusb's C ABI that libfreenect uses, with libusb.h's layouts.
//!
//! Configuration (environment): `KINECTD_SHIM_SCENE` — a scene file for the emulated camera
//! (the bundled desk scene otherwise); `KINECTD_SHIM_SERIAL` — its serial number;
//! `KINECTD_SHIM_LOG` — a file to append every motor-device request to (tests read it);
//! `KINECTD_SHIM_PERSONALITY` — whose calibration replies the camera gives and which model it
//! is (`xbox-1414-2010`, `openiss-2017`, with `+1473` or `+k4w` for those models; a 1414 comes
//! with its motor device, the others with an audio device running its firmware);
//! `KINECTD_SHIM_DROP` — packets the camera never sends, as `depth:FRAME:PACKET` or
//! `video:FRAME:PACKET`, comma-separated (fault injection);
//! `KINECTD_SHIM_DEPTH_FILES` — instead of a scene, real depth frames to stream in turn:
//! comma-separated fakenect/NYU-style PGMs of raw 11-bit disparity (little-endian u16), with
//! `KINECTD_SHIM_BAYER_FILE` — a raw 640×480 GRBG mosaic streamed as every video frame.
//!
//! Isochronous transfers complete inside `libusb_handle_events*`: each pending transfer is
//! filled slot by slot (slot stride = length / packets) with packets the emulator produced,
//! then its callback runs, with the shim's lock released so the callback may resubmit.
//!
//! The exported functions are `unsafe`: the caller must keep libusb's contract (pointers
//! valid for the call, transfers alive until their callback). Every `unsafe` block inside
//! dereferences such a pointer, or one this library allocated and handed out.

#![allow(non_camel_case_types, non_snake_case)]
#![deny(unsafe_op_in_unsafe_fn)]
// Each function's safety contract is libusb's own (libusb.h), summarised above.
#![allow(clippy::missing_safety_doc)]

use std::collections::{HashMap, VecDeque};
use std::ffi::{c_char, c_int, c_uchar, c_uint, c_void, CStr};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::Duration;

use kinectd::calib::KinectCalibration;
use kinectd::scene::render::Renderer;
use kinectd::scene::Scene;
use kinectd::source::device::SceneSupplier;
use kinectd::usb::emulated_head::{EmulatedAudio, EmulatedMotor};
use kinectd::usb::emulator::{
    EmulatedKinect, EmulatorOptions, Fault, FaultAt, FrameSupplier, Pacing, Personality,
};
use kinectd::usb::iso::StreamKind;
use kinectd::usb::transport::{ControlSetup, IsoConfig, IsoPacketStatus, UsbDevice, UsbError};

const LIBUSB_SUCCESS: c_int = 0;
const LIBUSB_ERROR_IO: c_int = -1;
const LIBUSB_ERROR_INVALID_PARAM: c_int = -2;
const LIBUSB_ERROR_ACCESS: c_int = -3;
const LIBUSB_ERROR_NO_DEVICE: c_int = -4;
const LIBUSB_ERROR_NOT_FOUND: c_int = -5;
const LIBUSB_ERROR_BUSY: c_int = -6;
const LIBUSB_ERROR_TIMEOUT: c_int = -7;
const LIBUSB_ERROR_PIPE: c_int = -9;
const LIBUSB_ERROR_NO_MEM: c_int = -11;
const LIBUSB_ERROR_NOT_SUPPORTED: c_int = -12;

const LIBUSB_TRANSFER_COMPLETED: c_int = 0;
const LIBUSB_TRANSFER_CANCELLED: c_int = 3;
const LIBUSB_TRANSFER_NO_DEVICE: c_int = 5;
const LIBUSB_TRANSFER_TYPE_ISOCHRONOUS: u8 = 1;

#[repr(C)]
pub struct libusb_device_descriptor {
    bLength: u8,
    bDescriptorType: u8,
    bcdUSB: u16,
    bDeviceClass: u8,
    bDeviceSubClass: u8,
    bDeviceProtocol: u8,
    bMaxPacketSize0: u8,
    idVendor: u16,
    idProduct: u16,
    bcdDevice: u16,
    iManufacturer: u8,
    iProduct: u8,
    iSerialNumber: u8,
    bNumConfigurations: u8,
}

#[repr(C)]
pub struct libusb_interface_descriptor {
    bLength: u8,
    bDescriptorType: u8,
    bInterfaceNumber: u8,
    bAlternateSetting: u8,
    bNumEndpoints: u8,
    bInterfaceClass: u8,
    bInterfaceSubClass: u8,
    bInterfaceProtocol: u8,
    iInterface: u8,
    endpoint: *const c_void,
    extra: *const c_uchar,
    extra_length: c_int,
}

#[repr(C)]
pub struct libusb_interface {
    altsetting: *const libusb_interface_descriptor,
    num_altsetting: c_int,
}

#[repr(C)]
pub struct libusb_config_descriptor {
    bLength: u8,
    bDescriptorType: u8,
    wTotalLength: u16,
    bNumInterfaces: u8,
    bConfigurationValue: u8,
    iConfiguration: u8,
    bmAttributes: u8,
    MaxPower: u8,
    interface: *const libusb_interface,
    extra: *const c_uchar,
    extra_length: c_int,
}

#[repr(C)]
pub struct libusb_iso_packet_descriptor {
    length: c_uint,
    actual_length: c_uint,
    status: c_int,
}

pub type libusb_transfer_cb_fn = extern "C" fn(*mut libusb_transfer);

#[repr(C)]
pub struct libusb_transfer {
    dev_handle: *mut libusb_device_handle,
    flags: u8,
    endpoint: c_uchar,
    transfer_type: c_uchar,
    timeout: c_uint,
    status: c_int,
    length: c_int,
    actual_length: c_int,
    callback: Option<libusb_transfer_cb_fn>,
    user_data: *mut c_void,
    buffer: *mut c_uchar,
    num_iso_packets: c_int,
    iso_packet_desc: [libusb_iso_packet_descriptor; 0],
}

/// Opaque to callers: a device is its index in the shim's table, plus one.
pub struct libusb_device {
    index: usize,
}

pub struct libusb_device_handle {
    index: usize,
}

pub struct libusb_context {
    _private: u8,
}

/// An emulated USB device and what libfreenect needs to know of it.
struct ShimDevice {
    device: Box<dyn UsbDevice>,
    product_id: u16,
    bcd_device: u16,
    serial: String,
    /// The `libusb_device` handed out for it (stable address for the shim's life).
    handle: Box<libusb_device>,
    /// Packets received from the emulator and not yet placed in a transfer, per endpoint.
    queued: HashMap<u8, VecDeque<(IsoPacketStatus, Vec<u8>)>>,
    iso_started: Vec<u8>,
}

/// A transfer libfreenect submitted; raw pointer kept as an address so the state is `Send`.
#[derive(Clone, Copy, PartialEq, Eq)]
struct Pending {
    transfer: usize,
    device: usize,
    endpoint: u8,
    cancelled: bool,
}

struct Shim {
    devices: Vec<ShimDevice>,
    pending: Vec<Pending>,
    context: Box<libusb_context>,
    hub: Box<libusb_device>,
}

fn build() -> Result<Shim, String> {
    let scene = match std::env::var_os("KINECTD_SHIM_SCENE") {
        Some(p) => Scene::load(Path::new(&p)).map_err(|e| e.to_string())?,
        None => Scene::parse(Path::new("desk.toml"), kinectd::scene::DESK_SCENE)
            .map_err(|e| e.to_string())?,
    };
    let serial = std::env::var("KINECTD_SHIM_SERIAL").unwrap_or_else(|_| "EMULATED00000001".into());
    let name =
        std::env::var("KINECTD_SHIM_PERSONALITY").unwrap_or_else(|_| "xbox-1414-2010".into());
    let personality =
        Personality::by_name(&name).ok_or_else(|| format!("unknown personality `{name}`"))?;
    let is_1414 = personality.is_1414();
    let stored = personality
        .device_calibration()
        .map_err(|e| e.to_string())?;
    let mut calib = KinectCalibration::kinect_v1_default();
    calib.depth_model = stored.depth_model();
    let supplier: Box<dyn FrameSupplier> = match std::env::var("KINECTD_SHIM_DEPTH_FILES") {
        Ok(files) => {
            let depth: Vec<PathBuf> = files
                .split(',')
                .filter(|p| !p.is_empty())
                .map(PathBuf::from)
                .collect();
            let bayer = std::env::var_os("KINECTD_SHIM_BAYER_FILE").map(PathBuf::from);
            Box::new(
                kinectd::usb::recorded_frames::RecordedFrames::load(&depth, bayer.as_deref())
                    .map_err(|e| format!("KINECTD_SHIM_DEPTH_FILES: {e}"))?,
            )
        }
        Err(_) => Box::new(SceneSupplier::new(
            Renderer::new(&scene, &calib).map_err(|e| e.to_string())?,
        )),
    };
    let options = EmulatorOptions {
        serial: serial.clone(),
        pacing: Pacing::RealTime,
        faults: dropped_packets()?,
        ..EmulatorOptions::default()
    };
    let camera = EmulatedKinect::new(personality, supplier, options);
    let (camera_pid, camera_bcd) = (camera.info().product_id, camera.info().bcd_device);
    let head: Box<dyn UsbDevice> = if is_1414 {
        Box::new(EmulatedMotor::new(&serial))
    } else {
        Box::new(EmulatedAudio::new(&serial, true))
    };
    let (head_pid, head_bcd) = (head.info().product_id, head.info().bcd_device);
    let device = |index: usize, device: Box<dyn UsbDevice>, product_id, bcd_device| ShimDevice {
        device,
        product_id,
        bcd_device,
        serial: serial.clone(),
        handle: Box::new(libusb_device { index }),
        queued: HashMap::new(),
        iso_started: Vec::new(),
    };
    Ok(Shim {
        devices: vec![
            device(0, Box::new(camera), camera_pid, camera_bcd),
            device(1, head, head_pid, head_bcd),
        ],
        pending: Vec::new(),
        context: Box::new(libusb_context { _private: 0 }),
        hub: Box::new(libusb_device { index: usize::MAX }),
    })
}

/// Parses `KINECTD_SHIM_DROP`.
fn dropped_packets() -> Result<Vec<FaultAt>, String> {
    let Ok(spec) = std::env::var("KINECTD_SHIM_DROP") else {
        return Ok(Vec::new());
    };
    spec.split(',')
        .filter(|s| !s.is_empty())
        .map(|item| {
            let parts: Vec<&str> = item.split(':').collect();
            let bad = || format!("KINECTD_SHIM_DROP: `{item}` is not STREAM:FRAME:PACKET");
            let [stream, frame, packet] = parts[..] else {
                return Err(bad());
            };
            let stream = match stream {
                "depth" => StreamKind::Depth,
                "video" => StreamKind::Video,
                _ => return Err(bad()),
            };
            Ok(FaultAt {
                stream,
                frame: frame.parse().map_err(|_| bad())?,
                packet: packet.parse().map_err(|_| bad())?,
                fault: Fault::Drop,
            })
        })
        .collect()
}

fn shim() -> MutexGuard<'static, Shim> {
    static SHIM: OnceLock<Mutex<Shim>> = OnceLock::new();
    let m = SHIM.get_or_init(|| {
        Mutex::new(build().unwrap_or_else(|e| {
            eprintln!("kinectd-usbshim: cannot build the emulated Kinect: {e}");
            std::process::abort()
        }))
    });
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn error_code(e: &UsbError) -> c_int {
    match e {
        UsbError::NoDevice => LIBUSB_ERROR_NO_DEVICE,
        UsbError::Access => LIBUSB_ERROR_ACCESS,
        UsbError::Busy => LIBUSB_ERROR_BUSY,
        UsbError::Timeout => LIBUSB_ERROR_TIMEOUT,
        UsbError::Pipe => LIBUSB_ERROR_PIPE,
        UsbError::Other(_) => LIBUSB_ERROR_IO,
    }
}

fn device_index(dev: *const libusb_device) -> Option<usize> {
    // SAFETY: `dev` is null or one of the `libusb_device`s this library handed out, which
    // live as long as the shim.
    unsafe { dev.as_ref() }
        .map(|d| d.index)
        .filter(|i| *i != usize::MAX)
}

fn handle_index(h: *const libusb_device_handle) -> Option<usize> {
    // SAFETY: `h` is null or a handle `libusb_open` allocated and `libusb_close` not yet freed.
    unsafe { h.as_ref() }.map(|h| h.index)
}

#[no_mangle]
pub unsafe extern "C" fn libusb_init(ctx: *mut *mut libusb_context) -> c_int {
    let mut s = shim();
    if !ctx.is_null() {
        // SAFETY: the caller passes a valid out-pointer.
        unsafe { *ctx = &mut *s.context as *mut libusb_context };
    }
    LIBUSB_SUCCESS
}

#[no_mangle]
pub unsafe extern "C" fn libusb_exit(_ctx: *mut libusb_context) {}

#[no_mangle]
pub unsafe extern "C" fn libusb_get_device_list(
    _ctx: *mut libusb_context,
    list: *mut *mut *mut libusb_device,
) -> isize {
    let mut s = shim();
    let mut pointers: Vec<*mut libusb_device> = s
        .devices
        .iter_mut()
        .map(|d| &mut *d.handle as *mut libusb_device)
        .collect();
    let count = pointers.len() as isize;
    pointers.push(std::ptr::null_mut());
    let boxed = pointers.into_boxed_slice();
    if list.is_null() {
        return LIBUSB_ERROR_INVALID_PARAM as isize;
    }
    // SAFETY: valid out-pointer from the caller; the array is freed by libusb_free_device_list.
    unsafe { *list = Box::into_raw(boxed) as *mut *mut libusb_device };
    count
}

#[no_mangle]
pub unsafe extern "C" fn libusb_free_device_list(list: *mut *mut libusb_device, _unref: c_int) {
    if list.is_null() {
        return;
    }
    let len = shim().devices.len() + 1;
    // SAFETY: `list` came from libusb_get_device_list with exactly this length.
    unsafe { drop(Box::from_raw(std::ptr::slice_from_raw_parts_mut(list, len))) };
}

#[no_mangle]
pub unsafe extern "C" fn libusb_get_device_descriptor(
    dev: *mut libusb_device,
    desc: *mut libusb_device_descriptor,
) -> c_int {
    let Some(i) = device_index(dev) else {
        return LIBUSB_ERROR_INVALID_PARAM;
    };
    let s = shim();
    let d = &s.devices[i];
    let value = libusb_device_descriptor {
        bLength: 18,
        bDescriptorType: 1,
        bcdUSB: 0x0200,
        bDeviceClass: 0,
        bDeviceSubClass: 0,
        bDeviceProtocol: 0,
        bMaxPacketSize0: 64,
        idVendor: 0x045E,
        idProduct: d.product_id,
        bcdDevice: d.bcd_device,
        iManufacturer: 1,
        iProduct: 2,
        iSerialNumber: 3,
        bNumConfigurations: 1,
    };
    // SAFETY: valid out-pointer from the caller.
    unsafe { desc.write(value) };
    LIBUSB_SUCCESS
}

/// An immutable C structure shared with callers.
struct Shared<T>(T);
// SAFETY: only ever read; the raw pointers inside point at other immutable statics or null.
unsafe impl<T> Sync for Shared<T> {}

static INTERFACE_DESCRIPTOR: Shared<libusb_interface_descriptor> =
    Shared(libusb_interface_descriptor {
        bLength: 9,
        bDescriptorType: 4,
        bInterfaceNumber: 0,
        bAlternateSetting: 0,
        bNumEndpoints: 0,
        bInterfaceClass: 0xFF,
        bInterfaceSubClass: 0xFF,
        bInterfaceProtocol: 0xFF,
        iInterface: 0,
        endpoint: std::ptr::null(),
        extra: std::ptr::null(),
        extra_length: 0,
    });

static INTERFACE: Shared<libusb_interface> = Shared(libusb_interface {
    altsetting: &INTERFACE_DESCRIPTOR.0,
    num_altsetting: 1,
});

static INTERFACES_2: Shared<[libusb_interface; 2]> = Shared([
    libusb_interface {
        altsetting: &INTERFACE_DESCRIPTOR.0,
        num_altsetting: 1,
    },
    libusb_interface {
        altsetting: &INTERFACE_DESCRIPTOR.0,
        num_altsetting: 1,
    },
]);

#[no_mangle]
pub unsafe extern "C" fn libusb_get_active_config_descriptor(
    dev: *mut libusb_device,
    config: *mut *mut libusb_config_descriptor,
) -> c_int {
    let Some(index) = device_index(dev) else {
        return LIBUSB_ERROR_INVALID_PARAM;
    };
    if config.is_null() {
        return LIBUSB_ERROR_INVALID_PARAM;
    }
    // A running audio device has two interfaces; libfreenect counts them to tell it from the
    // bootloader.
    let audio = kinectd::usb::audio::PRODUCTS_AUDIO.contains(&shim().devices[index].product_id);
    let value = Box::new(libusb_config_descriptor {
        bLength: 9,
        bDescriptorType: 2,
        wTotalLength: 18,
        bNumInterfaces: if audio { 2 } else { 1 },
        bConfigurationValue: 1,
        iConfiguration: 0,
        bmAttributes: 0x80,
        MaxPower: 250,
        interface: if audio {
            INTERFACES_2.0.as_ptr()
        } else {
            &INTERFACE.0
        },
        extra: std::ptr::null(),
        extra_length: 0,
    });
    // SAFETY: valid out-pointer; freed by libusb_free_config_descriptor.
    unsafe { *config = Box::into_raw(value) };
    LIBUSB_SUCCESS
}

#[no_mangle]
pub unsafe extern "C" fn libusb_free_config_descriptor(config: *mut libusb_config_descriptor) {
    if !config.is_null() {
        // SAFETY: allocated by libusb_get_active_config_descriptor.
        unsafe { drop(Box::from_raw(config)) };
    }
}

#[no_mangle]
pub unsafe extern "C" fn libusb_get_string_descriptor_ascii(
    handle: *mut libusb_device_handle,
    index: u8,
    data: *mut c_uchar,
    length: c_int,
) -> c_int {
    let Some(i) = handle_index(handle) else {
        return LIBUSB_ERROR_INVALID_PARAM;
    };
    let text = match index {
        1 => "Microsoft".to_string(),
        2 => "Xbox NUI".to_string(),
        3 => shim().devices[i].serial.clone(),
        _ => return LIBUSB_ERROR_PIPE,
    };
    let n = text.len().min(length.max(1) as usize - 1);
    // SAFETY: the caller's buffer holds `length` bytes; we write n + 1 ≤ length.
    unsafe {
        std::ptr::copy_nonoverlapping(text.as_ptr(), data, n);
        *data.add(n) = 0;
    }
    n as c_int
}

#[no_mangle]
pub unsafe extern "C" fn libusb_get_bus_number(_dev: *mut libusb_device) -> u8 {
    1
}

#[no_mangle]
pub unsafe extern "C" fn libusb_get_parent(dev: *mut libusb_device) -> *mut libusb_device {
    match device_index(dev) {
        // Every emulated device hangs off the same hub, as a Kinect's do.
        Some(_) => &mut *shim().hub as *mut libusb_device,
        None => std::ptr::null_mut(),
    }
}

#[no_mangle]
pub unsafe extern "C" fn libusb_get_device(
    handle: *mut libusb_device_handle,
) -> *mut libusb_device {
    match handle_index(handle) {
        Some(i) => &mut *shim().devices[i].handle as *mut libusb_device,
        None => std::ptr::null_mut(),
    }
}

#[no_mangle]
pub unsafe extern "C" fn libusb_open(
    dev: *mut libusb_device,
    handle: *mut *mut libusb_device_handle,
) -> c_int {
    let Some(index) = device_index(dev) else {
        return LIBUSB_ERROR_NOT_FOUND;
    };
    // SAFETY: valid out-pointer; freed by libusb_close.
    unsafe { *handle = Box::into_raw(Box::new(libusb_device_handle { index })) };
    LIBUSB_SUCCESS
}

#[no_mangle]
pub unsafe extern "C" fn libusb_close(handle: *mut libusb_device_handle) {
    if !handle.is_null() {
        // SAFETY: allocated by libusb_open.
        unsafe { drop(Box::from_raw(handle)) };
    }
}

#[no_mangle]
pub unsafe extern "C" fn libusb_kernel_driver_active(
    _h: *mut libusb_device_handle,
    _i: c_int,
) -> c_int {
    0
}

#[no_mangle]
pub unsafe extern "C" fn libusb_detach_kernel_driver(
    _h: *mut libusb_device_handle,
    _i: c_int,
) -> c_int {
    LIBUSB_SUCCESS
}

#[no_mangle]
pub unsafe extern "C" fn libusb_attach_kernel_driver(
    _h: *mut libusb_device_handle,
    _i: c_int,
) -> c_int {
    LIBUSB_SUCCESS
}

#[no_mangle]
pub unsafe extern "C" fn libusb_claim_interface(
    handle: *mut libusb_device_handle,
    interface: c_int,
) -> c_int {
    let Some(i) = handle_index(handle) else {
        return LIBUSB_ERROR_INVALID_PARAM;
    };
    match shim().devices[i].device.claim_interface(interface as u8) {
        Ok(()) => LIBUSB_SUCCESS,
        Err(e) => error_code(&e),
    }
}

#[no_mangle]
pub unsafe extern "C" fn libusb_release_interface(
    _h: *mut libusb_device_handle,
    _i: c_int,
) -> c_int {
    LIBUSB_SUCCESS
}

#[no_mangle]
pub unsafe extern "C" fn libusb_set_interface_alt_setting(
    handle: *mut libusb_device_handle,
    interface: c_int,
    alt: c_int,
) -> c_int {
    let Some(i) = handle_index(handle) else {
        return LIBUSB_ERROR_INVALID_PARAM;
    };
    match shim().devices[i]
        .device
        .set_alt_setting(interface as u8, alt as u8)
    {
        Ok(()) => LIBUSB_SUCCESS,
        Err(e) => error_code(&e),
    }
}

#[no_mangle]
pub unsafe extern "C" fn libusb_reset_device(handle: *mut libusb_device_handle) -> c_int {
    let Some(i) = handle_index(handle) else {
        return LIBUSB_ERROR_INVALID_PARAM;
    };
    match shim().devices[i].device.reset() {
        Ok(()) => LIBUSB_SUCCESS,
        Err(e) => error_code(&e),
    }
}

#[no_mangle]
pub unsafe extern "C" fn libusb_get_max_iso_packet_size(
    _dev: *mut libusb_device,
    _endpoint: c_uchar,
) -> c_int {
    1920
}

#[no_mangle]
pub unsafe extern "C" fn libusb_control_transfer(
    handle: *mut libusb_device_handle,
    request_type: u8,
    request: u8,
    value: u16,
    index: u16,
    data: *mut c_uchar,
    length: u16,
    timeout: c_uint,
) -> c_int {
    let Some(i) = handle_index(handle) else {
        return LIBUSB_ERROR_INVALID_PARAM;
    };
    let setup = ControlSetup {
        request_type,
        request,
        value,
        index,
    };
    let timeout = Duration::from_millis(u64::from(timeout));
    let mut s = shim();
    let d = &mut s.devices[i];
    if d.product_id == kinectd::usb::motor::PRODUCT_MOTOR_1414 && request_type & 0x80 == 0 {
        log_request(request, value);
    }
    let device = &mut d.device;
    let result = if request_type & 0x80 != 0 {
        // SAFETY: the caller's buffer holds `length` bytes (null only when length is 0).
        let buffer = if length == 0 {
            &mut [][..]
        } else {
            unsafe { std::slice::from_raw_parts_mut(data, usize::from(length)) }
        };
        device.control_in(setup, buffer, timeout)
    } else {
        // SAFETY: as above, read-only.
        let bytes = if length == 0 {
            &[][..]
        } else {
            unsafe { std::slice::from_raw_parts(data, usize::from(length)) }
        };
        device.control_out(setup, bytes, timeout)
    };
    match result {
        Ok(n) => n as c_int,
        Err(e) => error_code(&e),
    }
}

#[no_mangle]
pub unsafe extern "C" fn libusb_bulk_transfer(
    handle: *mut libusb_device_handle,
    endpoint: c_uchar,
    data: *mut c_uchar,
    length: c_int,
    transferred: *mut c_int,
    timeout: c_uint,
) -> c_int {
    let Some(i) = handle_index(handle) else {
        return LIBUSB_ERROR_INVALID_PARAM;
    };
    let length = length.max(0) as usize;
    let timeout = Duration::from_millis(u64::from(timeout));
    let device = &mut shim().devices[i].device;
    let result = if endpoint & 0x80 != 0 {
        // SAFETY: the caller's buffer holds `length` bytes.
        let buffer = unsafe { std::slice::from_raw_parts_mut(data, length) };
        device.bulk_in(endpoint, buffer, timeout)
    } else {
        // SAFETY: as above, read-only.
        let bytes = unsafe { std::slice::from_raw_parts(data, length) };
        device.bulk_out(endpoint, bytes, timeout)
    };
    match result {
        Ok(n) => {
            if !transferred.is_null() {
                // SAFETY: valid out-pointer from the caller.
                unsafe { *transferred = n as c_int };
            }
            LIBUSB_SUCCESS
        }
        Err(e) => error_code(&e),
    }
}

/// Appends a motor request to `KINECTD_SHIM_LOG`, if set.
fn log_request(request: u8, value: u16) {
    use std::io::Write;
    if let Some(path) = std::env::var_os("KINECTD_SHIM_LOG") {
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
        {
            let _ = writeln!(f, "motor request 0x{request:02x} value {}", value as i16);
        }
    }
}

fn transfer_layout(iso_packets: usize) -> std::alloc::Layout {
    let size = std::mem::size_of::<libusb_transfer>()
        + iso_packets * std::mem::size_of::<libusb_iso_packet_descriptor>();
    std::alloc::Layout::from_size_align(size, std::mem::align_of::<libusb_transfer>())
        .expect("transfer layout")
}

#[no_mangle]
pub unsafe extern "C" fn libusb_alloc_transfer(iso_packets: c_int) -> *mut libusb_transfer {
    let n = iso_packets.max(0) as usize;
    // A hidden header before the transfer records its descriptor count, for freeing.
    let header = std::mem::size_of::<usize>().max(std::mem::align_of::<libusb_transfer>());
    let layout = transfer_layout(n);
    let full = std::alloc::Layout::from_size_align(header + layout.size(), layout.align().max(8))
        .expect("transfer layout");
    // SAFETY: non-zero size; the memory is zeroed, a valid state for every field.
    unsafe {
        let base = std::alloc::alloc_zeroed(full);
        if base.is_null() {
            return std::ptr::null_mut();
        }
        (base as *mut usize).write(n);
        let t = base.add(header) as *mut libusb_transfer;
        (*t).num_iso_packets = iso_packets;
        t
    }
}

#[no_mangle]
pub unsafe extern "C" fn libusb_free_transfer(transfer: *mut libusb_transfer) {
    if transfer.is_null() {
        return;
    }
    let header = std::mem::size_of::<usize>().max(std::mem::align_of::<libusb_transfer>());
    // SAFETY: `transfer` came from libusb_alloc_transfer, which put the count `header` bytes
    // before it in one allocation of this layout.
    unsafe {
        let base = (transfer as *mut u8).sub(header);
        let n = (base as *const usize).read();
        let layout = transfer_layout(n);
        let full =
            std::alloc::Layout::from_size_align(header + layout.size(), layout.align().max(8))
                .expect("transfer layout");
        std::alloc::dealloc(base, full);
    }
}

#[no_mangle]
pub unsafe extern "C" fn libusb_submit_transfer(transfer: *mut libusb_transfer) -> c_int {
    // SAFETY: the caller passes a transfer it filled in.
    let t = unsafe { &*transfer };
    let Some(device) = handle_index(t.dev_handle) else {
        return LIBUSB_ERROR_INVALID_PARAM;
    };
    if t.transfer_type != LIBUSB_TRANSFER_TYPE_ISOCHRONOUS {
        return LIBUSB_ERROR_NOT_SUPPORTED;
    }
    let mut s = shim();
    let endpoint = t.endpoint;
    let d = &mut s.devices[device];
    if !d.iso_started.contains(&endpoint) {
        if let Err(e) = d.device.start_iso(endpoint, IsoConfig::DEFAULT) {
            return error_code(&e);
        }
        d.iso_started.push(endpoint);
    }
    s.pending.push(Pending {
        transfer: transfer as usize,
        device,
        endpoint,
        cancelled: false,
    });
    LIBUSB_SUCCESS
}

#[no_mangle]
pub unsafe extern "C" fn libusb_cancel_transfer(transfer: *mut libusb_transfer) -> c_int {
    let mut s = shim();
    match s
        .pending
        .iter_mut()
        .find(|p| p.transfer == transfer as usize)
    {
        Some(p) => {
            p.cancelled = true;
            LIBUSB_SUCCESS
        }
        None => LIBUSB_ERROR_NOT_FOUND,
    }
}

/// Completes what can be completed; returns the transfers to call back, with their status.
fn complete(s: &mut Shim, timeout: Duration) -> Vec<(usize, c_int)> {
    let mut done = Vec::new();
    // Cancelled transfers come back first; the stream's iso is stopped once none remain.
    let (cancelled, rest): (Vec<Pending>, Vec<Pending>) =
        s.pending.drain(..).partition(|p| p.cancelled);
    s.pending = rest;
    for p in cancelled {
        done.push((p.transfer, LIBUSB_TRANSFER_CANCELLED));
        let still = s
            .pending
            .iter()
            .any(|q| q.device == p.device && q.endpoint == p.endpoint);
        let d = &mut s.devices[p.device];
        if !still && d.iso_started.contains(&p.endpoint) {
            let _ = d.device.stop_iso(p.endpoint);
            d.iso_started.retain(|e| *e != p.endpoint);
            d.queued.remove(&p.endpoint);
        }
    }
    if !done.is_empty() {
        return done;
    }
    // Fill pending transfers from queued packets; fetch a frame period when short of them.
    let mut gone = false;
    for attempt in 0..2 {
        let mut still_pending = Vec::new();
        for p in std::mem::take(&mut s.pending) {
            // SAFETY: a submitted transfer stays valid until its callback has run.
            let t = unsafe { &mut *(p.transfer as *mut libusb_transfer) };
            let slots = t.num_iso_packets.max(0) as usize;
            let queue = s.devices[p.device].queued.entry(p.endpoint).or_default();
            if queue.len() < slots {
                still_pending.push(p);
                continue;
            }
            let stride = (t.length.max(0) as usize).checked_div(slots).unwrap_or(0);
            let mut total = 0;
            for slot in 0..slots {
                let (status, data) = queue.pop_front().expect("checked length");
                let n = data.len().min(stride);
                // SAFETY: slot `slot` of the caller's buffer spans `stride` bytes, and the
                // transfer has `slots` descriptors after it.
                unsafe {
                    std::ptr::copy_nonoverlapping(data.as_ptr(), t.buffer.add(slot * stride), n);
                    let desc = &mut *t.iso_packet_desc.as_mut_ptr().add(slot);
                    desc.actual_length = n as c_uint;
                    desc.status = match status {
                        IsoPacketStatus::Completed => 0,
                        IsoPacketStatus::Error => 1,
                    };
                }
                total += n;
            }
            t.actual_length = total as c_int;
            done.push((p.transfer, LIBUSB_TRANSFER_COMPLETED));
        }
        s.pending = still_pending;
        if s.pending.is_empty() || attempt == 1 {
            break;
        }
        // Ask the camera for the next frame period's packets (it paces itself at 30 fps).
        for d in s.devices.iter_mut().filter(|d| !d.iso_started.is_empty()) {
            let queued = &mut d.queued;
            let result = d.device.poll_iso(timeout, &mut |endpoint, status, data| {
                queued
                    .entry(endpoint)
                    .or_default()
                    .push_back((status, data.to_vec()));
            });
            if result == Err(UsbError::NoDevice) {
                gone = true;
            }
        }
    }
    if gone {
        for p in s.pending.drain(..) {
            done.push((p.transfer, LIBUSB_TRANSFER_NO_DEVICE));
        }
    }
    done
}

fn handle_events(timeout: Duration) -> c_int {
    let done = complete(&mut shim(), timeout);
    for (transfer, status) in done {
        let t = transfer as *mut libusb_transfer;
        // SAFETY: the transfer is ours to complete; the lock is released so the callback can
        // resubmit or free it.
        unsafe {
            (*t).status = status;
            if let Some(callback) = (*t).callback {
                callback(t);
            }
        }
    }
    LIBUSB_SUCCESS
}

#[repr(C)]
pub struct timeval {
    tv_sec: std::ffi::c_long,
    tv_usec: std::ffi::c_long,
}

#[no_mangle]
pub unsafe extern "C" fn libusb_handle_events(_ctx: *mut libusb_context) -> c_int {
    handle_events(Duration::from_millis(60))
}

#[no_mangle]
pub unsafe extern "C" fn libusb_handle_events_timeout(
    _ctx: *mut libusb_context,
    tv: *mut timeval,
) -> c_int {
    // SAFETY: null or a valid timeval from the caller.
    let timeout = match unsafe { tv.as_ref() } {
        Some(tv) => {
            Duration::from_secs(tv.tv_sec.max(0) as u64)
                + Duration::from_micros(tv.tv_usec.max(0) as u64)
        }
        None => Duration::from_millis(60),
    };
    handle_events(timeout)
}

#[no_mangle]
pub unsafe extern "C" fn libusb_error_name(code: c_int) -> *const c_char {
    let name: &'static CStr = match code {
        LIBUSB_SUCCESS => c"LIBUSB_SUCCESS",
        LIBUSB_ERROR_IO => c"LIBUSB_ERROR_IO",
        LIBUSB_ERROR_INVALID_PARAM => c"LIBUSB_ERROR_INVALID_PARAM",
        LIBUSB_ERROR_ACCESS => c"LIBUSB_ERROR_ACCESS",
        LIBUSB_ERROR_NO_DEVICE => c"LIBUSB_ERROR_NO_DEVICE",
        LIBUSB_ERROR_NOT_FOUND => c"LIBUSB_ERROR_NOT_FOUND",
        LIBUSB_ERROR_BUSY => c"LIBUSB_ERROR_BUSY",
        LIBUSB_ERROR_TIMEOUT => c"LIBUSB_ERROR_TIMEOUT",
        LIBUSB_ERROR_PIPE => c"LIBUSB_ERROR_PIPE",
        LIBUSB_ERROR_NO_MEM => c"LIBUSB_ERROR_NO_MEM",
        LIBUSB_ERROR_NOT_SUPPORTED => c"LIBUSB_ERROR_NOT_SUPPORTED",
        _ => c"LIBUSB_ERROR_OTHER",
    };
    name.as_ptr()
}
