//! Segments files: `segments_file::parse` on any text and `parse_line` on
//! each of its lines; whatever parses must validate and survive a write and
//! read back unchanged.

use mlrl_shared::segments_file::{self, SegmentRecord};

/// Panics on a finding.
pub fn check(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(segs) = segments_file::parse(text, "fuzz.jsonl") {
        for s in &segs {
            s.validate().expect("parse returns only valid segments");
            let _ = s.true_return();
            let line = serde_json::to_string(s).expect("a segment serialises");
            let back: SegmentRecord = segments_file::parse_line(&line, "again")
                .expect("a written segment reads back")
                .expect("not blank");
            assert_eq!(&back, s, "a segment survives a write and a read");
        }
    }
    for (i, line) in text.lines().enumerate() {
        let _ = segments_file::parse_line(line, &format!("fuzz.jsonl: line {}", i + 1));
    }
}
