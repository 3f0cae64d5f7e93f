//! The driver end to end against the emulated Kinect: init, calibration readout, streaming
//! bit for bit, every injected fault, malformed commands, refused mode combinations.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use kinectd::calib::KinectCalibration;
use kinectd::frame::events::SideEvent;
use kinectd::frame::{DepthMode, Resolution, VideoFormat, VideoMode};
use kinectd::scene::render::Renderer;
use kinectd::scene::Scene;
use kinectd::source::device::{DeviceSource, SceneSupplier};
use kinectd::source::FrameSource;
use kinectd::usb::camera::{Camera, CameraError, CommandTiming, StreamFrame};
use kinectd::usb::emulated_bus::EmulatedBus;
use kinectd::usb::emulator::{
    EmulatedKinect, EmulatorOptions, Fault, FaultAt, FrameSupplier, Personality, Plug, SentFrame,
};
use kinectd::usb::iso::StreamKind;
use kinectd::usb::protocol::{self, opcode};
use kinectd::usb::session::{
    list_kinects, select, DeviceSelector, KinectSession, SessionEvent, StreamConfig,
};
use kinectd::usb::transport::{ControlSetup, UsbDevice};

/// A supplier whose frames are cheap and all different.
struct Counting;

impl FrameSupplier for Counting {
    fn depth(&mut self, index: u64, mode: DepthMode) -> Vec<u8> {
        (0..mode.frame_bytes())
            .map(|i| (i as u64 * 7 + index * 13) as u8)
            .collect()
    }
    fn video(&mut self, index: u64, mode: VideoMode) -> Vec<u8> {
        (0..mode.frame_bytes())
            .map(|i| (i as u64 * 3 + index * 5) as u8)
            .collect()
    }
}

fn emulator(options: EmulatorOptions) -> EmulatedKinect {
    EmulatedKinect::new(Personality::xbox_1414_2010(), Box::new(Counting), options)
}

/// Streams `periods` frame periods and returns what the driver delivered and what was sent.
fn stream(options: EmulatorOptions, periods: usize) -> (Vec<StreamFrame>, Vec<SentFrame>, Camera) {
    let options = EmulatorOptions {
        keep_sent_frames: true,
        ..options
    };
    let device = emulator(options);
    let probe = device.probe();
    let mut camera = Camera::open(Box::new(device)).unwrap();
    camera.read_calibration().unwrap();
    camera.start_depth(DepthMode::DEFAULT).unwrap();
    camera.start_video(VideoMode::DEFAULT).unwrap();
    let mut got = Vec::new();
    for _ in 0..periods {
        got.extend(camera.poll_frames(Duration::from_millis(10)).unwrap());
    }
    (got, probe.sent_frames(), camera)
}

fn delivered(frames: &[StreamFrame], stream: StreamKind) -> Vec<(u32, &[u8])> {
    frames
        .iter()
        .filter(|f| f.stream == stream)
        .map(|f| (f.timestamp, f.data.as_slice()))
        .collect()
}

fn expected(sent: &[SentFrame], stream: StreamKind, skip: &[u64]) -> Vec<(u32, Vec<u8>)> {
    sent.iter()
        .filter(|f| f.stream == stream && !skip.contains(&f.index))
        .map(|f| (f.timestamp, f.data.clone()))
        .collect()
}

fn same(a: &[(u32, &[u8])], b: &[(u32, Vec<u8>)]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| x.0 == y.0 && x.1 == y.1.as_slice())
}

#[test]
fn init_reads_the_real_devices_calibration() {
    let mut camera = Camera::open(Box::new(emulator(EmulatorOptions::default()))).unwrap();
    let c = camera.read_calibration().unwrap();
    // Values decoded from the same transcript (shared data, registration_decoded_from_inits.json).
    assert_eq!(c.const_shift, 200);
    assert_eq!(c.registration.get("ax"), Some(1859));
    assert_eq!(c.registration.get("bx"), Some(-108));
    assert_eq!(c.registration.get("dy_start"), Some(7255));
    assert_eq!(c.registration.get("dydydy_start"), Some(134_214_882));
    assert_eq!(c.zero_plane.emitter_distance_cm, 7.5);
    assert!((c.zero_plane.rgb_distance_cm - 2.3).abs() < 1e-6);
    assert_eq!(c.zero_plane.reference_distance_mm, 120.0);
    assert!((c.zero_plane.reference_pixel_size_mm - 0.1042).abs() < 1e-6);
    assert_eq!(c.pad.start_lines, 0);
    let z = c.depth_model().metres(800).unwrap();
    assert!((z - 1.194).abs() < 0.002, "raw 800 → {z} m");
}

