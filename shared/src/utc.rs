//! Dates in UTC from Unix seconds, on the `time` crate's calendar: the one
//! date formatting of mlrl (the ratings export, the sweep's log lines).

use time::format_description::BorrowedFormatItem;
use time::macros::format_description;

/// ISO 8601, `2024-01-02T03:04:05Z` (the ratings export).
pub const ISO_8601: &[BorrowedFormatItem<'static>] =
    format_description!("[year]-[month]-[day]T[hour]:[minute]:[second]Z");

/// `2026-12-13 19:51:22 UTC` (log lines).
pub const LOG: &[BorrowedFormatItem<'static>] =
    format_description!("[year]-[month]-[day] [hour]:[minute]:[second] UTC");

/// `unix` seconds in `format`; seconds past the calendar's year 9999 print
/// as `N s after the Unix epoch`.
pub fn utc(unix: u64, format: &[BorrowedFormatItem<'_>]) -> String {
    i64::try_from(unix)
        .ok()
        .and_then(|u| time::OffsetDateTime::from_unix_timestamp(u).ok())
        .and_then(|t| t.format(format).ok())
        .unwrap_or_else(|| format!("{unix} s after the Unix epoch"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_dates() {
        assert_eq!(utc(0, LOG), "1970-01-01 00:00:00 UTC");
        assert_eq!(utc(951_782_400, LOG), "2000-02-29 00:00:00 UTC");
        assert_eq!(utc(1_797_191_482, LOG), "2026-12-13 19:51:22 UTC");
        assert_eq!(utc(253_402_300_799, LOG), "9999-12-31 23:59:59 UTC");
        assert_eq!(
            utc(u64::MAX, LOG),
            "18446744073709551615 s after the Unix epoch"
        );
    }

    #[test]
    fn iso_dates() {
        assert_eq!(utc(0, ISO_8601), "1970-01-01T00:00:00Z");
        assert_eq!(utc(1_704_164_645, ISO_8601), "2024-01-02T03:04:05Z");
        // A leap day, and the last second of a century leap year.
        assert_eq!(utc(1_709_164_800, ISO_8601), "2024-02-29T00:00:00Z");
        assert_eq!(utc(978_307_199, ISO_8601), "2000-12-31T23:59:59Z");
        assert_eq!(utc(951_782_400, ISO_8601), "2000-02-29T00:00:00Z");
        assert_eq!(utc(4_107_542_400, ISO_8601), "2100-03-01T00:00:00Z");
    }
}
