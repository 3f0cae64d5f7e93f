//! The sensor's clock mapped onto the host's: the 32-bit 60 MHz device timestamp is widened
//! across wrap-arounds (every ≈71.6 s) and fitted against host arrival times with drift, so
//! each frame gets a host-clock estimate of when the sensor actually stamped it.
//!
//! Arrival times carry only positive noise (USB and scheduling latency), so the fit follows
//! the lower envelope: per second of device time only the earliest arrival is kept, a line is
//! fitted through those minima over the last five minutes, and shifted down to the earliest
//! arrival it explains. A long baseline is what makes the drift estimate good to a few ppm.

use std::collections::VecDeque;
use std::time::Duration;

use crate::frame::DEVICE_CLOCK_HZ;

/// One-second buckets kept in the fit (five minutes).
const BUCKETS: usize = 300;

/// The device clock as the host sees it.
#[derive(Clone, Debug, Default)]
pub struct DeviceClock {
    last_raw: Option<u32>,
    wraps: u64,
    /// Per device second: (second, device s, host s) of the earliest arrival.
    minima: VecDeque<(u64, f64, f64)>,
    fit: Option<(f64, f64)>,
}

/// What the clock model says about one timestamp.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClockEstimate {
    /// The device timestamp widened to 64 bits.
    pub ticks: u64,
    /// When, on the host's monotonic clock, the sensor stamped it, up to the smallest
    /// transport latency seen (which the host cannot observe).
    pub host: Duration,
    /// Device clock rate error against the host clock, parts per million (0 until two samples).
    pub drift_ppm: f64,
}

impl DeviceClock {
    pub fn new() -> DeviceClock {
        DeviceClock::default()
    }

    /// Widens a 32-bit timestamp, counting a wrap whenever it steps back by more than half
    /// the range (frames are 2 M ticks apart; a real step back is never that large).
    pub fn unwrap(&mut self, raw: u32) -> u64 {
        if let Some(last) = self.last_raw {
            if raw < last && last - raw > u32::MAX / 2 {
                self.wraps += 1;
            } else if raw > last && raw - last > u32::MAX / 2 && self.wraps > 0 {
                // A late timestamp from before the last wrap.
                return (self.wraps - 1) << 32 | u64::from(raw);
            }
        }
        self.last_raw = Some(raw);
        self.wraps << 32 | u64::from(raw)
    }

    /// Records a timestamp and its host arrival time; returns the estimate for it.
    pub fn observe(&mut self, raw: u32, arrival: Duration) -> ClockEstimate {
        let ticks = self.unwrap(raw);
        let device_s = ticks as f64 / f64::from(DEVICE_CLOCK_HZ);
        let host_s = arrival.as_secs_f64();
        let second = device_s as u64;
        match self.minima.back_mut() {
            Some(last) if last.0 == second => {
                if host_s - device_s < last.2 - last.1 {
                    *last = (second, device_s, host_s);
                }
            }
            _ => {
                self.minima.push_back((second, device_s, host_s));
                if self.minima.len() > BUCKETS {
                    self.minima.pop_front();
                }
            }
        }
        self.refit();
        let (offset, rate) = self.fit.unwrap_or((host_s - device_s, 1.0));
        let host = (offset + rate * device_s).max(0.0);
        ClockEstimate {
            ticks,
            host: Duration::from_secs_f64(host),
            drift_ppm: (1.0 / rate - 1.0) * 1e6,
        }
    }

    fn refit(&mut self) {
        let n = self.minima.len() as f64;
        if n < 2.0 {
            // One bucket: no rate yet, offset from its earliest arrival.
            self.fit = self.minima.front().map(|&(_, d, h)| (h - d, 1.0));
            return;
        }
        // Centre on the first sample so the sums stay well conditioned.
        let (_, d0, h0) = self.minima[0];
        let (mut sd, mut sh, mut sdd, mut sdh) = (0.0, 0.0, 0.0, 0.0);
        for &(_, d, h) in &self.minima {
            let (d, h) = (d - d0, h - h0);
            sd += d;
            sh += h;
            sdd += d * d;
            sdh += d * h;
        }
        let denom = n * sdd - sd * sd;
        if denom.abs() < 1e-18 {
            return;
        }
        let rate = (n * sdh - sd * sh) / denom;
        let intercept = (sh - rate * sd) / n;
        // Lower envelope: no arrival can precede its stamping.
        let lowest = self
            .minima
            .iter()
            .map(|&(_, d, h)| (h - h0) - (intercept + rate * (d - d0)))
            .fold(f64::INFINITY, f64::min);
        let intercept = intercept + lowest;
        self.fit = Some((h0 + intercept - rate * d0, rate));
    }
}

/// Signed difference `later − earlier` of two device timestamps, in milliseconds, correct
/// across a wrap-around.
pub fn skew_ms(earlier: u32, later: u32) -> f64 {
    f64::from(later.wrapping_sub(earlier) as i32) * 1000.0 / f64::from(DEVICE_CLOCK_HZ)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::rng::SimRng;

    #[test]
    fn timestamps_widen_monotonically_across_wrap_arounds() {
        let mut clock = DeviceClock::new();
        let mut raw = u32::MAX - 5_000_000;
        let mut last = 0u64;
        for _ in 0..200 {
            let wide = clock.unwrap(raw);
            assert!(wide > last || last == 0);
            last = wide;
            raw = raw.wrapping_add(2_002_155);
        }
        assert!(last > u64::from(u32::MAX), "crossed the wrap");
    }

    #[test]
    fn fit_recovers_drift_and_sensor_time_through_jitter_and_wraps() {
        // Device clock 40 ppm fast, stamps every 1/30 s of true time; arrivals 1–6 ms late.
        let mut rng = SimRng::new(5);
        let mut clock = DeviceClock::new();
        let start_raw = u32::MAX - 30_000_000;
        let mut worst = 0.0f64;
        let mut last = None;
        for k in 0..2000u64 {
            let true_s = 10.0 + k as f64 / 30.0;
            let ticks = (k as f64 / 30.0) * 60e6 * (1.0 + 40e-6);
            let raw = start_raw.wrapping_add(ticks as u64 as u32);
            let arrival = true_s + 0.001 + 0.005 * rng.uniform();
            let est = clock.observe(raw, Duration::from_secs_f64(arrival));
            if k > 200 {
                worst = worst.max((est.host.as_secs_f64() - (true_s + 0.001)).abs());
            }
            last = Some(est);
        }
        let est = last.unwrap();
        assert!(
            (est.drift_ppm - 40.0).abs() < 5.0,
            "drift {} ppm",
            est.drift_ppm
        );
        assert!(
            worst < 0.001,
            "worst host estimate error {:.3} ms",
            worst * 1e3
        );
    }

    #[test]
    fn skew_is_signed_and_survives_the_wrap() {
        assert!((skew_ms(2_320_228_015, 2_321_038_574) - 13.509).abs() < 0.001);
        assert!((skew_ms(5, u32::MAX - 59_994) + 1.0).abs() < 1e-9);
    }
}
