//! Latency, jitter, allocation and IPC benchmarks.
