//! The servo's loop body, one for every way the servo flies: the flight binary
//! (`crossvs-servo run`, over iceoryx2 and a real vehicle link) and the simulator's runs
//! (a simulated vehicle and a manual clock) both drive [`ServoHost`], so a fix to how a
//! tick treats frames, the link or the command is in both.
//!
//! - [`link`]: the [`VehicleLink`] trait the servo owns and every vehicle implements, and
//!   its small error;
//! - [`host`]: [`ServoHost`] (frames in, the link's state, one core tick, the command out,
//!   the tick's [`crossvs_tick_record::TickRecord`]) and the views of a record
//!   ([`telemetry`]).
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod host;
pub mod link;

pub use host::{
    build_servo, replay_tick, telemetry, tick_on_record, ServoHost, TickTiming, LINK_SEND_FAILED,
    LINK_STATE_FAILED,
};
pub use link::{LinkError, VehicleLink};
