//! The flight log's tests: files written, cut and read back (the record codec is tested in
//! crossvs-tick-record).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use firmware_core::geometry::Pose;
use firmware_core::nalgebra::Point3;
use shm_schemas::{CommandFrame, Keypoint};

use super::reader::{chunk_records, read_log_from};
use super::*;
use crossvs_log::file::NewFileError;
use crossvs_tick_record::{Delivery, TickRecord, RECORD_SIZE};

fn sample(tick: u64) -> TickRecord {
    let mut r = TickRecord {
        tick,
        now_ns: 1_000 + tick,
        has_frame: 1,
        ..TickRecord::default()
    };
    r.frame.sequence = 7;
    r.frame.keypoints[3] = Keypoint::detected(1.25, -0.0, 0.5);
    r.vehicle.position_m = [1.0, f64::MIN_POSITIVE, -3.5];
    r.outputs.command.frame = CommandFrame::Camera.code();
    r.outputs.command.linear_m_s = [0.1, 0.2, 0.3];
    r.outputs.world_from_camera = [1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0];
    r.delivery = Delivery {
        command_time_ns: 990 + tick,
        sent_ns: 1_100 + tick,
    };
    r
}

fn same_bits(a: &TickRecord, b: &TickRecord) -> bool {
    let (mut x, mut y) = ([0u8; RECORD_SIZE], [0u8; RECORD_SIZE]);
    a.encode(&mut x);
    b.encode(&mut y);
    x == y
}

/// A folder of its own for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("crossvs-log-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn header() -> LogHeader {
    let mut model = firmware_core::category::EMPTY_KEYPOINT_SET;
    model[0] = Some(Point3::new(0.1, 0.2, 1.0 / 3.0));
    LogHeader::new(
        "rate_hz = 50\n".into(),
        "x.toml".into(),
        model,
        Pose::identity(),
    )
}

fn log_in_memory(records: &[TickRecord]) -> Vec<u8> {
    let path = Path::new("x.mcap");
    let mut w = McapLogWriter::new(std::io::Cursor::new(Vec::new()), path, &header()).unwrap();
    for r in records {
        w.write(r).unwrap();
    }
    w.finish().unwrap().0.into_inner()
}

