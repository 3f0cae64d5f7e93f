//! An order-sensitive digest (64-bit FNV-1a) of processed outputs, so two runs over the same
//! input can be compared bit for bit without keeping their outputs.

use crate::frame::Capture;

const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const PRIME: u64 = 0x0000_0100_0000_01b3;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OutputDigest(u64);

impl Default for OutputDigest {
    fn default() -> OutputDigest {
        OutputDigest(OFFSET)
    }
}

impl OutputDigest {
    pub fn update(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(PRIME);
        }
    }

    fn update_f32(&mut self, values: &[f32]) {
        for v in values {
            self.update(&v.to_bits().to_le_bytes());
        }
    }

    /// Folds in every product attached to a capture, in a fixed order.
    pub fn add_capture(&mut self, capture: &Capture) {
        let p = &capture.products;
        if let Some(d) = p.metric_depth.get() {
            self.update_f32(&d.metres);
        }
        if let Some(d) = p.registered_depth.get() {
            self.update_f32(&d.metres);
        }
        if let Some(rgb) = p.rgb.get() {
            self.update(&rgb.data);
        }
        if let Some(cloud) = p.cloud.get() {
            for q in &cloud.points {
                self.update_f32(&[q.x, q.y, q.z]);
                self.update(&q.rgba);
            }
        }
    }

    pub fn value(self) -> u64 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_published_fnv1a_test_vector() {
        let mut d = OutputDigest::default();
        d.update(b"a");
        assert_eq!(d.value(), 0xaf63_dc4c_8601_ec8c);
    }
}