#[test]
fn start_sequences_leave_the_documented_registers() {
    let device = emulator(EmulatorOptions::default());
    let probe = device.probe();
    let mut camera = Camera::open(Box::new(device)).unwrap();
    camera.start_depth(DepthMode::DEFAULT).unwrap();
    camera.start_video(VideoMode::DEFAULT).unwrap();
    // Protocol sheet §2.5: depth 0x105←0, 0x12←3, 0x13←1, 0x14←30, 0x06←2, 0x17←0;
    // Bayer 640×480: 0x0C←0, 0x0D←1, 0x0E←30, 0x05←1, 0x47←0.
    for (param, value) in [
        (0x105, 0),
        (0x12, 3),
        (0x13, 1),
        (0x14, 30),
        (0x06, 2),
        (0x17, 0),
        (0x0C, 0),
        (0x0D, 1),
        (0x0E, 30),
        (0x05, 1),
        (0x47, 0),
    ] {
        assert_eq!(probe.param(param), Some(value), "param 0x{param:x}");
    }
    // Streaming starts: depth and video frames arrive.
    let frames = camera.poll_frames(Duration::from_millis(10)).unwrap();
    assert_eq!(frames.len(), 2);
}

#[test]
fn streamed_frames_equal_the_sent_frames_bit_for_bit() {
    let (got, sent, camera) = stream(EmulatorOptions::default(), 6);
    assert!(same(
        &delivered(&got, StreamKind::Depth),
        &expected(&sent, StreamKind::Depth, &[])
    ));
    assert!(same(
        &delivered(&got, StreamKind::Video),
        &expected(&sent, StreamKind::Video, &[])
    ));
    let (d, v) = camera.stream_stats();
    assert_eq!(
        (d.frames_delivered, d.frames_dropped, v.frames_delivered),
        (6, 0, 6)
    );
}

#[test]
fn each_fault_drops_exactly_the_damaged_frame_and_the_next_comes_through() {
    let faults = [
        Fault::Drop,
        Fault::CorruptHeader,
        Fault::Truncate(100),
        Fault::SwapWithNext,
        Fault::SlotError,
    ];
    for fault in faults {
        for stream_kind in [StreamKind::Depth, StreamKind::Video] {
            let options = EmulatorOptions {
                faults: vec![FaultAt {
                    stream: stream_kind,
                    frame: 2,
                    packet: 30,
                    fault,
                }],
                ..EmulatorOptions::default()
            };
            let (got, sent, camera) = stream(options, 5);
            let other = match stream_kind {
                StreamKind::Depth => StreamKind::Video,
                StreamKind::Video => StreamKind::Depth,
            };
            assert!(
                same(
                    &delivered(&got, stream_kind),
                    &expected(&sent, stream_kind, &[2])
                ),
                "{fault:?} on {stream_kind:?}"
            );
            assert!(
                same(&delivered(&got, other), &expected(&sent, other, &[])),
                "{fault:?}"
            );
            let (d, v) = camera.stream_stats();
            let dropped = match stream_kind {
                StreamKind::Depth => (d.frames_dropped, v.frames_dropped),
                StreamKind::Video => (v.frames_dropped, d.frames_dropped),
            };
            assert_eq!(dropped, (1, 0), "{fault:?} on {stream_kind:?}");
        }
    }
}

#[test]
fn a_duplicated_packet_costs_no_frame() {
    let options = EmulatorOptions {
        faults: vec![FaultAt {
            stream: StreamKind::Depth,
            frame: 1,
            packet: 10,
            fault: Fault::Duplicate,
        }],
        ..EmulatorOptions::default()
    };
    let (got, sent, camera) = stream(options, 3);
    assert!(same(
        &delivered(&got, StreamKind::Depth),
        &expected(&sent, StreamKind::Depth, &[])
    ));
    assert_eq!(camera.stream_stats().0.duplicate_packets, 1);
}

#[test]
fn an_unplugged_device_is_reported_not_hung_on() {
    let options = EmulatorOptions {
        disconnect_after_frames: Some(2),
        ..EmulatorOptions::default()
    };
    let mut camera = Camera::open(Box::new(emulator(options))).unwrap();
    camera.start_depth(DepthMode::DEFAULT).unwrap();
    assert_eq!(
        camera.poll_frames(Duration::from_millis(10)).unwrap().len(),
        1
    );
    assert_eq!(
        camera.poll_frames(Duration::from_millis(10)).unwrap().len(),
        1
    );
    let err = camera.poll_frames(Duration::from_millis(10)).unwrap_err();
    assert!(err.to_string().contains("device is gone"), "{err}");
}

