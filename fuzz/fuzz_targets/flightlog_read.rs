//! Arbitrary bytes as an MCAP flight log through the servo's reader (`read_log_bytes`, the
//! code behind `read_log` and `crossvs-servo replay`): an error or the records, never a
//! panic or an unbounded allocation. What it reads round-trips: written again with the
//! flight-log writer and read back, the header and every record come back bit for bit.
#![no_main]

use std::io::Cursor;
use std::path::Path;

use crossvs_servo::flightlog::{read_log_bytes, McapLogWriter};
use crossvs_tick_record::RECORD_SIZE;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz.mcap");
    let Ok(log) = read_log_bytes(data, path) else {
        return;
    };
    let _ = log.header.check_compatible(path);
    let mut w = McapLogWriter::new(Cursor::new(Vec::new()), path, &log.header)
        .expect("writing to memory cannot fail");
    for r in &log.records {
        w.write(r).expect("writing to memory cannot fail");
    }
    let (out, n) = w.finish().expect("writing to memory cannot fail");
    assert_eq!(n, log.records.len() as u64);
    let again = read_log_bytes(out.get_ref(), path).expect("a written log reads back");
    assert!(again.end.is_complete());
    assert_eq!(again.records.len(), log.records.len());
    let (mut a, mut b) = ([0u8; RECORD_SIZE], [0u8; RECORD_SIZE]);
    for (x, y) in log.records.iter().zip(&again.records) {
        x.encode(&mut a);
        y.encode(&mut b);
        assert!(a == b, "a record changed through write and read");
    }
    let (h, g) = (&log.header, &again.header);
    assert_eq!(
        (h.format_version, h.schema_version, h.record_size),
        (g.format_version, g.schema_version, g.record_size)
    );
    assert_eq!(
        (&h.build_id, &h.config_toml, &h.config_path),
        (&g.build_id, &g.config_toml, &g.config_path)
    );
    let bits = |m: &firmware_core::category::KeypointSet| -> Vec<Option<[u64; 3]>> {
        m.iter()
            .map(|p| p.map(|p| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()]))
            .collect()
    };
    assert_eq!(bits(&h.source_model), bits(&g.source_model));
});
