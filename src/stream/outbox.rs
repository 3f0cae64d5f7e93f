//! One client's outgoing queue, the server's quality of service: protocol replies first, then
//! small channels in order, then the heavy channels latest-only. A client that falls behind
//! loses only its own older images and clouds (counted); it never loses a small message to a
//! heavy one. A client so far behind that even its small messages pile up past a limit is
//! disconnected, with the reason, rather than buffered without end.

use std::collections::VecDeque;
use std::sync::Arc;

/// A channel message's bytes, shared by every client it goes to: one encoded buffer, or the
/// message's head followed by a body a capture already holds (a cloud's points), sent one
/// after the other and never joined.
#[derive(Clone)]
pub struct Payload {
    head: Arc<Vec<u8>>,
    body: Option<SharedBody>,
}

/// Bytes that go after a message's head as they are (the chain's wire points).
pub type SharedBody = Arc<dyn AsRef<[u8]> + Send + Sync>;

impl Payload {
    /// A message encoded whole in one buffer.
    pub fn whole(bytes: Arc<Vec<u8>>) -> Payload {
        Payload {
            head: bytes,
            body: None,
        }
    }

    /// A message whose bytes are `head` then `body`.
    pub fn with_body(head: Arc<Vec<u8>>, body: SharedBody) -> Payload {
        Payload {
            head,
            body: Some(body),
        }
    }

    /// The head and the body, to hand on without a copy.
    pub fn into_parts(self) -> (Arc<Vec<u8>>, Option<SharedBody>) {
        (self.head, self.body)
    }

    /// The message's bytes, in order.
    pub fn parts(&self) -> [&[u8]; 2] {
        let body = self.body.as_ref().map_or(&[][..], |b| (**b).as_ref());
        [self.head.as_slice(), body]
    }

    pub fn len(&self) -> usize {
        self.parts().iter().map(|p| p.len()).sum()
    }

    /// What tells this payload from others (the address of its shared bytes): clones of
    /// one payload have the same.
    pub fn identity(&self) -> usize {
        match &self.body {
            Some(body) => Arc::as_ptr(body) as *const u8 as usize,
            None => Arc::as_ptr(&self.head) as usize,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The bytes joined (for tests and small messages).
    pub fn to_vec(&self) -> Vec<u8> {
        self.parts().concat()
    }
}

impl From<Arc<Vec<u8>>> for Payload {
    fn from(bytes: Arc<Vec<u8>>) -> Payload {
        Payload::whole(bytes)
    }
}

impl std::fmt::Debug for Payload {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [head, body] = self.parts();
        write!(f, "Payload({} + {} bytes)", head.len(), body.len())
    }
}

impl PartialEq for Payload {
    fn eq(&self, other: &Payload) -> bool {
        self.len() == other.len() && self.to_vec() == other.to_vec()
    }
}

/// A WebSocket message waiting to be sent.
#[derive(Clone, Debug, PartialEq)]
pub enum Outgoing {
    Text(String),
    Binary(Vec<u8>),
    /// A channel message: one payload shared by every client it goes to, framed for each
    /// (with its subscription id) only when sent, so a replaced message costs no copy.
    Data {
        subscription: u32,
        log_time: u64,
        payload: Payload,
    },
    /// Close the connection once everything before it is sent, saying why.
    Close(&'static str),
}

impl Outgoing {
    fn bytes(&self) -> usize {
        match self {
            Outgoing::Text(t) => t.len(),
            Outgoing::Binary(b) => b.len(),
            Outgoing::Data { payload, .. } => {
                payload.len() + crate::stream::protocol::MESSAGE_DATA_HEADER
            }
            Outgoing::Close(_) => 0,
        }
    }
}

/// The limits past which a client counts as gone.
#[derive(Clone, Copy, Debug)]
pub struct OutboxLimits {
    pub small_messages: usize,
    pub small_bytes: usize,
}

impl Default for OutboxLimits {
    fn default() -> OutboxLimits {
        OutboxLimits {
            small_messages: 4096,
            small_bytes: 64 << 20,
        }
    }
}

/// Why a message could not be queued.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Overflow {
    pub messages: usize,
    pub bytes: usize,
}

#[derive(Debug, Default)]
pub struct Outbox {
    control: VecDeque<Outgoing>,
    small: VecDeque<Outgoing>,
    small_bytes: usize,
    /// Latest message per heavy channel, in the order they first became due.
    heavy: Vec<(u32, Outgoing)>,
    limits: OutboxLimits,
    closing: Option<&'static str>,
    /// Heavy messages replaced by a newer one before this client took them.
    pub heavy_dropped: u64,
    pub sent_messages: u64,
}

impl Outbox {
    pub fn new(limits: OutboxLimits) -> Outbox {
        Outbox {
            limits,
            ..Outbox::default()
        }
    }

