//! Every individual rating out of the store, for analysis: CSV (RFC 4180,
//! the `csv` crate's writer, CRLF line ends) or JSON Lines. Each rating has its segment id, task, rater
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
//!
//! An export names every rater: [`export_to_file`] writes it readable by its
//! owner only (0600), as the rating database is.

use crate::store::{RatingRow, Store};
use mlrl_shared::utc::{utc, ISO_8601};
use serde::Serialize;
use std::borrow::Cow;
use std::io::Write;
use std::path::Path;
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
            time: utc(row.created_unix, ISO_8601),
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

/// [`export`] into the file at `path` (made or replaced), mode 0600 on
/// Unix whatever it was before; returns how many ratings.
pub fn export_to_file(store: &Store, format: ExportFormat, path: &Path) -> anyhow::Result<usize> {
    let mut buf = Vec::new();
    let n = export(store, format, &mut buf)?;
    let mut opts = std::fs::OpenOptions::new();
    opts.write(true).create(true).truncate(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut opts, 0o600);
    let mut f = opts.open(path)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        f.set_permissions(std::fs::Permissions::from_mode(0o600))?;
    }
    f.write_all(&buf)?;
    f.sync_all()?;
    Ok(n)
}

/// Writes `rows` to `out` in `format`.
pub fn write_rows(
    rows: &[RatingRow],
    format: ExportFormat,
    out: &mut dyn Write,
) -> std::io::Result<()> {
    match format {
        ExportFormat::Csv => {
            let mut csv = csv::WriterBuilder::new()
                .terminator(csv::Terminator::CRLF)
                .from_writer(&mut *out);
            csv.write_record(["segment_id", "task", "rater", "class", "time", "unix"])?;
            for row in rows {
                let l = Line::of(row);
                csv.write_record([
                    &*defuse_formula(l.segment_id),
                    &*defuse_formula(l.task),
                    &*defuse_formula(l.rater),
                    &l.class.to_string(),
                    &l.time,
                    &l.unix.to_string(),
                ])?;
            }
            csv.flush()?;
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

/// `s` with a leading `'` when it begins with a character that starts a
/// spreadsheet formula (`=`, `+`, `-`, `@`, tab, CR); as it is otherwise.
pub fn defuse_formula(s: &str) -> Cow<'_, str> {
    if s.starts_with(['=', '+', '-', '@', '\t', '\r']) {
        format!("'{s}").into()
    } else {
        s.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CSV of one rating by `rater` of segment `id`.
    fn csv_of(id: &str, rater: &str) -> String {
        let row = RatingRow {
            segment_id: id.into(),
            task: "walker-walk".into(),
            rater: rater.into(),
            class: 2,
            created_unix: 1_704_164_645,
        };
        let mut out = Vec::new();
        write_rows(&[row], ExportFormat::Csv, &mut out).unwrap();
        String::from_utf8(out).unwrap()
    }

    /// The fields of `csv_of`'s row before the task, as written.
    fn rater_field(rater: &str) -> String {
        let text = csv_of("s1", rater);
        let row = text.split_once("\r\n").unwrap().1;
        let row = row.strip_prefix("s1,walker-walk,").unwrap();
        row.strip_suffix(",2,2024-01-02T03:04:05Z,1704164645\r\n")
            .unwrap()
            .to_string()
    }

    #[test]
    fn csv_quoting() {
        assert_eq!(
            csv_of("s1", "alice"),
            "segment_id,task,rater,class,time,unix\r\n\
             s1,walker-walk,alice,2,2024-01-02T03:04:05Z,1704164645\r\n"
        );
        assert_eq!(rater_field("Smith, J."), "\"Smith, J.\"");
        assert_eq!(rater_field("say \"hi\""), "\"say \"\"hi\"\"\"");
        assert_eq!(rater_field("a\nb"), "\"a\nb\"");
        // RFC 4180: spaces are part of a field, unquoted.
        assert_eq!(rater_field(" x "), " x ");
    }

    #[test]
    fn csv_formulas_are_defused() {
        assert_eq!(rater_field("=1+2"), "'=1+2");
        assert_eq!(rater_field("+cmd"), "'+cmd");
        assert_eq!(rater_field("-2"), "'-2");
        assert_eq!(rater_field("@SUM(A1)"), "'@SUM(A1)");
        assert_eq!(rater_field("\tx"), "'\tx");
        assert_eq!(rater_field("\rx"), "\"'\rx\"");
        assert_eq!(
            rater_field("=HYPERLINK(\"http://x\",\"y\")"),
            "\"'=HYPERLINK(\"\"http://x\"\",\"\"y\"\")\""
        );
        // Inside a name, the characters are harmless.
        assert_eq!(rater_field("Ada-Lovelace"), "Ada-Lovelace");
        assert!(csv_of("-s1", "a").contains("\r\n'-s1,walker-walk,a,"));
        // JSON Lines has the name as stored.
        let row = RatingRow {
            segment_id: "s1".into(),
            task: "walker-walk".into(),
            rater: "=1+2".into(),
            class: 0,
            created_unix: 0,
        };
        let mut out = Vec::new();
        write_rows(&[row], ExportFormat::Jsonl, &mut out).unwrap();
        assert!(String::from_utf8(out)
            .unwrap()
            .contains("\"rater\":\"=1+2\""));
    }

    #[test]
    fn formats_parse() {
        assert_eq!("csv".parse::<ExportFormat>(), Ok(ExportFormat::Csv));
        assert_eq!("jsonl".parse::<ExportFormat>(), Ok(ExportFormat::Jsonl));
        assert!("xml".parse::<ExportFormat>().is_err());
    }
}
