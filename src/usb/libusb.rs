//! The transport on real hardware: libusb through `rusb` (vendored, so nothing needs
//! installing), and isochronous streaming through `rusb::ffi`, which rusb has no safe API
//! for. This file is the only place in kinectd with `unsafe` code.
//!
//! Isochronous design: per endpoint, `transfers` libusb transfers of `packets_per_transfer`
//! slots each stay in flight. A thread runs libusb's event loop; completion callbacks copy
//! the received slots into a channel and resubmit. Stopping cancels every transfer and waits
//! until libusb has handed each one back before its memory is freed.

use std::collections::HashMap;
use std::os::raw::{c_int, c_uint, c_void};
use std::ptr::NonNull;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rusb::constants::{
    LIBUSB_TRANSFER_CANCELLED, LIBUSB_TRANSFER_COMPLETED, LIBUSB_TRANSFER_NO_DEVICE,
};
use rusb::{ffi, Context, UsbContext};

use crate::usb::transport::{
    ControlSetup, DeviceInfo, IsoConfig, IsoPacketStatus, UsbBus, UsbDevice, UsbError,
    VENDOR_MICROSOFT,
};

fn map_error(e: rusb::Error) -> UsbError {
    match e {
        rusb::Error::NoDevice | rusb::Error::NotFound => UsbError::NoDevice,
        rusb::Error::Access => UsbError::Access,
        rusb::Error::Busy => UsbError::Busy,
        rusb::Error::Timeout => UsbError::Timeout,
        rusb::Error::Pipe => UsbError::Pipe,
        other => UsbError::Other(other.to_string()),
    }
}

/// libusb's event loop on its own thread, for as long as the bus lives.
struct EventThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Drop for EventThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The USB bus through libusb.
pub struct LibusbBus {
    context: Context,
    _events: EventThread,
}

impl LibusbBus {
    pub fn new() -> Result<LibusbBus, UsbError> {
        let context = Context::new().map_err(|e| {
            // rusb says "Other error" for libusb_init's own failure, which tells no one much.
            let why = match e {
                rusb::Error::Other => "libusb_init failed".to_string(),
                e => e.to_string(),
            };
            UsbError::Other(format!(
                "cannot start libusb ({why}); this machine may have no USB host \
                 (/dev/bus/usb missing, e.g. in a container without USB passthrough)"
            ))
        })?;
        let stop = Arc::new(AtomicBool::new(false));
        let (ctx, flag) = (context.clone(), stop.clone());
        let handle = std::thread::Builder::new()
            .name("kinectd-libusb-events".into())
            .spawn(move || {
                while !flag.load(Ordering::Acquire) {
                    let _ = ctx.handle_events(Some(Duration::from_millis(100)));
                }
            })
            .map_err(|e| UsbError::Other(format!("cannot start the USB event thread: {e}")))?;
        Ok(LibusbBus {
            context,
            _events: EventThread {
                stop,
                handle: Some(handle),
            },
        })
    }
}

impl UsbBus for LibusbBus {
    fn devices(&self) -> Result<Vec<DeviceInfo>, UsbError> {
        let mut out = Vec::new();
        for device in self.context.devices().map_err(map_error)?.iter() {
            let Ok(desc) = device.device_descriptor() else {
                continue;
            };
            if desc.vendor_id() != VENDOR_MICROSOFT {
                continue;
            }
            let version = desc.device_version();
            // Reading the serial needs the device opened; without permission it stays unknown.
            let serial = device
                .open()
                .ok()
                .and_then(|h| h.read_serial_number_string_ascii(&desc).ok());
            out.push(DeviceInfo {
                vendor_id: desc.vendor_id(),
                product_id: desc.product_id(),
                bcd_device: u16::from(version.major()) << 8
                    | u16::from(version.minor()) << 4
                    | u16::from(version.sub_minor()),
                serial,
                bus: device.bus_number(),
                address: device.address(),
            });
        }
        Ok(out)
    }

