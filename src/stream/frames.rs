//! Server-to-client WebSocket frames written straight to the socket (RFC 6455 §5.2: FIN set,
//! unmasked), so a channel message goes from the buffer every client shares to the kernel
//! in one vectored write: its frame and message-data headers beside the payload, which is
//! never copied into a frame first. The clients' frames are still read by tungstenite
//! ([`ReadOnly`] keeps its automatic replies off the socket; the server answers pings and
//! closes itself).

use std::io::{self, IoSlice};
use std::pin::Pin;
use std::task::{Context, Poll};

use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt, ReadBuf};

use crate::stream::protocol::{self, MESSAGE_DATA_HEADER};

const OP_TEXT: u8 = 0x1;
const OP_BINARY: u8 = 0x2;
const OP_CLOSE: u8 = 0x8;
const OP_PONG: u8 = 0xA;
const FIN: u8 = 0x80;
/// Payload lengths up to this fit the first length byte; up to u16::MAX take two more bytes,
/// longer ones eight.
const SHORT_LENGTH_MAX: usize = 125;
const LENGTH_16: u8 = 126;
const LENGTH_64: u8 = 127;
/// A control frame's payload (a close's code and reason, a pong) is at most this long.
const CONTROL_PAYLOAD_MAX: usize = 125;

/// Writes a client's frames.
pub struct FrameWriter<W> {
    out: W,
    /// The frame header and whatever goes before the payload, built per frame.
    head: Vec<u8>,
}

impl<W: AsyncWrite + Unpin> FrameWriter<W> {
    pub fn new(out: W) -> FrameWriter<W> {
        FrameWriter {
            out,
            head: Vec::with_capacity(16 + MESSAGE_DATA_HEADER),
        }
    }

    pub async fn text(&mut self, text: &str) -> io::Result<()> {
        self.frame(OP_TEXT, &[], [text.as_bytes(), &[]]).await
    }

    pub async fn binary(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.frame(OP_BINARY, &[], [bytes, &[]]).await
    }

    /// A channel message (the protocol's message-data operation) whose payload is the
    /// `parts` in order.
    pub async fn message_data(
        &mut self,
        subscription: u32,
        log_time: u64,
        parts: [&[u8]; 2],
    ) -> io::Result<()> {
        let prefix = protocol::message_data_header(subscription, log_time);
        self.frame(OP_BINARY, &prefix, parts).await
    }

    /// The answer to a ping, echoing its payload.
    pub async fn pong(&mut self, payload: &[u8]) -> io::Result<()> {
        let payload = &payload[..payload.len().min(CONTROL_PAYLOAD_MAX)];
        self.frame(OP_PONG, &[], [payload, &[]]).await
    }

    /// A close frame with `code` and as much of `reason` as fits a control frame.
    pub async fn close(&mut self, code: u16, reason: &str) -> io::Result<()> {
        let mut end = reason.len().min(CONTROL_PAYLOAD_MAX - 2);
        while !reason.is_char_boundary(end) {
            end -= 1;
        }
        self.frame(
            OP_CLOSE,
            &code.to_be_bytes(),
            [&reason.as_bytes()[..end], &[]],
        )
        .await?;
        self.out.flush().await
    }

    async fn frame(&mut self, opcode: u8, prefix: &[u8], payload: [&[u8]; 2]) -> io::Result<()> {
        let length = prefix.len() + payload[0].len() + payload[1].len();
        self.head.clear();
        self.head.push(FIN | opcode);
        match length {
            0..=SHORT_LENGTH_MAX => self.head.push(length as u8),
            n if n <= usize::from(u16::MAX) => {
                self.head.push(LENGTH_16);
                self.head.extend_from_slice(&(n as u16).to_be_bytes());
            }
            n => {
                self.head.push(LENGTH_64);
                self.head.extend_from_slice(&(n as u64).to_be_bytes());
            }
        }
        self.head.extend_from_slice(prefix);
        write_all(&mut self.out, [&self.head, payload[0], payload[1]]).await
    }
}

/// Writes `parts` in order, in as few writes as the socket takes.
async fn write_all<W: AsyncWrite + Unpin>(out: &mut W, mut parts: [&[u8]; 3]) -> io::Result<()> {
    while parts.iter().any(|p| !p.is_empty()) {
        let mut written = out.write_vectored(&parts.map(IoSlice::new)).await?;
        if written == 0 {
            return Err(io::ErrorKind::WriteZero.into());
        }
        for part in parts.iter_mut() {
            let taken = written.min(part.len());
            *part = &part[taken..];
            written -= taken;
        }
    }
    Ok(())
}

