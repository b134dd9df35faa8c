//! The checks several messages share: finite values, 0/1 flags, the unit interval, a
//! non-empty image, and the header of a stamped message (schema version, publish time not
//! before capture time, capture time not going backwards) with its error texts. Crate
//! private: each message's `validate` calls these and reports its own typed error.

use core::fmt;

use crate::SCHEMA_VERSION;

/// True when no value is NaN or infinite.
pub(crate) fn all_finite(values: impl IntoIterator<Item = f64>) -> bool {
    values.into_iter().all(f64::is_finite)
}

/// True when a 0/1 flag holds 0 or 1.
pub(crate) const fn is_flag(value: u32) -> bool {
    value <= 1
}

/// True when `value` lies in [0, 1] (false for NaN).
pub(crate) fn in_unit_interval(value: f32) -> bool {
    (0.0..=1.0).contains(&value)
}

/// True when an image has no pixels (its width or height is zero).
pub(crate) const fn is_empty_image(width_px: u32, height_px: u32) -> bool {
    width_px == 0 || height_px == 0
}

/// The error type of a stamped message ([`KeypointFrame`](crate::KeypointFrame),
/// [`CameraFrame`](crate::CameraFrame)): one variant per header check, built by
/// [`check_schema_version`] and [`check_times`]. Implemented with [`header_error!`].
pub(crate) trait HeaderError: Sized {
    /// `schema_version` is not [`SCHEMA_VERSION`].
    fn wrong_schema_version(found: u32) -> Self;
    /// Published before it was captured.
    fn published_before_capture() -> Self;
    /// Captured before the previously accepted frame.
    fn time_went_backwards(previous_ns: u64, found_ns: u64) -> Self;
}

/// Implements [`HeaderError`] for an error enum with the variants
/// `WrongSchemaVersion { found }`, `PublishedBeforeCapture` and
/// `TimeWentBackwards { previous_ns, found_ns }`.
macro_rules! header_error {
    ($error:ty) => {
        impl $crate::validate::HeaderError for $error {
            fn wrong_schema_version(found: u32) -> Self {
                Self::WrongSchemaVersion { found }
            }

            fn published_before_capture() -> Self {
                Self::PublishedBeforeCapture
            }

            fn time_went_backwards(previous_ns: u64, found_ns: u64) -> Self {
                Self::TimeWentBackwards {
                    previous_ns,
                    found_ns,
                }
            }
        }
    };
}
pub(crate) use header_error;

/// `schema_version` must equal [`SCHEMA_VERSION`].
pub(crate) fn check_schema_version<E: HeaderError>(schema_version: u32) -> Result<(), E> {
    if schema_version != SCHEMA_VERSION {
        return Err(E::wrong_schema_version(schema_version));
    }
    Ok(())
}

/// Publish time not before capture time, and capture time not before that of the previously
/// accepted frame (`previous_capture_ns`), checked in that order.
pub(crate) fn check_times<E: HeaderError>(
    capture_time_ns: u64,
    publish_time_ns: u64,
    previous_capture_ns: Option<u64>,
) -> Result<(), E> {
    if publish_time_ns < capture_time_ns {
        return Err(E::published_before_capture());
    }
    if let Some(previous_ns) = previous_capture_ns {
        if capture_time_ns < previous_ns {
            return Err(E::time_went_backwards(previous_ns, capture_time_ns));
        }
    }
    Ok(())
}

/// The text of [`HeaderError::wrong_schema_version`].
pub(crate) fn write_wrong_schema_version(f: &mut fmt::Formatter<'_>, found: u32) -> fmt::Result {
    write!(f, "schema version {found}, expected {SCHEMA_VERSION}")
}

/// The text of [`HeaderError::published_before_capture`].
pub(crate) const PUBLISHED_BEFORE_CAPTURE: &str = "published before it was captured";

/// The text of [`HeaderError::time_went_backwards`].
pub(crate) fn write_time_went_backwards(
    f: &mut fmt::Formatter<'_>,
    previous_ns: u64,
    found_ns: u64,
) -> fmt::Result {
    write!(
        f,
        "capture time {found_ns} ns is before the previous frame's {previous_ns} ns"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq)]
    enum Fault {
        WrongSchemaVersion { found: u32 },
        PublishedBeforeCapture,
        TimeWentBackwards { previous_ns: u64, found_ns: u64 },
    }
    header_error!(Fault);

    #[test]
    fn finite_flag_and_interval_checks() {
        assert!(all_finite([0.0, -1.5, f64::MAX]));
        assert!(all_finite([]));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(!all_finite([1.0, bad]));
        }
        assert!(is_flag(0) && is_flag(1) && !is_flag(2) && !is_flag(u32::MAX));
        assert!(in_unit_interval(0.0) && in_unit_interval(1.0) && in_unit_interval(0.5));
        assert!(!in_unit_interval(-0.01) && !in_unit_interval(1.01));
        assert!(!in_unit_interval(f32::NAN) && !in_unit_interval(f32::INFINITY));
        assert!(is_empty_image(0, 480) && is_empty_image(856, 0) && !is_empty_image(1, 1));
    }

    #[test]
    fn header_checks_report_through_the_message_error() {
        assert_eq!(check_schema_version::<Fault>(SCHEMA_VERSION), Ok(()));
        assert_eq!(
            check_schema_version::<Fault>(0),
            Err(Fault::WrongSchemaVersion { found: 0 })
        );
        assert_eq!(check_times::<Fault>(10, 10, Some(10)), Ok(()));
        assert_eq!(check_times::<Fault>(10, 11, None), Ok(()));
        assert_eq!(
            check_times::<Fault>(10, 9, Some(11)),
            Err(Fault::PublishedBeforeCapture)
        );
        assert_eq!(
            check_times::<Fault>(10, 12, Some(11)),
            Err(Fault::TimeWentBackwards {
                previous_ns: 11,
                found_ns: 10
            })
        );
    }
}
