//! Round trips of the sensor's packed formats over every value and over random frames.

use kinectd::process::raw::{pack_10bit, pack_11bit, unpack_10bit, unpack_11bit};
use kinectd::scene::rng::SimRng;

#[test]
fn pack_then_unpack_11bit_is_identity_for_all_2048_values() {
    let values: Vec<u16> = (0..2048).collect();
    let mut packed = vec![0u8; 2048 * 11 / 8];
    pack_11bit(&values, &mut packed).unwrap();
    let mut back = vec![0u16; 2048];
    unpack_11bit(&packed, &mut back).unwrap();
    assert_eq!(back, values);
}

#[test]
fn pack_then_unpack_11bit_is_identity_for_random_frames() {
    let mut rng = SimRng::new(42);
    let mut packed = vec![0u8; 422_400];
    let mut back = vec![0u16; 640 * 480];
    for _ in 0..5 {
        let frame: Vec<u16> = (0..640 * 480)
            .map(|_| (rng.next_u64() % 2048) as u16)
            .collect();
        pack_11bit(&frame, &mut packed).unwrap();
        unpack_11bit(&packed, &mut back).unwrap();
        assert_eq!(back, frame);
    }
}

#[test]
fn unpack_then_pack_11bit_reproduces_any_byte_stream() {
    let mut rng = SimRng::new(9);
    let bytes: Vec<u8> = (0..422_400).map(|_| rng.next_u64() as u8).collect();
    let mut values = vec![0u16; 640 * 480];
    unpack_11bit(&bytes, &mut values).unwrap();
    let mut again = vec![0u8; bytes.len()];
    pack_11bit(&values, &mut again).unwrap();
    assert_eq!(again, bytes);
}

#[test]
fn pack_then_unpack_10bit_is_identity_for_all_values_and_random_frames() {
    let values: Vec<u16> = (0..1024).collect();
    let mut packed = vec![0u8; 1280];
    pack_10bit(&values, &mut packed).unwrap();
    let mut back = vec![0u16; 1024];
    unpack_10bit(&packed, &mut back).unwrap();
    assert_eq!(back, values);

    let mut rng = SimRng::new(5);
    let frame: Vec<u16> = (0..640 * 488)
        .map(|_| (rng.next_u64() % 1024) as u16)
        .collect();
    let mut packed = vec![0u8; 640 * 488 * 10 / 8];
    pack_10bit(&frame, &mut packed).unwrap();
    let mut back = vec![0u16; frame.len()];
    unpack_10bit(&packed, &mut back).unwrap();
    assert_eq!(back, frame);
}
