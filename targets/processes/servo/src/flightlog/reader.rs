//! Reading a flight log back: linearly, record by record, every length checked before it
//! is trusted, up to the last whole record of a file cut anywhere.

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use super::header::{LogHeader, HEADER_NAME};
use super::record::{TICK_ENCODING, TICK_TOPIC};
use super::LogError;
use crossvs_tick_record::{TickRecord, RECORD_SIZE};

/// How a flight log file ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogEnd {
    /// The writer finished it: summary, footer and closing magic are there.
    Complete,
    /// The file stops before its end (the writer did not finish: a crash, a kill, a full
    /// disk); everything before `at_byte` was read.
    Cut {
        /// Tick records read, all of them whole.
        records: u64,
        /// Where the last whole MCAP record ends (for this build's unchunked logs, exactly).
        at_byte: u64,
        /// The file's length: more than `at_byte` when it stops inside a record.
        file_bytes: u64,
    },
}

impl LogEnd {
    /// True when the writer finished the file.
    pub fn is_complete(&self) -> bool {
        matches!(self, Self::Complete)
    }
}

impl std::fmt::Display for LogEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Self::Complete => f.write_str("log complete"),
            Self::Cut {
                records,
                at_byte,
                file_bytes,
            } => {
                write!(f, "log ends after record {records} at byte {at_byte}: ")?;
                if file_bytes > at_byte {
                    write!(
                        f,
                        "cut mid-record (a crash?), the last {} bytes are unreadable",
                        file_bytes - at_byte
                    )
                } else {
                    f.write_str("cut between records, no footer (a crash?)")
                }
            }
        }
    }
}

/// A flight log read back.
#[derive(Clone, Debug)]
pub struct LogContents {
    /// The header.
    pub header: LogHeader,
    /// Every whole tick record, in file order.
    pub records: Vec<TickRecord>,
    /// Whether the file was finished or where it was cut.
    pub end: LogEnd,
}

/// The records of a log as the linear reader yields them.
struct LogScan<'p> {
    path: &'p Path,
    header: Option<LogHeader>,
    tick_channel: Option<u16>,
    records: Vec<TickRecord>,
}

impl LogScan<'_> {
    fn fmt(&self, message: String) -> LogError {
        LogError::Format {
            path: self.path.to_path_buf(),
            message,
        }
    }

    /// A record as read: parsed when the log needs it, once its lengths are known to fit.
    fn raw(&mut self, opcode: u8, data: &[u8], fed: u64) -> Result<(), LogError> {
        use mcap::records::op;
        if !matches!(opcode, op::METADATA | op::CHANNEL | op::MESSAGE) {
            return Ok(());
        }
        if !lengths_fit(opcode, data) {
            return Err(self.fmt(format!(
                "record {opcode:#04x} ending at byte {fed}: a length field runs past the \
                 record (corrupt)"
            )));
        }
        let rec = mcap::parse_record(opcode, data).map_err(|source| LogError::Mcap {
            path: self.path.to_path_buf(),
            source,
        })?;
        self.record(rec)
    }

    fn record(&mut self, rec: mcap::records::Record<'_>) -> Result<(), LogError> {
        match rec {
            mcap::records::Record::Metadata(m) if m.name == HEADER_NAME => {
                if self.header.is_some() {
                    return Err(self.fmt("two headers".into()));
                }
                self.header = Some(LogHeader::from_metadata(&m.metadata, self.path)?);
            }
            mcap::records::Record::Channel(c) if c.topic == TICK_TOPIC => {
                if c.message_encoding != TICK_ENCODING {
                    return Err(self.fmt(format!(
                        "channel {TICK_TOPIC} has encoding {}, expected {TICK_ENCODING}",
                        c.message_encoding
                    )));
                }
                self.tick_channel = Some(c.id);
            }
            mcap::records::Record::Message { header: h, data } => {
                if Some(h.channel_id) != self.tick_channel {
                    return Ok(());
                }
                if self.header.is_none() {
                    return Err(self.fmt("a tick record comes before the header".into()));
                }
                let r = TickRecord::decode(&data).ok_or_else(|| {
                    self.fmt(format!(
                        "tick record {} is {} bytes, expected {RECORD_SIZE}",
                        self.records.len(),
                        data.len()
                    ))
                })?;
                self.records.push(r);
            }
            _ => {}
        }
        Ok(())
    }
}

/// Whether every length-prefixed string of a metadata or channel record lies inside the
/// record (other records have none). mcap's parser reserves a string's declared length
/// before reading it, so one corrupt length field would ask for up to 4 GiB.
fn lengths_fit(opcode: u8, data: &[u8]) -> bool {
    fn u32_at(rest: &mut &[u8]) -> Option<usize> {
        let (n, tail) = rest.split_first_chunk::<4>()?;
        *rest = tail;
        usize::try_from(u32::from_le_bytes(*n)).ok()
    }
    fn string(rest: &mut &[u8]) -> Option<()> {
        let n = u32_at(rest)?;
        *rest = rest.get(n..)?;
        Some(())
    }
    fn map(rest: &mut &[u8]) -> Option<()> {
        let byte_len = u32_at(rest)?;
        let start = rest.len();
        while start - rest.len() < byte_len {
            string(rest)?;
            string(rest)?;
        }
        Some(())
    }
    let mut rest = data;
    match opcode {
        mcap::records::op::METADATA => string(&mut rest).and_then(|()| map(&mut rest)),
        mcap::records::op::CHANNEL => rest
            .get(4..)
            .map(|r| rest = r)
            .and_then(|()| string(&mut rest))
            .and_then(|()| string(&mut rest))
            .and_then(|()| map(&mut rest)),
        _ => Some(()),
    }
    .is_some()
}