    fn open(&self, info: &DeviceInfo) -> Result<Box<dyn UsbDevice>, UsbError> {
        let device = self
            .context
            .devices()
            .map_err(map_error)?
            .iter()
            .find(|d| d.bus_number() == info.bus && d.address() == info.address)
            .ok_or(UsbError::NoDevice)?;
        let handle = device.open().map_err(map_error)?;
        let (sender, receiver) = mpsc::channel();
        Ok(Box::new(LibusbDevice {
            handle,
            info: info.clone(),
            streams: HashMap::new(),
            sender,
            receiver,
            claimed: Vec::new(),
        }))
    }
}

/// What the completion callback reports.
enum IsoEvent {
    /// One completed transfer: its slots' bytes back to back, and each slot's status and
    /// length (one copy per transfer rather than one allocation per packet).
    Packets {
        endpoint: u8,
        data: Vec<u8>,
        slots: Vec<(IsoPacketStatus, usize)>,
    },
    DeviceGone,
}

/// State a stream's callbacks share with the stream.
struct StreamShared {
    endpoint: u8,
    packet_bytes: usize,
    cancelling: AtomicBool,
    in_flight: AtomicUsize,
    sender: Mutex<Sender<IsoEvent>>,
}

impl StreamShared {
    fn send(&self, event: IsoEvent) {
        if let Ok(sender) = self.sender.lock() {
            let _ = sender.send(event);
        }
    }
}

/// One endpoint's transfers and their buffers.
struct IsoStream {
    transfers: Vec<NonNull<ffi::libusb_transfer>>,
    /// Backing memory of the transfers; must outlive every transfer in flight.
    buffers: Vec<Box<[u8]>>,
    shared: Arc<StreamShared>,
}

// SAFETY: the raw transfer pointers are only touched by this stream (submit, cancel, free)
// and by libusb's event thread through `iso_callback`, which synchronises with the stream
// through the atomics and mutex in `StreamShared`. Moving the owner between threads is sound.
unsafe impl Send for IsoStream {}

/// Completion callback of every iso transfer.
extern "system" fn iso_callback(transfer: *mut ffi::libusb_transfer) {
    // SAFETY: libusb passes back the transfer we allocated and submitted. Its `user_data` is
    // the `StreamShared` of its stream, kept alive by the stream's `Arc` until `in_flight`
    // reaches zero, which only happens below, after the last use of `shared`.
    let (shared, status, count) = unsafe {
        let t = &*transfer;
        (
            &*(t.user_data as *const StreamShared),
            t.status,
            t.num_iso_packets as usize,
        )
    };
    if status == LIBUSB_TRANSFER_COMPLETED {
        let mut data = Vec::with_capacity(count * shared.packet_bytes);
        let mut slots = Vec::with_capacity(count);
        for i in 0..count {
            // SAFETY: the transfer was allocated with `count` descriptors, and slot `i` of
            // the buffer starts at `i * packet_bytes` with `actual_length` bytes written.
            let (slot_status, bytes) = unsafe {
                let desc = &*(*transfer).iso_packet_desc.as_ptr().add(i);
                let len = (desc.actual_length as usize).min(shared.packet_bytes);
                let bytes = std::slice::from_raw_parts(
                    (*transfer).buffer.add(i * shared.packet_bytes),
                    len,
                );
                (desc.status, bytes)
            };
            data.extend_from_slice(bytes);
            let status = if slot_status == LIBUSB_TRANSFER_COMPLETED {
                IsoPacketStatus::Completed
            } else {
                IsoPacketStatus::Error
            };
            slots.push((status, bytes.len()));
        }
        shared.send(IsoEvent::Packets {
            endpoint: shared.endpoint,
            data,
            slots,
        });
    }
    let gone = status == LIBUSB_TRANSFER_NO_DEVICE;
    if gone {
        shared.send(IsoEvent::DeviceGone);
    }
    // Errors other than cancellation and removal are transient (libfreenect resubmits too).
    let resubmit =
        !gone && status != LIBUSB_TRANSFER_CANCELLED && !shared.cancelling.load(Ordering::Acquire);
    // SAFETY: the transfer is not in flight inside this callback; resubmitting it is allowed.
    if resubmit && unsafe { ffi::libusb_submit_transfer(transfer) } == 0 {
        return;
    }
    shared.in_flight.fetch_sub(1, Ordering::AcqRel);
}

