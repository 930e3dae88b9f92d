//! The web rater end to end: the `mlrl-rater` binary on a free port with a
//! segments file of real cartpole-balance physics states, talked to over
//! plain TCP (a rating flow, every kind of bad request, a restart that loses
//! nothing, the export, the command line's errors) and driven by headless
//! Chromium through playwright-core (`tests/web/rate.mjs`: sign in, watch the
//! video play, press a key, the rating arrives — also across a restart).
//!
//! The browser tests need what `scripts/setup.sh` installs: Chromium,
//! `.deps/node/node_modules/playwright-core`, ffmpeg and EGL for the videos.
//! `MLRL_WEB_SCREENSHOT=PATH` saves the page as the browser test sees it.

use mlrl_actors::Env;
use mlrl_shared::seeding::{rng, Purpose};
use mlrl_shared::segments_file::{self, SegmentRecord};
use rand::Rng;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_mlrl-rater");

// --- fixtures ---------------------------------------------------------------

/// `n` segments of `steps` steps from one cartpole-balance episode with
/// uniform random actions: the physics state before each step.
fn cartpole_segments(n: usize, steps: usize) -> Vec<SegmentRecord> {
    let mut env = Env::new("cartpole-balance").expect("cartpole-balance builds");
    let mut init = rng(7, Purpose::EnvInit(0));
    let mut actions = rng(7, Purpose::Actions(0));
    let mut obs = vec![0.0; env.obs_dim()];
    env.reset(&mut init, &mut obs);
    let mut action = vec![0.0; env.action_dim()];
    (0..n)
        .map(|i| {
            let mut seg = SegmentRecord {
                id: format!("cp-{i}"),
                task: "cartpole-balance".into(),
                state_size: env.physics().state_size(),
                states: Vec::new(),
                rewards: Vec::new(),
            };
            for _ in 0..steps {
                seg.states.extend(env.physics().state());
                for a in &mut action {
                    *a = actions.gen_range(-1.0..=1.0);
                }
                seg.rewards.push(env.step(&action, &mut obs).reward);
            }
            seg
        })
        .collect()
}