/// The records of an uncompressed chunk record's body, `(opcode, data)` each, every
/// length checked against the chunk; an error for a compressed or corrupt chunk.
pub(super) fn chunk_records(data: &[u8]) -> Result<Vec<(u8, &[u8])>, String> {
    let corrupt = || "a length field runs past the chunk (corrupt)".to_string();
    // message_start_time, message_end_time, uncompressed_size (u64), uncompressed_crc (u32)
    let rest = data.get(28..).ok_or_else(corrupt)?;
    let (n, rest) = rest.split_first_chunk::<4>().ok_or_else(corrupt)?;
    let n = usize::try_from(u32::from_le_bytes(*n)).map_err(|_| corrupt())?;
    let (compression, rest) = rest.split_at_checked(n).ok_or_else(corrupt)?;
    if !compression.is_empty() {
        return Err(format!(
            "compressed ({}): this build reads uncompressed logs",
            String::from_utf8_lossy(compression)
        ));
    }
    let (n, rest) = rest.split_first_chunk::<8>().ok_or_else(corrupt)?;
    let n = usize::try_from(u64::from_le_bytes(*n)).map_err(|_| corrupt())?;
    let mut rest = rest.get(..n).ok_or_else(corrupt)?;
    let mut records = Vec::new();
    while let Some((&opcode, tail)) = rest.split_first() {
        let (len, tail) = tail.split_first_chunk::<8>().ok_or_else(corrupt)?;
        let len = usize::try_from(u64::from_le_bytes(*len)).map_err(|_| corrupt())?;
        let (record, tail) = tail.split_at_checked(len).ok_or_else(corrupt)?;
        records.push((opcode, record));
        rest = tail;
    }
    Ok(records)
}

/// Longest MCAP record a flight log holds (the header with a large config is a few KiB): a
/// longer one is corruption, reported as such rather than read to the end of the file.
const MAX_MCAP_RECORD: usize = 64 << 20;

/// Reads a flight log: the header and the tick records (the JSON channel is skipped).
///
/// The file is read record by record from its start (the summary and footer are not
/// needed), so a log cut at any byte reads back up to its last whole record, with
/// [`LogContents::end`] saying where it ends. A file cut before its header is an error.
pub fn read_log(path: &Path) -> Result<LogContents, LogError> {
    let io = |source| LogError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io)?;
    let file_bytes = file.metadata().map_err(io)?.len();
    read_log_from(BufReader::with_capacity(1 << 16, file), file_bytes, path)
}

/// [`read_log`] on a log held in memory (`path` names it in errors): the same reader, for
/// logs that did not come from a file and for the fuzz targets.
pub fn read_log_bytes(bytes: &[u8], path: &Path) -> Result<LogContents, LogError> {
    read_log_from(bytes, bytes.len() as u64, path)
}

/// [`read_log`] on `file_bytes` bytes from `input` (`path` names them in errors).
pub(super) fn read_log_from<R: Read>(
    mut input: R,
    file_bytes: u64,
    path: &Path,
) -> Result<LogContents, LogError> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let io = |source| LogError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mcap_error = |source| LogError::Mcap {
        path: path.to_path_buf(),
        source,
    };
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(MAX_MCAP_RECORD)
            .with_emit_chunks(true),
    );
    let mut scan = LogScan {
        path,
        header: None,
        tick_channel: None,
        records: Vec::new(),
    };
    // Bytes handed to the reader. It asks for exactly what its next record needs and is
    // given no more, so when it yields a record, `fed` is where that record ends.
    let mut fed = 0u64;
    let mut last_end = 0u64;
    let mut footer = false;
    let end = loop {
        let Some(event) = reader.next_event() else {
            // Only after the closing magic.
            break if footer {
                LogEnd::Complete
            } else {
                LogEnd::Cut {
                    records: scan.records.len() as u64,
                    at_byte: last_end,
                    file_bytes,
                }
            };
        };
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let buf = reader.insert(need.min(1 << 16));
                let n = loop {
                    match input.read(buf) {
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        other => break other.map_err(io)?,
                    }
                };
                reader.notify_read(n);
                fed += n as u64;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                use mcap::records::op;
                last_end = fed;
                // Only the records the log needs are parsed (the summary's indexes and
                // statistics are skipped), and only once their lengths are known to fit.
                match opcode {
                    op::FOOTER => footer = true,
                    // Logs of earlier builds are chunked (uncompressed): their records are
                    // walked here, each length checked against the chunk (mcap's reader
                    // subtracts an inner record's length from the chunk's unchecked).
                    op::CHUNK => {
                        let records = chunk_records(data)
                            .map_err(|m| scan.fmt(format!("chunk ending at byte {fed}: {m}")))?;
                        for (opcode, data) in records {
                            scan.raw(opcode, data, fed)?;
                        }
                    }
                    _ => scan.raw(opcode, data, fed)?,
                }
            }
            Err(mcap::McapError::UnexpectedEof) => {
                break LogEnd::Cut {
                    records: scan.records.len() as u64,
                    at_byte: last_end,
                    file_bytes,
                }
            }
            Err(e) => return Err(mcap_error(e)),
        }
    };
    let Some(header) = scan.header else {
        return Err(scan.fmt(match end {
            LogEnd::Complete => "no crossvs.header metadata record".into(),
            LogEnd::Cut { .. } => format!(
                "the file ends at byte {file_bytes}, before its crossvs.header record is whole \
                 (cut: a crash?)"
            ),
        }));
    };
    Ok(LogContents {
        header,
        records: scan.records,
        end,
    })
}