#[test]
fn malformed_commands_get_no_reply_and_the_driver_gives_up_in_time() {
    let mut device = emulator(EmulatorOptions::default());
    let out = ControlSetup {
        request_type: 0x40,
        request: 0,
        value: 0,
        index: 0,
    };
    let mut bad = protocol::encode_command(opcode::SET_PARAM, 0, &[6, 2]).unwrap();
    bad[0] = b'X';
    device
        .control_out(out, &bad, Duration::from_millis(10))
        .unwrap();
    let mut buf = [0u8; 512];
    let n = device
        .control_in(
            ControlSetup {
                request_type: 0xC0,
                ..out
            },
            &mut buf,
            Duration::from_millis(10),
        )
        .unwrap();
    assert_eq!(n, 0, "no reply to garbage");
    assert_eq!(device.probe().commands_rejected(), 1);

    // An unknown opcode is refused with "invalid command"; the driver reports the status.
    let mut camera = Camera::open(Box::new(emulator(EmulatorOptions::default()))).unwrap();
    camera.set_timing(CommandTiming {
        transfer: Duration::from_millis(5),
        reply: Duration::from_millis(5),
        poll_interval: Duration::from_millis(1),
        attempts: 2,
    });
    match camera.command(0x7F, &[]) {
        Err(CameraError::Nack {
            opcode: 0x7F,
            status: 2,
        }) => {}
        other => panic!("{other:?}"),
    }
    // The tag moved on after the refused command; the next command still works.
    camera.set_param(0x17, 0).unwrap();
}

#[test]
fn impossible_modes_and_combinations_are_refused_clearly() {
    let mut camera = Camera::open(Box::new(emulator(EmulatorOptions::default()))).unwrap();
    let err = camera
        .start_video(VideoMode {
            format: VideoFormat::Uyvy,
            resolution: Resolution::VGA,
            fps: 30,
        })
        .unwrap_err();
    assert!(
        err.to_string().contains("no Uyvy 640x480 at 30 fps"),
        "{err}"
    );
    camera.start_depth(DepthMode::DEFAULT).unwrap();
    let hires_ir = VideoMode {
        format: VideoFormat::Ir10Packed,
        resolution: Resolution::SXGA,
        fps: 15,
    };
    let err = camera.start_video(hires_ir).unwrap_err();
    assert!(err.to_string().contains("while depth streams"), "{err}");
    camera.start_video(VideoMode::DEFAULT).unwrap();
    let err = camera
        .start_video(VideoMode {
            format: VideoFormat::Ir10Packed,
            resolution: Resolution::IR_VGA,
            fps: 30,
        })
        .unwrap_err();
    assert!(err.to_string().contains("share one endpoint"), "{err}");
}

#[test]
fn ir_mode_streams_640x488_frames() {
    let mut camera = Camera::open(Box::new(emulator(EmulatorOptions::default()))).unwrap();
    let ir = VideoMode {
        format: VideoFormat::Ir10Packed,
        resolution: Resolution::IR_VGA,
        fps: 30,
    };
    camera.start_video(ir).unwrap();
    let frames = camera.poll_frames(Duration::from_millis(10)).unwrap();
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0].data.len(), 390_400);
}

#[test]
fn scene_frames_survive_the_wire_and_decode_to_the_rendered_disparity() {
    let scene =
        Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/box-on-floor.toml"))
            .unwrap();
    let calib = KinectCalibration::kinect_v1_default();
    let supplier = SceneSupplier::new(Renderer::new(&scene, &calib).unwrap());
    let device = EmulatedKinect::new(
        Personality::xbox_1414_2010(),
        Box::new(supplier),
        EmulatorOptions::default(),
    );
    let mut camera = Camera::open(Box::new(device)).unwrap();
    camera.start_depth(DepthMode::DEFAULT).unwrap();
    let frames = camera.poll_frames(Duration::from_millis(10)).unwrap();
    let mut raw = vec![0u16; 640 * 480];
    kinectd::process::raw::unpack_11bit(&frames[0].data, &mut raw).unwrap();
    assert_eq!(
        raw,
        Renderer::new(&scene, &calib).unwrap().render(0).raw_depth
    );
}

/// Frames that say which device sent them.
struct Tagged(u8);

