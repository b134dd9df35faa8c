//! Writing a flight log: files that are never overwritten, the MCAP writer, and the
//! loop's non-blocking end of it ([`FlightLog`]) with its writer thread.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossvs_log::file::{self, NewFileError};
use firmware_core::category::KeypointSet;

use crate::ring::{ring, Consumer, Producer};

use super::foxglove::FoxgloveChannels;
use super::header::{LogHeader, HEADER_NAME};
use super::record::{layout_text, TICK_ENCODING, TICK_SCHEMA, TICK_SCHEMA_ENCODING, TICK_TOPIC};
use super::telemetry::{telemetry_json, TELEMETRY_JSON_SCHEMA, TELEMETRY_SCHEMA, TELEMETRY_TOPIC};
use super::LogError;
use crossvs_tick_record::{TickRecord, RECORD_SIZE};

/// What the writer wrote.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct LogSummary {
    /// Tick records written: handed to the OS and readable (see the module's flush policy).
    pub records: u64,
    /// Records dropped because the ring was full.
    pub dropped: u64,
}

/// How often the writer thread `fdatasync`s the file (besides at the end).
pub const SYNC_EVERY: Duration = Duration::from_secs(1);

/// A flight log's [`crossvs_log::file`] error, naming the file.
fn create_error(path: &Path) -> impl FnOnce(NewFileError) -> LogError + '_ {
    move |source| LogError::Create {
        path: path.to_path_buf(),
        source,
    }
}

/// Creates a new file at `path`; a file already there is never opened
/// ([`NewFileError::Exists`]).
pub fn create_new(path: &Path) -> Result<File, LogError> {
    file::create_new(path).map_err(create_error(path))
}

/// [`file::free_name`] for a flight log: the first of `path`, `NAME-2.EXT`, ... free now.
pub fn free_name(path: &Path) -> Result<PathBuf, LogError> {
    file::free_name(path).map_err(create_error(path))
}

/// [`file::create_at_free_name`] for a flight log: the first free file of `path`,
/// `NAME-2.EXT`, ..., created with `O_EXCL`, and its path.
pub fn create_at_free_name(path: &Path) -> Result<(File, PathBuf), LogError> {
    file::create_at_free_name(path).map_err(create_error(path))
}

/// Writes an MCAP flight log: the header, then records as they come, unchunked (each
/// record is readable once [`McapLogWriter::flush`] returns, whatever happens after).
pub struct McapLogWriter<W: Write + Seek> {
    writer: mcap::Writer<W>,
    tick_channel: u16,
    telemetry_channel: u16,
    foxglove: FoxgloveChannels,
    path: PathBuf,
    records: u64,
    flushed: u64,
    buf: Box<[u8; RECORD_SIZE]>,
}

