//! libfreenect's "fakenect" recording folder (protocol sheet §7): `INDEX.txt` naming one file
//! per event, `d-<wall>-<ts>.pgm` (one-line `P5 640 480 65535` header, then u16 disparity in
//! little-endian host order), `r-<wall>-<ts>.ppm` (`P6 640 480 255`, RGB) and
//! `a-<wall>-<ts>.dump` (libfreenect's 12-byte raw tilt state).

use crate::frame::events::TiltState;
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use thiserror::Error;

#[derive(Debug, Error)]
pub enum FakenectError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: already holds a recording (INDEX.txt exists); choose an empty folder", path.display())]
    Exists { path: PathBuf },
    #[error("{}: line {line}: `{text}` is not a fakenect file name (<d|r|a>-<time>-<timestamp>.<ext>)", path.display())]
    IndexLine {
        path: PathBuf,
        line: usize,
        text: String,
    },
    #[error("{}: {problem}", path.display())]
    Content { path: PathBuf, problem: String },
    #[error(transparent)]
    Calibration(#[from] crate::calib::files::CalibError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> FakenectError + '_ {
    move |source| FakenectError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// What an index line names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EntryKind {
    Depth,
    Rgb,
    Accelerometer,
}

#[derive(Clone, Debug, PartialEq)]
pub struct IndexEntry {
    pub kind: EntryKind,
    /// Host wall-clock seconds when the event was recorded.
    pub wall_time: f64,
    /// Device timestamp (60 MHz).
    pub timestamp: u32,
    pub file_name: String,
}

/// File-name times at or past this (the year 2286) are refused.
pub const MAX_WALL_TIME_S: f64 = 1e10;

/// An INDEX.txt listing more than this is not a recording's (an hour at 30 fps is 400 KB).
const INDEX_LIMIT: u64 = 256 << 20;

/// The largest image a Kinect v1 mode delivers, 1280×1024; PNM headers claiming more are
/// refused before anything is allocated.
pub const MAX_IMAGE: (usize, usize) = (1280, 1024);

/// A PNM header line is short; the longest file is a 1280×1024 RGB image.
const PNM_HEADER_LIMIT: usize = 64;

/// Parses a file name such as `d-1513096835.219278-2320228015.pgm`.
pub fn parse_file_name(name: &str) -> Option<IndexEntry> {
    let (stem, ext) = name.rsplit_once('.')?;
    let mut parts = stem.splitn(3, '-');
    let kind = match (parts.next()?, ext) {
        ("d", "pgm") => EntryKind::Depth,
        ("r", "ppm") => EntryKind::Rgb,
        ("a", "dump") => EntryKind::Accelerometer,
        _ => return None,
    };
    let wall_time: f64 = parts.next()?.parse().ok()?;
    // Seconds since 1970 as a clock reading: negative, infinite or centuries-away times are
    // not a recording's (and would not fit a clock).
    if !(0.0..MAX_WALL_TIME_S).contains(&wall_time) {
        return None;
    }
    let timestamp = parts.next()?.parse().ok()?;
    Some(IndexEntry {
        kind,
        wall_time,
        timestamp,
        file_name: name.to_string(),
    })
}

/// Reads `INDEX.txt` of a recording folder.
pub fn read_index(dir: &Path) -> Result<Vec<IndexEntry>, FakenectError> {
    let path = dir.join("INDEX.txt");
    let text = crate::input_file::read_text(&path, INDEX_LIMIT).map_err(io(&path))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            parse_file_name(l.trim()).ok_or_else(|| FakenectError::IndexLine {
                path: path.clone(),
                line: i + 1,
                text: l.to_string(),
            })
        })
        .collect()
}

