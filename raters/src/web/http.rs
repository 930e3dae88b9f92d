//! HTTP plumbing of the web rater: a request as the handlers see it
//! ([`Incoming`], body already read under a size limit), a reply
//! ([`Reply`]) that always carries the security headers, and the small
//! parsers the handlers need (cookies, query strings, percent-decoding,
//! byte ranges). Nothing here knows about ratings.

use serde_json::{json, Value};
use std::net::IpAddr;

/// The largest request body accepted, in bytes (a rating is about 60).
pub const MAX_BODY: usize = 4096;

/// The headers every response carries: only this origin's scripts, styles
/// and media; no framing; no MIME sniffing; no referrer leaves the page.
pub const SECURITY_HEADERS: [(&str, &str); 4] = [
    (
        "Content-Security-Policy",
        "default-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'self'",
    ),
    ("X-Content-Type-Options", "nosniff"),
    ("X-Frame-Options", "DENY"),
    ("Referrer-Policy", "no-referrer"),
];

/// A request as the handlers see it.
#[derive(Debug, Clone, PartialEq)]
pub struct Incoming {
    /// Upper case: `GET`, `POST`, ...
    pub method: String,
    /// The path as sent, without the query string (not percent-decoded).
    pub path: String,
    /// The raw query string, without `?` (empty if none).
    pub query: String,
    /// Names in lower case.
    pub headers: Vec<(String, String)>,
    /// The body, or the error that reading it gave (too large, unreadable).
    pub body: Result<Vec<u8>, ApiError>,
    /// The client's address (`None` in tests that build requests by hand).
    pub peer: Option<IpAddr>,
}

impl Incoming {
    /// A request with no headers and no body (for tests and tools).
    pub fn new(method: &str, url: &str) -> Incoming {
        let (path, query) = split_url(url);
        Incoming {
            method: method.to_string(),
            path,
            query,
            headers: Vec::new(),
            body: Ok(Vec::new()),
            peer: None,
        }
    }

    /// With a header added (builder style, for tests).
    pub fn with_header(mut self, name: &str, value: &str) -> Incoming {
        self.headers
            .push((name.to_ascii_lowercase(), value.to_string()));
        self
    }

    /// With a body (builder style, for tests).
    pub fn with_body(mut self, body: &[u8]) -> Incoming {
        self.body = if body.len() > MAX_BODY {
            Err(too_large())
        } else {
            Ok(body.to_vec())
        };
        self
    }

    /// The first header of that name (any case).
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }

    /// A cookie's value from the `Cookie` headers.
    pub fn cookie(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .filter(|(n, _)| n == "cookie")
            .flat_map(|(_, v)| v.split(';'))
            .filter_map(|kv| kv.trim().split_once('='))
            .find(|(k, _)| *k == name)
            .map(|(_, v)| v)
    }

    /// A query parameter, percent-decoded; `None` if absent or undecodable.
    pub fn query_param(&self, name: &str) -> Option<String> {
        self.query
            .split('&')
            .filter_map(|kv| kv.split_once('=').or(Some((kv, ""))))
            .find(|(k, _)| *k == name)
            .and_then(|(_, v)| percent_decode(&v.replace('+', " ")))
    }

    /// The body parsed as JSON into `T`; the error says what is wrong with it.
    pub fn json<T: serde::de::DeserializeOwned>(&self) -> Result<T, ApiError> {
        let body = self.body.as_ref().map_err(Clone::clone)?;
        serde_json::from_slice(body).map_err(|e| {
            ApiError::new(
                400,
                format!("the request body is not what was expected: {e}"),
            )
        })
    }
}

/// The 413 of a body over [`MAX_BODY`].
pub fn too_large() -> ApiError {
    ApiError::new(
        413,
        format!("the request body is larger than {MAX_BODY} bytes"),
    )
}

/// `(path, query)` of a request target.
pub fn split_url(url: &str) -> (String, String) {
    match url.split_once('?') {
        Some((p, q)) => (p.to_string(), q.to_string()),
        None => (url.to_string(), String::new()),
    }
}

/// Decodes `%XX` escapes; `None` for a bad escape or text that is not UTF-8.
pub fn percent_decode(s: &str) -> Option<String> {
    let bytes = s.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = s.get(i + 1..i + 3)?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// An error reply: a 4xx or 5xx status and a message for the person or
/// program that sent the request; the body is `{"error": message}`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    pub status: u16,
    pub message: String,
}

impl ApiError {
    pub fn new(status: u16, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            message: message.into(),
        }
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}", self.status, self.message)
    }
}

/// A response. [`Reply::all_headers`] adds [`SECURITY_HEADERS`] and `Cache-Control`.
#[derive(Debug, Clone, PartialEq)]
pub struct Reply {
    pub status: u16,
    pub content_type: &'static str,
    pub body: Vec<u8>,
    /// `Cache-Control`; `no-store` unless a handler says otherwise.
    pub cache: &'static str,
    pub headers: Vec<(String, String)>,
}

impl Reply {
    pub fn new(status: u16, content_type: &'static str, body: Vec<u8>) -> Reply {
        Reply {
            status,
            content_type,
            body,
            cache: "no-store",
            headers: Vec::new(),
        }
    }

    pub fn json(status: u16, value: &Value) -> Reply {
        Reply::new(status, "application/json", value.to_string().into_bytes())
    }

