//! The ticks file (`tests/data/reference.ticks`): a log's tick records, byte for byte as
//! its `crossvs/tick` channel holds them, for replays that have no MCAP reader (the
//! Cortex-M7 image includes it). Layout: [`TICKS_MAGIC`], the record count and the record
//! size (u32 little-endian each), then the records.

use crate::codec::{TickRecord, RECORD_SIZE};

/// First bytes of a ticks file.
pub const TICKS_MAGIC: &[u8; 8] = b"CVSTICK1";

/// Bytes before the first record.
pub const TICKS_HEADER_SIZE: usize = 16;

/// The header of a ticks file holding `count` records of this layout.
pub fn ticks_header(count: u32) -> [u8; TICKS_HEADER_SIZE] {
    let mut h = [0u8; TICKS_HEADER_SIZE];
    h[..8].copy_from_slice(TICKS_MAGIC);
    h[8..12].copy_from_slice(&count.to_le_bytes());
    h[12..].copy_from_slice(&(RECORD_SIZE as u32).to_le_bytes());
    h
}

/// Why a ticks file cannot be read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TicksError {
    /// Not a ticks file.
    BadMagic,
    /// Its records are not this layout's size.
    RecordSize(u32),
    /// Shorter than its header says.
    Truncated,
}

/// The records of a ticks file, checked and counted.
pub struct Ticks<'a> {
    records: &'a [u8],
    count: usize,
}

impl<'a> Ticks<'a> {
    /// Checks the header and the length.
    pub fn new(file: &'a [u8]) -> Result<Self, TicksError> {
        let (Some(magic), Some(count), Some(size), Some(records)) = (
            file.get(..8),
            file.get(8..12),
            file.get(12..16),
            file.get(TICKS_HEADER_SIZE..),
        ) else {
            return Err(TicksError::BadMagic);
        };
        if magic != TICKS_MAGIC {
            return Err(TicksError::BadMagic);
        }
        let le = |b: &[u8]| u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        let (count, size) = (le(count) as usize, le(size));
        if size as usize != RECORD_SIZE {
            return Err(TicksError::RecordSize(size));
        }
        if records.len() / RECORD_SIZE < count {
            return Err(TicksError::Truncated);
        }
        Ok(Self { records, count })
    }

    /// Number of records.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Whether the file holds no record.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The records in order.
    pub fn iter(&self) -> impl Iterator<Item = TickRecord> + 'a {
        self.records
            .chunks_exact(RECORD_SIZE)
            .take(self.count)
            .filter_map(TickRecord::decode)
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec::Vec;

    use super::*;

    fn file(records: &[TickRecord]) -> Vec<u8> {
        let mut out = ticks_header(records.len() as u32).to_vec();
        let mut buf = [0u8; RECORD_SIZE];
        for r in records {
            r.encode(&mut buf);
            out.extend_from_slice(&buf);
        }
        out
    }

    #[test]
    fn a_written_file_reads_back_its_records() {
        let records: Vec<TickRecord> = (0..3)
            .map(|i| TickRecord {
                tick: i,
                now_ns: 1000 * i + 7,
                ..TickRecord::default()
            })
            .collect();
        let bytes = file(&records);
        let t = Ticks::new(&bytes).unwrap();
        assert_eq!(t.len(), 3);
        // Compared as bytes: the default outputs hold NaN.
        let back: Vec<TickRecord> = t.iter().collect();
        assert_eq!(file(&back), bytes);
        assert_eq!(back[2].now_ns, 2007);
        assert!(Ticks::new(&file(&[])).unwrap().is_empty());
    }

    #[test]
    fn bad_files_are_refused_with_the_reason() {
        let good = file(&[TickRecord::default(), TickRecord::default()]);
        assert_eq!(Ticks::new(&good[..10]).err(), Some(TicksError::BadMagic));
        let mut magic = good.clone();
        magic[0] ^= 1;
        assert_eq!(Ticks::new(&magic).err(), Some(TicksError::BadMagic));
        let mut size = good.clone();
        size[12..16].copy_from_slice(&(RECORD_SIZE as u32 - 8).to_le_bytes());
        assert_eq!(
            Ticks::new(&size).err(),
            Some(TicksError::RecordSize(RECORD_SIZE as u32 - 8))
        );
        assert_eq!(
            Ticks::new(&good[..good.len() - 1]).err(),
            Some(TicksError::Truncated)
        );
        let mut count = good.clone();
        count[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(Ticks::new(&count).err(), Some(TicksError::Truncated));
    }
}