/// The read half of a client's socket as tungstenite needs it, its writes discarded: the
/// pongs and close replies tungstenite would send on its own are sent by the server through
/// [`FrameWriter`] instead, so that one writer owns the socket's outgoing bytes.
pub struct ReadOnly<R>(pub R);

impl<R: AsyncRead + Unpin> AsyncRead for ReadOnly<R> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.0).poll_read(cx, buf)
    }
}

impl<R: Unpin> AsyncWrite for ReadOnly<R> {
    fn poll_write(
        self: Pin<&mut Self>,
        _: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Poll::Ready(Ok(buf.len()))
    }

    fn poll_flush(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<io::Result<()>> {
        Poll::Ready(Ok(()))
    }

    fn poll_shutdown(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<io::Result<()>> {
        Poll::Ready(Ok(()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The frames a writer produced, parsed back: (opcode, payload).
    fn parse(mut bytes: &[u8]) -> Vec<(u8, Vec<u8>)> {
        let mut out = Vec::new();
        while !bytes.is_empty() {
            assert_eq!(bytes[0] & FIN, FIN);
            let opcode = bytes[0] & 0x0F;
            assert_eq!(bytes[1] & 0x80, 0, "server frames are unmasked");
            let (length, header) = match bytes[1] {
                LENGTH_16 => (u16::from_be_bytes([bytes[2], bytes[3]]) as usize, 4),
                LENGTH_64 => (
                    u64::from_be_bytes(bytes[2..10].try_into().unwrap()) as usize,
                    10,
                ),
                n => (n as usize, 2),
            };
            out.push((opcode, bytes[header..header + length].to_vec()));
            bytes = &bytes[header + length..];
        }
        out
    }

    fn written(f: impl AsyncFnOnce(&mut FrameWriter<Vec<u8>>) -> io::Result<()>) -> Vec<u8> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        runtime.block_on(async {
            let mut writer = FrameWriter::new(Vec::new());
            f(&mut writer).await.unwrap();
            writer.out
        })
    }

    #[test]
    fn each_length_takes_its_own_header_form() {
        for size in [0, 125, 126, 65_535, 65_536, 5_000_000] {
            let payload = vec![7u8; size];
            let bytes = written(async |w| w.binary(&payload).await);
            let frames = parse(&bytes);
            assert_eq!(frames, vec![(OP_BINARY, payload)], "{size}");
        }
    }

    #[test]
    fn a_channel_message_carries_its_subscription_time_and_payload() {
        let bytes = written(async |w| w.message_data(5, 1_700_000_000_123, [b"abc", b""]).await);
        let frames = parse(&bytes);
        assert_eq!(frames.len(), 1);
        assert_eq!(
            protocol::parse_message_data(&frames[0].1),
            Ok((5, 1_700_000_000_123, &b"abc"[..]))
        );
    }

    #[test]
    fn a_message_sent_as_a_head_and_a_body_arrives_as_one_payload() {
        let body = vec![9u8; 70_000];
        let bytes = written(async |w| w.message_data(2, 42, [b"head", &body]).await);
        let frames = parse(&bytes);
        assert_eq!(frames.len(), 1);
        let (subscription, time, payload) = protocol::parse_message_data(&frames[0].1).unwrap();
        assert_eq!((subscription, time), (2, 42));
        assert_eq!(&payload[..4], b"head");
        assert_eq!(&payload[4..], &body[..]);
    }

    #[test]
    fn text_pongs_and_closes_are_framed_as_the_rfc_says() {
        let long_reason = "é".repeat(100);
        let bytes = written(async |w| {
            w.text("{\"op\":\"x\"}").await?;
            w.pong(b"ping!").await?;
            w.close(1001, &long_reason).await
        });
        let frames = parse(&bytes);
        assert_eq!(frames[0], (OP_TEXT, b"{\"op\":\"x\"}".to_vec()));
        assert_eq!(frames[1], (OP_PONG, b"ping!".to_vec()));
        let (opcode, close) = &frames[2];
        assert_eq!(*opcode, OP_CLOSE);
        assert_eq!(u16::from_be_bytes([close[0], close[1]]), 1001);
        assert!(close.len() <= CONTROL_PAYLOAD_MAX);
        assert!(std::str::from_utf8(&close[2..]).is_ok());
    }
}
