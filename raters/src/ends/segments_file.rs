//! [`SegmentsFile`]: a segments file (`mlrl_shared::segments_file`) as a
//! [`QuerySource`], read once (`--segments FILE`) or followed as it grows
//! (`--run-dir RUN`: `RUN/segments.jsonl`).

use super::QuerySource;
use mlrl_shared::segments_file::{self, SegmentRecord};
use mlrl_shared::InputError;
use std::collections::HashSet;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// A segments file, read once or followed.
///
/// A follower reads only the bytes appended since its last poll: it keeps
/// the offset it has read up to and the partial line after the last
/// newline (a line being written), so following a file reads each byte
/// once over a run. A bad line is reported once (with its line number) and
/// passed over; the segments read with it come with the next poll. A file
/// that shrank (replaced) is read again from its start; ids already yielded
/// are not yielded again.
pub struct SegmentsFile {
    path: PathBuf,
    follow: bool,
    seen: HashSet<String>,
    /// Bytes of the file read so far.
    offset: u64,
    /// What followed the last newline read.
    partial: Vec<u8>,
    /// Complete lines read so far (for line numbers).
    lines: usize,
    /// Bytes read from the file over the source's life.
    bytes_read: u64,
    /// Read by a poll that met an error, yielded by the next.
    pending: Vec<SegmentRecord>,
}

impl SegmentsFile {
    /// Reads `path` now (an error names the file and line); with `follow`,
    /// later polls pick up segments appended to it (the file need not exist
    /// yet, and a last line without its newline waits for it).
    pub fn open(
        path: &Path,
        follow: bool,
    ) -> Result<(SegmentsFile, Vec<SegmentRecord>), InputError> {
        let mut source = SegmentsFile {
            path: path.to_path_buf(),
            follow,
            seen: HashSet::new(),
            offset: 0,
            partial: Vec::new(),
            lines: 0,
            bytes_read: 0,
            pending: Vec::new(),
        };
        if !follow {
            let segments = segments_file::read(path)?;
            source.seen = segments.iter().map(|s| s.id.clone()).collect();
            return Ok((source, segments));
        }
        let (segments, errors) = source.read_new()?;
        if !errors.is_empty() {
            return Err(InputError(errors.join("; ")));
        }
        Ok((source, segments))
    }

    /// Bytes read from the file so far.
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read
    }

    /// The new complete lines' segments (ids not seen before) and the
    /// errors of bad lines.
    fn read_new(&mut self) -> Result<(Vec<SegmentRecord>, Vec<String>), InputError> {
        let shown = self.path.display().to_string();
        let cannot =
            |e: std::io::Error| InputError(format!("cannot read segments file {shown}: {e}"));
        let mut file = match std::fs::File::open(&self.path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Ok((Vec::new(), Vec::new()))
            }
            Err(e) => return Err(cannot(e)),
        };
        let len = file.metadata().map_err(cannot)?.len();
        if len < self.offset {
            // Replaced by a shorter file: read it from the start.
            self.offset = 0;
            self.partial.clear();
            self.lines = 0;
        }
        if len == self.offset {
            return Ok((Vec::new(), Vec::new()));
        }
        file.seek(SeekFrom::Start(self.offset)).map_err(cannot)?;
        let before = self.partial.len();
        file.take(len - self.offset)
            .read_to_end(&mut self.partial)
            .map_err(cannot)?;
        let n = (self.partial.len() - before) as u64;
        self.offset += n;
        self.bytes_read += n;
        let Some(end) = self.partial.iter().rposition(|&b| b == b'\n') else {
            return Ok((Vec::new(), Vec::new()));
        };
        let complete: Vec<u8> = self.partial.drain(..=end).collect();
        let (mut out, mut errors) = (Vec::new(), Vec::new());
        for line in complete[..end].split(|&b| b == b'\n') {
            self.lines += 1;
            let at = format!("{shown}: line {}", self.lines);
            let parsed = match std::str::from_utf8(line) {
                Ok(text) => segments_file::parse_line(text, &at),
                Err(e) => Err(InputError(format!("{at}: not UTF-8: {e}"))),
            };
            match parsed {
                Ok(Some(seg)) => {
                    if self.seen.insert(seg.id.clone()) {
                        out.push(seg);
                    }
                }
                Ok(None) => {}
                Err(e) => errors.push(e.0),
            }
        }
        Ok((out, errors))
    }
}

