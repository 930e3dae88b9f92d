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
                env.random_action(&mut actions, &mut action);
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

    /// A sign-in request as the page sends it, with `body` as given.
    fn sign_in_raw(&self, body: &Value) -> Resp {
        let h = vec![
            ("Content-Type", "application/json".to_string()),
            ("Origin", format!("http://{}", self.addr)),
        ];
        request(
            &self.addr,
            "POST",
            "/api/signin",
            &h,
            body.to_string().as_bytes(),
        )
    }

    fn sign_in(&self, name: &str) -> Session {
        self.sign_in_with(&json!({ "name": name }))
    }

    fn sign_in_with(&self, body: &Value) -> Session {
        let r = self.sign_in_raw(body);
        assert_eq!(r.status, 200, "{}", r.text());
        let set = r.header("set-cookie").expect("a cookie").to_string();
        assert!(
            set.contains("HttpOnly") && set.contains("SameSite=Strict"),
            "{set}"
        );
        Session {
            cookie: set.split(';').next().unwrap().to_string(),
            csrf: r.json()["csrf"].as_str().unwrap().to_string(),
            code: r.json()["code"].as_str().map(String::from),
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
    /// The personal code a new name got.
    code: Option<String>,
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
    send(
        TcpStream::connect(addr).unwrap(),
        addr,
        method,
        path,
        headers,
        body,
    )
}

/// [`request`] over the connection `s` to `addr`.
fn send(
    mut s: TcpStream,
    addr: &str,
    method: &str,
    path: &str,
    headers: &[(&str, String)],
    body: &[u8],
) -> Resp {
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
    let more = s
        .get("/api/next?exclude=cp-0,cp-1", Some(&ada.cookie))
        .json();
    assert_eq!(more["segment"], "cp-2", "{more}");
    let all = "/api/next?exclude=cp-0,cp-1,cp-2";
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
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(state.join("ratings.sqlite"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o077, 0, "ratings.sqlite is private: {mode:o}");
    }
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
    // The training's progress, from the learner's rating_metrics.csv.
    assert_eq!(s.get("/api/stats", None).json()["run"], Value::Null);
    assert!(s
        .get("/stats", None)
        .text()
        .contains("has not finished a round"));
    std::fs::write(
        run.join("rating_metrics.csv"),
        "round,env_steps,ratings_total,ratings_round,class_0,class_1,class_2,fit_epochs,\
         fit_loss,fit_accuracy,fit_s,wait_s,pearson,spearman,selection_score\n\
         3,6000,30,10,11,12,7,20,0.8,0.6,0.1,0.2,0.5,0.25,\n",
    )
    .unwrap();
    let stats = s.get("/api/stats", None).json();
    assert_eq!(
        (&stats["run"]["rounds"], &stats["run"]["per_class"]),
        (&json!(3), &json!([11, 12, 7]))
    );
    let page = s.get("/stats", None).text();
    assert!(
        page.contains("<tr><td>meh</td><td class=\"num\">12</td></tr>"),
        "{page}"
    );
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
    // Ratings are of clips given to their rater.
    for who in [&ada, &bob] {
        assert_eq!(
            s.get("/api/next", Some(&who.cookie)).json()["segment"],
            "cp-0"
        );
    }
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
            "--classes = 12: expected an integer from 2 to 10",
        ),
        (
            vec!["web", "--segments", f, "--labels", "a,b"],
            "--labels = [\"a\", \"b\"]: expected one label per class, --classes = 4",
        ),
        (
            vec!["web", "--segments", f, "--ratings-per-segment", "0"],
            "--ratings-per-segment = 0: expected an integer from 1 to 100",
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
            vec!["web", "--segments", f, "--invite", "7"],
            "--invite: the code is too weak (1 characters",
        ),
        (
            vec!["web", "--segments", f, "--invite", "aaaaaaaaaaaa"],
            "too weak",
        ),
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
        err.contains("nothing to rate yet") && err.contains("attaches to it"),
        "the run-dir error says how to attach to a training: {err}"
    );
}

// --- the HTTP layer and sessions under hostile clients ----------------------

fn loopback_server(name: &str, n: usize, extra: &[&str]) -> (PathBuf, Server) {
    let (dir, file) = scratch(name, n);
    let mut args = vec![
        "--segments",
        file.to_str().unwrap(),
        "--bind",
        "127.0.0.1:0",
    ];
    args.extend_from_slice(extra);
    let s = Server::start(&args);
    (dir, s)
}

/// Sends `raw` over a fresh connection and reads what comes back within
/// `wait` (the status line and headers, as text; empty if nothing).
fn exchange(addr: &str, raw: &[u8], wait: Duration) -> String {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(wait)).unwrap();
    let _ = s.write_all(raw);
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    while let Ok(n) = s.read(&mut buf) {
        if n == 0 {
            break;
        }
        got.extend_from_slice(&buf[..n]);
        if got.windows(4).any(|w| w == b"\r\n\r\n") {
            break;
        }
    }
    String::from_utf8_lossy(&got).into_owned()
}

