//! Arbitrary packet streams into the frame assembler: it must never panic, and whatever it
//! delivers must have the frame's exact size. The input is cut into packets by 2-byte
//! little-endian lengths.
#![no_main]

use kinectd::usb::iso::{DamagePolicy, FrameAssembler, StreamKind, StreamLayout};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // Small frames so that complete frames are within the fuzzer's reach.
    for (stream, frame_bytes) in [
        (StreamKind::Depth, 1748 * 2 + 100),
        (StreamKind::Video, 1908 + 12),
    ] {
        for policy in [DamagePolicy::Drop, DamagePolicy::DeliverMarked] {
            let layout = StreamLayout::new(stream, frame_bytes);
            let mut assembler = FrameAssembler::new(layout, policy);
            let mut rest = data;
            while rest.len() >= 2 {
                let len = usize::from(u16::from_le_bytes([rest[0], rest[1]])) % 2048;
                rest = &rest[2..];
                let (packet, tail) = rest.split_at(len.min(rest.len()));
                rest = tail;
                if let Some(frame) = assembler.push(packet) {
                    assert_eq!(frame.data.len(), frame_bytes);
                }
            }
            let s = assembler.stats();
            assert!(s.frames_delivered + s.frames_delivered_damaged <= s.packets);
        }
    }
});