impl FrameSupplier for Tagged {
    fn depth(&mut self, index: u64, mode: DepthMode) -> Vec<u8> {
        vec![self.0.wrapping_add(index as u8); mode.frame_bytes()]
    }
    fn video(&mut self, index: u64, mode: VideoMode) -> Vec<u8> {
        vec![self.0.wrapping_mul(3).wrapping_add(index as u8); mode.frame_bytes()]
    }
}

fn bus_with(devices: &[(&'static str, u8, Option<u64>)]) -> (Arc<EmulatedBus>, Vec<Plug>) {
    let bus = Arc::new(EmulatedBus::new());
    let plugs = devices
        .iter()
        .map(|&(serial, tag, disconnect)| {
            bus.attach(Box::new(move || {
                EmulatedKinect::new(
                    Personality::xbox_1414_2010(),
                    Box::new(Tagged(tag)),
                    EmulatorOptions {
                        serial: serial.to_string(),
                        disconnect_after_frames: disconnect,
                        ..EmulatorOptions::default()
                    },
                )
            }))
        })
        .collect();
    (bus, plugs)
}

#[test]
fn two_emulated_devices_stream_at_once_selected_by_serial() {
    let (bus, _plugs) = bus_with(&[
        ("A00000000000000A", 10, None),
        ("B00000000000000B", 20, None),
    ]);
    let listed: Vec<String> = list_kinects(bus.as_ref())
        .unwrap()
        .into_iter()
        .map(|k| k.serial)
        .collect();
    assert_eq!(listed, ["A00000000000000A", "B00000000000000B"]);
    let mut b = KinectSession::open(
        bus.clone(),
        &"B00000000000000B".parse().unwrap(),
        StreamConfig::default(),
    )
    .unwrap();
    let mut a = KinectSession::open(
        bus.clone(),
        &"A00000000000000A".parse().unwrap(),
        StreamConfig::default(),
    )
    .unwrap();
    for period in 0..3u8 {
        for (session, tag) in [(&mut a, 10u8), (&mut b, 20u8)] {
            let frames = session.poll(Duration::from_millis(10)).unwrap();
            let depth = frames
                .iter()
                .find(|f| f.stream == StreamKind::Depth)
                .unwrap();
            assert!(
                depth.data.iter().all(|&v| v == tag + period),
                "{} period {period}",
                session.serial()
            );
        }
    }
    assert_eq!(
        select(bus.as_ref(), &DeviceSelector::Index(1))
            .unwrap()
            .serial,
        "B00000000000000B"
    );
    let err = select(bus.as_ref(), &"C00000000000000C".parse().unwrap())
        .unwrap_err()
        .to_string();
    assert!(err.contains("A00000000000000A, B00000000000000B"), "{err}");
}

#[test]
fn streaming_resumes_after_the_device_is_unplugged_and_replugged() {
    let (bus, plugs) = bus_with(&[("A00000000000000A", 1, Some(3))]);
    let mut session =
        KinectSession::open(bus.clone(), &DeviceSelector::First, StreamConfig::default()).unwrap();
    let poll = |s: &mut KinectSession| s.poll(Duration::from_millis(5)).unwrap();
    for _ in 0..3 {
        assert_eq!(poll(&mut session).len(), 2);
    }
    assert!(poll(&mut session).is_empty(), "the device unplugged itself");
    assert!(!session.is_connected());
    assert!(matches!(session.events(), [SessionEvent::Lost { .. }]));
    assert!(poll(&mut session).is_empty(), "still gone");
    plugs[0].replug();
    assert!(poll(&mut session).is_empty(), "this poll reopens it");
    assert!(session.is_connected());
    assert!(matches!(
        session.events(),
        [SessionEvent::Lost { .. }, SessionEvent::Reopened { .. }]
    ));
    let frames = poll(&mut session);
    assert_eq!(frames.len(), 2, "streaming again");
    assert!(
        frames[0].data.iter().all(|&v| v == 1),
        "a replugged device starts from reset"
    );
    assert_eq!(bus.open_count("A00000000000000A"), 2);
    assert_eq!(session.stream_stats().0.frames_delivered, 4);
}

#[test]
fn no_kinect_is_a_clear_error() {
    let bus = Arc::new(EmulatedBus::new());
    let err = KinectSession::open(bus, &DeviceSelector::First, StreamConfig::default())
        .err()
        .unwrap();
    assert_eq!(err.to_string(), "no Kinect found");
}

#[test]
fn tilt_led_and_accelerometer_reach_the_motor_with_the_right_values() {
    use kinectd::usb::emulated_head::EmulatedMotor;
    use kinectd::usb::motor::{LedMode, Motor, MotorError};
    let device = EmulatedMotor::new("A00000000000000A");
    let observed = device.observed();
    let mut motor = Motor::open(Box::new(device)).unwrap();
    motor.set_tilt(-12.5).unwrap();
    motor.set_led(LedMode::BlinkGreen).unwrap();
    let seen = *observed.lock().unwrap();
    assert_eq!((seen.tilt_half_degrees, seen.led), (-25, Some(4)));
    let state = motor.state().unwrap();
    assert_eq!(state.tilt_deg, -12.5);
    assert!(
        (state.pitch_deg() + 12.5).abs() < 0.1,
        "{}",
        state.pitch_deg()
    );
    let norm = state
        .acceleration()
        .iter()
        .map(|a| a * a)
        .sum::<f64>()
        .sqrt();
    assert!((norm - 9.80665).abs() < 0.02, "{norm}");
    assert_eq!(motor.set_tilt(40.0), Err(MotorError::TiltRange(40.0)));
    assert_eq!(
        observed.lock().unwrap().tilt_half_degrees,
        -25,
        "refused tilt never sent"
    );
}

#[test]
fn simulated_accelerometer_gives_the_scene_cameras_pitch() {
    use kinectd::usb::motor::{MotorStatus, TiltState};
    let scene = Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/desk.toml"))
        .unwrap();
    let frame = Renderer::new(&scene, &KinectCalibration::kinect_v1_default())
        .unwrap()
        .render(0);
    let state = TiltState {
        accelerometer_counts: frame.accelerometer,
        tilt_deg: 0.0,
        status: MotorStatus::Stopped,
    };
    assert!(
        (state.pitch_deg() + 30.0).abs() < 0.1,
        "{}",
        state.pitch_deg()
    );
    assert!(state.roll_deg().abs() < 0.1);
}

/// A firmware image of our own making with a valid header (kinectd never ships the real one).
fn test_firmware(len: usize) -> Vec<u8> {
    let mut fw = vec![0u8; len];
    fw[0..4].copy_from_slice(&0xCA77_F00Du32.to_le_bytes());
    for (k, v) in [1u16, 2, 810, 0].iter().enumerate() {
        fw[4 + 2 * k..6 + 2 * k].copy_from_slice(&v.to_le_bytes());
    }
    fw[12..16].copy_from_slice(&0x0008_0000u32.to_le_bytes());
    fw[16..20].copy_from_slice(&(len as u32).to_le_bytes());
    fw[20..24].copy_from_slice(&0x0008_0030u32.to_le_bytes());
    for (i, b) in fw.iter_mut().enumerate().skip(24) {
        *b = (i * 7) as u8;
    }
    fw
}

#[test]
fn audio_firmware_upload_then_tilt_and_led_on_a_1473() {
    use kinectd::usb::audio::{AudioMotor, Firmware};
    use kinectd::usb::emulated_head::EmulatedAudio;
    use kinectd::usb::motor::LedMode;
    let bytes = test_firmware(0x9000);
    let firmware = Firmware::parse(Path::new("audios.bin"), bytes.clone()).unwrap();
    assert_eq!(firmware.version, [1, 2, 810, 0]);
    let device = EmulatedAudio::new("A00000000000000A", false);
    let observed = device.observed();
    let mut audio = AudioMotor::open(Box::new(device)).unwrap();
    assert!(
        audio.set_led(LedMode::Green).is_err(),
        "a bootloader has no LED"
    );
    audio.upload_firmware(&firmware).unwrap();
    {
        let seen = observed.lock().unwrap();
        // Whole file, header included, from the base address in 16 KiB pages.
        let addresses: Vec<u32> = seen.firmware.iter().map(|(a, _)| *a).collect();
        assert_eq!(addresses, [0x80000, 0x84000, 0x88000]);
        let received: Vec<u8> = seen.firmware.iter().flat_map(|(_, b)| b.clone()).collect();
        assert_eq!(received, bytes);
        assert_eq!(seen.started_at, Some(0x0008_0030));
    }
    audio.set_tilt(-7.0).unwrap();
    audio.set_led(LedMode::Red).unwrap();
    let state = audio.state().unwrap();
    assert_eq!(state.tilt_deg, -7.0);
    assert!(
        (state.pitch_deg() + 7.0).abs() < 0.2,
        "{}",
        state.pitch_deg()
    );
    let seen = observed.lock().unwrap();
    assert_eq!((seen.tilt_degrees, seen.led), (Some(-7), Some(4)));
}

#[test]
fn a_1473_refuses_yellow_instead_of_lighting_green() {
    use kinectd::usb::audio::{AudioMotor, Firmware};
    use kinectd::usb::emulated_head::EmulatedAudio;
    use kinectd::usb::motor::LedMode;
    let firmware = Firmware::parse(Path::new("audios.bin"), test_firmware(0x9000)).unwrap();
    let device = EmulatedAudio::new("A00000000000000A", false);
    let observed = device.observed();
    let mut audio = AudioMotor::open(Box::new(device)).unwrap();
    audio.upload_firmware(&firmware).unwrap();
    audio.set_led(LedMode::Green).unwrap();
    for mode in [LedMode::Yellow, LedMode::BlinkRedYellow] {
        let err = audio.set_led(mode).unwrap_err().to_string();
        assert!(err.contains("does not exist on a model 1473"), "{err}");
    }
    assert_eq!(observed.lock().unwrap().led, Some(3), "green's code stays");
}

#[test]
fn a_bad_firmware_file_is_named_and_a_missing_one_says_where_it_comes_from() {
    use kinectd::usb::audio::{AudioError, Firmware};
    let mut bytes = test_firmware(100);
    bytes[0] = 0;
    let err = Firmware::parse(Path::new("/tmp/audios.bin"), bytes)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("/tmp/audios.bin") && err.contains("magic"),
        "{err}"
    );
    let err =
        Firmware::parse(Path::new("short.bin"), test_firmware(100)[..50].to_vec()).unwrap_err();
    assert!(
        err.to_string()
            .contains("header says 100 bytes, the file has 50"),
        "{err}"
    );
    let missing = AudioError::FirmwareMissing {
        searched: vec!["/nowhere".into()],
    };
    assert!(missing.to_string().contains("Xbox 360 system update"));
}

#[test]
fn a_stalled_stream_delivers_nothing_then_carries_on_without_loss() {
    let options = EmulatorOptions {
        stall: Some((2, Duration::from_millis(60))),
        ..EmulatorOptions::default()
    };
    let mut camera = Camera::open(Box::new(emulator(options))).unwrap();
    camera.start_depth(DepthMode::DEFAULT).unwrap();
    let mut empty_polls = 0;
    let mut frames = 0;
    let start = std::time::Instant::now();
    while frames < 5 {
        let got = camera.poll_frames(Duration::from_millis(10)).unwrap().len();
        if got == 0 {
            empty_polls += 1;
        }
        frames += got;
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "stream never resumed"
        );
    }
    assert!(
        empty_polls >= 4,
        "{empty_polls} empty polls during a 60 ms stall"
    );
    assert_eq!(camera.stream_stats().0.frames_dropped, 0);
}