    /// Protocol replies (server info, advertisements, status, errors).
    pub fn push_control(&mut self, message: Outgoing) -> Result<(), Overflow> {
        self.check(message.bytes())?;
        self.small_bytes += message.bytes();
        self.control.push_back(message);
        Ok(())
    }

    /// A message on a small channel: kept in order, never replaced.
    pub fn push_small(&mut self, message: Outgoing) -> Result<(), Overflow> {
        self.check(message.bytes())?;
        self.small_bytes += message.bytes();
        self.small.push_back(message);
        Ok(())
    }

    /// A message on a heavy channel: replaces the one of the same channel not yet sent.
    pub fn push_heavy(&mut self, channel: u32, message: Outgoing) {
        match self.heavy.iter_mut().find(|(c, _)| *c == channel) {
            Some(slot) => {
                slot.1 = message;
                self.heavy_dropped += 1;
            }
            None => self.heavy.push((channel, message)),
        }
    }

    /// Sends what is queued, then closes with `reason`.
    pub fn close(&mut self, reason: &'static str) {
        self.closing.get_or_insert(reason);
    }

    /// Whether answers to the client's own requests wait in it (protocol replies, status).
    pub fn answers_waiting(&self) -> bool {
        !self.control.is_empty()
    }

    pub fn is_closing(&self) -> bool {
        self.closing.is_some()
    }

    fn check(&self, bytes: usize) -> Result<(), Overflow> {
        let messages = self.control.len() + self.small.len();
        if messages >= self.limits.small_messages
            || self.small_bytes + bytes > self.limits.small_bytes
        {
            return Err(Overflow {
                messages,
                bytes: self.small_bytes,
            });
        }
        Ok(())
    }

    /// The next message to send, in priority order; `Close` once closing and empty.
    pub fn pop(&mut self) -> Option<Outgoing> {
        let next = self
            .control
            .pop_front()
            .or_else(|| self.small.pop_front())
            .inspect(|m| self.small_bytes -= m.bytes())
            .or_else(|| (!self.heavy.is_empty()).then(|| self.heavy.remove(0).1));
        match next {
            Some(m) => {
                self.sent_messages += 1;
                Some(m)
            }
            None => self.closing.take().map(Outgoing::Close),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.control.is_empty() && self.small.is_empty() && self.heavy.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(s: &str) -> Outgoing {
        Outgoing::Text(s.to_string())
    }

    #[test]
    fn replies_go_before_small_messages_and_small_before_heavy() {
        let mut outbox = Outbox::new(OutboxLimits::default());
        outbox.push_heavy(1, Outgoing::Binary(vec![1]));
        outbox.push_small(text("tf")).unwrap();
        outbox.push_control(text("status")).unwrap();
        assert_eq!(outbox.pop(), Some(text("status")));
        assert_eq!(outbox.pop(), Some(text("tf")));
        assert_eq!(outbox.pop(), Some(Outgoing::Binary(vec![1])));
        assert_eq!(outbox.pop(), None);
    }

    #[test]
    fn a_heavy_channel_keeps_only_its_latest_message_and_counts_the_rest() {
        let mut outbox = Outbox::new(OutboxLimits::default());
        for i in 0..5 {
            outbox.push_heavy(1, Outgoing::Binary(vec![i]));
            outbox.push_heavy(2, Outgoing::Binary(vec![100 + i]));
            outbox.push_small(text(&format!("status {i}"))).unwrap();
        }
        let all: Vec<_> = std::iter::from_fn(|| outbox.pop()).collect();
        assert_eq!(all.len(), 7);
        assert_eq!(all[5], Outgoing::Binary(vec![4]));
        assert_eq!(all[6], Outgoing::Binary(vec![104]));
        assert_eq!(outbox.heavy_dropped, 8);
    }

    #[test]
    fn small_messages_past_the_limit_overflow_instead_of_growing_without_end() {
        let mut outbox = Outbox::new(OutboxLimits {
            small_messages: 3,
            small_bytes: 1 << 20,
        });
        for _ in 0..3 {
            outbox.push_small(text("x")).unwrap();
        }
        assert_eq!(
            outbox.push_small(text("x")),
            Err(Overflow {
                messages: 3,
                bytes: 3
            })
        );
    }

    #[test]
    fn closing_sends_everything_queued_then_close() {
        let mut outbox = Outbox::new(OutboxLimits::default());
        outbox.push_small(text("last")).unwrap();
        outbox.close("stopping");
        assert_eq!(outbox.pop(), Some(text("last")));
        assert_eq!(outbox.pop(), Some(Outgoing::Close("stopping")));
        assert_eq!(outbox.pop(), None);
    }
}
