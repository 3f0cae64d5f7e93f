//! The chain allocates nothing per frame: once its pools hold a buffer per product, processing
//! another capture makes no heap allocation at all, whichever kernels and demosaic run. Checked
//! with a global allocator that counts the allocations of the calling thread (tests run on
//! threads of their own, so other tests do not disturb the count).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use kinectd::calib::KinectCalibration;
use kinectd::process::chain::Chain;
use kinectd::process::demosaic::DemosaicMethod;
use kinectd::process::kernel::Kernel;

mod desk;
use desk::desk_capture;

struct CountingAllocator;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: every call is forwarded unchanged to the system allocator; the counter is a
// const-initialised thread-local `Cell`, which needs no allocation and has no destructor.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        // SAFETY: the caller's contract for `alloc` is passed on as is.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout (see `alloc`).
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        // SAFETY: as for `alloc` and `dealloc`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static COUNTER: CountingAllocator = CountingAllocator;

fn allocations_during(f: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.with(Cell::get);
    f();
    ALLOCATIONS.with(Cell::get) - before
}

#[test]
fn processing_a_capture_allocates_nothing_once_the_pools_are_filled() {
    let (depth, video) = desk_capture(0);
    let calib = KinectCalibration::kinect_v1_default();
    let kernels = [Kernel::Portable, Kernel::Avx2, Kernel::Avx512];
    for kernel in kernels.into_iter().filter(|k| k.is_available()) {
        for method in [DemosaicMethod::Bilinear, DemosaicMethod::MalvarHeCutler] {
            let mut chain = Chain::with_kernel(&calib, method, kernel).unwrap();
            drop(chain.process(&depth, Some(&video)).unwrap());
            let steady = allocations_during(|| {
                for _ in 0..3 {
                    let out = chain.process(&depth, Some(&video)).unwrap();
                    assert!(out.cloud.valid_count() > 100_000);
                }
            });
            assert_eq!(steady, 0, "{kernel:?} kernels, {method:?} demosaic");
        }
    }
}

#[test]
fn the_counter_sees_allocations() {
    let n = allocations_during(|| drop(std::hint::black_box(vec![0u8; 4096])));
    assert_eq!(n, 1);
}
