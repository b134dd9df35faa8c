//! `crossvs-servo check --deployment`: what a companion computer must give the servo and
//! perception before a flight, one line per item, each a pass or a failure with its fix.
//!
//! The items: real-time priority and memory locking as the config asks for them, the CPU
//! frequency governor, the clock source, shared memory for iceoryx2, free disk for an hour
//! of flight log, the keypoint model (loaded by `crossvs-perception info`, it must name the
//! car category's keypoints in order), the camera or stream (perception takes one frame),
//! and the vehicle link (the Bebop answers on its port; a MAVLink autopilot's heartbeat
//! comes, with its mode, armed state and battery). What the checks read of the
//! machine goes through [`Machine`], so each verdict is tested on a machine made up for it.

use std::fmt;
use std::io;
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use crossvs_config::servo_config::{LinkKind, Resolved};
use crossvs_tick_record::RECORD_SIZE;
use firmware_core::category::CAR;
use shm_schemas::CameraFrame;

/// A check's outcome.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// What the flight needs is there.
    Pass,
    /// It is not: the finding says how to fix it.
    Fail,
    /// Nothing to check on this machine or for this config (said why).
    Skip,
}

/// One line of the preflight.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Finding {
    /// What was checked.
    pub item: &'static str,
    /// Its outcome.
    pub verdict: Verdict,
    /// What was found.
    pub detail: String,
    /// How to fix a failure.
    pub fix: Option<String>,
}

impl Finding {
    fn pass(item: &'static str, detail: impl Into<String>) -> Self {
        Self {
            item,
            verdict: Verdict::Pass,
            detail: detail.into(),
            fix: None,
        }
    }
    fn fail(item: &'static str, detail: impl Into<String>, fix: impl Into<String>) -> Self {
        Self {
            item,
            verdict: Verdict::Fail,
            detail: detail.into(),
            fix: Some(fix.into()),
        }
    }
    fn skip(item: &'static str, detail: impl Into<String>) -> Self {
        Self {
            item,
            verdict: Verdict::Skip,
            detail: detail.into(),
            fix: None,
        }
    }
}

impl fmt::Display for Finding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let tag = match self.verdict {
            Verdict::Pass => "pass",
            Verdict::Fail => "FAIL",
            Verdict::Skip => "skip",
        };
        write!(f, "{tag:<4}  {:<22} {}", self.item, self.detail)?;
        if let Some(fix) = &self.fix {
            write!(f, "\n      fix: {fix}")?;
        }
        Ok(())
    }
}

/// A resource limit's soft value; `None` is unlimited.
pub type Limit = Option<u64>;

/// A capability that lifts a resource limit the servo needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Capability {
    /// `CAP_SYS_NICE`: any SCHED_FIFO priority, whatever `RLIMIT_RTPRIO` says.
    SysNice,
    /// `CAP_IPC_LOCK`: `mlockall` past `RLIMIT_MEMLOCK`.
    IpcLock,
}

impl Capability {
    /// Its bit in the kernel's capability sets (`linux/capability.h`).
    pub fn bit(self) -> u32 {
        match self {
            Self::SysNice => 23,
            Self::IpcLock => 14,
        }
    }

    /// Its name, as `capabilities(7)` writes it.
    pub fn name(self) -> &'static str {
        match self {
            Self::SysNice => "CAP_SYS_NICE",
            Self::IpcLock => "CAP_IPC_LOCK",
        }
    }
}

/// The effective capability set in `/proc/<pid>/status` text (`CapEff:`, hexadecimal).
pub fn effective_capabilities(status: &str) -> Option<u64> {
    let hex = status.lines().find_map(|l| l.strip_prefix("CapEff:"))?;
    u64::from_str_radix(hex.trim(), 16).ok()
}

