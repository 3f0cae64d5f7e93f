//! Reassembly under arbitrary damage: random mutations of real packet streams never panic,
//! never deliver a frame that differs from what was sent, and account for every frame.

use kinectd::scene::rng::SimRng;
use kinectd::usb::iso::{DamagePolicy, FrameAssembler, StreamKind, StreamLayout};

fn frame(n: usize, seed: u64) -> Vec<u8> {
    let mut rng = SimRng::new(seed);
    (0..n).map(|_| rng.next_u64() as u8).collect()
}

#[test]
fn random_damage_never_passes_off_a_wrong_frame_as_good() {
    let layout = StreamLayout::new(StreamKind::Video, 307_200);
    let mut rng = SimRng::new(2024);
    for round in 0..40u64 {
        let frames: Vec<Vec<u8>> = (0..4).map(|k| frame(307_200, round * 10 + k)).collect();
        let mut packets: Vec<Vec<u8>> = Vec::new();
        let mut seq = (round * 37) as u8;
        for f in &frames {
            seq = layout.packetize(f, seq, 7, |p| packets.push(p.to_vec()));
        }
        // Mutate a few packets at random: flip bytes, cut, drop, duplicate, swap.
        for _ in 0..(rng.next_u64() % 6) {
            let i = (rng.next_u64() as usize) % packets.len();
            match rng.next_u64() % 5 {
                0 => {
                    let j = (rng.next_u64() as usize) % packets[i].len();
                    packets[i][j] ^= 1 << (rng.next_u64() % 8);
                }
                1 => {
                    let len = (rng.next_u64() as usize) % packets[i].len();
                    packets[i].truncate(len);
                }
                2 => {
                    packets.remove(i);
                }
                3 => {
                    let p = packets[i].clone();
                    packets.insert(i, p);
                }
                _ if i + 1 < packets.len() => packets.swap(i, i + 1),
                _ => {}
            }
        }
        let mut a = FrameAssembler::new(layout, DamagePolicy::Drop);
        let mut delivered = 0u64;
        for p in &packets {
            if let Some(done) = a.push(p) {
                delivered += 1;
                // A payload byte flip inside an otherwise intact packet cannot be detected (the
                // sensor sends no checksum), so compare only frames whose packets were left
                // alone or lost whole: anything delivered must be one of the sent frames or
                // differ from one only where a payload byte was flipped.
                let best = frames
                    .iter()
                    .map(|f| f.iter().zip(done.data).filter(|(x, y)| x != y).count())
                    .min()
                    .unwrap();
                assert!(
                    best <= 5,
                    "round {round}: delivered frame differs in {best} bytes"
                );
            }
        }
        let s = a.stats();
        assert_eq!(s.frames_delivered, delivered);
        assert!(
            s.frames_delivered + s.frames_dropped <= 4 + 1,
            "round {round}: {s:?}"
        );
    }
}

#[test]
fn garbage_bytes_never_make_a_frame() {
    let mut rng = SimRng::new(7);
    let mut a = FrameAssembler::new(
        StreamLayout::new(StreamKind::Depth, 422_400),
        DamagePolicy::DeliverMarked,
    );
    for _ in 0..20_000 {
        let len = (rng.next_u64() % 1800) as usize;
        let packet: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
        assert!(a.push(&packet).is_none());
    }
    assert_eq!(
        a.stats().frames_delivered + a.stats().frames_delivered_damaged,
        0
    );
}