#[test]
fn projector_mirroring_and_version_reach_the_device() {
    let device = emulator(EmulatorOptions::default());
    let probe = device.probe();
    let mut camera = Camera::open(Box::new(device)).unwrap();
    camera.start_depth(DepthMode::DEFAULT).unwrap();
    camera.start_video(VideoMode::DEFAULT).unwrap();
    camera.set_projector_intensity(12).unwrap();
    camera.set_mirror(StreamKind::Depth, true).unwrap();
    camera.set_mirror(StreamKind::Video, true).unwrap();
    assert_eq!(
        (probe.param(0x15), probe.param(0x17), probe.param(0x47)),
        (Some(12), Some(1), Some(1))
    );
    assert!(camera.set_projector_intensity(0).is_err());
    // The real device's GET_VERSION reply from the transcript: 9 words after the status.
    let words = camera.version_words().unwrap();
    assert_eq!(
        words,
        [0x0501, 0x0004, 0x2020, 0x0020, 0x010b, 0x0007, 0x0101, 0x2025, 0x0000]
    );
}

#[test]
fn a_device_left_claimed_by_a_killed_process_is_reset_and_opened() {
    use std::sync::atomic::{AtomicBool, Ordering};
    let stale = Arc::new(AtomicBool::new(true));
    let bus = Arc::new(EmulatedBus::new());
    let flag = stale.clone();
    bus.attach(Box::new(move || {
        EmulatedKinect::new(
            Personality::xbox_1414_2010(),
            Box::new(Tagged(3)),
            EmulatorOptions {
                serial: "A00000000000000A".into(),
                stale_claim: Some(flag.clone()),
                ..EmulatorOptions::default()
            },
        )
    }));
    let mut session =
        KinectSession::open(bus.clone(), &DeviceSelector::First, StreamConfig::default()).unwrap();
    assert!(
        !stale.load(Ordering::Acquire),
        "the reset cleared the stale claim"
    );
    assert_eq!(
        bus.open_count("A00000000000000A"),
        2,
        "opened, reset, opened again"
    );
    assert_eq!(session.poll(Duration::from_millis(5)).unwrap().len(), 2);
}