impl<W: Write + Seek> McapLogWriter<W> {
    /// Starts a log on `out` (`path` names it in errors) and writes the header.
    pub fn new(out: W, path: &Path, header: &LogHeader) -> Result<Self, LogError> {
        let m = |source| LogError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let mut writer = crossvs_foxglove::log_write_options()
            .create(out)
            .map_err(m)?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: HEADER_NAME.to_string(),
                metadata: header.to_metadata(),
            })
            .map_err(m)?;
        let tick_schema = writer
            .add_schema(TICK_SCHEMA, TICK_SCHEMA_ENCODING, layout_text().as_bytes())
            .map_err(m)?;
        let tick_channel = writer
            .add_channel(tick_schema, TICK_TOPIC, TICK_ENCODING, &BTreeMap::new())
            .map_err(m)?;
        let telemetry_schema = writer
            .add_schema(
                TELEMETRY_SCHEMA,
                "jsonschema",
                TELEMETRY_JSON_SCHEMA.as_bytes(),
            )
            .map_err(m)?;
        let telemetry_channel = writer
            .add_channel(telemetry_schema, TELEMETRY_TOPIC, "json", &BTreeMap::new())
            .map_err(m)?;
        let foxglove = FoxgloveChannels::add(&mut writer).map_err(m)?;
        Ok(Self {
            writer,
            tick_channel,
            telemetry_channel,
            foxglove,
            path: path.to_path_buf(),
            records: 0,
            flushed: 0,
            buf: Box::new([0u8; RECORD_SIZE]),
        })
    }

    /// Appends one record on every channel (buffered until [`Self::flush`]); the scene
    /// has no map.
    pub fn write(&mut self, r: &TickRecord) -> Result<(), LogError> {
        self.write_with_map(r, None)
    }

    /// [`Self::write`], with the core's map points of this tick for the scene.
    pub fn write_with_map(
        &mut self,
        r: &TickRecord,
        map: Option<&KeypointSet>,
    ) -> Result<(), LogError> {
        let m = |source| LogError::Mcap {
            path: self.path.clone(),
            source,
        };
        r.encode(&mut self.buf);
        let publish_time = if r.has_frame == 1 {
            r.frame.capture_time_ns
        } else {
            r.now_ns
        };
        let header = mcap::records::MessageHeader {
            channel_id: self.tick_channel,
            sequence: r.tick as u32,
            log_time: r.now_ns,
            publish_time,
        };
        self.writer
            .write_to_known_channel(&header, &self.buf[..])
            .map_err(m)?;
        let json = telemetry_json(r).to_string();
        let header = mcap::records::MessageHeader {
            channel_id: self.telemetry_channel,
            ..header
        };
        self.writer
            .write_to_known_channel(&header, json.as_bytes())
            .map_err(|source| LogError::Mcap {
                path: self.path.clone(),
                source,
            })?;
        for message in self.foxglove.messages(r, map) {
            let header = mcap::records::MessageHeader {
                channel_id: message.channel,
                log_time: message.log_time,
                ..header
            };
            self.writer
                .write_to_known_channel(&header, message.json.as_bytes())
                .map_err(|source| LogError::Mcap {
                    path: self.path.clone(),
                    source,
                })?;
        }
        self.records += 1;
        Ok(())
    }

    /// Hands every record written so far to the OS; returns how many records that is.
    pub fn flush(&mut self) -> Result<u64, LogError> {
        self.writer.flush().map_err(|source| LogError::Mcap {
            path: self.path.clone(),
            source,
        })?;
        self.flushed = self.records;
        Ok(self.flushed)
    }

    /// Records handed to the OS so far.
    pub fn flushed(&self) -> u64 {
        self.flushed
    }

    /// Writes the summary and footer and returns the stream; every error is returned.
    pub fn finish(mut self) -> Result<(W, u64), LogError> {
        self.writer.finish().map_err(|source| LogError::Mcap {
            path: self.path.clone(),
            source,
        })?;
        let records = self.records;
        Ok((self.writer.into_inner(), records))
    }
}

/// What the loop hands the writer thread: the tick's record and, optionally, the map.
#[derive(Clone, Copy)]
struct LogEntry {
    record: TickRecord,
    map: Option<KeypointSet>,
}

/// The loop's end of the flight log: push records, never blocks; a writer thread drains
/// the ring into the file.
pub struct FlightLog {
    producer: Producer<LogEntry>,
    stop: Arc<AtomicBool>,
    written: Arc<AtomicU64>,
    thread: Option<JoinHandle<Result<u64, LogError>>>,
    path: PathBuf,
}

fn drain_into(
    consumer: &mut Consumer<LogEntry>,
    writer: &mut McapLogWriter<BufWriter<File>>,
) -> Result<usize, LogError> {
    let mut n = 0;
    while let Some(e) = consumer.pop() {
        writer.write_with_map(&e.record, e.map.as_ref())?;
        n += 1;
    }
    Ok(n)
}

impl FlightLog {
    /// Creates the file (refusing one that exists: [`LogError::Exists`]), writes the header
    /// and starts the writer thread with a ring of `capacity` records (allocated here, once).
    pub fn start(path: &Path, header: &LogHeader, capacity: usize) -> Result<Self, LogError> {
        Self::start_in(create_new(path)?, path, header, capacity)
    }

    /// As [`Self::start`], at the first free name of `path`, `NAME-2.EXT`, ... (see
    /// [`Self::path`] for the one taken).
    pub fn start_at_free_name(
        path: &Path,
        header: &LogHeader,
        capacity: usize,
    ) -> Result<Self, LogError> {
        let (file, path) = create_at_free_name(path)?;
        Self::start_in(file, &path, header, capacity)
    }

