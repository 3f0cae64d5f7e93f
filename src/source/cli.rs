//! The commands that talk to a Kinect (on USB, or the emulated one): `kinectd info` (the
//! Kinects attached), `tilt` and `led`; and the emulated Kinect's options (`--fault`,
//! `--stall`, `--unplug-after`, …), which `run` takes too.

use std::error::Error;
use std::path::PathBuf;
use std::time::Duration;

use clap::ValueEnum;

use crate::console::{outln, parse_count, parse_seconds, CliResult};
use crate::errors::Outcome;

/// Whose head `tilt` and `led` drive.
#[derive(clap::Args)]
pub struct HeadArgs {
    /// Which Kinect, by index in enumeration order of their heads (the device that carries
    /// motor, LED and accelerometer).
    #[arg(long, default_value_t = 0)]
    pub device: usize,
    /// `live` (a Kinect on USB) or `emulated` (the emulated Kinect's head, through the same
    /// driver code; it starts level; personality xbox-1414-2010 unless --personality).
    #[arg(long, value_name = "SOURCE", default_value = "live")]
    pub source: HeadSource,
    /// The emulated Kinect's personality (its model decides which device carries the motor).
    #[arg(long, value_name = "NAME", value_parser = parse_personality, requires = "source")]
    pub personality: Option<crate::usb::emulator::Personality>,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum HeadSource {
    Live,
    Emulated,
}

pub fn parse_tilt(text: &str) -> Result<f64, String> {
    let degrees: f64 = text
        .parse()
        .map_err(|_| format!("`{text}` is not a number of degrees"))?;
    crate::usb::head::check_tilt(degrees).map_err(|e| e.to_string())?;
    Ok(degrees)
}

/// How `--source emulated` behaves: the driver runs unchanged against it.
#[derive(clap::Args)]
#[command(next_help_heading = "Emulated Kinect (--source emulated)")]
pub struct EmulatorArgs {
    /// Whose Kinect to emulate: its stored calibration and model. xbox-1414-2010 (the
    /// replies transcribed from a 2010 Xbox Kinect; the default) or openiss-2017 (OpenISS's
    /// device), each optionally as a model 1473 or Kinect for Windows: NAME+1473, NAME+k4w.
    #[arg(long, value_name = "NAME", value_parser = parse_personality)]
    pub personality: Option<crate::usb::emulator::Personality>,
    /// Stream these real raw-disparity frames (640x480 PGM, as fakenect and NYU dumps keep
    /// them) in turn instead of rendering a scene. Repeatable.
    #[arg(long = "emulated-depth", value_name = "FILE.pgm")]
    pub emulated_depth: Vec<PathBuf>,
    /// Stream this raw 640x480 GRBG mosaic as every video frame (with --emulated-depth).
    #[arg(
        long = "emulated-bayer",
        value_name = "FILE",
        requires = "emulated_depth"
    )]
    pub emulated_bayer: Option<PathBuf>,
    /// Damage one USB packet: STREAM:FRAME:PACKET:KIND, KIND one of drop, corrupt,
    /// truncate=BYTES, swap, duplicate, slot-error (frames and packets from 0). Repeatable.
    #[arg(long, value_name = "SPEC")]
    pub fault: Vec<crate::usb::emulator::FaultAt>,
    /// Stall the stream: nothing arrives for SECONDS before frame period FRAME.
    #[arg(long, value_name = "FRAME:SECONDS", value_parser = parse_stall)]
    pub stall: Option<(u64, Duration)>,
    /// The emulated Kinect's serial number (EMULATED00000001, …02 for the next source, …),
    /// which names it on the stream and on Zenoh. Repeatable: one per emulated source.
    #[arg(long = "emulated-serial", value_name = "SERIAL", value_parser = parse_serial)]
    pub emulated_serial: Vec<String>,
    /// Unplug the emulated Kinect after it sent this many frame periods.
    #[arg(long, value_name = "N", value_parser = parse_count)]
    pub unplug_after: Option<u64>,
    /// Plug it back in this long after the driver noticed it was gone (with --unplug-after).
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds, requires = "unplug_after")]
    pub replug_after: Option<Duration>,
    /// Send frames at the sensor's 30 fps instead of as fast as the driver takes them.
    #[arg(long)]
    pub real_time: bool,
}

impl EmulatorArgs {
    /// Whether any option was given (they apply only to `--source emulated`).
    pub fn any(&self) -> bool {
        self.personality.is_some()
            || !self.emulated_depth.is_empty()
            || !self.fault.is_empty()
            || self.stall.is_some()
            || self.unplug_after.is_some()
            || self.real_time
    }

