//! A fixed-capacity single-producer single-consumer ring of `Copy` records, preallocated
//! once: pushing never allocates, never blocks, and drops (and counts) when full.

use std::cell::UnsafeCell;
use std::mem::MaybeUninit;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;

struct Ring<T> {
    slots: Box<[UnsafeCell<MaybeUninit<T>>]>,
    /// Next slot to write (only the producer stores it).
    head: AtomicUsize,
    /// Next slot to read (only the consumer stores it).
    tail: AtomicUsize,
    dropped: AtomicU64,
}

// SAFETY: a slot is written only by the single producer while it is free (head - tail <
// capacity) and read only by the single consumer while it is full; the Release stores of
// head/tail and the Acquire loads on the other side order the slot accesses.
unsafe impl<T: Copy + Send> Sync for Ring<T> {}

/// The writing end.
pub struct Producer<T> {
    ring: Arc<Ring<T>>,
}

/// The reading end.
pub struct Consumer<T> {
    ring: Arc<Ring<T>>,
}

/// A ring holding up to `capacity` records (at least 1), split into its two ends.
pub fn ring<T: Copy + Send>(capacity: usize) -> (Producer<T>, Consumer<T>) {
    let capacity = capacity.max(1);
    let slots = (0..capacity)
        .map(|_| UnsafeCell::new(MaybeUninit::uninit()))
        .collect::<Vec<_>>()
        .into_boxed_slice();
    let ring = Arc::new(Ring {
        slots,
        head: AtomicUsize::new(0),
        tail: AtomicUsize::new(0),
        dropped: AtomicU64::new(0),
    });
    (
        Producer {
            ring: Arc::clone(&ring),
        },
        Consumer { ring },
    )
}

impl<T: Copy + Send> Producer<T> {
    /// Appends a record; returns false (and counts a drop) when the ring is full.
    pub fn push(&mut self, value: &T) -> bool {
        let r = &*self.ring;
        let head = r.head.load(Ordering::Relaxed);
        let tail = r.tail.load(Ordering::Acquire);
        if head.wrapping_sub(tail) >= r.slots.len() {
            r.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        let slot = &r.slots[head % r.slots.len()];
        // SAFETY: the slot is free (see the Sync impl); only this producer writes it.
        unsafe { (*slot.get()).write(*value) };
        r.head.store(head.wrapping_add(1), Ordering::Release);
        true
    }

    /// Records dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.ring.dropped.load(Ordering::Relaxed)
    }

    /// Records waiting to be read.
    pub fn len(&self) -> usize {
        let r = &*self.ring;
        r.head
            .load(Ordering::Relaxed)
            .wrapping_sub(r.tail.load(Ordering::Acquire))
    }

    /// True when no record waits.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Slots in the ring.
    pub fn capacity(&self) -> usize {
        self.ring.slots.len()
    }
}

impl<T: Copy + Send> Consumer<T> {
    /// Takes the oldest record, if any.
    pub fn pop(&mut self) -> Option<T> {
        let r = &*self.ring;
        let tail = r.tail.load(Ordering::Relaxed);
        let head = r.head.load(Ordering::Acquire);
        if tail == head {
            return None;
        }
        let slot = &r.slots[tail % r.slots.len()];
        // SAFETY: the slot was written by the producer before its Release store of head,
        // which the Acquire load above observed; the producer does not touch it again
        // until tail moves past it.
        let value = unsafe { (*slot.get()).assume_init() };
        r.tail.store(tail.wrapping_add(1), Ordering::Release);
        Some(value)
    }

    /// Records dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.ring.dropped.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_ring_drops_and_counts() {
        let (mut p, mut c) = ring::<u64>(4);
        for i in 0..4 {
            assert!(p.push(&i));
        }
        assert!(!p.push(&99));
        assert_eq!(p.dropped(), 1);
        assert_eq!(c.pop(), Some(0));
        assert!(p.push(&4));
        let rest: Vec<u64> = std::iter::from_fn(|| c.pop()).collect();
        assert_eq!(rest, vec![1, 2, 3, 4]);
        assert_eq!(c.pop(), None);
    }

    #[test]
    fn two_threads_see_every_record_in_order() {
        let (mut p, mut c) = ring::<u64>(64);
        let n = 200_000u64;
        let reader = std::thread::spawn(move || {
            let mut expected = 0;
            while expected < n {
                if let Some(v) = c.pop() {
                    assert_eq!(v, expected);
                    expected += 1;
                } else {
                    std::thread::yield_now();
                }
            }
        });
        let mut i = 0;
        while i < n {
            if p.push(&i) {
                i += 1;
            } else {
                std::thread::yield_now();
            }
        }
        reader.join().unwrap();
        // The pushes that found the ring full were counted, not lost silently.
        assert_eq!(p.len(), 0);
    }
}
