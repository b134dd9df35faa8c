//! What a vehicle link does with the vehicle when the servo stops (`on_exit` of
//! `[link.bebop]` and `[link.mavlink]`).

use serde::{Deserialize, Serialize};

/// `on_exit` (`[link.bebop]`, `[link.mavlink]`): what the link does with the vehicle when
/// the servo stops.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ExitAction {
    /// Land and wait until landed (default).
    #[default]
    Land,
    /// Hover in place (zero velocity) and leave the drone to its pilot.
    Hover,
}