#[test]
fn hostile_content_lengths_leave_the_server_answering() {
    let (_dir, s) = loopback_server("content-length", 1, &[]);
    for length in [
        "1000000000000000000",
        "18446744073709551615",
        "18446744073709551614",
        "18446744073709551616",
        "99999999999999999999999999",
        "-1",
        "4097",
    ] {
        for host in [s.addr.as_str(), "evil.example"] {
            let raw = format!(
                "POST /api/signin HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n\
                 Origin: http://{host}\r\nContent-Length: {length}\r\n\r\n{{\"name\":"
            );
            let head = exchange(&s.addr, raw.as_bytes(), Duration::from_secs(5));
            let status = head.split(' ').nth(1).unwrap_or("");
            assert!(
                ["400", "413", "421", "431"].contains(&status),
                "Content-Length {length}, Host {host}: {head:?}"
            );
            let r = s.get("/api/session", None);
            assert_eq!(r.status, 200, "after Content-Length {length}: {}", r.text());
        }
    }
}

#[test]
fn connections_holding_half_sent_requests_do_not_stop_others() {
    let (_dir, s) = loopback_server("slow", 1, &[]);
    let ada = s.sign_in("Ada");
    let origin = format!("http://{}", s.addr);
    let holders: Vec<TcpStream> = (0..8)
        .map(|i| {
            let mut c = TcpStream::connect(&s.addr).unwrap();
            let raw = match i % 4 {
                // Half a body.
                0 | 1 => format!(
                    "POST /api/rate HTTP/1.1\r\nHost: {}\r\nOrigin: {origin}\r\n\
                     Content-Type: application/json\r\nCookie: {}\r\nX-CSRF-Token: {}\r\n\
                     Content-Length: 100\r\n\r\n{{\"segment\":",
                    s.addr, ada.cookie, ada.csrf
                ),
                // An oversized body, refused, then never finished.
                2 => format!(
                    "POST /api/signin HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\n\
                     Content-Length: 100000\r\n\r\n{}",
                    s.addr,
                    "x".repeat(2000)
                ),
                // An upgrade, and half a header.
                _ if i == 3 => format!(
                    "GET / HTTP/1.1\r\nHost: {}\r\nConnection: Upgrade\r\nUpgrade: websocket\r\n\r\n",
                    s.addr
                ),
                _ => format!("GET / HTTP/1.1\r\nHost: {}\r\nX-Slow:", s.addr),
            };
            c.write_all(raw.as_bytes()).unwrap();
            c
        })
        .collect();
    std::thread::sleep(Duration::from_millis(200));
    let started = Instant::now();
    let r = s.get("/api/session", Some(&ada.cookie));
    let took = started.elapsed();
    assert_eq!(r.status, 200);
    assert!(
        took < Duration::from_secs(1),
        "the ninth request took {took:?}"
    );
    let next = s.get("/api/next", Some(&ada.cookie));
    assert_eq!(next.json()["state"], "segment");
    drop(holders);
}

#[test]
fn signing_out_revokes_the_token_on_the_server() {
    let (_dir, s) = loopback_server("sign-out", 1, &[]);
    let ada = s.sign_in("Ada");
    assert_eq!(s.get("/api/next", Some(&ada.cookie)).status, 200);
    let r = s.post("/api/signout", &ada, &json!({}));
    assert_eq!(r.status, 200, "{}", r.text());
    assert!(r.header("set-cookie").unwrap().contains("Max-Age=0"));
    // The old cookie, sent again as it was (not expired by the browser): refused.
    let r = s.get("/api/next", Some(&ada.cookie));
    assert_eq!(r.status, 401, "{}", r.text());
    assert!(r.error().contains("sign in again"), "{}", r.error());
    let r = s.post("/api/rate", &ada, &json!({"segment": "cp-0", "class": 1}));
    assert_eq!(r.status, 401, "{}", r.text());
    assert_eq!(
        s.get("/api/session", Some(&ada.cookie)).json()["signed_in"],
        false
    );
}

#[test]
fn sessions_expire_after_their_lifetime() {
    // 0.001 h = 3.6 s, kept as 3 whole seconds: the store counts in unix
    // seconds, so a session made at t lives until floor(t) + 3, at least 2 s
    // and at most 3 s of wall time.
    let (_dir, s) = loopback_server("expiry", 1, &["--session-hours", "0.001"]);
    let before = std::time::Instant::now();
    let ada = s.sign_in("Ada");
    let signed_in = std::time::Instant::now();
    let r = s.sign_in_raw(&json!({"name": "Bea"}));
    let cookie = r.header("set-cookie").unwrap();
    assert!(cookie.ends_with("; Max-Age=3"), "{cookie}");
    let status = s.get("/api/next", Some(&ada.cookie)).status;
    // Alive within the lifetime it is sure to have (a loaded machine may take
    // longer than that to get here: then only the expiry below is checked).
    if before.elapsed() < Duration::from_secs(2) {
        assert_eq!(status, 200);
    }
    std::thread::sleep(Duration::from_millis(3300).saturating_sub(signed_in.elapsed()));
    assert_eq!(s.get("/api/next", Some(&ada.cookie)).status, 401);
}