#[test]
fn a_1473_is_named_by_its_audio_serial_and_kept_alive_through_the_audio_device() {
    use kinectd::usb::camera::Model;
    use kinectd::usb::emulated_head::EmulatedAudio;
    let bus = Arc::new(EmulatedBus::new());
    bus.attach(Box::new(|| {
        let mut personality = Personality::xbox_1414_2010();
        personality.bcd_device = 0x010C;
        EmulatedKinect::new(
            personality,
            Box::new(Tagged(5)),
            EmulatorOptions {
                serial: "0000000000000000".into(),
                ..EmulatorOptions::default()
            },
        )
    }));
    let observed = Arc::new(std::sync::Mutex::new(Default::default()));
    let shared = observed.clone();
    bus.attach_other(Box::new(move || {
        Box::new(EmulatedAudio::observed_by(
            "A00366A20113045A",
            true,
            shared.clone(),
        ))
    }));
    let kinects = list_kinects(bus.as_ref()).unwrap();
    assert_eq!(kinects.len(), 1);
    assert_eq!(
        (kinects[0].serial.as_str(), kinects[0].model),
        ("A00366A20113045A", Model::Xbox1473)
    );
    let mut session = KinectSession::open(
        bus.clone(),
        &"A00366A20113045A".parse().unwrap(),
        StreamConfig::default(),
    )
    .unwrap();
    let seen: kinectd::usb::emulated_head::AudioObserved = observed.lock().unwrap().clone();
    assert_eq!(seen.led, Some(3), "keep-alive LED solid green");
    assert_eq!(
        bus.open_count("A00366A20113045A"),
        2,
        "opened to reset, then for the LED"
    );
    assert_eq!(session.poll(Duration::from_millis(5)).unwrap().len(), 2);
}