impl QuerySource for SegmentsFile {
    fn poll(&mut self) -> Result<Vec<SegmentRecord>, InputError> {
        if !self.follow {
            return Ok(Vec::new());
        }
        let (new, errors) = self.read_new()?;
        let mut out = std::mem::take(&mut self.pending);
        out.extend(new);
        if errors.is_empty() {
            Ok(out)
        } else {
            self.pending = out;
            Err(InputError(errors.join("; ")))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(id: &str) -> SegmentRecord {
        SegmentRecord {
            id: id.into(),
            task: "cartpole-balance".into(),
            state_size: 1,
            states: vec![0.0],
            rewards: vec![0.5],
        }
    }

    #[test]
    fn a_followed_file_yields_each_new_complete_line_once() {
        let dir = std::env::temp_dir().join(format!("mlrl-web-source-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("segments.jsonl");
        segments_file::write(&path, &[seg("a")]).unwrap();
        let (mut src, first) = SegmentsFile::open(&path, true).unwrap();
        assert_eq!(first, vec![seg("a")]);
        assert!(src.poll().unwrap().is_empty());
        let line = |s: &SegmentRecord| serde_json::to_string(s).unwrap();
        let half = line(&seg("c"));
        let text = format!("{}\n{}\n{}", line(&seg("a")), line(&seg("b")), &half[..10]);
        std::fs::write(&path, text).unwrap();
        assert_eq!(src.poll().unwrap(), vec![seg("b")]);
        let text = format!("{}\n{}\n{half}\n", line(&seg("a")), line(&seg("b")));
        std::fs::write(&path, text).unwrap();
        assert_eq!(src.poll().unwrap(), vec![seg("c")]);
        assert!(src.poll().unwrap().is_empty());

        assert_eq!(src.bytes_read(), std::fs::metadata(&path).unwrap().len());

        let (mut once, _) = SegmentsFile::open(&path, false).unwrap();
        std::fs::write(&path, format!("{}\n", line(&seg("d")))).unwrap();
        assert!(once.poll().unwrap().is_empty());
    }

    /// Each poll reads what was appended since the last, not the file:
    /// bytes read stay equal to the file's length however many polls.
    #[test]
    fn a_follower_reads_only_what_was_appended() {
        use std::io::Write;
        let dir = std::env::temp_dir().join(format!("mlrl-web-append-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("segments.jsonl");
        let _ = std::fs::remove_file(&path);
        let (mut src, first) = SegmentsFile::open(&path, true).unwrap();
        assert!(first.is_empty(), "the file need not exist yet");
        let line = |id: &str| format!("{}\n", serde_json::to_string(&seg(id)).unwrap());
        let append = |text: &str| {
            let mut f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .unwrap();
            f.write_all(text.as_bytes()).unwrap();
        };
        let mut total = 0u64;
        for round in 0..50 {
            let ids: Vec<String> = (0..3).map(|k| format!("r{round}-{k}")).collect();
            let text: String = ids.iter().map(|id| line(id)).collect();
            append(&text);
            total += text.len() as u64;
            let got: Vec<String> = src.poll().unwrap().into_iter().map(|s| s.id).collect();
            assert_eq!(got, ids);
            assert_eq!(src.bytes_read(), total, "round {round}: only the new bytes");
        }
        assert!(src.poll().unwrap().is_empty());
        assert_eq!(src.bytes_read(), total, "nothing new, nothing read");
        // A line being written: its first half now, the rest later.
        let whole = line("late");
        let (head, tail) = whole.split_at(20);
        append(head);
        assert!(src.poll().unwrap().is_empty());
        append(tail);
        assert_eq!(src.poll().unwrap(), vec![seg("late")]);
        total += whole.len() as u64;
        assert_eq!(src.bytes_read(), total, "the half line was read once");
        // A bad line is reported once with its line number and passed over;
        // what came with it is yielded by the next poll.
        append(&format!("{{\"id\":\"x\"}}\n{}", line("after")));
        let err = src.poll().unwrap_err().0;
        assert!(
            err.contains("line 152:") && err.contains("missing field"),
            "{err}"
        );
        assert_eq!(src.poll().unwrap(), vec![seg("after")]);
        assert!(src.poll().unwrap().is_empty());
        // A replaced (shorter) file is read from its start, new ids only.
        std::fs::write(&path, format!("{}{}", line("r0-0"), line("fresh"))).unwrap();
        assert_eq!(src.poll().unwrap(), vec![seg("fresh")]);
    }
}
