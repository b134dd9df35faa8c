//! The tick channel of the flight log: its topic, encoding and schema. The record itself
//! (fields, byte layout, codec) is `crossvs-tick-record`'s, shared with every replay.

use crossvs_tick_record::TICK_LAYOUT;

/// Topic of the raw tick records.
pub const TICK_TOPIC: &str = "crossvs/tick";
/// Message encoding of the raw tick records.
pub const TICK_ENCODING: &str = "crossvs-tick-le";
/// Schema name of the tick channel (schema encoding [`TICK_SCHEMA_ENCODING`], data
/// [`layout_text`]).
pub(super) const TICK_SCHEMA: &str = "crossvs/TickRecord/v1";
/// Schema encoding of the tick channel: the field list of [`TICK_LAYOUT`].
pub(super) const TICK_SCHEMA_ENCODING: &str = "crossvs-layout";

/// [`TICK_LAYOUT`] as text, one `field: type` a line (the tick schema's data).
pub(super) fn layout_text() -> String {
    TICK_LAYOUT
        .iter()
        .map(|(n, t)| format!("{n}: {t}"))
        .collect::<Vec<_>>()
        .join("\n")
}