/// A fresh directory for one test, with a segments file of `n` segments.
fn scratch(name: &str, n: usize) -> (PathBuf, PathBuf) {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("web-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("segments.jsonl");
    segments_file::write(&file, &cartpole_segments(n, 50)).unwrap();
    (dir, file)
}

/// A running `mlrl-rater web`; killed (SIGKILL) when dropped.
struct Server {
    child: Child,
    addr: String,
    _stdout: BufReader<ChildStdout>,
}

impl Server {
    fn start(args: &[&str]) -> Server {
        let mut child = Command::new(BIN)
            .arg("web")
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("mlrl-rater starts");
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        stdout.read_line(&mut line).unwrap();
        let addr = line
            .trim()
            .strip_prefix("listening on http://")
            .and_then(|s| s.strip_suffix('/'))
            .unwrap_or_else(|| panic!("first line: {line:?}"))
            .to_string();
        Server {
            child,
            addr,
            _stdout: stdout,
        }
    }

    fn port(&self) -> &str {
        self.addr.rsplit(':').next().unwrap()
    }

    fn get(&self, path: &str, cookie: Option<&str>) -> Resp {
        let mut h = vec![];
        if let Some(c) = cookie {
            h.push(("Cookie", c.to_string()));
        }
        request(&self.addr, "GET", path, &h, b"")
    }

    /// A POST as the page sends it: JSON, same origin, cookie and CSRF token.
    fn post(&self, path: &str, session: &Session, body: &Value) -> Resp {
        let h = vec![
            ("Content-Type", "application/json".to_string()),
            ("Origin", format!("http://{}", self.addr)),
            ("Cookie", session.cookie.clone()),
            ("X-CSRF-Token", session.csrf.clone()),
        ];
        request(&self.addr, "POST", path, &h, body.to_string().as_bytes())
    }

    fn sign_in(&self, name: &str) -> Session {
        let h = vec![
            ("Content-Type", "application/json".to_string()),
            ("Origin", format!("http://{}", self.addr)),
        ];
        let r = request(
            &self.addr,
            "POST",
            "/api/signin",
            &h,
            json!({"name": name}).to_string().as_bytes(),
        );
        assert_eq!(r.status, 200, "{}", r.text());
        let set = r.header("set-cookie").expect("a cookie").to_string();
        assert!(
            set.contains("HttpOnly") && set.contains("SameSite=Strict"),
            "{set}"
        );
        Session {
            cookie: set.split(';').next().unwrap().to_string(),
            csrf: r.json()["csrf"].as_str().unwrap().to_string(),
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[derive(Clone)]
struct Session {
    cookie: String,
    csrf: String,
}

struct Resp {
    status: u16,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

impl Resp {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("{e}: {}", self.text()))
    }
    fn error(&self) -> String {
        self.json()["error"]
            .as_str()
            .unwrap_or_default()
            .to_string()
    }
}

/// One HTTP/1.1 request over a fresh connection, sent byte for byte as
/// given (so `..` and `%2e` reach the server unnormalised).
fn request(addr: &str, method: &str, path: &str, headers: &[(&str, String)], body: &[u8]) -> Resp {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let mut head = format!("{method} {path} HTTP/1.1\r\nConnection: close\r\n");
    if !headers.iter().any(|(n, _)| n.eq_ignore_ascii_case("host")) {
        head.push_str(&format!("Host: {addr}\r\n"));
    }
    if !body.is_empty() {
        head.push_str(&format!("Content-Length: {}\r\n", body.len()));
    }
    for (n, v) in headers {
        head.push_str(&format!("{n}: {v}\r\n"));
    }
    head.push_str("\r\n");
    s.write_all(head.as_bytes()).unwrap();
    s.write_all(body).unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("a header end");
    let head = String::from_utf8_lossy(&raw[..split]).into_owned();
    let mut lines = head.split("\r\n");
    let status = lines
        .next()
        .unwrap()
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_string(), v.trim().to_string()))
        .collect();
    Resp {
        status,
        headers,
        body: raw[split + 4..].to_vec(),
    }
}

fn export_csv(dir: &Path) -> String {
    let out = Command::new(BIN)
        .args(["export", dir.to_str().unwrap(), "--format", "csv"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

// --- over TCP ---------------------------------------------------------------

#[test]
fn sign_in_rate_and_stats() {
    let (dir, file) = scratch("flow", 3);
    let state = dir.join("state");
    let s = Server::start(&[
        "--segments",
        file.to_str().unwrap(),
        "--state-dir",
        state.to_str().unwrap(),
        "--bind",
        "127.0.0.1:0",
        "--labels",
        "awful,poor,fine,great",
    ]);
    let r = s.get("/api/session", None);
    assert_eq!(
        r.json(),
        json!({"signed_in": false, "invite_required": false})
    );
    let page = s.get("/", None);
    assert_eq!(page.status, 200);
    assert!(page.text().contains("/static/app.js"));
    assert_eq!(
        page.header("content-security-policy")
            .map(|v| v.starts_with("default-src 'self'")),
        Some(true)
    );
    assert_eq!(page.header("x-content-type-options"), Some("nosniff"));

    let ada = s.sign_in("Ada");
    let r = s.get("/api/session", Some(&ada.cookie));
    assert_eq!(r.json()["name"], "Ada");
    assert_eq!(r.json()["csrf"].as_str(), Some(ada.csrf.as_str()));

    let next = s.get("/api/next", Some(&ada.cookie)).json();
    assert_eq!(next["state"], "segment");
    assert_eq!(next["segment"], "cp-0");
    assert_eq!(next["title"], "Cart and pole");
    assert_eq!(
        next["good"],
        "Keep the pole upright and the cart near the middle."
    );
    assert_eq!(next["labels"], json!(["awful", "poor", "fine", "great"]));
    assert_eq!(next["classes"], 4);
    assert_eq!(next["waiting"], 3);
    assert_eq!(next["video"], "/video/cp-0.webm");
    // While the page holds the rating of cp-0 (its undo window), cp-0 is not
    // offered: the next clip is; with every open clip held, "pending".
    let held = s.get("/api/next?exclude=cp-0", Some(&ada.cookie)).json();
    assert_eq!(
        (
            held["state"].as_str(),
            held["segment"].as_str(),
            held["waiting"].as_u64()
        ),
        (Some("segment"), Some("cp-1"), Some(2))
    );
    let all = "/api/next?exclude=cp-0,cp-1,cp-2,cp-3";
    let held = s.get(all, Some(&ada.cookie)).json();
    assert_eq!(held["state"], "pending", "{held}");

    let r = s.post("/api/rate", &ada, &json!({"segment": "cp-0", "class": 2}));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["waiting"], 2);
    // A retry of the same rating (its answer lost) is fine; a different one is not.
    let r = s.post("/api/rate", &ada, &json!({"segment": "cp-0", "class": 2}));
    assert_eq!((r.status, r.json()["already"].clone()), (200, json!(true)));
    let r = s.post("/api/rate", &ada, &json!({"segment": "cp-0", "class": 1}));
    assert_eq!(r.status, 409, "{}", r.text());
    let r = s.post("/api/skip", &ada, &json!({"segment": "cp-1"}));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(
        s.get("/api/next", Some(&ada.cookie)).json()["segment"],
        "cp-2"
    );

    let stats = s.get("/api/stats", None).json();
    assert_eq!(stats["segments"], 3);
    assert_eq!(stats["ratings"], 1);
    assert_eq!(stats["aggregated"], 1);
    assert_eq!(stats["per_rater"], json!([{"name": "Ada", "ratings": 1}]));
    let page = s.get("/stats", None);
    assert!(page.text().contains("Krippendorff") && page.text().contains("<td>Ada</td>"));
    let metrics = std::fs::read_to_string(state.join("rater_metrics.csv")).unwrap();
    assert!(metrics.starts_with("unix_time,segments,ratings,raters,aggregated,delivered,alpha\n"));
    assert!(
        metrics.lines().nth(1).unwrap().ends_with(",3,1,1,1,0,"),
        "{metrics}"
    );

    let csv = export_csv(&state);
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 2, "{csv}");
    assert!(rows[1].starts_with("cp-0,cartpole-balance,Ada,2,"), "{csv}");

    // The video: 202 while it is made, then the WebM, whole or by byte range.
    let started = Instant::now();
    let whole = loop {
        let r = s.get("/video/cp-0.webm", Some(&ada.cookie));
        if r.status == 200 {
            break r;
        }
        assert_eq!(r.status, 202, "{}", r.text());
        assert_eq!(r.json()["state"], "rendering");
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the video takes too long"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(whole.header("content-type"), Some("video/webm"));
    assert_eq!(
        &whole.body[..4],
        [0x1a, 0x45, 0xdf, 0xa3],
        "an EBML (WebM) header"
    );
    let len = whole.body.len();
    let h = [
        ("Cookie", ada.cookie.clone()),
        ("Range", "bytes=0-99".to_string()),
    ];
    let part = request(&s.addr, "GET", "/video/cp-0.webm", &h, b"");
    assert_eq!(part.status, 206);
    assert_eq!(
        part.header("content-range"),
        Some(format!("bytes 0-99/{len}").as_str())
    );
    assert_eq!(part.body, whole.body[..100]);
    let h = [
        ("Cookie", ada.cookie.clone()),
        ("Range", format!("bytes={len}-")),
    ];
    assert_eq!(
        request(&s.addr, "GET", "/video/cp-0.webm", &h, b"").status,
        416
    );
    assert!(state.join("videos/cp-0.webm").is_file());
}

#[test]
fn a_run_directory_takes_its_settings_and_follows_its_segments() {
    let (dir, _file) = scratch("run-dir", 1);
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(
        run.join("config.toml"),
        "[run]\ntask = \"cartpole-balance\"\n[rating]\nclasses = 3\nlabels = [\"no\", \"meh\", \"yes\"]\n",
    )
    .unwrap();
    let mut segs = cartpole_segments(2, 10);
    segments_file::write(&run.join("segments.jsonl"), &segs[..1]).unwrap();
    let s = Server::start(&["--run-dir", run.to_str().unwrap(), "--bind", "127.0.0.1:0"]);
    let ada = s.sign_in("Ada");
    let next = s.get("/api/next", Some(&ada.cookie)).json();
    assert_eq!(
        (next["classes"].as_u64(), next["labels"].clone()),
        (Some(3), json!(["no", "meh", "yes"]))
    );
    let r = s.post("/api/rate", &ada, &json!({"segment": "cp-0", "class": 3}));
    assert_eq!(r.status, 400, "3 classes: {}", r.text());
    // A segment appended to RUN/segments.jsonl is picked up.
    segs[1].id = "later".into();
    segments_file::write(&run.join("segments.jsonl"), &segs).unwrap();
    let started = Instant::now();
    while s.get("/api/stats", None).json()["segments"] != 2 {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "the new segment never arrived"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(run.join("ratings.sqlite").is_file() && run.join("videos").is_dir());
}

#[test]
fn bad_requests_get_4xx_with_a_message() {
    let (_dir, file) = scratch("bad", 2);
    let s = Server::start(&[
        "--segments",
        file.to_str().unwrap(),
        "--bind",
        "127.0.0.1:0",
    ]);
    let ada = s.sign_in("Ada");
    let origin = format!("http://{}", s.addr);
    let rate = |headers: Vec<(&str, String)>, body: &str| {
        request(&s.addr, "POST", "/api/rate", &headers, body.as_bytes())
    };
    let full = |skip: &str| {
        [
            ("Content-Type", "application/json".to_string()),
            ("Origin", origin.clone()),
            ("Cookie", ada.cookie.clone()),
            ("X-CSRF-Token", ada.csrf.clone()),
        ]
        .into_iter()
        .filter(|(n, _)| *n != skip)
        .collect::<Vec<_>>()
    };
    let ok_body = r#"{"segment":"cp-0","class":1}"#;
    let with = |name: &'static str, value: &str| {
        let mut h = full(name);
        h.push((name, value.to_string()));
        h
    };
    let big = format!(
        r#"{{"segment":"cp-0","class":1,"pad":"{}"}}"#,
        "x".repeat(5000)
    );
    let cases: Vec<(&str, Resp, u16, &str)> = vec![
        (
            "class too high",
            rate(full(""), r#"{"segment":"cp-0","class":4}"#),
            400,
            "class 4 is out of range: expected 0 to 3",
        ),
        (
            "class negative",
            rate(full(""), r#"{"segment":"cp-0","class":-1}"#),
            400,
            "out of range",
        ),
        (
            "class a float",
            rate(full(""), r#"{"segment":"cp-0","class":1.5}"#),
            400,
            "not what was expected",
        ),
        (
            "unknown segment",
            rate(full(""), r#"{"segment":"cp-9","class":1}"#),
            400,
            "unknown segment \"cp-9\"",
        ),
        (
            "bad segment id",
            rate(full(""), r#"{"segment":"../x","class":1}"#),
            400,
            "unknown segment",
        ),
        (
            "bad JSON",
            rate(full(""), r#"{"segment":"#),
            400,
            "not what was expected",
        ),
        (
            "unknown field",
            rate(full(""), r#"{"segment":"cp-0","class":1,"x":2}"#),
            400,
            "unknown field",
        ),
        (
            "too big",
            rate(full(""), &big),
            413,
            "larger than 4096 bytes",
        ),
        (
            "no CSRF header",
            rate(full("X-CSRF-Token"), ok_body),
            403,
            "missing X-CSRF-Token",
        ),
        (
            "wrong CSRF",
            rate(with("X-CSRF-Token", &"0".repeat(64)), ok_body),
            403,
            "does not match",
        ),
        (
            "wrong origin",
            rate(with("Origin", "http://evil.example"), ok_body),
            403,
            "cross-site",
        ),
        (
            "no origin",
            rate(full("Origin"), ok_body),
            403,
            "Origin header",
        ),
        (
            "form post",
            rate(
                with("Content-Type", "application/x-www-form-urlencoded"),
                ok_body,
            ),
            415,
            "application/json",
        ),
        (
            "no cookie",
            rate(full("Cookie"), ok_body),
            401,
            "not signed in",
        ),
        (
            "unknown token",
            rate(
                with("Cookie", &format!("mlrl_rater={}", "a".repeat(64))),
                ok_body,
            ),
            401,
            "sign in again",
        ),
        (
            "other Host",
            rate(with("Host", "evil.example"), ok_body),
            421,
            "answers to",
        ),
        (
            "GET on a POST route",
            s.get("/api/rate", Some(&ada.cookie)),
            405,
            "use POST",
        ),
        ("unknown route", s.get("/api/nope", None), 404, "not a page"),
        (
            "static traversal",
            s.get("/static/../Cargo.toml", None),
            404,
            "no such file",
        ),
        (
            "encoded traversal",
            s.get("/static/%2e%2e/Cargo.toml", None),
            404,
            "no such file",
        ),
        (
            "encoded slash",
            s.get("/static/..%2f..%2fCargo.toml", None),
            404,
            "no such file",
        ),
        (
            "unknown static",
            s.get("/static/secret.txt", None),
            404,
            "no such file",
        ),
        (
            "video, no cookie",
            s.get("/video/cp-0.webm", None),
            401,
            "not signed in",
        ),
        (
            "unknown video",
            s.get("/video/cp-9.webm", Some(&ada.cookie)),
            404,
            "no such clip",
        ),
        (
            "video traversal",
            s.get("/video/..%2fratings.sqlite", Some(&ada.cookie)),
            404,
            "no such clip",
        ),
        (
            "next, no cookie",
            s.get("/api/next", None),
            401,
            "not signed in",
        ),
        (
            "skip unknown",
            s.post("/api/skip", &ada, &json!({"segment": "nope"})),
            400,
            "unknown segment",
        ),
        (
            "empty name",
            request(
                &s.addr,
                "POST",
                "/api/signin",
                &[
                    ("Content-Type", "application/json".into()),
                    ("Origin", origin.clone()),
                ],
                br#"{"name":"  "}"#,
            ),
            400,
            "a name must be 1 to 40 characters",
        ),
    ];
    for (what, r, status, message) in cases {
        assert_eq!(r.status, status, "{what}: {}", r.text());
        assert!(
            r.error().contains(message),
            "{what}: {:?} lacks {message:?}",
            r.error()
        );
        assert_eq!(r.header("content-type"), Some("application/json"), "{what}");
        assert_eq!(
            r.header("x-content-type-options"),
            Some("nosniff"),
            "{what}"
        );
    }
    assert_eq!(s.get("/api/rate", None).header("allow"), Some("POST"));
    let js = s.get("/static/app.js", None);
    assert_eq!(
        (js.status, js.header("content-type")),
        (200, Some("text/javascript; charset=utf-8"))
    );
    // Nothing of that was stored.
    assert_eq!(s.get("/api/stats", None).json()["ratings"], 0);
}

#[test]
fn a_restart_loses_nothing() {
    let (dir, file) = scratch("restart", 3);
    let args = [
        "--segments",
        file.to_str().unwrap(),
        "--bind",
        "127.0.0.1:0",
        "--ratings-per-segment",
        "2",
    ];
    let s = Server::start(&args);
    let ada = s.sign_in("Ada");
    let bob = s.sign_in("Bob");
    assert_eq!(
        s.post("/api/rate", &ada, &json!({"segment": "cp-0", "class": 3}))
            .status,
        200
    );
    assert_eq!(
        s.post("/api/skip", &ada, &json!({"segment": "cp-1"}))
            .status,
        200
    );
    assert_eq!(
        s.post("/api/rate", &bob, &json!({"segment": "cp-0", "class": 2}))
            .status,
        200
    );
    drop(s); // SIGKILL: no chance to tidy up

    let s = Server::start(&args);
    // The tokens, their CSRF tokens, the ratings, the skips and the queue survived.
    let r = s.get("/api/session", Some(&ada.cookie)).json();
    assert_eq!(
        (r["name"].as_str(), r["csrf"].as_str()),
        (Some("Ada"), Some(ada.csrf.as_str()))
    );
    let next = s.get("/api/next", Some(&ada.cookie)).json();
    assert_eq!(
        (next["segment"].as_str(), next["waiting"].as_u64()),
        (Some("cp-2"), Some(1))
    );
    assert_eq!(
        s.get("/api/next", Some(&bob.cookie)).json()["segment"],
        "cp-1"
    );
    let stats = s.get("/api/stats", None).json();
    assert_eq!(
        (stats["ratings"].as_u64(), stats["aggregated"].as_u64()),
        (Some(2), Some(1))
    );
    // A rating sent after the restart with the old cookie and CSRF token is taken.
    let r = s.post("/api/rate", &ada, &json!({"segment": "cp-2", "class": 0}));
    assert_eq!(r.status, 200, "{}", r.text());
    drop(s);

    let csv = export_csv(&dir.join("segments.jsonl.rater"));
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 3, "{csv}");
    for want in [
        "cp-0,cartpole-balance,Ada,3,",
        "cp-0,cartpole-balance,Bob,2,",
        "cp-2,cartpole-balance,Ada,0,",
    ] {
        assert!(rows.iter().any(|r| r.starts_with(want)), "{want} in {csv}");
    }
}

#[test]
fn beyond_loopback_signing_in_needs_the_invite() {
    let (dir, file) = scratch("invite", 1);
    let state = dir.join("state");
    let s = Server::start(&[
        "--segments",
        file.to_str().unwrap(),
        "--state-dir",
        state.to_str().unwrap(),
        "--bind",
        "0.0.0.0:0",
        "--invite",
        "open-sesame",
    ]);
    let addr = format!("127.0.0.1:{}", s.port());
    let h = vec![
        ("Content-Type", "application/json".to_string()),
        ("Origin", format!("http://{addr}")),
    ];
    let sign = |body: Value| {
        request(
            &addr,
            "POST",
            "/api/signin",
            &h,
            body.to_string().as_bytes(),
        )
    };
    let r = sign(json!({"name": "Eve"}));
    assert_eq!(
        (r.status, r.error().contains("needs the invite code")),
        (403, true),
        "{}",
        r.text()
    );
    let r = sign(json!({"name": "Eve", "invite": "guess"}));
    assert_eq!(
        (r.status, r.error().contains("not right")),
        (403, true),
        "{}",
        r.text()
    );
    assert_eq!(
        sign(json!({"name": "Ada", "invite": "open-sesame"})).status,
        200
    );
    assert_eq!(
        request(&addr, "GET", "/api/session", &[], b"").json()["invite_required"],
        true
    );
    // Progress is for people who signed in.
    assert_eq!(request(&addr, "GET", "/api/stats", &[], b"").status, 401);
}

#[test]
fn command_line_errors_exit_2_naming_the_problem() {
    let (dir, file) = scratch("cli", 1);
    let run = |args: &[&str]| {
        let out = Command::new(BIN).args(args).output().unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let f = file.to_str().unwrap();
    let empty_run = dir.join("run");
    std::fs::create_dir_all(&empty_run).unwrap();
    std::fs::write(
        empty_run.join("config.toml"),
        "[run]\ntask = \"cartpole-balance\"\n",
    )
    .unwrap();
    // A state directory whose database has these segments with 4 classes.
    let state = dir.join("state");
    let first = Server::start(&[
        "--segments",
        f,
        "--state-dir",
        state.to_str().unwrap(),
        "--bind",
        "127.0.0.1:0",
    ]);
    drop(first);
    let bad_file = dir.join("bad.jsonl");
    std::fs::write(&bad_file, "{\"id\": \"x\"}\n").unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["web", "--segments", "/nonexistent.jsonl"],
            "cannot read segments file /nonexistent.jsonl",
        ),
        (
            vec!["web", "--segments", bad_file.to_str().unwrap()],
            "line 1: missing field",
        ),
        (
            vec!["web", "--segments", f, "--classes", "12"],
            "--classes 12: expected an integer from 2 to 10",
        ),
        (
            vec!["web", "--segments", f, "--labels", "a,b"],
            "--labels has 2 labels: expected one per class, 4",
        ),
        (
            vec!["web", "--segments", f, "--ratings-per-segment", "0"],
            "--ratings-per-segment 0",
        ),
        (
            vec!["web", "--segments", f, "--aggregate", "mode"],
            "'mode'",
        ),
        (
            vec!["web", "--segments", f, "--bind", "nowhere"],
            "'nowhere'",
        ),
        (
            vec!["web", "--run-dir", empty_run.to_str().unwrap()],
            "has no segments.jsonl",
        ),
        (
            vec!["web", "--run-dir", "/nonexistent-run"],
            "no such directory",
        ),
        (
            vec![
                "web",
                "--run-dir",
                empty_run.to_str().unwrap(),
                "--classes",
                "3",
            ],
            "cannot be used with",
        ),
        (vec!["web"], "--segments <FILE>"),
        (
            vec!["export", dir.to_str().unwrap(), "--format", "csv"],
            "no rating database at",
        ),
        (
            vec!["export", f, "--format", "csv"],
            "not a rating database",
        ),
        (vec!["export", f, "--format", "xml"], "'xml'"),
        (
            vec![
                "web",
                "--segments",
                f,
                "--state-dir",
                state.to_str().unwrap(),
                "--classes",
                "3",
            ],
            "already exists with task \"cartpole-balance\", 50 steps, 4 classes",
        ),
    ];
    for (args, want) in cases {
        let (code, err) = run(&args);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err:?} lacks {want:?}");
    }
    let (_, err) = run(&["web", "--run-dir", empty_run.to_str().unwrap()]);
    assert!(
        err.contains("not built"),
        "the run-dir error says live feeding is not there yet: {err}"
    );
}

// --- in a browser -----------------------------------------------------------

/// Runs `tests/web/rate.mjs` against `url`; `on_line` sees each line it prints.
fn run_browser(url: &str, extra_env: &[(&str, &str)], mut on_line: impl FnMut(&str)) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let script = root.join("tests/web/rate.mjs");
    let mut cmd = Command::new("node");
    cmd.arg(&script)
        .env("MLRL_URL", url)
        .env(
            "PLAYWRIGHT_CORE",
            root.join(".deps/node/node_modules/playwright-core/index.mjs"),
        )
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    if let Ok(shot) = std::env::var("MLRL_WEB_SCREENSHOT") {
        cmd.env("MLRL_SCREENSHOT", shot);
    }
    for (k, v) in extra_env {
        cmd.env(k, v);
    }
    let mut child = cmd
        .spawn()
        .expect("node runs (scripts/setup.sh installs it)");
    let started = Instant::now();
    for line in BufReader::new(child.stdout.take().unwrap()).lines() {
        let line = line.unwrap();
        eprintln!("rate.mjs: {line}");
        on_line(&line);
    }
    let status = child.wait().unwrap();
    assert!(
        status.success(),
        "rate.mjs failed ({status}) after {:?}",
        started.elapsed()
    );
}

#[test]
fn in_a_browser_a_key_press_rates_the_playing_clip() {
    let (dir, file) = scratch("browser", 2);
    let s = Server::start(&[
        "--segments",
        file.to_str().unwrap(),
        "--bind",
        "127.0.0.1:0",
    ]);
    run_browser(
        &format!("http://{}/", s.addr),
        &[("MLRL_NAME", "Ada")],
        |_| {},
    );
    let csv = export_csv(&dir.join("segments.jsonl.rater"));
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 1, "{csv}");
    assert!(
        rows[0].starts_with("cp-0,cartpole-balance,Ada,2,"),
        "key 3 is class 2: {csv}"
    );
}

#[test]
fn in_a_browser_a_rating_survives_a_restart_of_the_server() {
    let (dir, file) = scratch("browser-restart", 2);
    let args_for = |port: &str| {
        vec![
            "--segments".to_string(),
            file.to_str().unwrap().to_string(),
            "--bind".to_string(),
            format!("127.0.0.1:{port}"),
        ]
    };
    let first = Server::start(&args_for("0").iter().map(String::as_str).collect::<Vec<_>>());
    let (url, port) = (format!("http://{}/", first.addr), first.port().to_string());
    let mut server = Some(first);
    let mut seen = Vec::new();
    run_browser(
        &url,
        &[
            ("MLRL_NAME", "Bea"),
            ("MLRL_RESTART", "1"),
            ("MLRL_SCREENSHOT", ""),
        ],
        |line| {
            match line {
                // The rating is held on the page: stop the server under it.
                "PRESSED" => drop(server.take()),
                // Its send failed and the page keeps it: start the server again.
                "OFFLINE" => {
                    let args = args_for(&port);
                    server = Some(Server::start(
                        &args.iter().map(String::as_str).collect::<Vec<_>>(),
                    ))
                }
                _ => {}
            }
            seen.push(line.to_string());
        },
    );
    assert_eq!(seen, ["PRESSED", "OFFLINE", "SENT"]);
    let csv = export_csv(&dir.join("segments.jsonl.rater"));
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 1, "{csv}");
    assert!(rows[0].starts_with("cp-0,cartpole-balance,Bea,2,"), "{csv}");
}
