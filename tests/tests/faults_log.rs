//! Failsafes of the flight log across processes: the disk full mid-flight (the servo's
//! file-size limit, `RLIMIT_FSIZE`, lowered under it while it flies: every write past it
//! fails with `EFBIG`, as on a full disk): the loop keeps its rate, the ticks not logged are
//! counted and reported, and the log reads back up to the fault; and a soak of many flights
//! recorded and read back under CPU and disk load. The measured figures are printed
//! (`--nocapture`).

use std::time::{Duration, Instant};

use crossvs_clock::monotonic_ns;
use crossvs_tests::{read_log_without_gaps, servo_summary, Flight};

/// Lowers the file-size limit of process `pid` to `bytes` (soft and hard).
fn limit_file_size(pid: libc::pid_t, bytes: u64) {
    let limit = libc::rlimit {
        rlim_cur: bytes,
        rlim_max: bytes,
    };
    // SAFETY: prlimit reads the limit we own and writes nothing (old limit: null); the
    // process is our child.
    let rc = unsafe { libc::prlimit(pid, libc::RLIMIT_FSIZE, &limit, std::ptr::null_mut()) };
    assert_eq!(rc, 0, "prlimit: {}", std::io::Error::last_os_error());
}

#[test]
fn flight_log_disk_full_the_loop_keeps_its_rate_and_the_log_reads_back_to_the_fault() {
    let duration_s = 6.0;
    let mut f = Flight::start("faults-disk-full", duration_s, false, |_| {});
    // A while into the flight (tick 100 at 50 Hz), the disk is full 16 KB further on.
    f.telemetry
        .wait_for(Duration::from_secs(30), |t| t.tick >= 100)
        .expect("the servo runs");
    let size = std::fs::metadata(&f.log).unwrap().len();
    let fault_tick = f.telemetry.latest.unwrap().tick;
    let t_fault = monotonic_ns();
    limit_file_size(f.servo.pid(), size + 16_384);
    // The servo's telemetry after the fault: the loop goes on at its rate.
    let mut ticks_after = Vec::new();
    let t0 = Instant::now();
    while f.servo.wait_exit(Duration::from_millis(20)).is_none() {
        f.telemetry.drain(|t| ticks_after.push((t.tick, t.time_ns)));
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the servo did not stop"
        );
    }
    f.telemetry.drain(|t| ticks_after.push((t.tick, t.time_ns)));
    let out = f.servo.output();
    let (ticks, written, dropped) = servo_summary(&out).unwrap_or_else(|| panic!("{out}"));
    // It said so at once and at the end, naming the file and the error; the exit is a
    // failure (the flight's record is incomplete).
    assert!(
        out.contains("the writer stopped after") && out.contains("the writer failed"),
        "{out}"
    );
    assert!(out.contains("File too large"), "{out}");
    let status = f.servo.wait_exit(Duration::ZERO);
    assert!(status.is_none_or(|s| !s.success()), "{out}");

    // The loop kept its rate: ticks for the whole duration, consecutive telemetry after the
    // fault.
    let expected = (duration_s * 50.0) as u64;
    assert!(ticks + 5 >= expected, "{ticks} ticks of {expected}");
    let after: Vec<_> = ticks_after
        .iter()
        .filter(|(_, t)| *t > t_fault + 200_000_000)
        .collect();
    assert!(
        after.len() as u64 + 20 >= ticks - fault_tick - 10,
        "{} ticks of telemetry after the fault",
        after.len()
    );
    // Drops counted and reported: every tick is written or counted as dropped.
    assert_eq!(written + dropped, ticks, "{out}");
    assert!(dropped > 0);
    // The log reads back, cut, every tick from 0 to the fault there (at least what the
    // writer reported written; the records are unchunked, so whatever reached the disk).
    let log = read_log_without_gaps(&f.log);
    assert!(!log.end.is_complete());
    let last = log.records.last().unwrap().tick;
    assert!(
        log.records.len() as u64 >= written,
        "{} < {written}",
        log.records.len()
    );
    assert!(
        last >= fault_tick,
        "logged to tick {last}, the fault at {fault_tick}"
    );
    let stats = std::process::Command::new(&crossvs_tests::binaries().servo)
        .arg("log-stats")
        .arg(&f.log)
        .output()
        .unwrap();
    let stats_err = String::from_utf8_lossy(&stats.stderr);
    assert!(stats.status.success(), "{stats_err}");
    assert!(stats_err.contains("log ends after record"), "{stats_err}");
    println!(
        "disk full at tick {fault_tick} ({} bytes + 16 KB): {ticks} ticks of {expected} \
         (the loop flew on), {written} written, {dropped} reported dropped; the log reads \
         back {} records, ticks 0..={last} without a gap; log-stats: {}",
        size,
        log.records.len(),
        stats_err.trim()
    );
    let _ = std::fs::remove_dir_all(&f.dir);
}

