//! How every crossvs process logs: `tracing`'s lines on stderr (stdout stays for results
//! and tables), filtered by `RUST_LOG`, `info` when it is unset or unreadable; and how a
//! process creates the files that record a run, never over another one ([`file`]).

pub mod file;

/// Installs the process's log subscriber; a second call, or one after another subscriber
/// was installed (a test harness), changes nothing.
pub fn init() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .try_init();
}
