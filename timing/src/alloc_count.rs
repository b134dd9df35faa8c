//! A counting global allocator: wraps the system allocator and counts, per thread, the
//! allocations, reallocations and deallocations made.
//!
//! Install it in a binary (`#[global_allocator] static A: CountingAllocator =
//! CountingAllocator;`), then wrap the code under test in [`count_allocations`]. Counts are
//! per thread, so a logger or writer thread does not pollute the loop thread's figure.
//! Without the allocator installed every count stays 0: [`counting_installed`] tells.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The system allocator, counting.
pub struct CountingAllocator;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    static REALLOCS: Cell<u64> = const { Cell::new(0) };
    static FREES: Cell<u64> = const { Cell::new(0) };
    static BYTES: Cell<u64> = const { Cell::new(0) };
}

fn bump(counter: &'static std::thread::LocalKey<Cell<u64>>, by: u64) {
    // `try_with`: during thread teardown the slot may be gone; then the event is not counted.
    let _ = counter.try_with(|c| c.set(c.get().wrapping_add(by)));
}

// SAFETY: every call is forwarded unchanged to `System`; the counters are const-initialised
// thread-locals without destructors, so touching them never allocates or recurses.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        bump(&ALLOCS, 1);
        bump(&BYTES, layout.size() as u64);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        bump(&ALLOCS, 1);
        bump(&BYTES, layout.size() as u64);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        bump(&FREES, 1);
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        bump(&REALLOCS, 1);
        bump(&BYTES, new_size as u64);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocator events on one thread.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct AllocCounts {
    /// `alloc` and `alloc_zeroed` calls.
    pub allocations: u64,
    /// `realloc` calls.
    pub reallocations: u64,
    /// `dealloc` calls.
    pub deallocations: u64,
    /// Bytes asked for by allocations and reallocations.
    pub bytes: u64,
}

impl AllocCounts {
    /// Allocations plus reallocations: each one a trip into the allocator that may block.
    pub fn acquisitions(&self) -> u64 {
        self.allocations + self.reallocations
    }
}

fn snapshot() -> AllocCounts {
    let get = |k: &'static std::thread::LocalKey<Cell<u64>>| k.try_with(Cell::get).unwrap_or(0);
    AllocCounts {
        allocations: get(&ALLOCS),
        reallocations: get(&REALLOCS),
        deallocations: get(&FREES),
        bytes: get(&BYTES),
    }
}

/// Runs `f` and returns its result with the allocator events it caused on this thread.
pub fn count_allocations<R>(f: impl FnOnce() -> R) -> (R, AllocCounts) {
    let before = snapshot();
    let r = f();
    let after = snapshot();
    (
        r,
        AllocCounts {
            allocations: after.allocations.wrapping_sub(before.allocations),
            reallocations: after.reallocations.wrapping_sub(before.reallocations),
            deallocations: after.deallocations.wrapping_sub(before.deallocations),
            bytes: after.bytes.wrapping_sub(before.bytes),
        },
    )
}

/// True when [`CountingAllocator`] is this process's global allocator (a probe allocation
/// is seen).
pub fn counting_installed() -> bool {
    let (_, c) = count_allocations(|| std::hint::black_box(Box::new(0u64)));
    c.allocations > 0
}
