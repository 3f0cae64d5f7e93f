//! Any byte string handed to the recording reader, and every raw frame it yields handed to
//! the frame decoders, ends in a result or an error, never a panic or an unbounded allocation.
#![no_main]

use std::path::Path;

use kinectd::channels::codec;
use kinectd::channels::schema::RawFrameMessage;
use kinectd::record::reader::{Item, RecordingReader};
use libfuzzer_sys::fuzz_target;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let mut reader = RecordingReader::from_reader(
        Path::new("fuzz.mcap"),
        Box::new(std::io::Cursor::new(data.to_vec())),
    );
    while let Ok(Some(item)) = reader.next_item() {
        if let Item::Message(m) = item {
            if let Ok(frame) = RawFrameMessage::decode(m.data.as_slice()) {
                let _ = codec::decode_depth(frame.clone());
                let _ = codec::decode_video(frame);
            }
        }
    }
});