    pub fn html(body: String) -> Reply {
        Reply::new(200, "text/html; charset=utf-8", body.into_bytes())
    }

    pub fn with_header(mut self, name: &str, value: impl Into<String>) -> Reply {
        self.headers.push((name.to_string(), value.into()));
        self
    }

    pub fn with_cache(mut self, cache: &'static str) -> Reply {
        self.cache = cache;
        self
    }

    /// The body as JSON, for tests.
    pub fn body_json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or(Value::Null)
    }

    /// Every header the response carries: its content type, cache policy,
    /// [`SECURITY_HEADERS`], then the handler's own.
    pub fn all_headers(&self) -> Vec<(&str, &str)> {
        let mut h = vec![
            ("Content-Type", self.content_type),
            ("Cache-Control", self.cache),
        ];
        h.extend(SECURITY_HEADERS);
        h.extend(self.headers.iter().map(|(n, v)| (n.as_str(), v.as_str())));
        h
    }
}

impl From<ApiError> for Reply {
    fn from(e: ApiError) -> Reply {
        Reply::json(e.status, &json!({ "error": e.message }))
    }
}

/// What a `Range` header asks of a body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteRange {
    /// No header, or one this server does not understand: the whole body.
    Whole,
    /// Bytes `start..=end`.
    Part(usize, usize),
    /// Outside the body (416).
    Unsatisfiable,
}

/// The byte range a `Range` header asks for in a body of `len` bytes. Only
/// single ranges (`bytes=a-b`, `bytes=a-`, `bytes=-n`) are understood;
/// others get the whole body, which HTTP allows.
pub fn byte_range(header: Option<&str>, len: usize) -> ByteRange {
    let Some(spec) = header.and_then(|h| h.trim().strip_prefix("bytes=")) else {
        return ByteRange::Whole;
    };
    let Some((a, b)) = spec.split_once('-').filter(|_| !spec.contains(',')) else {
        return ByteRange::Whole;
    };
    let (a, b) = (a.trim(), b.trim());
    let last = len.saturating_sub(1);
    let range = match (a.parse::<usize>(), b.parse::<usize>()) {
        (Ok(start), Ok(end)) => Some((start, end.min(last))),
        (Ok(start), Err(_)) if b.is_empty() => Some((start, last)),
        (Err(_), Ok(n)) if a.is_empty() && n > 0 => Some((len.saturating_sub(n), last)),
        _ => None,
    };
    match range {
        Some((start, end)) if len > 0 && start < len && start <= end => ByteRange::Part(start, end),
        _ => ByteRange::Unsatisfiable,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percent_decoding() {
        assert_eq!(percent_decode("%2e%2E/a%20b").as_deref(), Some("../a b"));
        assert_eq!(percent_decode("plain").as_deref(), Some("plain"));
        assert_eq!(percent_decode("%2"), None);
        assert_eq!(percent_decode("%zz"), None);
        assert_eq!(percent_decode("%ff"), None);
    }

    #[test]
    fn cookies_queries_headers() {
        let r = Incoming::new("GET", "/api/next?exclude=a%2Cb&x")
            .with_header("Cookie", "x=1; mlrl_rater=tok; y=2")
            .with_header("Content-Type", "application/json");
        assert_eq!(r.path, "/api/next");
        assert_eq!(r.cookie("mlrl_rater"), Some("tok"));
        assert_eq!(r.cookie("nope"), None);
        assert_eq!(r.query_param("exclude").as_deref(), Some("a,b"));
        assert_eq!(r.query_param("x").as_deref(), Some(""));
        assert_eq!(r.header("content-type"), Some("application/json"));
    }

    #[test]
    fn bodies_are_limited_and_parsed() {
        let big = vec![b' '; MAX_BODY + 1];
        let r = Incoming::new("POST", "/").with_body(&big);
        assert_eq!(r.json::<Value>().unwrap_err().status, 413);
        let r = Incoming::new("POST", "/").with_body(b"{\"a\":");
        let e = r.json::<Value>().unwrap_err();
        assert_eq!(e.status, 400);
        assert!(e.message.contains("not what was expected"), "{e}");
    }

    #[test]
    fn byte_ranges() {
        use ByteRange::*;
        assert_eq!(byte_range(None, 10), Whole);
        assert_eq!(byte_range(Some("bytes=0-"), 10), Part(0, 9));
        assert_eq!(byte_range(Some("bytes=2-4"), 10), Part(2, 4));
        assert_eq!(byte_range(Some("bytes=2-40"), 10), Part(2, 9));
        assert_eq!(byte_range(Some("bytes=-3"), 10), Part(7, 9));
        assert_eq!(byte_range(Some("bytes=-30"), 10), Part(0, 9));
        assert_eq!(byte_range(Some("bytes=10-"), 10), Unsatisfiable);
        assert_eq!(byte_range(Some("bytes=5-2"), 10), Unsatisfiable);
        assert_eq!(byte_range(Some("bytes=x-2"), 10), Unsatisfiable);
        assert_eq!(byte_range(Some("bytes=-0"), 10), Unsatisfiable);
        assert_eq!(byte_range(Some("bytes=0-1,4-5"), 10), Whole);
        assert_eq!(byte_range(Some("items=0-1"), 10), Whole);
    }
}