pub struct LibusbDevice {
    handle: rusb::DeviceHandle<Context>,
    info: DeviceInfo,
    streams: HashMap<u8, IsoStream>,
    sender: Sender<IsoEvent>,
    receiver: Receiver<IsoEvent>,
    claimed: Vec<u8>,
}

impl LibusbDevice {
    fn start_stream(&mut self, endpoint: u8, config: IsoConfig) -> Result<IsoStream, UsbError> {
        let shared = Arc::new(StreamShared {
            endpoint,
            packet_bytes: config.packet_bytes,
            cancelling: AtomicBool::new(false),
            in_flight: AtomicUsize::new(0),
            sender: Mutex::new(self.sender.clone()),
        });
        let mut stream = IsoStream {
            transfers: Vec::new(),
            buffers: Vec::new(),
            shared,
        };
        let length = config.packet_bytes * config.packets_per_transfer;
        for _ in 0..config.transfers {
            // SAFETY: allocating a transfer with the requested descriptor count has no
            // preconditions; a null result is handled.
            let raw = unsafe { ffi::libusb_alloc_transfer(config.packets_per_transfer as c_int) };
            let Some(transfer) = NonNull::new(raw) else {
                self.stop_stream(stream);
                return Err(UsbError::Other(
                    "libusb could not allocate a transfer".into(),
                ));
            };
            let mut buffer = vec![0u8; length].into_boxed_slice();
            // SAFETY: `transfer` is freshly allocated and not in flight; the buffer and the
            // shared state it points to live in `stream` until the transfer is freed.
            let rc = unsafe {
                ffi::libusb_fill_iso_transfer(
                    transfer.as_ptr(),
                    self.handle.as_raw(),
                    endpoint,
                    buffer.as_mut_ptr(),
                    length as c_int,
                    config.packets_per_transfer as c_int,
                    iso_callback,
                    Arc::as_ptr(&stream.shared) as *mut c_void,
                    0,
                );
                ffi::libusb_set_iso_packet_lengths(
                    transfer.as_ptr(),
                    config.packet_bytes as c_uint,
                );
                stream.shared.in_flight.fetch_add(1, Ordering::AcqRel);
                ffi::libusb_submit_transfer(transfer.as_ptr())
            };
            stream.transfers.push(transfer);
            stream.buffers.push(buffer);
            if rc != 0 {
                stream.shared.in_flight.fetch_sub(1, Ordering::AcqRel);
                self.stop_stream(stream);
                return Err(UsbError::Other(format!(
                    "submitting an isochronous transfer on 0x{endpoint:02x} failed ({rc})"
                )));
            }
        }
        Ok(stream)
    }

