//! What stalled clients may keep alive. A client whose socket is full stops mid-message,
//! and the write waiting to go on holds that message's payload (a 4.9 MB cloud), which
//! every other client has long moved past: 200 clients stalled at different captures would
//! hold 200 clouds. So a write blocked for a moment pins its payload here, within a budget
//! shared by all clients; a payload another blocked client holds already costs nothing
//! more, and a client whose blocked write does not fit is closed as too slow.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Bytes of payloads blocked writes may hold at once, over all clients.
pub const PINNED_BYTES: usize = 16 << 20;

/// The payloads blocked writes hold, and their bytes.
#[derive(Debug)]
pub struct PinBudget {
    limit: usize,
    state: Mutex<PinState>,
}

#[derive(Debug, Default)]
struct PinState {
    /// Payload identity → (blocked writes holding it, its bytes).
    held: HashMap<usize, (usize, usize)>,
    bytes: usize,
}

/// A blocked write's hold on its payload, given up when dropped.
#[derive(Debug)]
pub struct Pin {
    budget: Arc<PinBudget>,
    key: usize,
}

impl PinBudget {
    pub fn new(limit: usize) -> Arc<PinBudget> {
        Arc::new(PinBudget {
            limit,
            state: Mutex::new(PinState::default()),
        })
    }

    /// Pins the payload `key` of `bytes` for a blocked write: `None` when it is held by no
    /// other write and does not fit the budget.
    pub fn pin(self: &Arc<Self>, key: usize, bytes: usize) -> Option<Pin> {
        let mut guard = self.state.lock().unwrap_or_else(|p| p.into_inner());
        let state = &mut *guard;
        match state.held.get_mut(&key) {
            Some((writes, _)) => *writes += 1,
            None if state.bytes + bytes <= self.limit => {
                state.held.insert(key, (1, bytes));
                state.bytes += bytes;
            }
            None => return None,
        }
        Some(Pin {
            budget: Arc::clone(self),
            key,
        })
    }

    /// Bytes pinned now.
    pub fn pinned_bytes(&self) -> usize {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).bytes
    }
}

impl Drop for Pin {
    fn drop(&mut self) {
        let mut state = self.budget.state.lock().unwrap_or_else(|p| p.into_inner());
        let Some((writes, bytes)) = state.held.get_mut(&self.key) else {
            return;
        };
        *writes -= 1;
        if *writes == 0 {
            let bytes = *bytes;
            state.held.remove(&self.key);
            state.bytes -= bytes;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_payload_held_already_costs_nothing_more() {
        let budget = PinBudget::new(10);
        let a = budget.pin(1, 8).unwrap();
        let b = budget.pin(1, 8).unwrap();
        assert_eq!(budget.pinned_bytes(), 8);
        drop(a);
        assert_eq!(budget.pinned_bytes(), 8);
        drop(b);
        assert_eq!(budget.pinned_bytes(), 0);
    }

    #[test]
    fn a_new_payload_past_the_budget_is_refused_until_one_is_let_go() {
        let budget = PinBudget::new(10);
        let a = budget.pin(1, 8).unwrap();
        assert!(budget.pin(2, 8).is_none());
        drop(a);
        assert!(budget.pin(2, 8).is_some());
    }
}