/// What the checks read of the machine.
pub trait Machine {
    /// Whether the process has `cap` in its effective set (root has every one, unless a
    /// container or a unit's `CapabilityBoundingSet=` took it away).
    fn has_capability(&self, cap: Capability) -> bool;
    /// `RLIMIT_RTPRIO`.
    fn rtprio_limit(&self) -> io::Result<Limit>;
    /// `RLIMIT_MEMLOCK`, bytes.
    fn memlock_limit(&self) -> io::Result<Limit>;
    /// Each CPU's cpufreq governor (empty: no cpufreq).
    fn governors(&self) -> Vec<(String, String)>;
    /// The current clock source, if the kernel says.
    fn clock_source(&self) -> Option<String>;
    /// Bytes available to an unprivileged writer on the file system of `path`.
    fn available_bytes(&self, path: &Path) -> io::Result<u64>;
}

/// This machine: `getrlimit`, `/sys`, `statvfs`.
pub struct ThisMachine;

fn rlimit(resource: libc::__rlimit_resource_t) -> io::Result<Limit> {
    let mut l = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the struct it is given and nothing else.
    if unsafe { libc::getrlimit(resource, &mut l) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok((l.rlim_cur != libc::RLIM_INFINITY).then_some(l.rlim_cur))
}

impl Machine for ThisMachine {
    fn has_capability(&self, cap: Capability) -> bool {
        std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|t| effective_capabilities(&t))
            .is_some_and(|set| set & (1 << cap.bit()) != 0)
    }
    fn rtprio_limit(&self) -> io::Result<Limit> {
        rlimit(libc::RLIMIT_RTPRIO)
    }
    fn memlock_limit(&self) -> io::Result<Limit> {
        rlimit(libc::RLIMIT_MEMLOCK)
    }
    fn governors(&self) -> Vec<(String, String)> {
        let mut found = Vec::new();
        let Ok(dir) = std::fs::read_dir("/sys/devices/system/cpu") else {
            return found;
        };
        for entry in dir.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if !name.starts_with("cpu") || !name[3..].chars().all(|c| c.is_ascii_digit()) {
                continue;
            }
            if let Ok(g) = std::fs::read_to_string(entry.path().join("cpufreq/scaling_governor")) {
                found.push((name, g.trim().to_string()));
            }
        }
        found.sort();
        found
    }
    fn clock_source(&self) -> Option<String> {
        std::fs::read_to_string("/sys/devices/system/clocksource/clocksource0/current_clocksource")
            .ok()
            .map(|s| s.trim().to_string())
    }
    fn available_bytes(&self, path: &Path) -> io::Result<u64> {
        use std::os::unix::ffi::OsStrExt;
        let c = std::ffi::CString::new(path.as_os_str().as_bytes())
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
        // SAFETY: all-zero is a valid statvfs; statvfs fills it for the NUL-terminated path.
        let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
        // SAFETY: `c` is NUL-terminated and `s` is a valid statvfs to write.
        if unsafe { libc::statvfs(c.as_ptr(), &mut s) } != 0 {
            return Err(io::Error::last_os_error());
        }
        // The field types are 32-bit on some 32-bit targets.
        #[allow(clippy::useless_conversion)]
        let (blocks, size) = (u64::from(s.f_bavail), u64::from(s.f_frsize));
        Ok(blocks.saturating_mul(size))
    }
}

/// What the preflight checks besides the config.
#[derive(Clone, Debug)]
pub struct DeploymentArgs {
    /// The keypoint model perception will load.
    pub model: Option<PathBuf>,
    /// The `crossvs-perception` binary.
    pub perception_bin: PathBuf,
    /// The frame source perception will open (`camera:0`, an .sdp file, a video).
    pub source: Option<String>,
    /// Where the flight logs go.
    pub log_dir: PathBuf,
}

/// Frames the iceoryx2 frame service holds at once (its publisher's history and loans and
/// the subscribers' buffers), with room to spare; the keypoint and telemetry services are
/// small beside it.
const SHM_FRAMES: u64 = 16;
/// Headroom on /dev/shm beyond the frames, bytes.
const SHM_SPARE_BYTES: u64 = 16 << 20;
/// One flight's log: an hour at the loop's rate, the raw records and the JSON channels
/// beside them (about twice as much again).
const LOG_HOURS: u64 = 1;
const LOG_BYTES_PER_RECORD: u64 = 3 * RECORD_SIZE as u64;
/// Clock sources that read a CPU counter (fast, monotonic, fine-grained).
const GOOD_CLOCK_SOURCES: &[&str] = &[
    "tsc",
    "arch_sys_counter",
    "kvm-clock",
    "hyperv_clocksource_tsc_page",
];

