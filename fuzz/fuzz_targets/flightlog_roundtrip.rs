//! The flight log's writer and reader against each other. The input, cut into
//! `RECORD_SIZE` chunks, is a sequence of tick records (every bit pattern is one); each
//! chunk decodes and re-encodes to itself; the records written with the fixed header read
//! back bit for bit; and the written file cut at any byte (the first input byte picks
//! where, as a crash would leave it) reads back as a prefix of the records, or as the
//! error for a file cut before its header.
#![no_main]

use std::io::Cursor;
use std::path::Path;

use crossvs_fuzz::fixed_header;
use crossvs_servo::flightlog::{read_log_bytes, LogEnd, McapLogWriter};
use crossvs_tick_record::{TickRecord, RECORD_SIZE};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&cut, body)) = data.split_first() else {
        return;
    };
    let records: Vec<TickRecord> = body
        .chunks_exact(RECORD_SIZE)
        .take(16)
        .map(|c| {
            let r = TickRecord::decode(c).expect("a whole chunk decodes");
            let mut again = [0u8; RECORD_SIZE];
            r.encode(&mut again);
            assert!(again[..] == *c, "a record must re-encode to its bytes");
            r
        })
        .collect();
    let path = Path::new("fuzz.mcap");
    let header = fixed_header();
    let mut w = McapLogWriter::new(Cursor::new(Vec::new()), path, &header)
        .expect("writing to memory cannot fail");
    for r in &records {
        w.write(r).expect("writing to memory cannot fail");
    }
    let (out, _) = w.finish().expect("writing to memory cannot fail");
    let bytes = out.into_inner();

    let log = read_log_bytes(&bytes, path).expect("a written log reads back");
    assert!(log.end.is_complete());
    assert_eq!(log.header.config_toml, header.config_toml);
    let same = |a: &TickRecord, b: &TickRecord| {
        let (mut x, mut y) = ([0u8; RECORD_SIZE], [0u8; RECORD_SIZE]);
        a.encode(&mut x);
        b.encode(&mut y);
        x == y
    };
    assert_eq!(log.records.len(), records.len());
    assert!(log.records.iter().zip(&records).all(|(a, b)| same(a, b)));

    // Cut where the first byte says (scaled over the file).
    let at = bytes.len() * usize::from(cut) / 255;
    match read_log_bytes(&bytes[..at], path) {
        Ok(part) => {
            assert!(part.records.len() <= records.len());
            assert!(part.records.iter().zip(&records).all(|(a, b)| same(a, b)));
            match part.end {
                LogEnd::Complete => assert_eq!(at, bytes.len()),
                LogEnd::Cut {
                    records: n,
                    at_byte,
                    file_bytes,
                } => {
                    assert_eq!(n as usize, part.records.len());
                    assert!(at_byte <= file_bytes && file_bytes == at as u64);
                }
            }
        }
        Err(e) => assert!(at < bytes.len(), "the whole file must read: {e}"),
    }
});