/// `flights` flights of `seconds` each, `parallel` at a time, each `crossvs-servo run`
/// with its own log, while one thread spins a CPU and another writes and syncs a file
/// (1 MB at a time) beside the logs; every log read back (complete, every tick, as many
/// records as the servo reported) and replayed bit for bit. Returns the flights read back.
fn soak(test: &str, flights: usize, seconds: f64, parallel: usize) -> usize {
    crossvs_tests::binaries(); // built before the clock starts
    let dir = crossvs_tests::temp_dir(test);
    let scenario = crossvs_tests::write_scenario(&dir, "");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let load = |f: fn(&std::sync::atomic::AtomicBool, &std::path::Path)| {
        let (stop, dir) = (std::sync::Arc::clone(&stop), dir.clone());
        std::thread::spawn(move || f(&stop, &dir))
    };
    let cpu = load(|stop, _| {
        let mut x = 0u64;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
    });
    let disk = load(|stop, dir| {
        use std::io::Write;
        let block = vec![0x5au8; 1 << 20];
        let path = dir.join("disk-load.bin");
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            let mut file = std::fs::File::create(&path).unwrap();
            for _ in 0..16 {
                file.write_all(&block).unwrap();
                file.sync_data().unwrap();
            }
        }
        let _ = std::fs::remove_file(&path);
    });
    let t0 = Instant::now();
    let mut read_back = 0;
    let mut records = 0u64;
    for batch in 0..flights.div_ceil(parallel) {
        let mut running = Vec::new();
        for k in 0..parallel.min(flights - batch * parallel) {
            let i = batch * parallel + k;
            let prefix = crossvs_tests::unique_prefix(&format!("{test}-{i}"));
            let mut config = crossvs_tests::servo_config(&scenario, &prefix);
            config.duration_s = seconds;
            let path = crossvs_tests::write_config(&dir, &format!("servo{i}.toml"), &config);
            let log = dir.join(format!("flight{i}.mcap"));
            let servo = crossvs_tests::spawn_servo_run(&path, &log, &format!("soak{i}"), &dir);
            let perception =
                crossvs_tests::spawn_keypoints(&scenario, &prefix, &format!("soak{i}"), &dir);
            running.push((servo, perception, log));
        }
        for (mut servo, mut perception, log) in running {
            let status = servo.wait_exit(Duration::from_secs(60));
            perception.kill();
            let out = servo.output();
            assert!(status.is_some_and(|s| s.success()), "{out}");
            let (ticks, written, dropped) = servo_summary(&out).unwrap();
            let contents = read_log_without_gaps(&log);
            assert!(
                contents.end.is_complete(),
                "{}: {}",
                log.display(),
                contents.end
            );
            assert_eq!(
                (contents.records.len() as u64, written, dropped),
                (ticks, ticks, 0)
            );
            let replayed = crossvs_tests::replay_with_binary(&log);
            assert_eq!(replayed.code, 0, "{replayed:?}");
            records += ticks;
            read_back += 1;
            let _ = std::fs::remove_file(&log);
        }
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    cpu.join().unwrap();
    disk.join().unwrap();
    println!(
        "soak: {read_back} of {flights} flights of {seconds} s ({parallel} at a time, a CPU \
         spinning, 16 MB written and synced over and over beside the logs) recorded, read \
         back complete and replayed bit for bit: {records} records, 0 unreadable, in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&dir);
    read_back
}

#[test]
fn soak_flight_logs_recorded_under_load_all_read_back() {
    assert_eq!(soak("soak", 20, 1.0, 4), 20);
}

/// The long soak: `cargo test -p crossvs-tests --release --test faults_log -- --ignored
/// --nocapture soak_long` (300 flights of 5 s, about 10 minutes).
#[test]
#[ignore = "long: 300 flights, about 10 minutes"]
fn soak_long() {
    assert_eq!(soak("soak-long", 300, 5.0, 3), 300);
}