fn mib(bytes: u64) -> String {
    if bytes < 1 << 20 {
        format!("{} KiB", bytes >> 10)
    } else {
        format!("{:.0} MiB", bytes as f64 / f64::from(1u32 << 20))
    }
}

/// Real-time priority as `[realtime] fifo_priority` asks.
pub fn check_rtprio(m: &dyn Machine, wanted: Option<u8>) -> Finding {
    const ITEM: &str = "real-time priority";
    let Some(p) = wanted else {
        return Finding::skip(ITEM, "the config asks for none ([realtime] fifo_priority)");
    };
    if m.has_capability(Capability::SysNice) {
        return Finding::pass(
            ITEM,
            format!("SCHED_FIFO {p} ({})", Capability::SysNice.name()),
        );
    }
    match m.rtprio_limit() {
        Ok(None) => Finding::pass(ITEM, format!("SCHED_FIFO {p} (RLIMIT_RTPRIO unlimited)")),
        Ok(Some(l)) if l >= u64::from(p) => {
            Finding::pass(ITEM, format!("SCHED_FIFO {p} (RLIMIT_RTPRIO {l})"))
        }
        Ok(Some(l)) => Finding::fail(
            ITEM,
            format!("SCHED_FIFO {p} asked, RLIMIT_RTPRIO is {l}"),
            format!(
                "run the servo from its systemd unit (LimitRTPRIO={p}), or add `USER - rtprio {p}` \
                 to /etc/security/limits.d/crossvs.conf and log in again"
            ),
        ),
        Err(e) => Finding::fail(ITEM, format!("getrlimit: {e}"), "run on Linux"),
    }
}

/// Memory locking as `[realtime] lock_memory` asks: `mlockall` of the whole process needs
/// an unlimited RLIMIT_MEMLOCK (or CAP_IPC_LOCK).
pub fn check_memlock(m: &dyn Machine, wanted: bool) -> Finding {
    const ITEM: &str = "memory lock";
    if !wanted {
        return Finding::skip(ITEM, "the config asks for none ([realtime] lock_memory)");
    }
    if m.has_capability(Capability::IpcLock) {
        return Finding::pass(ITEM, format!("mlockall ({})", Capability::IpcLock.name()));
    }
    match m.memlock_limit() {
        Ok(None) => Finding::pass(ITEM, "mlockall (RLIMIT_MEMLOCK unlimited)"),
        Ok(Some(l)) => Finding::fail(
            ITEM,
            format!(
                "mlockall asked, RLIMIT_MEMLOCK is {} (the process grows past it)",
                mib(l)
            ),
            "run the servo from its systemd unit (LimitMEMLOCK=infinity), or add `USER - memlock \
             unlimited` to /etc/security/limits.d/crossvs.conf and log in again",
        ),
        Err(e) => Finding::fail(ITEM, format!("getrlimit: {e}"), "run on Linux"),
    }
}

/// Every CPU at its top frequency: another governor ramps the clock with the load, and the
/// loop's first tick after an idle spell runs slow.
pub fn check_governor(m: &dyn Machine) -> Finding {
    const ITEM: &str = "CPU frequency governor";
    let g = m.governors();
    if g.is_empty() {
        return Finding::skip(ITEM, "no cpufreq on this machine (a fixed clock or a VM)");
    }
    let slow: Vec<String> = g
        .iter()
        .filter(|(_, gov)| gov != "performance")
        .map(|(cpu, gov)| format!("{cpu} {gov}"))
        .collect();
    if slow.is_empty() {
        Finding::pass(ITEM, format!("performance on all {} CPUs", g.len()))
    } else {
        Finding::fail(
            ITEM,
            format!("not performance: {}", slow.join(", ")),
            "echo performance | sudo tee /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor \
             (to keep it: cpufrequtils with GOVERNOR=performance)",
        )
    }
}

