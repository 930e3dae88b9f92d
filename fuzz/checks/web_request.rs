//! The web rater's request handling without a network: any bytes as a
//! request (`METHOD TARGET` line, `Name: value` header lines, a blank line,
//! the body), answered by `routes::handle` of two apps (a loopback bind
//! without invite, and a network bind with one) over a real store in a
//! temporary directory, plus the request parsers (cookies, query, ranges).
//! The store holds segments (`s0`..`s7`) but the apps none of their physics,
//! so no video is ever rendered.

use mlrl_raters::store::Store;
use mlrl_raters::video::VideoCache;
use mlrl_raters::web::access::Access;
use mlrl_raters::web::app::{add_to_store, App, Settings};
use mlrl_raters::web::http::{byte_range, percent_decode, Incoming};
use mlrl_raters::web::routes;
use mlrl_shared::config::{default_labels, Aggregate};
use mlrl_shared::segments_file::SegmentRecord;
use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::Duration;

const CLASSES: u32 = 4;
/// Ratings wanted of each segment: the most a store takes, so that the
/// segments stay to be rated.
const RATINGS: u32 = *mlrl_shared::config::RATINGS_PER_SEGMENT.end();

fn app(name: &str, bind: &str, invite: Option<&str>) -> App {
    // The regression test's scratch folder under target/, else /tmp.
    let tmp = option_env!("CARGO_TARGET_TMPDIR").map_or_else(std::env::temp_dir, PathBuf::from);
    let dir = tmp.join(format!("mlrl-fuzz-web-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let store = Store::open(&dir.join("ratings.sqlite"), Aggregate::Median).unwrap();
    let segments: Vec<SegmentRecord> = (0..8)
        .map(|i| SegmentRecord {
            id: format!("s{i}"),
            task: "cartpole-balance".into(),
            state_size: 1,
            states: vec![0.0; 50],
            rewards: vec![0.0; 50],
        })
        .collect();
    add_to_store(&store, &segments, CLASSES, RATINGS).unwrap();
    let settings = Settings {
        classes: CLASSES,
        labels: default_labels(CLASSES),
        ratings_per_segment: RATINGS,
        metrics_path: dir.join("rater_metrics.csv"),
        lease: Duration::from_secs(60),
    };
    App::new(
        store,
        VideoCache::new(&dir.join("videos")).unwrap(),
        Access::new([7; 32], bind.parse().unwrap(), invite.map(String::from)),
        settings,
    )
}

fn apps() -> &'static [App; 2] {
    static APPS: OnceLock<[App; 2]> = OnceLock::new();
    APPS.get_or_init(|| {
        [
            app("local", "127.0.0.1:8000", None),
            app("net", "0.0.0.0:8000", Some("fuzz-invite-code-1234")),
        ]
    })
}

/// The request that `data` spells, as the server would hand it over.
fn request(data: &[u8]) -> Incoming {
    let split = data
        .windows(2)
        .position(|w| w == b"\n\n")
        .map_or((data, &[][..]), |i| (&data[..i], &data[i + 2..]));
    let head = String::from_utf8_lossy(split.0);
    let mut lines = head.lines();
    let first = lines.next().unwrap_or("");
    let (method, target) = first.split_once(' ').unwrap_or((first, "/"));
    let mut req = Incoming::new(&method.to_ascii_uppercase(), target);
    for line in lines {
        if let Some((name, value)) = line.split_once(':') {
            req = req.with_header(name.trim(), value.trim());
        }
    }
    req.peer = Some([127, 0, 0, 1].into());
    req.with_body(split.1)
}

/// Panics on a finding.
pub fn check(data: &[u8]) {
    let req = request(data);
    for app in apps() {
        let reply = routes::handle(app, &req);
        assert!((200..600).contains(&reply.status), "{}", reply.status);
        let _ = reply.all_headers();
    }
    let _ = req.cookie("mlrl_rater");
    let _ = req.query_param("exclude");
    let _ = percent_decode(&req.path);
    for len in [0, 1, 4096, usize::MAX] {
        let _ = byte_range(req.header("range"), len);
    }
}
