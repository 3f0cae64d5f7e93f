//! The camera's command protocol (protocol sheet §2): commands are control OUT transfers
//! carrying a "GM" packet, replies come back on control IN as an "RB" packet with the same
//! opcode and tag. Pure encoding and validation; the exchange itself is in `camera`.

use thiserror::Error;

/// Magic of a command.
pub const COMMAND_MAGIC: [u8; 2] = *b"GM";
/// Magic of a reply.
pub const REPLY_MAGIC: [u8; 2] = *b"RB";
/// Header bytes of commands and replies.
pub const HEADER_BYTES: usize = 8;
/// Largest command payload the camera accepts.
pub const MAX_PAYLOAD_BYTES: usize = 0x3F8;
/// Buffer size of a reply read.
pub const REPLY_BUFFER_BYTES: usize = 0x200;

/// Opcodes (names from the PrimeSense protocol).
pub mod opcode {
    pub const GET_VERSION: u16 = 0x00;
    pub const GET_PARAM: u16 = 0x02;
    pub const SET_PARAM: u16 = 0x03;
    pub const GET_FIXED_PARAMS: u16 = 0x04;
    pub const GET_MODE: u16 = 0x05;
    pub const ALGORITHM_PARAMS: u16 = 0x16;
    pub const CMOS_REGISTER: u16 = 0x95;
}

/// Reply status codes (PrimeSense NACK codes; 0 = ACK).
pub mod status {
    pub const OK: u16 = 0;
    pub const INVALID_COMMAND: u16 = 2;
    pub const BAD_PACKET_SIZE: u16 = 4;
    pub const BAD_PARAMS: u16 = 5;
}

#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum PacketError {
    #[error("payload of {0} bytes is odd or longer than the camera accepts")]
    Payload(usize),
    #[error("packet of {0} bytes is shorter than its 8-byte header")]
    Short(usize),
    #[error("bad magic {0:02x?}")]
    Magic([u8; 2]),
    #[error("length field says {field} words, {actual} bytes follow the header")]
    Length { field: u16, actual: usize },
    #[error("reply is for opcode 0x{got:02x}, expected 0x{expected:02x}")]
    Opcode { expected: u16, got: u16 },
    #[error("reply has tag 0x{got:04x}, expected 0x{expected:04x}")]
    Tag { expected: u16, got: u16 },
    #[error("reply has no status word")]
    NoStatus,
}

/// The header fields of a command or reply.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    /// Payload length in 16-bit words.
    pub words: u16,
    pub opcode: u16,
    pub tag: u16,
}

fn parse(bytes: &[u8], magic: [u8; 2]) -> Result<(Header, &[u8]), PacketError> {
    if bytes.len() < HEADER_BYTES {
        return Err(PacketError::Short(bytes.len()));
    }
    let found = [bytes[0], bytes[1]];
    if found != magic {
        return Err(PacketError::Magic(found));
    }
    let word = |i: usize| u16::from_le_bytes([bytes[i], bytes[i + 1]]);
    let header = Header {
        words: word(2),
        opcode: word(4),
        tag: word(6),
    };
    let body = &bytes[HEADER_BYTES..];
    if usize::from(header.words) * 2 != body.len() {
        return Err(PacketError::Length {
            field: header.words,
            actual: body.len(),
        });
    }
    Ok((header, body))
}

fn encode(magic: [u8; 2], opcode: u16, tag: u16, body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_BYTES + body.len());
    out.extend_from_slice(&magic);
    out.extend_from_slice(&((body.len() / 2) as u16).to_le_bytes());
    out.extend_from_slice(&opcode.to_le_bytes());
    out.extend_from_slice(&tag.to_le_bytes());
    out.extend_from_slice(body);
    out
}

/// Builds a command packet; the payload is given as 16-bit words.
pub fn encode_command(opcode: u16, tag: u16, words: &[u16]) -> Result<Vec<u8>, PacketError> {
    let body: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
    if body.len() > MAX_PAYLOAD_BYTES {
        return Err(PacketError::Payload(body.len()));
    }
    Ok(encode(COMMAND_MAGIC, opcode, tag, &body))
}

/// Parses a command (the emulator's side): header and payload.
pub fn parse_command(bytes: &[u8]) -> Result<(Header, &[u8]), PacketError> {
    let (header, body) = parse(bytes, COMMAND_MAGIC)?;
    if body.len() > MAX_PAYLOAD_BYTES {
        return Err(PacketError::Payload(body.len()));
    }
    Ok((header, body))
}

/// Builds a reply: `status` then `data` (even length).
pub fn encode_reply(opcode: u16, tag: u16, status: u16, data: &[u8]) -> Vec<u8> {
    let mut body = status.to_le_bytes().to_vec();
    body.extend_from_slice(data);
    if body.len() % 2 == 1 {
        body.push(0);
    }
    encode(REPLY_MAGIC, opcode, tag, &body)
}

/// A validated reply.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Reply {
    pub status: u16,
    /// The bytes after the status word.
    pub data: Vec<u8>,
}

/// Checks a reply against the command it answers.
pub fn parse_reply(bytes: &[u8], opcode: u16, tag: u16) -> Result<Reply, PacketError> {
    let (header, body) = parse(bytes, REPLY_MAGIC)?;
    if header.opcode != opcode {
        return Err(PacketError::Opcode {
            expected: opcode,
            got: header.opcode,
        });
    }
    if header.tag != tag {
        return Err(PacketError::Tag {
            expected: tag,
            got: header.tag,
        });
    }
    if body.len() < 2 {
        return Err(PacketError::NoStatus);
    }
    Ok(Reply {
        status: u16::from_le_bytes([body[0], body[1]]),
        data: body[2..].to_vec(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_param_command_has_the_documented_bytes() {
        // SET_PARAM 0x06 ← 2 with tag 0x126b, as in the real Xbox init capture.
        let cmd = encode_command(opcode::SET_PARAM, 0x126b, &[0x06, 0x02]).unwrap();
        assert_eq!(cmd, [b'G', b'M', 2, 0, 3, 0, 0x6b, 0x12, 6, 0, 2, 0]);
        let (h, body) = parse_command(&cmd).unwrap();
        assert_eq!((h.opcode, h.tag, body), (3, 0x126b, &[6u8, 0, 2, 0][..]));
    }

    #[test]
    fn reply_is_checked_against_its_command() {
        let reply = encode_reply(opcode::SET_PARAM, 7, status::OK, &[]);
        assert_eq!(
            parse_reply(&reply, 3, 7).unwrap(),
            Reply {
                status: 0,
                data: vec![]
            }
        );
        assert_eq!(
            parse_reply(&reply, 3, 8),
            Err(PacketError::Tag {
                expected: 8,
                got: 7
            })
        );
        assert_eq!(
            parse_reply(&reply, 4, 7),
            Err(PacketError::Opcode {
                expected: 4,
                got: 3
            })
        );
        let mut bad = reply.clone();
        bad[2] = 9;
        assert!(matches!(
            parse_reply(&bad, 3, 7),
            Err(PacketError::Length { field: 9, .. })
        ));
        assert!(matches!(
            parse_reply(&reply[..5], 3, 7),
            Err(PacketError::Short(5))
        ));
    }

    #[test]
    fn oversized_payloads_are_refused() {
        assert!(encode_command(opcode::SET_PARAM, 0, &[0; 0x1FC]).is_ok());
        assert_eq!(
            encode_command(opcode::SET_PARAM, 0, &[0; 0x1FD]),
            Err(PacketError::Payload(0x3FA))
        );
    }
}
