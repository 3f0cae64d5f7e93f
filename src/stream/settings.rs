//! What a live session's clients may change while it runs, as the protocol's parameters
//! (`getParameters` / `setParameters`): the JPEG quality of `/kinect/rgb/compressed` and the
//! decimation of `/kinect/points/decimated`. The publisher reads them for every capture.

use std::sync::atomic::{AtomicU8, Ordering};

use serde_json::Value;

pub const JPEG_QUALITY: &str = "/kinectd/jpeg_quality";
pub const POINTS_DECIMATION: &str = "/kinectd/points_decimation";

#[derive(Debug)]
pub struct LiveSettings {
    jpeg_quality: AtomicU8,
    points_decimation: AtomicU8,
}

impl LiveSettings {
    pub fn new(jpeg_quality: u8, points_decimation: u8) -> LiveSettings {
        LiveSettings {
            jpeg_quality: AtomicU8::new(jpeg_quality.clamp(1, 100)),
            points_decimation: AtomicU8::new(points_decimation.clamp(1, 16)),
        }
    }

    pub fn jpeg_quality(&self) -> u8 {
        self.jpeg_quality.load(Ordering::Relaxed)
    }

    pub fn points_decimation(&self) -> usize {
        usize::from(self.points_decimation.load(Ordering::Relaxed))
    }

    /// The named parameters' values (every one when `names` is empty); unknown names are
    /// left out, as the protocol says.
    pub fn get(&self, names: &[String]) -> Vec<(&'static str, Value)> {
        [
            (JPEG_QUALITY, Value::from(self.jpeg_quality())),
            (POINTS_DECIMATION, Value::from(self.points_decimation())),
        ]
        .into_iter()
        .filter(|(n, _)| names.is_empty() || names.iter().any(|m| m == n))
        .collect()
    }

    /// Sets one parameter, or says why not.
    pub fn set(&self, name: &str, value: &Value) -> Result<(), String> {
        let integer = |lo: u64, hi: u64| {
            value
                .as_u64()
                .filter(|v| (lo..=hi).contains(v))
                .map(|v| v as u8)
                .ok_or_else(|| format!("{name} must be an integer from {lo} to {hi}, not {value}"))
        };
        match name {
            JPEG_QUALITY => self.jpeg_quality.store(integer(1, 100)?, Ordering::Relaxed),
            POINTS_DECIMATION => self.points_decimation.store(integer(1, 16)?, Ordering::Relaxed),
            _ => {
                return Err(format!(
                    "no parameter is called {name} (kinectd has {JPEG_QUALITY} and {POINTS_DECIMATION})"
                ))
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_are_set_within_their_range_and_refused_outside_it() {
        let s = LiveSettings::new(80, 4);
        assert_eq!(s.get(&[]).len(), 2);
        s.set(JPEG_QUALITY, &Value::from(30)).unwrap();
        assert_eq!(s.jpeg_quality(), 30);
        assert!(s.set(JPEG_QUALITY, &Value::from(0)).is_err());
        assert!(s.set(POINTS_DECIMATION, &Value::from("2")).is_err());
        assert!(s.set("/kinectd/nope", &Value::from(1)).is_err());
        assert_eq!(s.points_decimation(), 4);
        assert_eq!(
            s.get(&[POINTS_DECIMATION.to_string()]),
            vec![(POINTS_DECIMATION, Value::from(4))]
        );
    }
}
