//! What a source delivers besides captures (unpaired video frames, motor and accelerometer
//! readings, messages passed through from a recording) and what it lost, per stream: plain
//! types every layer above hands on.

use std::sync::Arc;

/// Something a source delivers outside a capture.
#[derive(Clone, Debug)]
pub enum SideEvent {
    /// A video frame that no depth frame was paired with.
    Video(Arc<crate::frame::RawVideoFrame>),
    /// A motor/accelerometer reading.
    Motor(MotorReading),
    /// A recorded message the pipeline does not make itself (ground truth, transforms of a
    /// replayed recording), passed on so that recording a replay keeps it.
    Message(PassedMessage),
    /// A looped replay started its recording again: `pass` (2 for the second) begins at log
    /// time `nanos`. A recorder marks it, so the jump back is not read as lost frames.
    LoopRestart { nanos: u64, pass: u64 },
}

/// Frames a source lost, per stream.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FramesDropped {
    pub depth: u64,
    pub video: u64,
}

impl FramesDropped {
    /// What was lost since `earlier`.
    pub fn since(self, earlier: FramesDropped) -> FramesDropped {
        FramesDropped {
            depth: self.depth.saturating_sub(earlier.depth),
            video: self.video.saturating_sub(earlier.video),
        }
    }
}

/// A message passed through from a recording, already encoded.
#[derive(Clone, Debug)]
pub struct PassedMessage {
    pub topic: &'static str,
    pub nanos: u64,
    pub data: Vec<u8>,
}

/// The tilt motor and accelerometer state at a moment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotorReading {
    pub host_wall: std::time::SystemTime,
    /// The device clock of the frame being delivered when the state was read.
    pub device_timestamp: u32,
    pub state: TiltState,
}

/// Accelerometer counts per g (the Kionix KXSD9; libfreenect's `FREENECT_COUNTS_PER_G`).
pub const ACCELEROMETER_COUNTS_PER_G: f64 = 819.0;
/// Standard gravity, m/s².
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// The camera's pitch in degrees, positive looking up, from the accelerometer's counts in
/// camera axes (x right, y down, z forward) while the head is still.
pub fn pitch_from_gravity_deg(counts: [i16; 3]) -> f64 {
    let [_, y, z] = counts.map(f64::from);
    (-z).atan2(y).to_degrees()
}

/// The camera's roll in degrees, positive when the right side is down, from the
/// accelerometer's counts as [`pitch_from_gravity_deg`] takes them.
pub fn roll_from_gravity_deg(counts: [i16; 3]) -> f64 {
    let [x, y, _] = counts.map(f64::from);
    x.atan2(y).to_degrees()
}

/// libfreenect's `freenect_raw_tilt_state` as fakenect dumps it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TiltState {
    pub accelerometer: [i16; 3],
    /// Motor angle in half-degrees.
    pub tilt_angle: i8,
    /// 0 stopped, 1 at limit, 4 moving.
    pub tilt_status: i32,
}

impl TiltState {
    pub const DUMP_BYTES: usize = 12;

    pub fn to_bytes(&self) -> [u8; 12] {
        let mut b = [0u8; 12];
        for (k, a) in self.accelerometer.iter().enumerate() {
            b[k * 2..k * 2 + 2].copy_from_slice(&a.to_le_bytes());
        }
        b[6] = self.tilt_angle as u8;
        b[8..12].copy_from_slice(&self.tilt_status.to_le_bytes());
        b
    }

    pub fn from_bytes(b: &[u8]) -> Option<TiltState> {
        if b.len() != Self::DUMP_BYTES {
            return None;
        }
        let a = |k: usize| i16::from_le_bytes([b[k * 2], b[k * 2 + 1]]);
        Some(TiltState {
            accelerometer: [a(0), a(1), a(2)],
            tilt_angle: b[6] as i8,
            tilt_status: i32::from_le_bytes([b[8], b[9], b[10], b[11]]),
        })
    }
}
