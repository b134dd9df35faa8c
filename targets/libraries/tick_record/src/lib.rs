//! The tick record: what one tick of the servo gave the core, what the core gave back and
//! the host's timings, as fixed-size little-endian bytes ([`TickRecord::encode`],
//! [`TickRecord::decode`], the field order of [`TICK_LAYOUT`]). The flight log
//! (`crossvs-servo`) stores these bytes; replay on any machine, the Cortex-M7 replay
//! included, decodes them with this crate and compares the core's outputs field by field
//! ([`first_difference`]), so the writer, the readers and the comparison share one
//! definition of the layout.
//!
//! `#![no_std]` and allocation-free: it builds for bare metal beside `firmware_core`.
#![no_std]
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod codec;
mod compare;
mod outputs;
mod ticks;

pub use codec::{TickRecord, RECORD_SIZE, TICK_LAYOUT};
pub use compare::{first_difference, Difference, Field, FieldBits, FieldName, OUTPUT_FIELDS};
pub use outputs::{pose_from_array, pose_to_array, CoreOutputs, Delivery};
pub use ticks::{ticks_header, Ticks, TicksError, TICKS_HEADER_SIZE, TICKS_MAGIC};