#[test]
fn every_personality_and_model_variant_opens_and_reports_its_calibration() {
    use kinectd::usb::camera::Model;
    let cases = [
        ("xbox-1414-2010", Model::Xbox1414, 1859, 2.3f32),
        ("xbox-1414-2010+1473", Model::Xbox1473, 1859, 2.3),
        ("xbox-1414-2010+k4w", Model::KinectForWindows, 1859, 2.3),
        ("openiss-2017", Model::Xbox1414, 1830, 2.4),
        ("openiss-2017+1473", Model::Xbox1473, 1830, 2.4),
    ];
    for (name, model, ax, rgb_distance) in cases {
        let personality = Personality::by_name(name).unwrap();
        let device =
            EmulatedKinect::new(personality, Box::new(Counting), EmulatorOptions::default());
        let mut camera = Camera::open(Box::new(device)).unwrap();
        assert_eq!(camera.model(), model, "{name}");
        let c = camera.read_calibration().unwrap();
        assert_eq!(c.registration.get("ax"), Some(ax), "{name}");
        assert_eq!(c.const_shift, 200, "{name}");
        assert!(
            (c.zero_plane.rgb_distance_cm - rgb_distance).abs() < 1e-6,
            "{name}"
        );
        assert!(
            (c.zero_plane.reference_pixel_size_mm - 0.1042).abs() < 1e-6,
            "{name}"
        );
        camera.start_depth(DepthMode::DEFAULT).unwrap();
        assert_eq!(
            camera.poll_frames(Duration::from_millis(5)).unwrap().len(),
            1,
            "{name}"
        );
    }
    // The OpenISS record's fields, as fakenect stored them.
    let openiss = Personality::openiss_2017().device_calibration().unwrap();
    assert_eq!(openiss.registration.get("dy_beta_start"), Some(130_801));
    assert_eq!(openiss.registration.get("dydydy_start"), Some(134_215_132));
    assert_eq!(
        openiss.registration.get("dx_center"),
        Some(0),
        "not recorded by fakenect"
    );
    assert!(Personality::by_name("xbox-1414-2010+1999").is_none());
}

