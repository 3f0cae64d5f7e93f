//! Buffer reuse for frames handed on as `Arc`: a stage fills a buffer nobody else holds any
//! more and shares it; once every consumer drops its `Arc`, the buffer is filled again. No
//! allocation happens per frame once as many buffers exist as frames are in flight.

use std::sync::Arc;

pub struct Pool<T> {
    items: Vec<Arc<T>>,
    make: Box<dyn Fn() -> T + Send>,
    allocations: usize,
}

impl<T> Pool<T> {
    pub fn new(make: impl Fn() -> T + Send + 'static) -> Pool<T> {
        Pool {
            items: Vec::new(),
            make: Box::new(make),
            allocations: 0,
        }
    }

    /// Fills a free buffer (allocating one only if all are still in use) and shares it.
    pub fn fill<E>(&mut self, f: impl FnOnce(&mut T) -> Result<(), E>) -> Result<Arc<T>, E> {
        let mut lease = self.lease();
        f(&mut lease)?;
        Ok(lease.share())
    }

    /// A free buffer to fill (allocated only if all are still in use); [`Lease::share`]
    /// hands it on, and a lease dropped unshared leaves it free.
    pub fn lease(&mut self) -> Lease<'_, T> {
        self.release_spares();
        let free = self.items.iter().position(|a| Arc::strong_count(a) == 1);
        let index = match free {
            Some(i) => i,
            None => {
                self.items.push(Arc::new((self.make)()));
                self.allocations += 1;
                self.items.len() - 1
            }
        };
        Lease {
            items: &mut self.items,
            index,
        }
    }

    /// How many buffers were ever allocated.
    pub fn allocations(&self) -> usize {
        self.allocations
    }

    /// Lets go of free buffers beyond [`SPARE_BUFFERS`], one a lease: once consumers that
    /// held many frames at once (stalled clients, a recorder behind a slow disk) let them
    /// go, the memory goes back instead of staying at their peak.
    fn release_spares(&mut self) {
        let mut free = self
            .items
            .iter()
            .enumerate()
            .filter(|(_, a)| Arc::strong_count(a) == 1)
            .map(|(i, _)| i);
        if let Some(last_spare) = free.nth(SPARE_BUFFERS) {
            self.items.swap_remove(last_spare);
        }
    }
}

/// Free buffers a pool keeps (the next one leased among them), so frames in flight varying
/// by a few never allocate.
const SPARE_BUFFERS: usize = 4;

/// A pooled buffer nobody else holds, being filled.
pub struct Lease<'a, T> {
    items: &'a mut Vec<Arc<T>>,
    index: usize,
}

impl<T> Lease<'_, T> {
    /// The filled buffer, shared.
    pub fn share(self) -> Arc<T> {
        Arc::clone(&self.items[self.index])
    }
}

impl<T> std::ops::Deref for Lease<'_, T> {
    type Target = T;

    fn deref(&self) -> &T {
        &self.items[self.index]
    }
}

impl<T> std::ops::DerefMut for Lease<'_, T> {
    fn deref_mut(&mut self) -> &mut T {
        // The lease was made of a buffer with no other owner, and the pool hands out no other
        // reference to it while the lease borrows the pool.
        Arc::get_mut(&mut self.items[self.index]).expect("a leased buffer has one owner")
    }
}

/// Makes the C allocator hand buffers of a megabyte and more (frames, clouds) back to the
/// system as soon as they are freed. glibc raises its threshold for that to the size of the
/// largest such block freed, after which freed frames stay in the heap and the resident
/// size stays at its peak.
pub fn return_large_buffers_to_the_system() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets an allocator parameter; it is called before any other
    // thread exists, and a refused value leaves the allocator as it was.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn released_buffers_are_reused_and_held_ones_are_not() {
        let mut pool = Pool::new(|| vec![0u8; 4]);
        let a = pool
            .fill(|b| {
                b[0] = 1;
                Ok::<_, ()>(())
            })
            .unwrap();
        drop(a);
        let b = pool
            .fill(|b| {
                b[0] += 1;
                Ok::<_, ()>(())
            })
            .unwrap();
        assert_eq!(b[0], 2, "the released buffer came back");
        let c = pool
            .fill(|b| {
                b[0] = 9;
                Ok::<_, ()>(())
            })
            .unwrap();
        assert_eq!((b[0], c[0]), (2, 9), "a held buffer is never overwritten");
        assert_eq!(pool.allocations(), 2);
    }

    #[test]
    fn buffers_beyond_the_spares_are_let_go_once_free() {
        let mut pool = Pool::new(|| vec![0u8; 4]);
        let held: Vec<_> = (0..12)
            .map(|_| pool.fill(|_| Ok::<_, ()>(())).unwrap())
            .collect();
        assert_eq!(pool.items.len(), 12);
        drop(held);
        for _ in 0..12 {
            drop(pool.fill(|_| Ok::<_, ()>(())).unwrap());
        }
        assert_eq!(pool.items.len(), SPARE_BUFFERS);
        assert_eq!(pool.allocations(), 12, "none allocated while shrinking");
    }
}