    /// Refuses a fault or stall that can never happen: past the packets of its stream's
    /// frame, past the frames the run captures, or on a stream that is off.
    pub fn check_faults(
        &self,
        frames: Option<u64>,
        modes: crate::source::device::SensorModes,
    ) -> Result<(), String> {
        use crate::usb::iso::{StreamKind, StreamLayout};
        let frames = frames.unwrap_or(crate::source::UNTIL_STOPPED);
        for f in &self.fault {
            let bytes = match f.stream {
                // The sensor sends packed depth whatever the host unpacks it to.
                StreamKind::Depth => modes.wire_depth().map(|m| m.frame_bytes()),
                StreamKind::Video => modes.video.map(|v| v.frame_bytes()),
            };
            let Some(bytes) = bytes else {
                return Err(format!("--fault {f}: the {} stream is off", f.stream));
            };
            let packets = StreamLayout::new(f.stream, bytes).packets();
            if f.packet >= packets {
                return Err(format!(
                    "--fault {f}: there is no packet {} of a {} frame, which has {packets} packets (0 to {})",
                    f.packet,
                    f.stream,
                    packets - 1
                ));
            }
            if f.frame >= frames.saturating_add(self.fault.len() as u64) {
                return Err(format!(
                    "--fault {f}: there is no frame {}: the run captures {frames} (--frames)",
                    f.frame
                ));
            }
        }
        if let Some((frame, _)) = self.stall {
            if frame >= frames {
                return Err(format!(
                    "--stall before frame {frame}: the run captures {frames} (--frames)"
                ));
            }
        }
        // The device as first plugged in is the one that stalls and faults; a replugged one
        // streams cleanly, so nothing planned at or past the unplug ever happens.
        if let Some(unplug) = self.unplug_after {
            let stall = self.stall.map(|(frame, _)| frame).filter(|&f| f >= unplug);
            if let Some(frame) = stall {
                return Err(format!(
                    "--stall before frame {frame} never happens: the Kinect is unplugged after {unplug} frames (--unplug-after) and a replugged one streams cleanly"
                ));
            }
            if let Some(f) = self.fault.iter().find(|f| f.frame >= unplug) {
                return Err(format!(
                    "--fault {f} never happens: the Kinect is unplugged after {unplug} frames (--unplug-after) and a replugged one streams cleanly"
                ));
            }
        }
        Ok(())
    }

    pub fn setup(&self) -> Result<crate::source::device::EmulatedSetup, Box<dyn Error>> {
        use crate::source::device::{EmulatedFrames, EmulatedSetup};
        let mut setup = EmulatedSetup::default();
        if let Some(p) = &self.personality {
            setup.personality = p.clone();
        }
        if !self.emulated_depth.is_empty() {
            setup.frames =
                EmulatedFrames::Recorded(crate::usb::recorded_frames::RecordedFrames::load(
                    &self.emulated_depth,
                    self.emulated_bayer.as_deref(),
                )?);
        }
        setup.options.faults = self.fault.clone();
        setup.options.stall = self.stall;
        setup.options.disconnect_after_frames = self.unplug_after;
        setup.options.one_shot = true;
        if self.real_time {
            setup.options.pacing = crate::usb::emulator::Pacing::RealTime;
        }
        setup.replug_after = self.replug_after;
        Ok(setup)
    }
}

pub fn parse_personality(name: &str) -> Result<crate::usb::emulator::Personality, String> {
    crate::usb::emulator::Personality::by_name(name).ok_or_else(|| {
        format!(
            "no such personality; known: {}",
            crate::usb::emulator::Personality::NAMES.join(", ")
        )
    })
}

pub fn parse_stall(text: &str) -> Result<(u64, Duration), String> {
    let (frame, seconds) = text
        .split_once(':')
        .ok_or("expected FRAME:SECONDS, e.g. 10:0.5")?;
    Ok((parse_count(frame)?, parse_seconds(seconds)?))
}

pub fn parse_serial(text: &str) -> Result<String, String> {
    match (1..=32).contains(&text.len()) && text.chars().all(|c| c.is_ascii_alphanumeric()) {
        true => Ok(text.to_string()),
        false => Err(format!(
            "`{text}` is not a serial number (1 to 32 letters and digits)"
        )),
    }
}