/// A clock source that reads a CPU counter: CLOCK_MONOTONIC is read every tick.
pub fn check_clock_source(m: &dyn Machine) -> Finding {
    const ITEM: &str = "clock source";
    match m.clock_source() {
        None => Finding::skip(ITEM, "the kernel does not say"),
        Some(s) if GOOD_CLOCK_SOURCES.contains(&s.as_str()) => Finding::pass(ITEM, s),
        Some(s) => Finding::fail(
            ITEM,
            format!("{s} (slow to read, coarse or unstable)"),
            "boot with the counter as clock source (x86-64: clocksource=tsc tsc=reliable on the \
             kernel command line; aarch64: arch_sys_counter is the default)",
        ),
    }
}

/// Room on /dev/shm for iceoryx2's camera frames.
pub fn check_shared_memory(m: &dyn Machine, shm: &Path) -> Finding {
    const ITEM: &str = "shared memory";
    let need = SHM_FRAMES * std::mem::size_of::<CameraFrame>() as u64 + SHM_SPARE_BYTES;
    match m.available_bytes(shm) {
        Ok(a) if a >= need => Finding::pass(
            ITEM,
            format!("{} free on {}, {} needed", mib(a), shm.display(), mib(need)),
        ),
        Ok(a) => Finding::fail(
            ITEM,
            format!("{} free on {}, {} needed", mib(a), shm.display(), mib(need)),
            format!(
                "sudo mount -o remount,size={}M {}",
                (need >> 20) * 2,
                shm.display()
            ),
        ),
        Err(e) => Finding::fail(
            ITEM,
            format!("{}: {e}", shm.display()),
            "mount a tmpfs at /dev/shm (iceoryx2's shared memory)",
        ),
    }
}

/// Room for an hour of flight log at the loop's rate.
pub fn check_log_disk(m: &dyn Machine, dir: &Path, period_ns: u64) -> Finding {
    const ITEM: &str = "flight log disk";
    let ticks_per_hour = 3_600_000_000_000 / period_ns.max(1);
    let need = LOG_HOURS * ticks_per_hour * LOG_BYTES_PER_RECORD;
    match m.available_bytes(dir) {
        Ok(a) if a >= need => Finding::pass(
            ITEM,
            format!(
                "{} free in {}, {} an hour",
                mib(a),
                dir.display(),
                mib(need)
            ),
        ),
        Ok(a) => Finding::fail(
            ITEM,
            format!(
                "{} free in {}, {} an hour",
                mib(a),
                dir.display(),
                mib(need)
            ),
            "free space there, or point --log-dir (and the config's [log] path) at a larger disk",
        ),
        Err(e) => Finding::fail(
            ITEM,
            format!("{}: {e}", dir.display()),
            format!("create it: mkdir -p {}", dir.display()),
        ),
    }
}

/// The model loads in ONNX Runtime and names the car category's keypoints in their order.
pub fn check_model(perception_bin: &Path, model: Option<&Path>) -> Finding {
    const ITEM: &str = "keypoint model";
    let Some(model) = model else {
        return Finding::skip(ITEM, "no --model given");
    };
    let out = match Command::new(perception_bin)
        .args(["info", "--model"])
        .arg(model)
        .stdin(Stdio::null())
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            return Finding::fail(
                ITEM,
                format!("{}: {e}", perception_bin.display()),
                "install crossvs-perception or pass --perception-bin",
            )
        }
    };
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        let why = String::from_utf8_lossy(&out.stderr);
        return Finding::fail(
            ITEM,
            format!("{} does not load: {}", model.display(), why.trim()),
            "point --model at the shipped model (car_keypoints.onnx) and check ORT_DYLIB_PATH",
        );
    }
    names_check(ITEM, model, &text)
}