/// Fuzzing regression (target `flightlog_read`, the input kept in
/// `tests/fuzz_regressions/`): a metadata record whose string length field runs past the
/// record made mcap's parser reserve that length (540 MB here, up to 4 GiB) first.
#[test]
fn a_length_field_past_its_record_is_refused_before_it_is_allocated() {
    let input = include_bytes!("../../tests/fuzz_regressions/flightlog_read-string-length");
    let e = read_log_bytes(input, Path::new("x.mcap")).unwrap_err();
    assert!(e.to_string().contains("runs past the record"), "{e}");

    // The same corruption by hand, in the header's name, a metadata key and the tick
    // channel's topic: a format error each time.
    let good = log_in_memory(&[sample(0)]);
    assert!(read_log_bytes(&good, Path::new("x.mcap")).is_ok());
    for text in [HEADER_NAME, "format_version", TICK_TOPIC] {
        let mut needle = (text.len() as u32).to_le_bytes().to_vec();
        needle.extend_from_slice(text.as_bytes());
        let at = good
            .windows(needle.len())
            .position(|w| w == needle)
            .unwrap_or_else(|| panic!("{text} is in the log"));
        let mut bad = good.clone();
        bad[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = read_log_bytes(&bad, Path::new("x.mcap")).unwrap_err();
        assert!(
            matches!(e, LogError::Format { .. }) && e.to_string().contains("runs past"),
            "{text}: {e}"
        );
    }
}

fn op_message_with_len(len: u64) -> Vec<u8> {
    let mut v = vec![mcap::records::op::MESSAGE];
    v.extend_from_slice(&len.to_le_bytes());
    v.extend_from_slice(&[0u8; 22]);
    v
}

/// Fuzzing regression (target `flightlog_read`, the input kept in
/// `tests/fuzz_regressions/`): a record inside an uncompressed chunk longer than the
/// chunk overflowed mcap's count of the chunk's remaining bytes (a panic in builds with
/// overflow checks, garbage records without).
#[test]
fn a_record_longer_than_its_chunk_is_an_error() {
    let input = include_bytes!("../../tests/fuzz_regressions/flightlog_read-chunk-record-length");
    let e = read_log_bytes(input, Path::new("x.mcap")).unwrap_err();
    assert!(matches!(e, LogError::Format { .. }), "{e}");
    // A whole chunk whose inner record claims more bytes than the chunk holds.
    let mut chunk = vec![0u8; 28];
    chunk.extend_from_slice(&0u32.to_le_bytes()); // compression ""
    let inner = [op_message_with_len(1000)].concat();
    chunk.extend_from_slice(&(inner.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&inner);
    assert!(chunk_records(&chunk)
        .unwrap_err()
        .contains("runs past the chunk"));
}

/// Fuzzing regression (target `flightlog_roundtrip`, input kept in
/// `tests/fuzz_regressions/`): the telemetry of a record whose rejection counters sum
/// past `u64::MAX` overflowed (a panic in debug builds) when the record was written.
#[test]
fn counters_at_their_limit_write_and_read_back() {
    let input = include_bytes!("../../tests/fuzz_regressions/flightlog_roundtrip-counter-overflow");
    let r = TickRecord::decode(&input[1..1 + RECORD_SIZE]).unwrap();
    let mut big = sample(1);
    big.outputs.frames_rejected = u64::MAX;
    big.frames_rejected_host = 1;
    let bytes = log_in_memory(&[r, big]);
    let back = read_log_bytes(&bytes, Path::new("x.mcap")).unwrap();
    assert_eq!(back.records.len(), 2);
    assert!(same_bits(&back.records[0], &r) && same_bits(&back.records[1], &big));
    assert_eq!(
        crossvs_servo_host::telemetry(&big).frames_rejected,
        u64::MAX
    );
}

fn push_all(log: &mut FlightLog, ticks: std::ops::Range<u64>) {
    for t in ticks {
        while !log.push(&sample(t)) {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

fn wait_written(log: &FlightLog, n: u64) {
    let start = Instant::now();
    while log.written() < n {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "{}",
            log.written()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn log_round_trips_header_and_records() {
    let dir = scratch("round-trip");
    let path = dir.join("t.mcap");
    let header = header();
    let mut log = FlightLog::start(&path, &header, 64).unwrap();
    push_all(&mut log, 0..500);
    let summary = log.finish().unwrap();
    assert_eq!(summary.records, 500);
    let back = read_log(&path).unwrap();
    assert_eq!(back.header, header);
    assert_eq!(back.end, LogEnd::Complete);
    assert_eq!(back.records.len(), 500);
    assert!(back
        .records
        .iter()
        .enumerate()
        .all(|(i, r)| same_bits(r, &sample(i as u64))));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// One top-level MCAP record, found from the framing alone (opcode, u64 length, body),
/// independently of the reader under test.
struct Framed {
    opcode: u8,
    end: usize,
    channel: Option<u16>,
    topic: Option<String>,
}

fn framing(bytes: &[u8]) -> Vec<Framed> {
    let mut at = mcap::MAGIC.len();
    let mut out = Vec::new();
    while at + 9 <= bytes.len() {
        let opcode = bytes[at];
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        let body = &bytes[at + 9..at + 9 + len];
        let u16_at = |i: usize| u16::from_le_bytes([body[i], body[i + 1]]);
        let topic = (opcode == mcap::records::op::CHANNEL).then(|| {
            let n = u32::from_le_bytes(body[4..8].try_into().unwrap()) as usize;
            String::from_utf8(body[8..8 + n].to_vec()).unwrap()
        });
        let channel = matches!(
            opcode,
            mcap::records::op::CHANNEL | mcap::records::op::MESSAGE
        )
        .then(|| u16_at(0));
        at += 9 + len;
        out.push(Framed {
            opcode,
            end: at,
            channel,
            topic,
        });
        if opcode == mcap::records::op::FOOTER {
            break;
        }
    }
    out
}

#[test]
fn a_log_cut_at_any_byte_reads_back_up_to_its_last_whole_record() {
    let dir = scratch("cut");
    let path = dir.join("full.mcap");
    let full: Vec<TickRecord> = (0..40).map(sample).collect();
    write_log(&path, &header(), &full).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let frames = framing(&bytes);
    let tick_channel = frames
        .iter()
        .find(|f| f.topic.as_deref() == Some(TICK_TOPIC))
        .and_then(|f| f.channel)
        .unwrap();
    let is_tick =
        |f: &Framed| f.opcode == mcap::records::op::MESSAGE && f.channel == Some(tick_channel);
    assert_eq!(frames.iter().filter(|f| is_tick(f)).count(), full.len());
    let header_end = frames
        .iter()
        .find(|f| f.opcode == mcap::records::op::METADATA)
        .unwrap()
        .end;

    // Every k-th byte, and each record's end with the bytes either side of it. k = 1:
    // every byte (82,592 cuts of the 82,591-byte log, about 5 s in a debug build).
    let k = 1;
    let mut cuts: Vec<usize> = (0..=bytes.len()).step_by(k).collect();
    for f in &frames {
        cuts.extend([f.end - 1, f.end, f.end + 1]);
    }
    cuts.extend([bytes.len() - 1, bytes.len()]);
    cuts.retain(|&c| c <= bytes.len());
    cuts.sort_unstable();
    cuts.dedup();

    let mut previous = 0;
    for &cut in &cuts {
        let got = read_log_from(&bytes[..cut], cut as u64, &path);
        if cut < header_end {
            let e = got.unwrap_err().to_string();
            assert!(e.contains("full.mcap"), "cut {cut}: {e}");
            continue;
        }
        let got = got.unwrap_or_else(|e| panic!("cut {cut}: {e}"));
        let whole: Vec<&Framed> = frames.iter().filter(|f| f.end <= cut).collect();
        let n = whole.iter().filter(|f| is_tick(f)).count();
        assert_eq!(got.records.len(), n, "cut {cut}");
        assert!(n >= previous, "cut {cut}: {n} records after {previous}");
        previous = n;
        assert!(got.records.iter().zip(&full).all(|(a, b)| same_bits(a, b)));
        if cut == bytes.len() {
            assert_eq!(got.end, LogEnd::Complete);
            assert_eq!(n, full.len());
        } else {
            let at_byte = whole.last().unwrap().end as u64;
            assert_eq!(
                got.end,
                LogEnd::Cut {
                    records: n as u64,
                    at_byte,
                    file_bytes: cut as u64
                },
                "cut {cut}"
            );
            let text = got.end.to_string();
            let expect = if at_byte < cut as u64 {
                "cut mid-record"
            } else {
                "cut between records"
            };
            assert!(
                text.starts_with(&format!("log ends after record {n} at byte {at_byte}: "))
                    && text.contains(expect),
                "{text}"
            );
        }
    }
    assert_eq!(previous, full.len());
    eprintln!(
        "{} cut positions checked in a {}-byte log of {} records",
        cuts.len(),
        bytes.len(),
        full.len()
    );

    // The same through files, as `replay` and `log-stats` read them.
    let tick_ends: Vec<usize> = frames
        .iter()
        .filter(|f| is_tick(f))
        .map(|f| f.end)
        .collect();
    let cut = tick_ends[20] + 5;
    let cut_path = dir.join("cut.mcap");
    std::fs::write(&cut_path, &bytes[..cut]).unwrap();
    let got = read_log(&cut_path).unwrap();
    assert_eq!(got.records.len(), 21);
    assert!(got.end.to_string().contains("cut mid-record (a crash?)"));
    let short = dir.join("short.mcap");
    std::fs::write(&short, &bytes[..header_end - 1]).unwrap();
    let e = read_log(&short).unwrap_err().to_string();
    assert!(
        e.contains("short.mcap") && e.contains("before its crossvs.header"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_second_writer_on_the_same_path_is_refused_and_the_first_log_stays_intact() {
    let dir = scratch("second-writer");
    let path = dir.join("flight.mcap");
    let mut first = FlightLog::start(&path, &header(), 64).unwrap();
    push_all(&mut first, 0..100);

    let e = FlightLog::start(&path, &header(), 64).err().unwrap();
    assert!(
        matches!(&e, LogError::Create { path: p, source: NewFileError::Exists } if *p == path),
        "{e}"
    );
    let text = e.to_string();
    assert!(
        text.contains(&path.display().to_string()) && text.contains("never overwritten"),
        "{text}"
    );
    assert!(matches!(
        write_log(&path, &header(), &[sample(0)]),
        Err(LogError::Create {
            source: NewFileError::Exists,
            ..
        })
    ));

    // A default name instead: the next free one.
    let mut second = FlightLog::start_at_free_name(&path, &header(), 64).unwrap();
    assert_eq!(second.path(), dir.join("flight-2.mcap"));
    assert_eq!(free_name(&path).unwrap(), dir.join("flight-3.mcap"));
    push_all(&mut second, 0..10);
    push_all(&mut first, 100..200);
    assert_eq!(second.finish().unwrap().records, 10);
    assert_eq!(first.finish().unwrap().records, 200);

    let back = read_log(&path).unwrap();
    assert_eq!(back.end, LogEnd::Complete);
    assert_eq!(back.records.len(), 200);
    assert!(back
        .records
        .iter()
        .enumerate()
        .all(|(i, r)| same_bits(r, &sample(i as u64))));
    assert_eq!(
        read_log(&dir.join("flight-2.mcap")).unwrap().records.len(),
        10
    );

    // A file that is not a log is not touched either.
    let other = dir.join("notes.txt");
    std::fs::write(&other, b"keep me").unwrap();
    assert!(FlightLog::start(&other, &header(), 8).is_err());
    assert_eq!(std::fs::read(&other).unwrap(), b"keep me");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn records_written_are_readable_while_the_writer_runs() {
    let dir = scratch("written");
    let path = dir.join("flight.mcap");
    let mut log = FlightLog::start(&path, &header(), 64).unwrap();
    assert_eq!(log.written(), 0);
    // The header alone is on disk from the start.
    let back = read_log(&path).unwrap();
    assert_eq!((back.records.len(), back.end.is_complete()), (0, false));
    for n in [1u64, 37, 150] {
        let from = log.written();
        push_all(&mut log, from..n);
        wait_written(&log, n);
        // As a reader sees the file if this process died now.
        let back = read_log(&path).unwrap();
        assert_eq!(back.records.len() as u64, n);
        assert!(
            back.end.to_string().contains("cut between records"),
            "{}",
            back.end
        );
    }
    assert_eq!(log.finish().unwrap().records, 150);
    assert!(read_log(&path).unwrap().end.is_complete());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_chunked_log_of_an_earlier_build_still_reads() {
    let dir = scratch("chunked");
    let path = dir.join("old.mcap");
    let header = header();
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .profile("crossvs")
        .create(BufWriter::new(File::create(&path).unwrap()))
        .unwrap();
    w.write_metadata(&mcap::records::Metadata {
        name: HEADER_NAME.to_string(),
        metadata: header.to_metadata(),
    })
    .unwrap();
    let schema = w
        .add_schema(record::TICK_SCHEMA, record::TICK_SCHEMA_ENCODING, b"")
        .unwrap();
    let channel = w
        .add_channel(schema, TICK_TOPIC, TICK_ENCODING, &BTreeMap::new())
        .unwrap();
    let mut buf = [0u8; RECORD_SIZE];
    for t in 0..30 {
        sample(t).encode(&mut buf);
        let h = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: t as u32,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&h, &buf).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    let back = read_log(&path).unwrap();
    assert_eq!((back.records.len(), back.end), (30, LogEnd::Complete));
    assert_eq!(back.header, header);
    std::fs::remove_dir_all(&dir).unwrap();
}