    /// Cancels, waits for libusb to return every transfer, then frees them. If libusb does
    /// not return them within two seconds, they are leaked rather than freed under its feet.
    fn stop_stream(&mut self, stream: IsoStream) {
        stream.shared.cancelling.store(true, Ordering::Release);
        for t in &stream.transfers {
            // SAFETY: cancelling a transfer that is not in flight is allowed and returns an
            // error we ignore.
            unsafe {
                ffi::libusb_cancel_transfer(t.as_ptr());
            }
        }
        let deadline = Instant::now() + Duration::from_secs(2);
        while stream.shared.in_flight.load(Ordering::Acquire) > 0 {
            if Instant::now() > deadline {
                std::mem::forget(stream);
                return;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        for t in &stream.transfers {
            // SAFETY: no transfer is in flight any more, so libusb holds no reference to it.
            unsafe { ffi::libusb_free_transfer(t.as_ptr()) };
        }
    }
}

impl Drop for LibusbDevice {
    fn drop(&mut self) {
        let endpoints: Vec<u8> = self.streams.keys().copied().collect();
        for e in endpoints {
            let _ = self.stop_iso(e);
        }
        for interface in std::mem::take(&mut self.claimed) {
            let _ = self.handle.release_interface(interface);
        }
    }
}

impl UsbDevice for LibusbDevice {
    fn info(&self) -> &DeviceInfo {
        &self.info
    }

    fn claim_interface(&mut self, interface: u8) -> Result<(), UsbError> {
        // The kernel's gspca_kinect driver binds the camera; detach it while we have it.
        let _ = self.handle.set_auto_detach_kernel_driver(true);
        self.handle.claim_interface(interface).map_err(map_error)?;
        self.claimed.push(interface);
        Ok(())
    }

    fn set_alt_setting(&mut self, interface: u8, alt_setting: u8) -> Result<(), UsbError> {
        self.handle
            .set_alternate_setting(interface, alt_setting)
            .map_err(map_error)
    }

    fn control_out(
        &mut self,
        setup: ControlSetup,
        data: &[u8],
        timeout: Duration,
    ) -> Result<usize, UsbError> {
        self.handle
            .write_control(
                setup.request_type,
                setup.request,
                setup.value,
                setup.index,
                data,
                timeout,
            )
            .map_err(map_error)
    }

    fn control_in(
        &mut self,
        setup: ControlSetup,
        buffer: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, UsbError> {
        self.handle
            .read_control(
                setup.request_type,
                setup.request,
                setup.value,
                setup.index,
                buffer,
                timeout,
            )
            .map_err(map_error)
    }

    fn bulk_out(
        &mut self,
        endpoint: u8,
        data: &[u8],
        timeout: Duration,
    ) -> Result<usize, UsbError> {
        self.handle
            .write_bulk(endpoint, data, timeout)
            .map_err(map_error)
    }

    fn bulk_in(
        &mut self,
        endpoint: u8,
        buffer: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, UsbError> {
        self.handle
            .read_bulk(endpoint, buffer, timeout)
            .map_err(map_error)
    }

    fn reset(&mut self) -> Result<(), UsbError> {
        self.handle.reset().map_err(map_error)
    }

    fn start_iso(&mut self, endpoint: u8, config: IsoConfig) -> Result<(), UsbError> {
        if self.streams.contains_key(&endpoint) {
            return Err(UsbError::Other(format!(
                "endpoint 0x{endpoint:02x} already streams"
            )));
        }
        let stream = self.start_stream(endpoint, config)?;
        self.streams.insert(endpoint, stream);
        Ok(())
    }

    fn stop_iso(&mut self, endpoint: u8) -> Result<(), UsbError> {
        if let Some(stream) = self.streams.remove(&endpoint) {
            self.stop_stream(stream);
        }
        Ok(())
    }

    fn poll_iso(
        &mut self,
        timeout: Duration,
        sink: &mut dyn FnMut(u8, IsoPacketStatus, &[u8]),
    ) -> Result<usize, UsbError> {
        let mut handed = 0;
        let mut deliver = |event: IsoEvent| -> Result<(), UsbError> {
            match event {
                IsoEvent::Packets {
                    endpoint,
                    data,
                    slots,
                } => {
                    let mut at = 0;
                    for (status, len) in slots {
                        sink(endpoint, status, &data[at..at + len]);
                        at += len;
                        handed += 1;
                    }
                    Ok(())
                }
                IsoEvent::DeviceGone => Err(UsbError::NoDevice),
            }
        };
        match self.receiver.recv_timeout(timeout) {
            Ok(event) => deliver(event)?,
            Err(RecvTimeoutError::Timeout) => return Ok(0),
            Err(RecvTimeoutError::Disconnected) => return Err(UsbError::NoDevice),
        }
        while let Ok(event) = self.receiver.try_recv() {
            deliver(event)?;
        }
        Ok(handed)
    }
}