/// The names `crossvs-perception info` printed, in the category's order.
fn names_check(item: &'static str, model: &Path, info: &str) -> Finding {
    let printed: Vec<&str> = info
        .lines()
        .map(str::trim)
        .filter_map(|l| l.strip_prefix('"').and_then(|l| l.strip_suffix("\",")))
        .collect();
    let wanted: Vec<&str> = CAR.keypoint_names.to_vec();
    if printed == wanted {
        Finding::pass(
            item,
            format!("{}: the {} car keypoints", model.display(), wanted.len()),
        )
    } else {
        Finding::fail(
            item,
            format!(
                "{} names {} keypoints, not the car category's {} in order",
                model.display(),
                printed.len(),
                wanted.len()
            ),
            "use a model trained for the car category (tools/keypoint_training)",
        )
    }
}

/// The camera or stream delivers a frame to perception.
pub fn check_source(perception_bin: &Path, model: Option<&Path>, source: Option<&str>) -> Finding {
    const ITEM: &str = "camera or stream";
    let (Some(source), Some(model)) = (source, model) else {
        return Finding::skip(ITEM, "no --source (and --model) given");
    };
    let out = Command::new(perception_bin)
        .args(["run", "--source", source, "--max-frames", "1", "--model"])
        .arg(model)
        .stdin(Stdio::null())
        .output();
    match out {
        Ok(o) if o.status.success() => Finding::pass(ITEM, format!("{source}: a frame")),
        Ok(o) => Finding::fail(
            ITEM,
            format!(
                "{source}: {}",
                String::from_utf8_lossy(&o.stderr)
                    .trim()
                    .lines()
                    .last()
                    .unwrap_or("no frame")
            ),
            "check the camera is connected (v4l2-ctl --list-devices) or the stream is playing",
        ),
        Err(e) => Finding::fail(
            ITEM,
            format!("{}: {e}", perception_bin.display()),
            "install crossvs-perception or pass --perception-bin",
        ),
    }
}

/// The vehicle answers: the Bebop's discovery port takes a connection.
pub fn check_vehicle(resolved: &Resolved) -> Finding {
    const ITEM: &str = "vehicle link";
    match (resolved.link_kind, &resolved.bebop_link) {
        (LinkKind::Bebop, Some(b)) => tcp_answers(ITEM, b.arsdk.drone, Duration::from_secs(2)),
        (LinkKind::Mavlink, _) => match &resolved.mavlink_link {
            Some(m) => mavlink_heartbeat(ITEM, m, Duration::from_secs(3)),
            None => Finding::fail(ITEM, "no [link.mavlink]", "add [link.mavlink] connection"),
        },
        (kind, _) => Finding::skip(ITEM, format!("link kind {kind:?}: a simulated vehicle")),
    }
}

/// A MAVLink autopilot's heartbeat comes within `timeout` on the configured connection
/// (with the key, when signing is on): its flight stack, mode, armed state and battery.
fn mavlink_heartbeat(
    item: &'static str,
    config: &crossvs_config::mavlink::MavlinkLinkConfig,
    timeout: Duration,
) -> Finding {
    let mut c = config.clone();
    c.connect_timeout_ns = timeout.as_nanos() as u64;
    let clock: std::sync::Arc<dyn crossvs_clock::Clock> =
        std::sync::Arc::new(crossvs_clock::Monotonic);
    match crossvs_mavlink::link::MavlinkLink::connect(&c, clock) {
        Ok(link) => {
            let v = link.status().vehicle;
            let what = format!(
                "{} heartbeat on {}: system {}, mode {}, {}, battery {}",
                v.autopilot.map_or("an autopilot's", |a| a.name()),
                config.connection,
                v.ids.map_or(0, |(s, _)| s),
                v.mode_name(),
                if v.armed { "ARMED" } else { "disarmed" },
                v.battery_pct
                    .map_or("unknown".to_string(), |b| format!("{b} %")),
            );
            link.close();
            if v.armed {
                Finding::fail(
                    item,
                    what,
                    "the vehicle is armed: the servo arms and takes off itself; disarm it first",
                )
            } else {
                Finding::pass(item, what)
            }
        }
        Err(e) => Finding::fail(
            item,
            format!("{}: {e}", config.connection),
            "check the flight controller is powered, the wiring or network, the baud rate \
             (SERIALx_BAUD / MAV_x_RATE) and, with signing, the key",
        ),
    }
}