#[test]
fn a_taken_name_needs_its_personal_code() {
    let (_dir, s) = loopback_server("taken", 2, &[]);
    let ada = s.sign_in("Ada");
    let code = ada
        .code
        .clone()
        .expect("the first sign-in shows a personal code");
    // Someone else types "Ada": refused, and Ada stays signed in.
    let r = s.sign_in_raw(&json!({"name": "Ada"}));
    assert_eq!(r.status, 403, "{}", r.text());
    assert!(r.error().contains("is taken"), "{}", r.error());
    assert!(r.header("set-cookie").is_none());
    let r = s.sign_in_raw(&json!({"name": "Ada", "code": "abcd-efgh-jkmn"}));
    assert_eq!(r.status, 403, "{}", r.text());
    assert!(r.error().contains("not the personal code"), "{}", r.error());
    let next = s.get("/api/next", Some(&ada.cookie)).json();
    assert_eq!(next["segment"], "cp-0");
    // Ada on a second device, with her code: both sessions work.
    let phone = s.sign_in_with(&json!({"name": "Ada", "code": code}));
    assert_eq!(phone.code, None, "the code is shown once");
    assert_ne!(phone.cookie, ada.cookie);
    let r = s.post("/api/rate", &phone, &json!({"segment": "cp-0", "class": 1}));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(
        s.get("/api/session", Some(&ada.cookie)).json()["name"],
        "Ada"
    );
}

#[test]
fn the_right_code_always_works_and_wrong_ones_back_off() {
    let (_dir, s) = loopback_server("limit", 1, &[]);
    let ada = s.sign_in("Ada");
    let code = ada.code.clone().unwrap();
    // Someone on the same address (loopback: everyone) guesses Ada's code.
    let mut refused = None;
    for i in 0..12 {
        let r = s.sign_in_raw(&json!({"name": "Ada", "code": format!("wrong-{i}")}));
        if r.status == 429 {
            refused = Some((i, r));
            break;
        }
        assert_eq!(r.status, 403, "attempt {i}: {}", r.text());
    }
    let (i, r) = refused.expect("wrong codes back off");
    assert!(i > 3, "a few wrong codes are free: refused at attempt {i}");
    assert!(r.error().contains("too many wrong codes"), "{}", r.error());
    let wait: u64 = r.header("retry-after").unwrap().parse().unwrap();
    assert!((1..=60).contains(&wait), "a back-off, not a wall: {wait}");
    // The owner's right code works all the same, from the same address.
    let phone = s.sign_in_with(&json!({"name": "Ada", "code": code}));
    assert_eq!(s.get("/api/next", Some(&phone.cookie)).status, 200);
    assert_eq!(s.get("/api/next", Some(&ada.cookie)).status, 200);
    // Once the wait is over, a wrong code is answered as wrong again.
    std::thread::sleep(Duration::from_secs(wait));
    let r = s.sign_in_raw(&json!({"name": "Ada", "code": "wrong-again"}));
    assert_eq!(r.status, 403, "{}", r.text());
}