pub fn info(json: bool) -> CliResult {
    let bus = crate::usb::libusb::LibusbBus::new()?;
    let kinects = crate::usb::session::list_kinects(&bus)?;
    if kinects.is_empty() && !json {
        eprintln!(
            "kinectd: no Kinect found. Check that it is plugged in and powered (the Xbox 360 \
             Kinect needs its 12 V adapter); on Linux the kernel should list 045e:02ae in lsusb."
        );
        return Ok(Outcome::Failed);
    }
    let mut unreadable = false;
    use crate::usb::transport::UsbBus;
    let mut listed = Vec::new();
    for (i, k) in kinects.iter().enumerate() {
        unreadable |= k.device.serial.is_none();
        // The camera's GET_VERSION reply; its layout is not documented, so shown as words.
        let firmware = bus
            .open(&k.device)
            .map_err(crate::usb::camera::CameraError::from)
            .and_then(crate::usb::camera::Camera::open)
            .and_then(|mut camera| camera.version_words())
            .map(|words| {
                words
                    .iter()
                    .map(|w| format!("{w:04x}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            });
        listed.push(serde_json::json!({
            "index": i,
            "model": format!("{:?}", k.model),
            "serial": k.serial,
            "serial_readable": k.device.serial.is_some(),
            "bus": k.bus,
            "address": k.address,
            "firmware": firmware.as_ref().ok(),
            "firmware_error": firmware.as_ref().err().map(|e| e.to_string()),
        }));
    }
    if json {
        outln!("{}", serde_json::to_string_pretty(&listed)?);
    } else {
        outln!(
            "{:<5} {:<18} {:<20} {:>3}:{:<3} firmware",
            "index",
            "model",
            "serial",
            "bus",
            "adr"
        );
        for k in &listed {
            let firmware = k["firmware"]
                .as_str()
                .map(str::to_string)
                .unwrap_or_else(|| {
                    format!(
                        "unreadable ({})",
                        k["firmware_error"].as_str().unwrap_or("?")
                    )
                });
            outln!(
                "{:<5} {:<18} {:<20} {:>3}:{:<3} {firmware}",
                k["index"],
                k["model"].as_str().unwrap_or(""),
                k["serial"].as_str().unwrap_or(""),
                k["bus"],
                k["address"]
            );
        }
    }
    if unreadable {
        eprintln!(
            "kinectd: a serial number could not be read: permission denied? Install the udev rule: \
             sudo cp udev/51-kinect.rules /etc/udev/rules.d/ && sudo udevadm control --reload, then replug"
        );
    }
    Ok(if kinects.is_empty() {
        Outcome::Failed
    } else {
        Outcome::Done
    })
}

pub fn head(
    args: &HeadArgs,
    tilt: Option<f64>,
    led: Option<crate::usb::motor::LedMode>,
) -> CliResult {
    let state = match args.source {
        HeadSource::Emulated => {
            let personality = args
                .personality
                .clone()
                .unwrap_or_else(crate::usb::emulator::Personality::xbox_1414_2010);
            let bus = crate::source::device::emulated_head_bus(&personality);
            crate::usb::head::drive(bus.as_ref(), args.device, tilt, led)?
        }
        HeadSource::Live => {
            if args.personality.is_some() {
                return Err("--personality applies to --source emulated".into());
            }
            drive_live(args.device, tilt, led)?
        }
    };
    if let Some(l) = led {
        outln!(
            "LED: {}",
            clap::ValueEnum::to_possible_value(&l)
                .map_or_else(|| format!("{l:?}"), |v| v.get_name().to_string())
        );
    }
    let [ax, ay, az] = state.acceleration();
    outln!(
        "tilt {:+.1}° ({:?}); accelerometer [{ax:+.2}, {ay:+.2}, {az:+.2}] m/s², pitch {:+.1}°, roll {:+.1}°",
        state.tilt_deg,
        state.status,
        // Rounded as shown, so a level head reads +0.0°, not -0.0°.
        (state.pitch_deg() * 10.0).round() / 10.0 + 0.0,
        (state.roll_deg() * 10.0).round() / 10.0 + 0.0
    );
    Ok(Outcome::Done)
}

pub fn drive_live(
    index: usize,
    tilt: Option<f64>,
    led: Option<crate::usb::motor::LedMode>,
) -> Result<crate::usb::motor::TiltState, Box<dyn Error>> {
    let bus = crate::usb::libusb::LibusbBus::new()?;
    Ok(crate::usb::head::drive(&bus, index, tilt, led)?)
}