fn tcp_answers(item: &'static str, addr: SocketAddr, timeout: Duration) -> Finding {
    match TcpStream::connect_timeout(&addr, timeout) {
        Ok(_) => Finding::pass(item, format!("the drone answers at {addr}")),
        Err(e) => Finding::fail(
            item,
            format!("{addr}: {e}"),
            "join the drone's Wi-Fi (the Bebop is 192.168.42.1) or fix [link.bebop.arsdk] drone",
        ),
    }
}

/// Every check, in order.
pub fn preflight(resolved: &Resolved, args: &DeploymentArgs, m: &dyn Machine) -> Vec<Finding> {
    let rt = &resolved.file.realtime;
    vec![
        check_rtprio(m, rt.fifo_priority),
        check_memlock(m, rt.lock_memory),
        check_governor(m),
        check_clock_source(m),
        check_shared_memory(m, Path::new("/dev/shm")),
        check_log_disk(m, &args.log_dir, resolved.period_ns),
        check_model(&args.perception_bin, args.model.as_deref()),
        check_source(
            &args.perception_bin,
            args.model.as_deref(),
            args.source.as_deref(),
        ),
        check_vehicle(resolved),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A machine made up for a test.
    struct Fake {
        root: bool,
        rtprio: Limit,
        memlock: Limit,
        governors: Vec<(String, String)>,
        clock: Option<String>,
        free: u64,
    }

    impl Default for Fake {
        fn default() -> Self {
            Self {
                root: false,
                rtprio: Some(0),
                memlock: Some(8 << 20),
                governors: Vec::new(),
                clock: Some("tsc".into()),
                free: 1 << 40,
            }
        }
    }

    impl Machine for Fake {
        fn has_capability(&self, _: Capability) -> bool {
            self.root
        }
        fn rtprio_limit(&self) -> io::Result<Limit> {
            Ok(self.rtprio)
        }
        fn memlock_limit(&self) -> io::Result<Limit> {
            Ok(self.memlock)
        }
        fn governors(&self) -> Vec<(String, String)> {
            self.governors.clone()
        }
        fn clock_source(&self) -> Option<String> {
            self.clock.clone()
        }
        fn available_bytes(&self, _: &Path) -> io::Result<u64> {
            Ok(self.free)
        }
    }

    #[test]
    fn the_effective_capabilities_are_read_from_proc_status() {
        // Root in a sandbox that took CAP_SYS_RESOURCE (bit 24) away, as on the CI machine.
        let status = "Name:\tcrossvs-servo\nCapPrm:\t000001fffeffffff\nCapEff:\t000001fffeffffff\n";
        let set = effective_capabilities(status).unwrap();
        assert_ne!(set & (1 << Capability::SysNice.bit()), 0);
        assert_ne!(set & (1 << Capability::IpcLock.bit()), 0);
        assert_eq!(set & (1 << 24), 0);
        // An unprivileged process: none.
        assert_eq!(
            effective_capabilities("CapEff:\t0000000000000000\n"),
            Some(0)
        );
        assert_eq!(effective_capabilities("Name:\tx\n"), None);
    }

    #[test]
    fn priority_and_locking_pass_only_within_the_limits_and_say_the_fix() {
        let m = Fake::default();
        let f = check_rtprio(&m, Some(80));
        assert_eq!(f.verdict, Verdict::Fail);
        assert!(
            f.fix.as_deref().unwrap_or("").contains("LimitRTPRIO=80"),
            "{f}"
        );
        assert_eq!(
            check_rtprio(
                &Fake {
                    rtprio: Some(80),
                    ..m
                },
                Some(80)
            )
            .verdict,
            Verdict::Pass
        );
        assert_eq!(
            check_rtprio(
                &Fake {
                    rtprio: Some(79),
                    ..Fake::default()
                },
                Some(80)
            )
            .verdict,
            Verdict::Fail
        );
        assert_eq!(check_rtprio(&Fake::default(), None).verdict, Verdict::Skip);
        assert_eq!(
            check_rtprio(
                &Fake {
                    root: true,
                    ..Fake::default()
                },
                Some(99)
            )
            .verdict,
            Verdict::Pass
        );
        let f = check_memlock(&Fake::default(), true);
        assert_eq!(f.verdict, Verdict::Fail);
        assert!(
            f.fix
                .as_deref()
                .unwrap_or("")
                .contains("LimitMEMLOCK=infinity"),
            "{f}"
        );
        assert_eq!(
            check_memlock(
                &Fake {
                    memlock: None,
                    ..Fake::default()
                },
                true
            )
            .verdict,
            Verdict::Pass
        );
        assert_eq!(
            check_memlock(&Fake::default(), false).verdict,
            Verdict::Skip
        );
    }

    #[test]
    fn the_governor_and_clock_source_fail_when_the_clock_would_wander() {
        let g = |v: &[&str]| Fake {
            governors: v
                .iter()
                .enumerate()
                .map(|(i, g)| (format!("cpu{i}"), g.to_string()))
                .collect(),
            ..Fake::default()
        };
        assert_eq!(check_governor(&g(&[])).verdict, Verdict::Skip);
        assert_eq!(
            check_governor(&g(&["performance", "performance"])).verdict,
            Verdict::Pass
        );
        let f = check_governor(&g(&["performance", "ondemand"]));
        assert_eq!(f.verdict, Verdict::Fail);
        assert!(f.detail.contains("cpu1 ondemand"), "{f}");
        assert_eq!(check_clock_source(&Fake::default()).verdict, Verdict::Pass);
        let hpet = Fake {
            clock: Some("hpet".into()),
            ..Fake::default()
        };
        assert_eq!(check_clock_source(&hpet).verdict, Verdict::Fail);
    }

    #[test]
    fn space_is_measured_against_what_the_flight_needs() {
        let frames = SHM_FRAMES * std::mem::size_of::<CameraFrame>() as u64 + SHM_SPARE_BYTES;
        let shm = |free| {
            check_shared_memory(
                &Fake {
                    free,
                    ..Fake::default()
                },
                Path::new("/dev/shm"),
            )
        };
        assert_eq!(shm(frames).verdict, Verdict::Pass);
        assert_eq!(shm(frames - 1).verdict, Verdict::Fail);
        // 200 Hz for an hour: 720,000 records, three times their size with the JSON channels.
        let hour = 720_000 * 3 * RECORD_SIZE as u64;
        let disk = |free| {
            check_log_disk(
                &Fake {
                    free,
                    ..Fake::default()
                },
                Path::new("/var/log"),
                5_000_000,
            )
        };
        assert_eq!(disk(hour).verdict, Verdict::Pass);
        assert_eq!(disk(hour - 1).verdict, Verdict::Fail);
    }

    #[test]
    fn the_model_must_name_the_car_keypoints_in_order() {
        let listed: String = CAR
            .keypoint_names
            .iter()
            .map(|n| format!("        \"{n}\",\n"))
            .collect();
        let info = format!("KeypointModelSpec {{\n    names: [\n{listed}    ],\n}}\n");
        assert_eq!(
            names_check("m", Path::new("m.onnx"), &info).verdict,
            Verdict::Pass
        );
        let swapped = info.replacen("L_F_WheelCenter", "R_F_WheelCenter", 1);
        assert_eq!(
            names_check("m", Path::new("m.onnx"), &swapped).verdict,
            Verdict::Fail
        );
        let short: String = listed.lines().take(13).map(|l| format!("{l}\n")).collect();
        assert_eq!(
            names_check("m", Path::new("m.onnx"), &short).verdict,
            Verdict::Fail
        );
    }

    #[test]
    fn a_port_nobody_listens_on_fails_with_the_fix() {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        assert_eq!(
            tcp_answers("v", addr, Duration::from_secs(1)).verdict,
            Verdict::Pass
        );
        drop(listener);
        let f = tcp_answers("v", addr, Duration::from_secs(1));
        assert_eq!(f.verdict, Verdict::Fail);
        assert!(f.fix.is_some());
    }
}
