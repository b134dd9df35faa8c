//! SIGINT/SIGTERM handling: the handler only sets an atomic flag; the loop polls it once
//! per tick, holds the vehicle, flushes the log and exits cleanly.
//!
//! SIGXFSZ (a write past the file-size limit, `RLIMIT_FSIZE`) is ignored: its default
//! action kills the process mid-flight; ignored, the write fails with `EFBIG`, which the
//! flight log reports like a full disk while the loop flies on.

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(signal: libc::c_int) {
    // Async-signal-safe: two atomic stores.
    SIGNAL.store(signal, Ordering::Relaxed);
    STOP.store(true, Ordering::Release);
}

/// Installs the handler for SIGINT and SIGTERM (SA_RESTART, so blocking calls resume) and
/// ignores SIGXFSZ.
pub fn install() -> std::io::Result<()> {
    // SAFETY: setting a signal's disposition to SIG_IGN has no preconditions.
    if unsafe { libc::signal(libc::SIGXFSZ, libc::SIG_IGN) } == libc::SIG_ERR {
        return Err(std::io::Error::last_os_error());
    }
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction is valid; the handler is an extern "C" fn that only
        // touches atomics; sa_mask is initialised by sigemptyset.
        let rc = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as *const () as usize;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(sig, &action, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// True once SIGINT or SIGTERM arrived (or [`request_stop`] was called).
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Acquire)
}

/// The signal that asked to stop (0: none).
pub fn stop_signal() -> i32 {
    SIGNAL.load(Ordering::Relaxed)
}

/// Asks the loop to stop, as a signal would.
pub fn request_stop() {
    STOP.store(true, Ordering::Release);
}
