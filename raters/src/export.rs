//! Every individual rating out of the store, for analysis: CSV (RFC 4180
//! quoting) or JSON Lines. Each rating has its segment id, task, rater
//! name, class (0 the lowest) and time, both ISO 8601 UTC and unix seconds:
//!
//! ```text
//! segment_id,task,rater,class,time,unix
//! s1,walker-walk,alice,2,2024-01-02T03:04:05Z,1704164645
//! ```
//!
//! ```text
//! {"segment_id":"s1","task":"walker-walk","rater":"alice","class":2,"time":"2024-01-02T03:04:05Z","unix":1704164645}
//! ```
//!
//! JSON Lines has the data as stored. In CSV, a field that a spreadsheet
//! would take for a formula (it begins with `=`, `+`, `-`, `@`, a tab or a
//! carriage return) gets a leading `'`, as OWASP advises against formula
//! injection: a rater named `=HYPERLINK(...)` is shown as text.

use crate::store::{RatingRow, Store};
use serde::Serialize;
use std::io::Write;
use std::str::FromStr;

/// The export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportFormat {
    Csv,
    Jsonl,
}

impl ExportFormat {
    /// The HTTP content type.
    pub fn content_type(self) -> &'static str {
        match self {
            ExportFormat::Csv => "text/csv; charset=utf-8",
            ExportFormat::Jsonl => "application/x-ndjson",
        }
    }

    /// The usual file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            ExportFormat::Csv => "csv",
            ExportFormat::Jsonl => "jsonl",
        }
    }
}

impl FromStr for ExportFormat {
    type Err = String;

    /// `"csv"` or `"jsonl"`.
    fn from_str(s: &str) -> Result<ExportFormat, String> {
        match s {
            "csv" => Ok(ExportFormat::Csv),
            "jsonl" => Ok(ExportFormat::Jsonl),
            other => Err(format!(
                "unknown export format {other:?}: use \"csv\" or \"jsonl\""
            )),
        }
    }
}

/// One exported line; field order is the column order.
#[derive(Serialize)]
struct Line<'a> {
    segment_id: &'a str,
    task: &'a str,
    rater: &'a str,
    class: u32,
    time: String,
    unix: u64,
}

impl<'a> Line<'a> {
    fn of(row: &'a RatingRow) -> Line<'a> {
        Line {
            segment_id: &row.segment_id,
            task: &row.task,
            rater: &row.rater,
            class: row.class,
            time: iso8601_utc(row.created_unix),
            unix: row.created_unix,
        }
    }
}

/// Writes every rating in `store` (by time, then arrival) to `out` in
/// `format`; returns how many.
pub fn export(store: &Store, format: ExportFormat, out: &mut dyn Write) -> anyhow::Result<usize> {
    let rows = store.ratings()?;
    write_rows(&rows, format, out)?;
    Ok(rows.len())
}

/// Writes `rows` to `out` in `format`.
pub fn write_rows(
    rows: &[RatingRow],
    format: ExportFormat,
    out: &mut dyn Write,
) -> std::io::Result<()> {
    match format {
        ExportFormat::Csv => {
            out.write_all(b"segment_id,task,rater,class,time,unix\r\n")?;
            for row in rows {
                let l = Line::of(row);
                write!(
                    out,
                    "{},{},{},{},{},{}\r\n",
                    csv_field(l.segment_id),
                    csv_field(l.task),
                    csv_field(l.rater),
                    l.class,
                    l.time,
                    l.unix
                )?;
            }
        }
        ExportFormat::Jsonl => {
            for row in rows {
                serde_json::to_writer(&mut *out, &Line::of(row))?;
                out.write_all(b"\n")?;
            }
        }
    }
    out.flush()
}

/// A CSV field (RFC 4180): quoted, with quotes doubled, when it holds a
/// comma, quote, CR or LF, or begins or ends with a space; a leading `'`
/// first when it begins with a character that starts a spreadsheet formula.
pub fn csv_field(s: &str) -> std::borrow::Cow<'_, str> {
    let s: std::borrow::Cow<'_, str> = if s.starts_with(['=', '+', '-', '@', '\t', '\r']) {
        format!("'{s}").into()
    } else {
        s.into()
    };
    let needs = s.contains([',', '"', '\r', '\n']) || s.starts_with(' ') || s.ends_with(' ');
    if needs {
        format!("\"{}\"", s.replace('"', "\"\"")).into()
    } else {
        s
    }
}

/// Unix seconds as ISO 8601 UTC, `YYYY-MM-DDThh:mm:ssZ`.
pub fn iso8601_utc(unix: u64) -> String {
    let days = (unix / 86_400) as i64;
    let secs = unix % 86_400;
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

/// The proleptic Gregorian date of `days` since 1970-01-01 (Howard
/// Hinnant's `civil_from_days`).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097); // [0, 146096]
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365; // [0, 399]
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100); // [0, 365]
    let mp = (5 * doy + 2) / 153; // [0, 11], March first
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iso_dates() {
        assert_eq!(iso8601_utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(iso8601_utc(1_704_164_645), "2024-01-02T03:04:05Z");
        // A leap day, and the last second of a century leap year.
        assert_eq!(iso8601_utc(1_709_164_800), "2024-02-29T00:00:00Z");
        assert_eq!(iso8601_utc(978_307_199), "2000-12-31T23:59:59Z");
        assert_eq!(iso8601_utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(iso8601_utc(4_107_542_400), "2100-03-01T00:00:00Z");
    }

    #[test]
    fn csv_quoting() {
        assert_eq!(csv_field("alice"), "alice");
        assert_eq!(csv_field("Smith, J."), "\"Smith, J.\"");
        assert_eq!(csv_field("say \"hi\""), "\"say \"\"hi\"\"\"");
        assert_eq!(csv_field("a\nb"), "\"a\nb\"");
        assert_eq!(csv_field(" x"), "\" x\"");
    }

    #[test]
    fn csv_formulas_are_defused() {
        assert_eq!(csv_field("=1+2"), "'=1+2");
        assert_eq!(csv_field("+cmd"), "'+cmd");
        assert_eq!(csv_field("-2"), "'-2");
        assert_eq!(csv_field("@SUM(A1)"), "'@SUM(A1)");
        assert_eq!(csv_field("\tx"), "'\tx");
        assert_eq!(
            csv_field("=HYPERLINK(\"http://x\",\"y\")"),
            "\"'=HYPERLINK(\"\"http://x\"\",\"\"y\"\")\""
        );
        // Inside a name, the characters are harmless.
        assert_eq!(csv_field("Ada-Lovelace"), "Ada-Lovelace");
        assert_eq!(csv_field("a0-e3-s12050"), "a0-e3-s12050");
    }

    #[test]
    fn formats_parse() {
        assert_eq!("csv".parse::<ExportFormat>(), Ok(ExportFormat::Csv));
        assert_eq!("jsonl".parse::<ExportFormat>(), Ok(ExportFormat::Jsonl));
        assert!("xml".parse::<ExportFormat>().is_err());
    }
}
