//! The counting allocator against known allocation patterns.

use std::hint::black_box;

use crossvs_timing::alloc_count::{
    count_allocations, counting_installed, AllocCounts, CountingAllocator,
};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn counts_exactly_what_the_closure_allocates() {
    assert!(counting_installed());
    let (v, c) = count_allocations(|| black_box(vec![7u8; 100]));
    assert_eq!(v.len(), 100);
    assert_eq!(c.allocations, 1);
    assert_eq!(c.deallocations, 0);
    assert_eq!(c.bytes, 100);
    let (_, c) = count_allocations(|| drop(black_box(vec![0u64; 4])));
    assert_eq!((c.allocations, c.deallocations), (1, 1));
    let (_, c) = count_allocations(|| {
        let mut v: Vec<u32> = Vec::with_capacity(1);
        for i in 0..1000 {
            v.push(black_box(i));
        }
        v
    });
    assert_eq!(c.allocations, 1);
    assert!(c.reallocations >= 5, "{c:?}");
}

#[test]
fn arithmetic_allocates_nothing() {
    let (x, c) = count_allocations(|| black_box(3u64).pow(black_box(5)));
    assert_eq!(x, 243);
    assert_eq!(c, AllocCounts::default());
}

#[test]
fn other_threads_are_not_counted() {
    let (_, c) = count_allocations(|| {
        std::thread::scope(|s| {
            // The spawn itself allocates on this thread; the child's allocations do not count.
            s.spawn(|| black_box(vec![1u8; 1 << 20]));
        });
    });
    assert!(c.bytes < 1 << 20, "{c:?}");
}