/// Splits a one-line PNM header (`P5 640 480 65535\n`) from the samples.
fn split_header<'a>(
    path: &Path,
    bytes: &'a [u8],
    magic: &str,
) -> Result<(Vec<u32>, &'a [u8]), FakenectError> {
    let bad = |problem: String| FakenectError::Content {
        path: path.to_path_buf(),
        problem,
    };
    // Four whitespace-separated tokens (magic, width, height, maximum), on one line as
    // fakenect writes them or on several with `#` comments as the PNM standard allows, then
    // one whitespace byte before the samples.
    let head = &bytes[..bytes.len().min(PNM_HEADER_LIMIT)];
    if !head.starts_with(magic.as_bytes()) {
        let start = String::from_utf8_lossy(&head[..head.len().min(16)]).into_owned();
        return Err(bad(format!(
            "starts with `{}`, not {magic}",
            start.split_whitespace().next().unwrap_or("")
        )));
    }
    let mut tokens: Vec<&[u8]> = Vec::with_capacity(4);
    let mut at = 0;
    while tokens.len() < 4 {
        match head.get(at) {
            None => {
                return Err(bad(
                    "the header ends before width, height and maximum".into()
                ))
            }
            Some(b'#') => {
                while head.get(at).is_some_and(|&b| b != b'\n') {
                    at += 1;
                }
            }
            Some(b) if b.is_ascii_whitespace() => at += 1,
            Some(_) => {
                let start = at;
                while head.get(at).is_some_and(|b| !b.is_ascii_whitespace()) {
                    at += 1;
                }
                tokens.push(&head[start..at]);
            }
        }
    }
    if !head.get(at).is_some_and(|b| b.is_ascii_whitespace()) {
        return Err(bad("the header ends before its samples begin".into()));
    }
    let end = at;
    let header = String::from_utf8_lossy(&head[..end])
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    if tokens[0] != magic.as_bytes() {
        return Err(bad(format!(
            "header `{header}` does not start with {magic}"
        )));
    }
    let numbers = tokens[1..]
        .iter()
        .map(|f| {
            std::str::from_utf8(f)
                .ok()
                .and_then(|f| f.parse::<u32>().ok())
                .ok_or_else(|| bad(format!("header `{header}` is malformed")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let (w, h) = (numbers[0] as usize, numbers[1] as usize);
    if w == 0 || h == 0 || w > MAX_IMAGE.0 || h > MAX_IMAGE.1 {
        return Err(bad(format!(
            "header `{header}`: {w}x{h} is not a Kinect v1 image size (at most {}x{})",
            MAX_IMAGE.0, MAX_IMAGE.1
        )));
    }
    Ok((numbers, &bytes[end + 1..]))
}

/// Reads a PNM file of at most `bytes_per_pixel` bytes per pixel of the largest mode.
fn read_pnm(path: &Path, bytes_per_pixel: usize) -> Result<Vec<u8>, FakenectError> {
    let limit = PNM_HEADER_LIMIT + MAX_IMAGE.0 * MAX_IMAGE.1 * bytes_per_pixel;
    crate::input_file::read_bounded(path, limit as u64).map_err(io(path))
}

/// A fakenect depth file as read.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthFile {
    pub width: usize,
    pub height: usize,
    pub raw: Vec<u16>,
    /// The samples were big-endian (the PGM standard's order, not fakenect's) and were read
    /// as such.
    pub big_endian: bool,
}

/// Reads a fakenect depth file. fakenect writes 16-bit samples little-endian against the
/// PGM standard; a standard big-endian file is recognised (raw disparity never exceeds
/// 2047, so only one of the two orders gives 11-bit values) and read in its own order.
pub fn read_depth_file(path: &Path) -> Result<DepthFile, FakenectError> {
    let bytes = read_pnm(path, 2)?;
    let (dims, data) = split_header(path, &bytes, "P5")?;
    let (w, h) = (dims[0] as usize, dims[1] as usize);
    if data.len() != w * h * 2 {
        return Err(FakenectError::Content {
            path: path.to_path_buf(),
            problem: format!(
                "{} bytes of samples, {w}x{h} needs {}",
                data.len(),
                w * h * 2
            ),
        });
    }
    let little: Vec<u16> = data
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    if little.iter().all(|&v| v <= 2047) {
        return Ok(DepthFile {
            width: w,
            height: h,
            raw: little,
            big_endian: false,
        });
    }
    let big: Vec<u16> = little.iter().map(|v| v.swap_bytes()).collect();
    if big.iter().all(|&v| v <= 2047) {
        return Ok(DepthFile {
            width: w,
            height: h,
            raw: big,
            big_endian: true,
        });
    }
    Err(FakenectError::Content {
        path: path.to_path_buf(),
        problem: "samples above 2047 in either byte order: not raw 11-bit Kinect disparity".into(),
    })
}

/// Reads a fakenect depth file: (width, height, raw values), in whichever byte order it has.
pub fn read_depth(path: &Path) -> Result<(usize, usize, Vec<u16>), FakenectError> {
    let file = read_depth_file(path)?;
    Ok((file.width, file.height, file.raw))
}

/// Reads a fakenect RGB file: (width, height, interleaved RGB).
pub fn read_rgb(path: &Path) -> Result<(usize, usize, Vec<u8>), FakenectError> {
    let bytes = read_pnm(path, 3)?;
    let (dims, data) = split_header(path, &bytes, "P6")?;
    let (w, h) = (dims[0] as usize, dims[1] as usize);
    if data.len() != w * h * 3 {
        return Err(FakenectError::Content {
            path: path.to_path_buf(),
            problem: format!(
                "{} bytes of samples, {w}x{h} needs {}",
                data.len(),
                w * h * 3
            ),
        });
    }
    Ok((w, h, data.to_vec()))
}

/// The device record an OpenISS-style fakenect folder keeps in `device.json` (its
/// registration block, padding, zero plane and const shift), as kinectd records a device's;
/// `Ok(None)` when the folder has none.
pub fn read_device_json(
    dir: &Path,
) -> Result<Option<crate::channels::schema::DeviceCalibrationMessage>, FakenectError> {
    let path = dir.join(DEVICE_JSON);
    if !path.exists() {
        return Ok(None);
    }
    let bad = |problem: String| FakenectError::Content {
        path: path.clone(),
        problem,
    };
    let text = crate::input_file::read_text(&path, 1 << 20).map_err(io(&path))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let reg = json
        .get("reg_info")
        .ok_or_else(|| bad("no `reg_info`".into()))?;
    let integer = |v: &serde_json::Value, key: &str| -> Result<i64, FakenectError> {
        v.get(key)
            .and_then(serde_json::Value::as_i64)
            .ok_or_else(|| bad(format!("`{key}` is missing or not an integer")))
    };
    let number = |v: &serde_json::Value, key: &str| -> Result<f32, FakenectError> {
        v.get(key)
            .and_then(serde_json::Value::as_f64)
            .filter(|x| x.is_finite())
            .map(|x| x as f32)
            .ok_or_else(|| bad(format!("`{key}` is missing or not a number")))
    };
    let mut registration = Vec::with_capacity(29 * 4);
    for field in crate::calib::device::REGISTRATION_FIELDS {
        // fakenect records only the fields libfreenect uses; the others are zero.
        let value = match reg.get(field) {
            Some(_) => integer(reg, field)?,
            None => 0,
        };
        let value = i32::try_from(value)
            .map_err(|_| bad(format!("`{field}` = {value} is out of range")))?;
        registration.extend_from_slice(&value.to_le_bytes());
    }
    let pad = reg
        .get("pad_info")
        .ok_or_else(|| bad("no `pad_info`".into()))?;
    let zero = reg
        .get("zero_plane_info")
        .ok_or_else(|| bad("no `zero_plane_info`".into()))?;
    let small = |v: &serde_json::Value, key: &str| -> Result<u32, FakenectError> {
        let n = integer(v, key)?;
        u16::try_from(n)
            .map(u32::from)
            .map_err(|_| bad(format!("`{key}` = {n} is out of range")))
    };
    Ok(Some(crate::channels::schema::DeviceCalibrationMessage {
        model: "Kinect v1 (from the fakenect device.json)".into(),
        serial: String::new(),
        firmware_words: Vec::new(),
        registration_info: registration,
        pad_start_lines: small(pad, "start_lines")?,
        pad_end_lines: small(pad, "end_lines")?,
        pad_cropping_lines: small(pad, "cropping_lines")?,
        const_shift: small(&json, "const_shift")?,
        emitter_distance_cm: number(zero, "dcmos_emitter_distance")?,
        rgb_distance_cm: number(zero, "dcmos_rcmos_distance")?,
        reference_distance_mm: number(zero, "reference_distance")?,
        reference_pixel_size_mm: number(zero, "reference_pixel_size")?,
    }))
}

/// The file of a fakenect folder holding the device's calibration (libfreenect's name).
pub const DEVICE_JSON: &str = "device.json";

/// The file of a fakenect folder holding a calibration that is not a device's own (kinectd's
/// TOML format), written by `kinectd export fakenect` and read by its import; libfreenect
/// ignores it.
pub const CALIBRATION_TOML: &str = "calibration.toml";

/// Writes a device record as libfreenect's `device.json` (its registration block, padding,
/// zero plane and const shift, laid out as libfreenect's fakenect-record writes them), the
/// file [`read_device_json`] reads back to the same record.
pub fn write_device_json(
    dir: &Path,
    record: &crate::channels::schema::DeviceCalibrationMessage,
) -> Result<(), FakenectError> {
    let path = dir.join(DEVICE_JSON);
    let words = record.registration_info.chunks_exact(4);
    if words.len() != crate::calib::device::REGISTRATION_FIELDS.len() {
        return Err(FakenectError::Content {
            path,
            problem: format!(
                "the recorded registration block has {} bytes, not {}",
                record.registration_info.len(),
                4 * crate::calib::device::REGISTRATION_FIELDS.len()
            ),
        });
    }
    let mut reg = serde_json::Map::new();
    for (field, word) in crate::calib::device::REGISTRATION_FIELDS.iter().zip(words) {
        let value = i32::from_le_bytes([word[0], word[1], word[2], word[3]]);
        reg.insert((*field).to_string(), value.into());
    }
    reg.insert(
        "pad_info".into(),
        serde_json::json!({
            "start_lines": record.pad_start_lines,
            "end_lines": record.pad_end_lines,
            "cropping_lines": record.pad_cropping_lines,
        }),
    );
    reg.insert(
        "zero_plane_info".into(),
        serde_json::json!({
            "dcmos_emitter_distance": record.emitter_distance_cm,
            "dcmos_rcmos_distance": record.rgb_distance_cm,
            "reference_distance": record.reference_distance_mm,
            "reference_pixel_size": record.reference_pixel_size_mm,
        }),
    );
    let json = serde_json::json!({ "reg_info": reg, "const_shift": record.const_shift });
    let text = serde_json::to_string_pretty(&json).expect("JSON of numbers");
    fs::write(&path, text).map_err(io(&path))
}

/// The kinectd calibration a fakenect folder keeps in `calibration.toml`; `Ok(None)` when it
/// has none.
pub fn read_calibration_toml(
    dir: &Path,
) -> Result<Option<crate::calib::KinectCalibration>, FakenectError> {
    let path = dir.join(CALIBRATION_TOML);
    if !path.exists() {
        return Ok(None);
    }
    let text = crate::input_file::read_text(&path, 1 << 20).map_err(io(&path))?;
    Ok(Some(crate::calib::files::parse_toml(&path, &text)?))
}

/// Whether `dir` holds a fakenect recording and nothing else (INDEX.txt and the files it
/// names by their pattern, plus the sub-folder `extra_folder` when given), so that `--force`
/// may replace it whole.
pub fn holds_only_a_recording(dir: &Path, extra_folder: Option<&str>) -> Result<(), String> {
    if !dir.join("INDEX.txt").is_file() {
        return Err("is not a fakenect folder (no INDEX.txt)".into());
    }
    crate::output::holds_only(dir, |name, kind| {
        if kind.is_dir() {
            return extra_folder == Some(name);
        }
        kind.is_file()
            && (name == "INDEX.txt"
                || name == DEVICE_JSON
                || name == CALIBRATION_TOML
                || parse_file_name(name).is_some())
    })
}

/// Writes a fakenect folder the way `fakenect-record` does.
pub struct FakenectWriter {
    dir: PathBuf,
    index: BufWriter<File>,
    index_path: PathBuf,
}

impl FakenectWriter {
    /// Creates the folder (and parents); refuses one that already holds a recording.
    pub fn create(dir: &Path) -> Result<FakenectWriter, FakenectError> {
        let index_path = dir.join("INDEX.txt");
        if index_path.exists() {
            return Err(FakenectError::Exists {
                path: dir.to_path_buf(),
            });
        }
        fs::create_dir_all(dir).map_err(io(dir))?;
        let file = File::create(&index_path).map_err(io(&index_path))?;
        Ok(FakenectWriter {
            dir: dir.to_path_buf(),
            index: BufWriter::new(file),
            index_path,
        })
    }

    fn write(
        &mut self,
        kind: char,
        ext: &str,
        wall: f64,
        ts: u32,
        parts: &[&[u8]],
    ) -> Result<(), FakenectError> {
        let name = format!("{kind}-{wall:.6}-{ts}.{ext}");
        let path = self.dir.join(&name);
        let mut file = BufWriter::new(File::create(&path).map_err(io(&path))?);
        for part in parts {
            file.write_all(part).map_err(io(&path))?;
        }
        file.flush().map_err(io(&path))?;
        writeln!(self.index, "{name}").map_err(io(&self.index_path))
    }

    pub fn write_depth(
        &mut self,
        wall: f64,
        ts: u32,
        width: usize,
        height: usize,
        raw: &[u16],
    ) -> Result<(), FakenectError> {
        let header = format!("P5 {width} {height} 65535\n");
        let samples: Vec<u8> = raw.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.write('d', "pgm", wall, ts, &[header.as_bytes(), &samples])
    }

    pub fn write_rgb(
        &mut self,
        wall: f64,
        ts: u32,
        width: usize,
        height: usize,
        rgb: &[u8],
    ) -> Result<(), FakenectError> {
        let header = format!("P6 {width} {height} 255\n");
        self.write('r', "ppm", wall, ts, &[header.as_bytes(), rgb])
    }

    pub fn write_tilt(
        &mut self,
        wall: f64,
        ts: u32,
        state: &TiltState,
    ) -> Result<(), FakenectError> {
        self.write('a', "dump", wall, ts, &[&state.to_bytes()])
    }

    pub fn finish(mut self) -> Result<(), FakenectError> {
        self.index.flush().map_err(io(&self.index_path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn real_file_names_parse() {
        let e = parse_file_name("d-1513096835.219278-2320228015.pgm").unwrap();
        assert_eq!(e.kind, EntryKind::Depth);
        assert_eq!(e.timestamp, 2_320_228_015);
        assert!((e.wall_time - 1513096835.219278).abs() < 1e-6);
        assert!(parse_file_name("x-1-2.pgm").is_none());
        assert!(parse_file_name("d-1-2.ppm").is_none());
    }

    #[test]
    fn a_written_device_json_reads_back_as_the_same_record() {
        let real = tempfile::tempdir().unwrap();
        let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/openiss-device.json");
        fs::copy(data, real.path().join(DEVICE_JSON)).unwrap();
        let record = read_device_json(real.path()).unwrap().unwrap();
        let written = tempfile::tempdir().unwrap();
        write_device_json(written.path(), &record).unwrap();
        assert_eq!(read_device_json(written.path()).unwrap(), Some(record));
    }

    #[test]
    fn tilt_state_round_trips_through_its_12_bytes() {
        let s = TiltState {
            accelerometer: [9, 814, -17],
            tilt_angle: -3,
            tilt_status: 4,
        };
        assert_eq!(TiltState::from_bytes(&s.to_bytes()), Some(s));
    }
}