#[test]
fn beyond_loopback_wrong_invites_back_off_but_a_personal_code_signs_in() {
    let (_dir, file) = scratch("invite-limit", 1);
    let s = Server::start(&[
        "--segments",
        file.to_str().unwrap(),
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
    let ada = sign(json!({"name": "Ada", "invite": "open-sesame"}));
    assert_eq!(ada.status, 200, "{}", ada.text());
    let code = ada.json()["code"].as_str().unwrap().to_string();
    let mut statuses = vec![];
    for i in 0..10 {
        statuses.push(sign(json!({"name": "Eve", "invite": format!("guess-{i}")})).status);
    }
    assert_eq!(statuses[..5], [403; 5], "{statuses:?}");
    assert_eq!(statuses.last(), Some(&429), "{statuses:?}");
    // While the address waits, the invite is not even looked at...
    let r = sign(json!({"name": "Eve", "invite": "open-sesame"}));
    assert_eq!(r.status, 429, "{}", r.text());
    let wait: u64 = r.header("retry-after").unwrap().parse().unwrap();
    assert!((1..=60).contains(&wait), "{wait}");
    // ...but a taken name's personal code needs no invite, and works.
    let r = sign(json!({"name": "Ada", "code": code}));
    assert_eq!(r.status, 200, "{}", r.text());
    // And a taken name without its code tells a stranger nothing.
    let r = sign(json!({"name": "Ada"}));
    assert!(
        r.status == 403 && r.error().contains("invite"),
        "{}",
        r.text()
    );
}

#[test]
fn new_names_are_limited_per_address() {
    let (_dir, s) = loopback_server("sign-ups", 1, &[]);
    let mut first_refused = None;
    for i in 0..30 {
        let r = s.sign_in_raw(&json!({ "name": format!("newcomer {i}") }));
        if r.status == 429 {
            assert!(r.error().contains("too many new names"), "{}", r.error());
            assert!(r.header("retry-after").is_some());
            first_refused = Some(i);
            break;
        }
        assert_eq!(r.status, 200, "{}", r.text());
    }
    assert_eq!(
        first_refused,
        Some(mlrl_raters::web::access::SIGNUP_BURST as usize)
    );
}

#[test]
fn sessions_per_name_are_bounded() {
    use mlrl_raters::store::MAX_SESSIONS_PER_RATER;
    let (_dir, s) = loopback_server("sessions-bound", 1, &[]);
    let first = s.sign_in("Ada");
    let code = first.code.clone().unwrap();
    let mut all = vec![first];
    for _ in 0..MAX_SESSIONS_PER_RATER + 2 {
        all.push(s.sign_in_with(&json!({"name": "Ada", "code": code})));
    }
    let live: Vec<bool> = all
        .iter()
        .map(|x| s.get("/api/session", Some(&x.cookie)).json()["signed_in"] == true)
        .collect();
    let n = live.len();
    assert!(!live[0] && !live[1], "the oldest sessions ended: {live:?}");
    assert!(
        live[n - MAX_SESSIONS_PER_RATER..].iter().all(|&l| l),
        "{live:?}"
    );
}

#[test]
fn names_are_normalised_and_look_alikes_refused() {
    let (_dir, s) = loopback_server("names", 1, &[]);
    let carol = s.sign_in("Carol");
    // Another case is the same person: the name is taken.
    let r = s.sign_in_raw(&json!({"name": "cAROL"}));
    assert!(
        r.status == 403 && r.error().contains("is taken"),
        "{}",
        r.text()
    );
    // ...and her code opens it under any case, shown as she claimed it.
    let code = carol.code.unwrap();
    let r = s.sign_in_raw(&json!({"name": "CAROL", "code": code}));
    assert_eq!((r.status, r.json()["name"].clone()), (200, json!("Carol")));
    for (name, says) in [
        ("C\u{0430}rol", "mixes Latin and Cyrillic"),
        ("Car\u{200B}ol", "U+200B, an invisible character"),
        ("\u{202E}loraC", "U+202E, a bidi control"),
        ("Caro1", "looks too much like \"Carol\""),
        ("\u{0421}\u{0430}r\u{043E}l", "mixes"),
    ] {
        let r = s.sign_in_raw(&json!({ "name": name }));
        assert_eq!(r.status, 400, "{name:?}: {}", r.text());
        assert!(r.error().contains(says), "{name:?}: {}", r.error());
    }
    // Compatibility forms become their plain letters.
    let r = s.sign_in_raw(&json!({"name": "\u{FF24}an"}));
    assert_eq!((r.status, r.json()["name"].clone()), (200, json!("Dan")));
}

#[test]
fn raters_asking_at_once_get_different_clips() {
    let (_dir, s) = loopback_server("leases", 3, &[]);
    let sessions: Vec<Session> = ["Ada", "Bea", "Cy"].iter().map(|n| s.sign_in(n)).collect();
    let barrier = std::sync::Barrier::new(3);
    let got: Vec<String> = std::thread::scope(|scope| {
        let handles: Vec<_> = sessions
            .iter()
            .map(|sess| {
                let (barrier, s) = (&barrier, &s);
                scope.spawn(move || {
                    barrier.wait();
                    let r = s.get("/api/next", Some(&sess.cookie)).json();
                    r["segment"].as_str().unwrap().to_string()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let mut distinct = got.clone();
    distinct.sort();
    distinct.dedup();
    assert_eq!(distinct, ["cp-0", "cp-1", "cp-2"], "{got:?}");
    // Asking again shows each the clip they hold; a fourth rater gets none.
    for (sess, want) in sessions.iter().zip(&got) {
        assert_eq!(
            &s.get("/api/next", Some(&sess.cookie)).json()["segment"],
            want
        );
    }
    let dan = s.sign_in("Dan");
    assert_eq!(
        s.get("/api/next", Some(&dan.cookie)).json()["state"],
        "empty"
    );
}

#[test]
fn a_rating_counts_only_for_a_clip_leased_to_its_rater() {
    let (dir, s) = loopback_server("lease-binds", 3, &[]);
    let (ada, bob) = (s.sign_in("Ada"), s.sign_in("Bob"));
    assert_eq!(
        s.get("/api/next", Some(&ada.cookie)).json()["segment"],
        "cp-0"
    );
    // Bob rates Ada's clip, and one never shown to him: both refused.
    for seg in ["cp-0", "cp-2"] {
        let r = s.post("/api/rate", &bob, &json!({"segment": seg, "class": 3}));
        assert_eq!(r.status, 409, "{seg}: {}", r.text());
        assert!(r.error().contains("not shown"), "{}", r.error());
    }
    let r = s.post("/api/rate", &ada, &json!({"segment": "cp-0", "class": 1}));
    assert_eq!(r.status, 200, "{}", r.text());
    // Bob rates what he is given.
    assert_eq!(
        s.get("/api/next", Some(&bob.cookie)).json()["segment"],
        "cp-1"
    );
    let r = s.post("/api/rate", &bob, &json!({"segment": "cp-1", "class": 2}));
    assert_eq!(r.status, 200, "{}", r.text());
    let csv = export_csv(&dir.join("segments.jsonl.rater"));
    assert_eq!(csv.lines().count(), 3, "{csv}");
}

#[test]
fn a_lapsed_lease_still_rates_unless_others_hold_the_clip() {
    // Times are whole seconds: a 3 s lease lasts 2 to 3 s.
    let (_dir, s) = loopback_server("lease-lapse", 2, &["--lease-seconds", "3"]);
    let (ada, bob) = (s.sign_in("Ada"), s.sign_in("Bob"));
    assert_eq!(
        s.get("/api/next", Some(&ada.cookie)).json()["segment"],
        "cp-0"
    );
    assert_eq!(
        s.get("/api/next", Some(&bob.cookie)).json()["segment"],
        "cp-1"
    );
    std::thread::sleep(Duration::from_millis(4100));
    // Ada's lease lapsed and no one took cp-0: her rating (say, one that
    // waited in the page's outbox) still counts.
    let r = s.post("/api/rate", &ada, &json!({"segment": "cp-0", "class": 1}));
    assert_eq!(r.status, 200, "{}", r.text());
    // Bob's lapsed too, and Ada now holds cp-1: his late rating is refused.
    assert_eq!(
        s.get("/api/next", Some(&ada.cookie)).json()["segment"],
        "cp-1"
    );
    let r = s.post("/api/rate", &bob, &json!({"segment": "cp-1", "class": 1}));
    assert_eq!(r.status, 409, "{}", r.text());
    assert!(r.error().contains("lapsed"), "{}", r.error());
}

#[test]
fn exclude_names_only_shown_clips_and_a_rater_holds_few_leases() {
    use mlrl_raters::store::MAX_LEASES;
    let n = MAX_LEASES + 2;
    let (_dir, s) = loopback_server("hoard", n, &[]);
    let (ada, bob) = (s.sign_in("Ada"), s.sign_in("Bob"));
    let r = s.get("/api/next?exclude=cp-3", Some(&ada.cookie));
    assert_eq!(r.status, 400, "{}", r.text());
    assert!(
        r.error().contains("\"cp-3\", a clip you were not shown"),
        "{}",
        r.error()
    );
    // Ada asks for every clip, excluding all she was shown so far.
    let mut shown: Vec<String> = vec![];
    for _ in 0..n {
        let q = if shown.is_empty() {
            String::new()
        } else {
            format!("?exclude={}", shown.join(","))
        };
        let r = s.get(&format!("/api/next{q}"), Some(&ada.cookie)).json();
        shown.push(
            r["segment"]
                .as_str()
                .unwrap_or_else(|| panic!("{r}"))
                .to_string(),
        );
    }
    // She holds MAX_LEASES of them: Bob gets one of the others.
    let r = s.get("/api/next", Some(&bob.cookie)).json();
    assert_eq!(r["state"], "segment", "{r}");
    assert_eq!(r["segment"], "cp-0", "{r}");
}

#[test]
fn the_names_of_one_address_together_hold_few_leases() {
    use mlrl_raters::store::{MAX_LEASES, MAX_LEASES_PER_ADDRESS};
    // Fewer clips than three throwaway names could hold (issue 29: one
    // address with 15 names held all 60 clips and honest raters got none).
    let names = 3;
    let n = names * MAX_LEASES - 2;
    assert!(n > MAX_LEASES_PER_ADDRESS);
    let (_dir, s) = loopback_server("hoard-names", n, &[]);
    let server_addr: std::net::SocketAddr = s.addr.parse().unwrap();
    let next_from = |from: &str, session: &Session, exclude: &[String]| {
        let q = if exclude.is_empty() {
            String::new()
        } else {
            format!("?exclude={}", exclude.join(","))
        };
        let h = [("Cookie", session.cookie.clone())];
        let c = connect_from(from, server_addr);
        let r = send(c, &s.addr, "GET", &format!("/api/next{q}"), &h, b"");
        assert_eq!(r.status, 200, "{}", r.text());
        r.json()
    };
    // Each name asks from 127.0.0.2 for all it may hold, keeping the rest.
    let mut held = 0;
    for i in 0..names {
        let mallory = s.sign_in(&format!("mallory {i}"));
        let mut shown: Vec<String> = vec![];
        for _ in 0..MAX_LEASES {
            let r = next_from("127.0.0.2", &mallory, &shown);
            match r["segment"].as_str() {
                Some(id) => shown.push(id.to_string()),
                None => assert_ne!(r["state"], "segment", "{r}"),
            }
        }
        held += shown.len();
    }
    assert_eq!(held, MAX_LEASES_PER_ADDRESS, "clips held from one address");
    // A rater of another address still gets clips.
    let ada = s.sign_in("Ada");
    let r = next_from("127.0.0.3", &ada, &[]);
    assert_eq!(r["state"], "segment", "{r}");
}

/// A TCP connection to `addr` from the loopback address `src` (another
/// client than 127.0.0.1 as far as the server can tell).
fn connect_from(src: &str, addr: std::net::SocketAddr) -> TcpStream {
    try_connect_from(src, addr).unwrap()
}

fn try_connect_from(src: &str, addr: std::net::SocketAddr) -> std::io::Result<TcpStream> {
    use std::os::fd::FromRawFd;
    let std::net::SocketAddr::V4(dst) = addr else {
        panic!("IPv4 only: {addr}")
    };
    let src: std::net::Ipv4Addr = src.parse().unwrap();
    let sockaddr = |ip: std::net::Ipv4Addr, port: u16| libc::sockaddr_in {
        sin_family: libc::AF_INET as libc::sa_family_t,
        sin_port: port.to_be(),
        sin_addr: libc::in_addr {
            s_addr: u32::from(ip).to_be(),
        },
        sin_zero: [0; 8],
    };
    let len = std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t;
    // SAFETY: a socket this function owns (closed with the TcpStream), and
    // sockaddr_in values that live across the calls.
    unsafe {
        let fd = libc::socket(libc::AF_INET, libc::SOCK_STREAM | libc::SOCK_CLOEXEC, 0);
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        let stream = TcpStream::from_raw_fd(fd);
        let from = sockaddr(src, 0);
        if libc::bind(fd, (&from as *const libc::sockaddr_in).cast(), len) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        let to = sockaddr(*dst.ip(), dst.port());
        if libc::connect(fd, (&to as *const libc::sockaddr_in).cast(), len) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(stream)
    }
}

/// A server of `{"ok": true}` under `limits`.
fn plain_server(limits: mlrl_raters::web::server::Limits) -> mlrl_raters::web::server::Server {
    use mlrl_raters::web::http::Reply;
    use mlrl_raters::web::server;
    let listener = server::bind("127.0.0.1:0".parse().unwrap()).unwrap();
    let handler: server::Handler = std::sync::Arc::new(|_| Reply::json(200, &json!({"ok": true})));
    server::serve(listener, limits, handler).unwrap()
}

#[test]
fn one_client_cannot_fill_the_server() {
    use mlrl_raters::web::server::Limits;
    let limits = Limits {
        max_connections: 40,
        ..Limits::default()
    };
    let srv = plain_server(limits);
    let addr = srv.addr.to_string();
    // 60 keep-alive connections from one client, each with a request done.
    let flood: Vec<TcpStream> = (0..60)
        .map(|_| {
            let mut c = connect_from("127.0.0.2", srv.addr);
            let _ = c.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n");
            c
        })
        .collect();
    std::thread::sleep(Duration::from_millis(300));
    let started = Instant::now();
    let r = request(&addr, "GET", "/", &[], b"");
    let took = started.elapsed();
    assert_eq!(r.status, 200);
    assert!(
        took < Duration::from_secs(1),
        "an honest request took {took:?}"
    );
    // The flood got its share and no more.
    let served = flood
        .into_iter()
        .filter(|c| {
            let mut c = c;
            c.set_read_timeout(Some(Duration::from_millis(200)))
                .unwrap();
            let mut b = [0u8; 512];
            matches!(c.read(&mut b), Ok(n) if n > 0)
        })
        .count();
    assert_eq!(
        served, limits.max_per_client,
        "connections of the flood served"
    );
    srv.stop();
}

#[test]
fn idle_keep_alive_connections_are_closed_after_the_idle_timeout() {
    use mlrl_raters::web::server::Limits;
    let limits = Limits {
        idle_timeout: Duration::from_secs(1),
        ..Limits::default()
    };
    assert!(limits.header_timeout >= Duration::from_secs(5));
    let srv = plain_server(limits);
    let mut c = TcpStream::connect(srv.addr).unwrap();
    c.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    c.set_read_timeout(Some(Duration::from_secs(8))).unwrap();
    let mut b = [0u8; 4096];
    assert!(c.read(&mut b).unwrap() > 0, "the answer");
    let started = Instant::now();
    // Then nothing: the server closes the connection (end of stream).
    let n = c.read(&mut b).expect("closed before the read timeout");
    let took = started.elapsed();
    assert_eq!(n, 0);
    assert!(
        took >= Duration::from_millis(800) && took < Duration::from_secs(3),
        "closed after {took:?}"
    );
    srv.stop();
}

#[test]
fn a_full_server_closes_its_oldest_idle_connection_for_a_new_one() {
    use mlrl_raters::web::server::Limits;
    let limits = Limits {
        max_connections: 32,
        max_per_client: 8,
        idle_timeout: Duration::from_secs(5),
        ..Limits::default()
    };
    let srv = plain_server(limits);
    // Issue 29: idle keep-alive connections spread over many addresses,
    // each within its share, fill the server; here 4 x 8 = the cap.
    let mut idle: Vec<TcpStream> = vec![];
    for i in 0..limits.max_connections {
        let from = format!("127.0.0.{}", 10 + i / limits.max_per_client);
        let mut c = connect_from(&from, srv.addr);
        c.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
        c.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let mut b = [0u8; 512];
        assert!(c.read(&mut b).unwrap() > 0, "connection {i} answered");
        idle.push(c);
    }
    std::thread::sleep(Duration::from_millis(200));
    // An honest request is answered at once, not when idle ones time out.
    let started = Instant::now();
    let r = request(&srv.addr.to_string(), "GET", "/", &[], b"");
    let took = started.elapsed();
    assert_eq!(r.status, 200);
    assert!(
        took < Duration::from_millis(2500),
        "an honest request took {took:?} (idle timeout {:?})",
        limits.idle_timeout
    );
    // The one that made room is the connection idle longest.
    let mut first = &idle[0];
    first
        .set_read_timeout(Some(Duration::from_secs(1)))
        .unwrap();
    let mut b = [0u8; 512];
    let closed = match first.read(&mut b) {
        Ok(n) => n == 0,
        Err(e) => !matches!(
            e.kind(),
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
        ),
    };
    assert!(closed, "the oldest idle connection was closed");
    srv.stop();
}

#[cfg(unix)]
#[test]
fn the_secret_and_exports_are_private() {
    use std::os::unix::fs::PermissionsExt;
    let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    let (dir, file) = scratch("private", 1);
    let state = dir.join("state");
    let args = [
        "--segments",
        file.to_str().unwrap(),
        "--state-dir",
        state.to_str().unwrap(),
        "--bind",
        "127.0.0.1:0",
    ];
    let s = Server::start(&args);
    let ada = s.sign_in("Ada");
    s.get("/api/next", Some(&ada.cookie));
    let r = s.post("/api/rate", &ada, &json!({"segment": "cp-0", "class": 1}));
    assert_eq!(r.status, 200, "{}", r.text());
    drop(s);
    let secret = state.join("rater_secret");
    std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o644)).unwrap();
    let s = Server::start(&args);
    assert_eq!(mode(&secret), 0o600, "rater_secret after a restart");
    drop(s);
    let out = dir.join("ratings.csv");
    std::fs::write(&out, "old").unwrap();
    std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o644)).unwrap();
    let run = Command::new(BIN)
        .args([
            "export",
            state.to_str().unwrap(),
            "--format",
            "csv",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert_eq!(mode(&out), 0o600, "the export");
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 2);
}

#[test]
fn a_handler_panic_answers_500_and_the_server_goes_on() {
    use mlrl_raters::web::http::Reply;
    use mlrl_raters::web::server;
    let listener = server::bind("127.0.0.1:0".parse().unwrap()).unwrap();
    let handler: server::Handler = std::sync::Arc::new(|req| {
        if req.path == "/panic" {
            panic!("injected by the test");
        }
        Reply::json(200, &json!({"ok": true}))
    });
    let srv = server::serve(listener, server::Limits::default(), handler).unwrap();
    let addr = srv.addr.to_string();
    for _ in 0..3 {
        let r = request(&addr, "GET", "/panic", &[], b"");
        assert_eq!(r.status, 500);
        assert!(r.error().contains("hit a bug"), "{}", r.text());
        assert_eq!(r.header("x-frame-options"), Some("DENY"));
        let r = request(&addr, "GET", "/fine", &[], b"");
        assert_eq!((r.status, r.json()), (200, json!({"ok": true})));
    }
    srv.stop();
}

#[test]
fn videos_are_only_those_of_known_segments_as_plain_files() {
    let (dir, file) = scratch("video-files", 3);
    let state = dir.join("state");
    let videos = state.join("videos");
    std::fs::create_dir_all(&videos).unwrap();
    std::fs::write(videos.join("stray.webm"), b"not a segment").unwrap();
    std::fs::write(
        videos.join("cp-1.error"),
        "ffmpeg failed (exit status: 1): /home/someone/secret/cp-1.webm: Permission denied",
    )
    .unwrap();
    #[cfg(unix)]
    std::os::unix::fs::symlink(&file, videos.join("cp-2.webm")).unwrap();
    let s = Server::start(&[
        "--segments",
        file.to_str().unwrap(),
        "--state-dir",
        state.to_str().unwrap(),
        "--bind",
        "127.0.0.1:0",
    ]);
    let ada = s.sign_in("Ada");
    let r = s.get("/video/stray.webm", Some(&ada.cookie));
    assert_eq!((r.status, r.error()), (404, "no such clip".to_string()));
    let r = s.get("/video/cp-1.webm", Some(&ada.cookie));
    assert_eq!(r.status, 500);
    assert!(
        r.error().contains("could not be made into a video"),
        "{}",
        r.text()
    );
    for leak in ["/home", "ffmpeg", "Permission"] {
        assert!(!r.text().contains(leak), "{leak} in {}", r.text());
    }
    #[cfg(unix)]
    {
        let r = s.get("/video/cp-2.webm", Some(&ada.cookie));
        assert_eq!(r.status, 404, "a link is not followed: {}", r.text());
        assert!(!r.text().contains("cartpole"), "{}", r.text());
    }
}

/// The load figures of the web rater's notes (not run by default: about 20
/// s of loopback traffic). `cargo test -p mlrl-raters --test web --
/// --ignored --nocapture load_figures`.
#[test]
#[ignore]
fn load_figures() {
    let (_dir, s) = loopback_server("load", 200, &[]);
    let sessions: Vec<Session> = (0..20).map(|i| s.sign_in(&format!("rater {i}"))).collect();
    let server_addr: std::net::SocketAddr = s.addr.parse().unwrap();
    let secs = 5.0;
    let deadline = Instant::now() + Duration::from_secs_f64(secs);
    let (ok, other): (usize, usize) = std::thread::scope(|scope| {
        let hs: Vec<_> = sessions
            .iter()
            .enumerate()
            .map(|(i, sess)| {
                let s = &s;
                // Twenty clients: twenty addresses.
                let from = format!("127.0.0.{}", 10 + i);
                scope.spawn(move || {
                    let (mut ok, mut other) = (0, 0);
                    while Instant::now() < deadline {
                        let c = connect_from(&from, server_addr);
                        let h = [("Cookie", sess.cookie.clone())];
                        let r = send(c, &s.addr, "GET", "/api/next", &h, b"");
                        if r.status == 200 {
                            ok += 1
                        } else {
                            other += 1
                        }
                    }
                    (ok, other)
                })
            })
            .collect();
        hs.into_iter()
            .map(|h| h.join().unwrap())
            .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1))
    });
    println!(
        "LOAD 20 clients, GET /api/next (lease write), one connection each: {:.0} requests/s ({ok} ok, {other} not)",
        ok as f64 / secs
    );
    // The idle connections are another client's (127.0.0.2), as they would
    // be in use: one address gets only its share of the server.
    let idle: Vec<TcpStream> = (0..100)
        .map(|i| {
            let mut c = connect_from("127.0.0.2", server_addr);
            if i % 2 == 1 {
                c.write_all(b"GET / HTTP/1.1\r\nHost: x").unwrap();
            }
            c
        })
        .collect();
    std::thread::sleep(Duration::from_millis(200));
    let mut times: Vec<Duration> = (0..20)
        .map(|_| {
            let t = Instant::now();
            assert_eq!(s.get("/", None).status, 200);
            t.elapsed()
        })
        .collect();
    times.sort();
    println!(
        "IDLE 100 idle or half-header connections open: GET / median {:?}, max {:?}",
        times[10], times[19]
    );
    std::thread::sleep(Duration::from_secs(11));
    let open = idle
        .into_iter()
        .filter(|c| {
            let mut c = c;
            c.set_read_timeout(Some(Duration::from_millis(100)))
                .unwrap();
            let mut b = [0u8; 512];
            // Still open: the read times out (closed: end of stream, a
            // reset, or the 408 then the end).
            matches!(
                c.read(&mut b),
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut)
            )
        })
        .count();
    println!("IDLE after 11 s, {open} of the 100 idle connections of one client still open");
    // Issue 29's floods, from one other client: 520 keep-alive connections
    // each sending a cheap GET every 5 s, and reopened as they close.
    let stop = std::sync::atomic::AtomicBool::new(false);
    let times = std::thread::scope(|scope| {
        scope.spawn(|| {
            let mut conns: Vec<Option<TcpStream>> = (0..520).map(|_| None).collect();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                for c in conns.iter_mut() {
                    let alive = c
                        .as_mut()
                        .is_some_and(|c| c.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n").is_ok());
                    if !alive {
                        *c = try_connect_from("127.0.0.2", server_addr).ok();
                    }
                }
                std::thread::sleep(Duration::from_secs(5));
            }
        });
        std::thread::sleep(Duration::from_secs(2));
        let mut times: Vec<Duration> = (0..40)
            .map(|_| {
                std::thread::sleep(Duration::from_millis(250));
                let t = Instant::now();
                assert_eq!(s.get("/", None).status, 200);
                t.elapsed()
            })
            .collect();
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        times.sort();
        times
    });
    println!(
        "FLOOD 520 keep-alive connections from one other client, a GET each every 5 s, reopened \
         as closed: an honest GET / median {:?}, max {:?} (40 over 10 s)",
        times[20], times[39]
    );
}

/// Issue 29's stall, measured (not run by default: about 6 s). Another
/// connection holds the database's write lock for 5 s, as a long write of
/// another process would, while a skip's write waits for it in the server;
/// 0.5 s in, another rater's honest reads, one after another: /api/stats,
/// /api/session (the sign-in check every request makes) and a clip's video
/// lookup; then /api/next (its lease is a write: it waits for the lock).
/// `cargo test -p mlrl-raters --test web -- --ignored --nocapture locked_database_figures`.
#[test]
#[ignore]
fn locked_database_figures() {
    let (dir, s) = loopback_server("locked", 4, &[]);
    let (alice, bob) = (s.sign_in("alice"), s.sign_in("bob"));
    let clip = s.get("/api/next", Some(&alice.cookie)).json()["segment"]
        .as_str()
        .unwrap()
        .to_string();
    s.get("/api/next", Some(&bob.cookie));
    let video = format!("/video/{clip}.webm");
    let reads = ["/api/stats", "/api/session", video.as_str()];
    let timed = |path: &str| {
        let t = Instant::now();
        let r = s.get(path, Some(&bob.cookie));
        (r.status, t.elapsed())
    };
    for path in reads {
        let (status, took) = timed(path);
        println!("UNLOCKED GET {path}: {status} in {took:?}");
    }
    let db = dir.join("segments.jsonl.rater/ratings.sqlite");
    let hold = Duration::from_secs(5);
    std::thread::scope(|scope| {
        let (locked_tx, locked_rx) = std::sync::mpsc::channel();
        let holder = scope.spawn(move || {
            let other = rusqlite::Connection::open(db).unwrap();
            other.execute_batch("BEGIN IMMEDIATE").unwrap();
            let locked = Instant::now();
            locked_tx.send(locked).unwrap();
            std::thread::sleep(hold);
            other.execute_batch("COMMIT").unwrap();
            locked.elapsed()
        });
        let locked = locked_rx.recv().unwrap();
        let write = scope.spawn(|| {
            let t = Instant::now();
            let r = s.post("/api/skip", &alice, &json!({ "segment": clip }));
            (r.status, t.elapsed())
        });
        std::thread::sleep(Duration::from_millis(500));
        for path in reads {
            let (status, took) = timed(path);
            println!(
                "LOCKED GET {path} (sent {:.2?} into the {hold:?} hold, a skip waiting): {status} in {took:?}",
                locked.elapsed() - took
            );
        }
        let next = timed("/api/next");
        println!("LOCK released after {:.2?}", holder.join().unwrap());
        let (status, took) = write.join().unwrap();
        println!("LOCKED POST /api/skip (sent at the lock): {status} in {took:.2?}");
        println!(
            "LOCKED GET /api/next (a lease, a write; sent after the reads): {} in {:.2?}",
            next.0, next.1
        );
    });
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

#[test]
fn in_a_browser_unsent_ratings_stay_with_the_person_who_made_them() {
    let (dir, file) = scratch("browser-switch", 2);
    let s = Server::start(&[
        "--segments",
        file.to_str().unwrap(),
        "--bind",
        "127.0.0.1:0",
    ]);
    let mut seen = Vec::new();
    let mut after_other = None;
    run_browser(
        &format!("http://{}/", s.addr),
        &[("MLRL_NAME", "Ada"), ("MLRL_SWITCH", "Bob")],
        |line| {
            if line == "OTHER" {
                after_other = Some(s.get("/api/stats", None).json()["ratings"].clone());
            }
            seen.push(line.to_string());
        },
    );
    assert_eq!(seen, ["OTHER", "SENT"]);
    assert_eq!(
        after_other,
        Some(json!(0)),
        "Bob sent none of Ada's ratings"
    );
    let csv = export_csv(&dir.join("segments.jsonl.rater"));
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 1, "{csv}");
    assert!(rows[0].starts_with("cp-0,cartpole-balance,Ada,2,"), "{csv}");
}
