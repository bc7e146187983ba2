//! A global allocator that counts allocations per thread, so benchmarks can report that a
//! hot loop allocates nothing. The test harness and the `multigrasp-counting` binary install
//! it (the `multigrasp` binary does not); a thread-local counter costs a few nanoseconds per
//! allocation.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};

thread_local! {
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

static INSTALLED: AtomicBool = AtomicBool::new(false);

/// The counting allocator (wraps the system allocator).
pub struct CountingAlloc;

// SAFETY: every call is forwarded unchanged to the system allocator.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        // Written once: a store on every allocation would bounce this cache line between
        // the cores of every parallel run.
        if !INSTALLED.load(Ordering::Relaxed) {
            INSTALLED.store(true, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations made by this thread so far, or `None` when the counting allocator is not
/// the global allocator of this program.
pub fn thread_allocations() -> Option<u64> {
    let probe = Box::new(0u8);
    std::hint::black_box(&probe);
    drop(probe);
    INSTALLED
        .load(Ordering::Relaxed)
        .then(|| COUNT.with(|c| c.get()))
}
