//! Freestanding probe: runs one servo tick with no operating system, no allocator and no std.
#![no_std]
#![no_main]

use core::panic::PanicInfo;
use firmware_core::category::{CAR, EMPTY_KEYPOINT_SET};
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Point3, Translation3, UnitQuaternion};
use firmware_core::servo::{DesiredView, Servo, ServoConfig, TickInput};
use shm_schemas::{KeypointFrame, VehicleState};

#[panic_handler]
fn panic(_info: &PanicInfo) -> ! {
    exit(101)
}

// Without a C library, the few symbols the compiler emits calls to come from here. Byte loops
// with volatile writes, so the compiler cannot turn them back into calls to themselves.

/// # Safety
/// `dest` and `src` must be valid for `n` bytes and not overlap.
#[no_mangle]
pub unsafe extern "C" fn memcpy(dest: *mut u8, src: *const u8, n: usize) -> *mut u8 {
    for i in 0..n {
        // SAFETY: the caller guarantees both ranges are valid for n bytes.
        unsafe { core::ptr::write_volatile(dest.add(i), *src.add(i)) };
    }
    dest
}

/// # Safety
/// `dest` must be valid for `n` bytes.
#[no_mangle]
pub unsafe extern "C" fn memset(dest: *mut u8, c: i32, n: usize) -> *mut u8 {
    for i in 0..n {
        // SAFETY: the caller guarantees the range is valid for n bytes.
        unsafe { core::ptr::write_volatile(dest.add(i), c as u8) };
    }
    dest
}

/// # Safety
/// `dest` and `src` must be valid for `n` bytes; they may overlap.
#[no_mangle]
pub unsafe extern "C" fn memmove(dest: *mut u8, src: *const u8, n: usize) -> *mut u8 {
    if (dest as usize) <= (src as usize) {
        for i in 0..n {
            // SAFETY: the caller guarantees both ranges are valid for n bytes.
            unsafe { core::ptr::write_volatile(dest.add(i), *src.add(i)) };
        }
    } else {
        for i in (0..n).rev() {
            // SAFETY: as above; copying backwards keeps overlapping bytes intact.
            unsafe { core::ptr::write_volatile(dest.add(i), *src.add(i)) };
        }
    }
    dest
}

/// # Safety
/// `a` and `b` must be valid for `n` bytes.
#[no_mangle]
pub unsafe extern "C" fn memcmp(a: *const u8, b: *const u8, n: usize) -> i32 {
    for i in 0..n {
        // SAFETY: the caller guarantees both ranges are valid for n bytes.
        let (x, y) = unsafe {
            (
                core::ptr::read_volatile(a.add(i)),
                core::ptr::read_volatile(b.add(i)),
            )
        };
        if x != y {
            return i32::from(x) - i32::from(y);
        }
    }
    0
}

/// # Safety
/// As [`memcmp`].
#[no_mangle]
pub unsafe extern "C" fn bcmp(a: *const u8, b: *const u8, n: usize) -> i32 {
    // SAFETY: same contract as memcmp.
    unsafe { memcmp(a, b, n) }
}

/// Referenced by the precompiled `core`'s unwind tables; never called with panic = "abort".
#[no_mangle]
pub extern "C" fn rust_eh_personality() {}

fn exit(code: i32) -> ! {
    // SAFETY: the Linux x86_64 exit syscall takes the status in rdi and never returns.
    unsafe {
        core::arch::asm!("syscall", in("rax") 60usize, in("rdi") code as usize, options(noreturn));
    }
}

// The kernel enters `_start` with the stack 16-byte aligned and no return address; Rust
// functions expect the alignment of a call, so enter them through one.
core::arch::global_asm!(
    ".globl _start",
    "_start:",
    "xor ebp, ebp",
    "and rsp, -16",
    "call probe_main",
    "ud2",
);

#[no_mangle]
pub extern "C" fn probe_main() -> ! {
    let mut model = EMPTY_KEYPOINT_SET;
    for (i, p) in model.iter_mut().take(4).enumerate() {
        let (x, y) = ((i / 2) as f64, (i % 2) as f64);
        *p = Some(Point3::new(1.0 - 2.0 * x, 0.8 - 1.6 * y, 0.0));
    }
    let desired = DesiredView {
        source_from_camera: Pose::from_parts(
            Translation3::new(0.0, -6.0, 1.0),
            UnitQuaternion::identity(),
        ),
    };
    let Ok(mut servo) = Servo::new(ServoConfig::default(), &CAR, &model, &desired) else {
        exit(2)
    };
    let frame = KeypointFrame::default();
    let vehicle = VehicleState::default();
    let out = servo.tick(&TickInput {
        now_ns: 1,
        frame: Some(&frame),
        vehicle: &vehicle,
    });
    // A default frame is invalid (empty image): the servo must hold.
    exit(if out.command.hold == 1 { 0 } else { 3 })
}