    fn start_in(
        file: File,
        path: &Path,
        header: &LogHeader,
        capacity: usize,
    ) -> Result<Self, LogError> {
        let io = |source| LogError::Io {
            path: path.to_path_buf(),
            source,
        };
        let sync_file = file.try_clone().map_err(io)?;
        let mut writer = McapLogWriter::new(BufWriter::new(file), path, header)?;
        writer.flush()?;
        let (producer, mut consumer) = ring::<LogEntry>(capacity);
        let stop = Arc::new(AtomicBool::new(false));
        let stop_w = Arc::clone(&stop);
        let written = Arc::new(AtomicU64::new(0));
        let written_w = Arc::clone(&written);
        let path_w = path.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("crossvs-log".into())
            .spawn(move || -> Result<u64, LogError> {
                let io = |source| LogError::Io {
                    path: path_w.clone(),
                    source,
                };
                let mut last_sync = Instant::now();
                loop {
                    let stopping = stop_w.load(Ordering::Acquire);
                    let n = drain_into(&mut consumer, &mut writer)?;
                    if n > 0 {
                        written_w.store(writer.flush()?, Ordering::Release);
                        if last_sync.elapsed() >= SYNC_EVERY {
                            sync_file.sync_data().map_err(io)?;
                            last_sync = Instant::now();
                        }
                    }
                    if stopping {
                        break;
                    }
                    if n == 0 {
                        std::thread::sleep(Duration::from_millis(5));
                    }
                }
                drain_into(&mut consumer, &mut writer)?;
                written_w.store(writer.flush()?, Ordering::Release);
                let (buffered, records) = writer.finish()?;
                let file = buffered.into_inner().map_err(|e| io(e.into_error()))?;
                file.sync_all().map_err(io)?;
                Ok(records)
            })
            .map_err(io)?;
        Ok(Self {
            producer,
            stop,
            written,
            thread: Some(thread),
            path: path.to_path_buf(),
        })
    }

    /// Queues a record for the writer; false (counted) when the ring is full. Never blocks,
    /// never allocates.
    pub fn push(&mut self, record: &TickRecord) -> bool {
        self.producer.push(&LogEntry {
            record: *record,
            map: None,
        })
    }

    /// [`Self::push`] with the core's map points of this tick, for the log's 3D scene
    /// (the reconstructed car). Never blocks, never allocates.
    pub fn push_with_map(&mut self, record: &TickRecord, map: &KeypointSet) -> bool {
        self.producer.push(&LogEntry {
            record: *record,
            map: Some(*map),
        })
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.producer.dropped()
    }

    /// Records in the file so far: handed to the OS, readable by [`read_log`](super::read_log) even if this
    /// process dies now. Never blocks.
    pub fn written(&self) -> u64 {
        self.written.load(Ordering::Acquire)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// True once the writer thread stopped before [`Self::finish`]: a write failed (a full
    /// disk, the file-size limit) and records pushed from then on are not written;
    /// [`Self::finish`] returns the error. Never blocks.
    pub fn writer_failed(&self) -> bool {
        self.thread.as_ref().is_some_and(JoinHandle::is_finished)
    }

    /// Stops the writer after it drained the ring, finishes the file and returns what was
    /// written; any write, finish or sync error is returned (the log is then cut, and
    /// [`read_log`](super::read_log) reads the records before the cut).
    pub fn finish(mut self) -> Result<LogSummary, LogError> {
        self.join()
    }

    fn join(&mut self) -> Result<LogSummary, LogError> {
        self.stop.store(true, Ordering::Release);
        let Some(thread) = self.thread.take() else {
            return Ok(LogSummary::default());
        };
        let records = thread.join().map_err(|_| LogError::WriterPanicked {
            path: self.path.clone(),
        })??;
        Ok(LogSummary {
            records,
            dropped: self.producer.dropped(),
        })
    }
}

impl Drop for FlightLog {
    fn drop(&mut self) {
        if self.thread.is_some() {
            // Dropped without finish(): still finish, and never swallow the error.
            if let Err(e) = self.join() {
                eprintln!(
                    "ERROR: {e}; the flight log is cut after {} records",
                    self.written()
                );
            }
        }
    }
}

/// Writes a log with the given header and records (tools and tests; not real-time). Like
/// [`FlightLog::start`], it refuses a path that exists.
pub fn write_log(path: &Path, header: &LogHeader, records: &[TickRecord]) -> Result<(), LogError> {
    let file = create_new(path)?;
    let mut w = McapLogWriter::new(BufWriter::new(file), path, header)?;
    for r in records {
        w.write(r)?;
    }
    let (buffered, _) = w.finish()?;
    buffered
        .into_inner()
        .map_err(|e| LogError::Io {
            path: path.to_path_buf(),
            source: e.into_error(),
        })?
        .sync_all()
        .map_err(|source| LogError::Io {
            path: path.to_path_buf(),
            source,
        })
}