#[test]
fn frames_completed_in_one_poll_are_all_delivered_each_with_its_nearest_video_frame() {
    // At frame period 3 the host finds four periods' frames completed at once.
    let options = EmulatorOptions {
        backlog: Some((3, 4)),
        ..Default::default()
    };
    let mut source = DeviceSource::open_emulated(
        kinectd::source::device::EmulatedSetup {
            options,
            ..Default::default()
        },
        None,
        10,
        Default::default(),
    )
    .unwrap();
    let (mut depth, mut paired) = (Vec::new(), Vec::new());
    while let Some(capture) = source.next_capture().unwrap() {
        depth.push(capture.depth.info.sequence);
        paired.push(capture.video.as_ref().map(|v| v.info.sequence));
    }
    assert_eq!(
        depth,
        (0..10).collect::<Vec<u64>>(),
        "no depth frame skipped"
    );
    // Each period sends depth then video 13.5 ms later, nearer than the previous period's
    // video (19.9 ms before): depth k pairs with video k, in a backlog as in a single period.
    assert_eq!(paired, (0..10).map(Some).collect::<Vec<_>>());
    let unpaired = source
        .side_events()
        .into_iter()
        .filter(|e| matches!(e, SideEvent::Video(_)))
        .count();
    assert_eq!(unpaired, 0);
    assert!(source.dropped().is_empty(), "{:?}", source.dropped());
}

#[test]
fn a_video_frame_whose_depth_frame_was_lost_goes_out_on_its_own() {
    let options = EmulatorOptions {
        faults: vec![FaultAt {
            stream: StreamKind::Depth,
            frame: 2,
            packet: 30,
            fault: Fault::Drop,
        }],
        ..Default::default()
    };
    let mut source = DeviceSource::open_emulated(
        kinectd::source::device::EmulatedSetup {
            options,
            ..Default::default()
        },
        None,
        4,
        Default::default(),
    )
    .unwrap();
    let mut paired = Vec::new();
    let mut unpaired = Vec::new();
    while let Some(capture) = source.next_capture().unwrap() {
        paired.push(capture.video.as_ref().map(|v| v.info.sequence));
        unpaired.extend(source.side_events().into_iter().filter_map(|e| match e {
            SideEvent::Video(v) => Some(v.info.sequence),
            SideEvent::Motor(_) | SideEvent::Message(_) | SideEvent::LoopRestart { .. } => None,
        }));
    }
    assert_eq!(paired, vec![Some(0), Some(1), Some(3), Some(4)]);
    assert_eq!(
        unpaired,
        vec![2],
        "video 2 lost its depth frame, not itself"
    );
    assert_eq!(source.dropped().len(), 1, "{:?}", source.dropped());
}

#[test]
fn the_device_source_refills_its_frame_buffers_instead_of_allocating() {
    let mut source =
        DeviceSource::open_emulated(Default::default(), None, 12, Default::default()).unwrap();
    let mut payloads = Vec::new();
    for _ in 0..4 {
        let capture = source.next_capture().unwrap().unwrap();
        payloads.push(capture.depth.payload.clone());
    }
    let warmed = source.frame_buffers_allocated();
    while let Some(capture) = source.next_capture().unwrap() {
        payloads.push(capture.depth.payload.clone());
    }
    assert_eq!(source.frame_buffers_allocated(), warmed);
    assert!(warmed.0 <= 2 && warmed.1 <= 3, "{warmed:?}");
    // Refilled buffers carry each frame's own data: the scene's noise differs frame to frame.
    assert_eq!(payloads.len(), 12);
    assert!(payloads.windows(2).all(|w| w[0] != w[1]));
}

#[test]
fn a_recording_books_each_lost_frame_under_the_stream_that_lost_it() {
    use kinectd::channels::header::RecordingHeader;
    use kinectd::output::{OutputKind, PendingOutput};
    use kinectd::record::writer::{Recorder, RecorderOptions};
    let options = EmulatorOptions {
        faults: vec![FaultAt {
            stream: StreamKind::Video,
            frame: 2,
            packet: 30,
            fault: Fault::Drop,
        }],
        ..Default::default()
    };
    let mut source = DeviceSource::open_emulated(
        kinectd::source::device::EmulatedSetup {
            options,
            ..Default::default()
        },
        None,
        6,
        Default::default(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("lost.mcap");
    let header = RecordingHeader::new(source.name(), source.calibration(), None);
    let pending = PendingOutput::plan(&path, OutputKind::File, &[], false, None).unwrap();
    let mut rec = Recorder::create(pending, &header, &RecorderOptions::default(), false).unwrap();
    let mut seen = Default::default();
    while let Some(capture) = source.next_capture().unwrap() {
        for event in source.side_events() {
            rec.record_side_event(&event);
        }
        let now = source.frames_dropped();
        rec.record(&capture, now.since(seen));
        seen = now;
    }
    rec.finish().unwrap();
    let info = kinectd::record::inspect::inspect(&path).unwrap();
    assert_eq!(info.video.dropped_by_transport, 1, "{:?}", info.video);
    assert_eq!(info.depth.dropped_by_transport, 0, "{:?}", info.depth);
}
