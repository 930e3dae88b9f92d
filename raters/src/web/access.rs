//! Who may do what on the web rater: the checks every request passes before
//! a handler sees it.
//!
//! - **Host**: on a loopback bind, only `127.0.0.1`, `localhost` and `[::1]`
//!   with the bound port are accepted, so a page on another site cannot reach
//!   the rater through DNS rebinding.
//! - **POSTs** must be `Content-Type: application/json` and carry an `Origin`
//!   equal to `http://<Host>`: a form or script on another site can send
//!   neither, and the sign-in cookie is `SameSite=Strict` besides.
//! - **Sign-in token**: an `HttpOnly` cookie ([`COOKIE`]) holding the token
//!   the store issued; the store keeps only its hash.
//! - **CSRF token**: every POST after sign-in also carries `X-CSRF-Token`,
//!   `hex(HMAC-SHA-256(secret, token))` with a secret kept in the state
//!   directory ([`SECRET_FILE`]), so the value survives a restart of the web
//!   process without being stored anywhere.
//! - **Invite code**: on a non-loopback bind, signing in needs the code given
//!   with `--invite` (at least [`MIN_INVITE_CHARS`] characters, of which
//!   [`MIN_INVITE_DISTINCT`] different; or generated and printed at start),
//!   so strangers on the network cannot sign in.
//! - **Personal codes** (the store's): a name already taken needs its
//!   code, and its code is enough (no invite: it was claimed with one).
//! - **Limits that no one can turn against the owner** ([`super::limit`]):
//!   - the right personal code always signs in: it is checked before any
//!     limit, so wrong guesses by others, from anywhere, cannot lock the
//!     owner out;
//!   - wrong personal codes count against the claimed name and against the
//!     client address, and a wrong invite against the address; past
//!     [`FREE_FAILURES`], each further failure makes that key wait
//!     [`BACKOFF_BASE`], doubling up to [`BACKOFF_MAX`] (a back-off, not a
//!     wall: a person who mistyped tries again within a minute); a key
//!     that failed nothing for [`FAILURE_MEMORY`] starts afresh. While a key
//!     waits, a wrong code gets 429 with `Retry-After` and an invite is not
//!     looked at. What keeps a personal code from being guessed is its 59
//!     bits: at the server's ~1,500 answers a second, finding one takes
//!     millions of years on average;
//!   - claiming new names is limited per client address ([`SIGNUP_BURST`]
//!     at once, then one per [`SIGNUP_EVERY`]).
//!
//!   Behind a proxy, or on loopback, every client is one address: the
//!   per-address limits are shared, but the owner's right code still works.
//! - The `rater_secret` file is made, and kept, mode 0600
//!   ([`load_or_make_secret`] puts it back at start).
//!
//! HMAC-SHA-256 is RustCrypto's `hmac` and `sha2`; comparisons of secrets
//! are constant-time (`hmac`'s `verify_slice`, `subtle`).

use super::http::{ApiError, Incoming};
use super::limit::{Backoff, Bucket};
use crate::store::sha256::hex;
use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;
use std::io::Write;
use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;
use subtle::ConstantTimeEq;

/// The shortest `--invite` accepted.
pub const MIN_INVITE_CHARS: usize = 10;
/// How many different characters an `--invite` must have at least.
pub const MIN_INVITE_DISTINCT: usize = 6;
/// Failed attempts per client address, and per claimed name, that cost nothing.
pub const FREE_FAILURES: u32 = 5;
/// The wait after the first failure past [`FREE_FAILURES`]; it doubles with each further one.
pub const BACKOFF_BASE: Duration = Duration::from_secs(1);
/// The longest wait between two counted attempts.
pub const BACKOFF_MAX: Duration = Duration::from_secs(60);
/// How long a key's failures are remembered after its last one.
pub const FAILURE_MEMORY: Duration = Duration::from_secs(15 * 60);
/// New names one client address may claim at once.
pub const SIGNUP_BURST: u32 = 20;
/// Then one more new name per this long.
pub const SIGNUP_EVERY: Duration = Duration::from_secs(30);

/// The sign-in cookie's name.
pub const COOKIE: &str = "mlrl_rater";

/// The file in the state directory that holds the CSRF secret (hex, 0600).
pub use mlrl_shared::run_dir::RATER_SECRET as SECRET_FILE;

/// The request-independent half of access control.
pub struct Access {
    secret: [u8; 32],
    bound: SocketAddr,
    invite: Option<String>,
    /// Failed invite and personal-code attempts, per address and per name.
    pub failures: Backoff,
    /// New names claimed, per address.
    pub signups: Bucket,
}

impl Access {
    pub fn new(secret: [u8; 32], bound: SocketAddr, invite: Option<String>) -> Access {
        Access {
            secret,
            bound,
            invite,
            failures: Backoff::new(FREE_FAILURES, BACKOFF_BASE, BACKOFF_MAX, FAILURE_MEMORY),
            signups: Bucket::new(SIGNUP_BURST, SIGNUP_EVERY),
        }
    }

    /// Whether signing in needs an invite code.
    pub fn invite_required(&self) -> bool {
        self.invite.is_some()
    }

    /// Rejects a request whose `Host` is not this server (loopback binds only).
    pub fn check_host(&self, req: &Incoming) -> Result<(), ApiError> {
        if !self.bound.ip().is_loopback() {
            return Ok(());
        }
        let port = self.bound.port();
        let host = req.header("host").unwrap_or("");
        let ok = ["127.0.0.1", "localhost", "[::1]"]
            .iter()
            .any(|h| host.eq_ignore_ascii_case(&format!("{h}:{port}")));
        if ok {
            Ok(())
        } else {
            Err(ApiError::new(
                421,
                format!("this server answers to http://127.0.0.1:{port}/ only, not Host {host:?}"),
            ))
        }
    }

    /// The checks of every POST: JSON content type and a same-origin `Origin`.
    pub fn check_post(&self, req: &Incoming) -> Result<(), ApiError> {
        let ct = req.header("content-type").unwrap_or("");
        if !ct
            .split(';')
            .next()
            .unwrap_or("")
            .trim()
            .eq_ignore_ascii_case("application/json")
        {
            return Err(ApiError::new(
                415,
                format!("expected Content-Type: application/json, got {ct:?}"),
            ));
        }
        let host = req.header("host").unwrap_or("");
        let want = format!("http://{host}");
        match req.header("origin") {
            Some(o) if !host.is_empty() && o.eq_ignore_ascii_case(&want) => Ok(()),
            Some(o) => Err(ApiError::new(
                403,
                format!("cross-site request refused: Origin {o:?} is not {want:?}"),
            )),
            None => Err(ApiError::new(
                403,
                "cross-site request refused: a POST must carry an Origin header",
            )),
        }
    }

    /// Checks an invite code given at sign-in.
    pub fn check_invite(&self, given: Option<&str>) -> Result<(), ApiError> {
        let Some(want) = &self.invite else {
            return Ok(());
        };
        let given = given.unwrap_or("").trim();
        if given.is_empty() {
            Err(ApiError::new(
                403,
                "signing in here needs the invite code: ask whoever runs this rater",
            ))
        } else if bool::from(given.as_bytes().ct_eq(want.as_bytes())) {
            Ok(())
        } else {
            Err(ApiError::new(403, "that invite code is not right"))
        }
    }

    /// The CSRF token that belongs with a sign-in token.
    pub fn csrf_for(&self, token: &str) -> String {
        hex(&hmac_sha256(&self.secret, token.as_bytes()))
    }

    /// Checks the `X-CSRF-Token` header against the sign-in token.
    pub fn check_csrf(&self, req: &Incoming, token: &str) -> Result<(), ApiError> {
        let mut mac = <Hmac<Sha256> as KeyInit>::new_from_slice(&self.secret)
            .expect("HMAC takes keys of any length");
        mac.update(token.as_bytes());
        match req.header("x-csrf-token") {
            Some(got) if unhex(got).is_some_and(|tag| mac.verify_slice(&tag).is_ok()) => Ok(()),
            Some(_) => Err(ApiError::new(
                403,
                "the X-CSRF-Token header does not match this sign-in: reload the page",
            )),
            None => Err(ApiError::new(
                403,
                "missing X-CSRF-Token header: reload the page",
            )),
        }
    }
}

/// The `Set-Cookie` value that signs a browser in (for `max_age`, the
/// session's lifetime) or out (`None`).
pub fn cookie_header(token: Option<&str>, max_age: std::time::Duration) -> String {
    match token {
        Some(t) => format!(
            "{COOKIE}={t}; Path=/; HttpOnly; SameSite=Strict; Max-Age={}",
            max_age.as_secs()
        ),
        None => format!("{COOKIE}=; Path=/; HttpOnly; SameSite=Strict; Max-Age=0"),
    }
}

/// Reads the state directory's secret, making it (random, mode 0600) if
/// absent; one found with wider permissions is put back to 0600.
pub fn load_or_make_secret(dir: &Path) -> std::io::Result<[u8; 32]> {
    let path = dir.join(SECRET_FILE);
    if let Ok(text) = std::fs::read_to_string(&path) {
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))?;
        }
        if let Some(bytes) = unhex(text.trim()) {
            if let Ok(secret) = <[u8; 32]>::try_from(bytes.as_slice()) {
                return Ok(secret);
            }
        }
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("{} is not 64 hex digits: delete it to make a new one (everyone then reloads the page)", path.display()),
        ));
    }
    let secret: [u8; 32] = rand::random();
    let mut opts = std::fs::OpenOptions::new();
    opts.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut opts, 0o600);
    let mut f = opts.open(&path)?;
    f.write_all(hex(&secret).as_bytes())?;
    f.sync_all()?;
    Ok(secret)
}

/// A random code of 12 lower-case letters and digits (no look-alikes), about
/// 59 bits, from the operating system's generator.
pub fn make_invite() -> String {
    use rand::Rng;
    const ALPHABET: &[u8] = crate::store::CODE_ALPHABET;
    let mut rng = rand::rngs::OsRng;
    loop {
        let code: String = (0..12)
            .map(|_| ALPHABET[rng.gen_range(0..ALPHABET.len())] as char)
            .collect();
        if check_invite_strength(&code).is_ok() {
            return code;
        }
    }
}

/// Whether a hand-given invite code is strong enough: at least
/// [`MIN_INVITE_CHARS`] characters, [`MIN_INVITE_DISTINCT`] of them different.
pub fn check_invite_strength(code: &str) -> Result<(), String> {
    let chars = code.chars().count();
    let distinct = code.chars().collect::<std::collections::HashSet<_>>().len();
    if chars < MIN_INVITE_CHARS || distinct < MIN_INVITE_DISTINCT {
        return Err(format!(
            "--invite: the code is too weak ({chars} characters, {distinct} different): use at \
             least {MIN_INVITE_CHARS} characters with {MIN_INVITE_DISTINCT} different ones, or \
             leave --invite out to have one made"
        ));
    }
    Ok(())
}

/// HMAC-SHA-256 (RFC 2104), RustCrypto's.
pub fn hmac_sha256(key: &[u8], msg: &[u8]) -> [u8; 32] {
    let mut mac =
        <Hmac<Sha256> as KeyInit>::new_from_slice(key).expect("HMAC takes keys of any length");
    mac.update(msg);
    mac.finalize()
        .into_bytes()
        .as_slice()
        .try_into()
        .expect("HMAC-SHA-256 is 32 bytes")
}

fn unhex(s: &str) -> Option<Vec<u8>> {
    if s.len() & 1 == 1 {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hmac_matches_rfc_4231() {
        // RFC 4231 test cases 1 and 2.
        let mac = hmac_sha256(&[0x0b; 20], b"Hi There");
        assert_eq!(
            hex(&mac),
            "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"
        );
        let mac = hmac_sha256(b"Jefe", b"what do ya want for nothing?");
        assert_eq!(
            hex(&mac),
            "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
        );
    }

    fn access(bind: &str, invite: Option<&str>) -> Access {
        Access::new([7; 32], bind.parse().unwrap(), invite.map(String::from))
    }

    #[test]
    fn hosts_origins_and_content_types() {
        let a = access("127.0.0.1:8765", None);
        let get = |host: &str| Incoming::new("GET", "/").with_header("Host", host);
        assert!(a.check_host(&get("127.0.0.1:8765")).is_ok());
        assert!(a.check_host(&get("localhost:8765")).is_ok());
        assert_eq!(
            a.check_host(&get("evil.example:8765")).unwrap_err().status,
            421
        );
        assert!(access("0.0.0.0:1", None).check_host(&get("any:1")).is_ok());

        let post = |ct: &str, origin: Option<&str>| {
            let r = Incoming::new("POST", "/api/rate")
                .with_header("Host", "127.0.0.1:8765")
                .with_header("Content-Type", ct);
            match origin {
                Some(o) => r.with_header("Origin", o),
                None => r,
            }
        };
        let ok = Some("http://127.0.0.1:8765");
        assert!(a
            .check_post(&post("application/json; charset=utf-8", ok))
            .is_ok());
        assert_eq!(
            a.check_post(&post("text/plain", ok)).unwrap_err().status,
            415
        );
        let e = a
            .check_post(&post("application/json", Some("http://evil.example")))
            .unwrap_err();
        assert!(e.status == 403 && e.message.contains("evil.example"), "{e}");
        assert_eq!(
            a.check_post(&post("application/json", None))
                .unwrap_err()
                .status,
            403
        );
    }

    #[test]
    fn csrf_and_invites() {
        let a = access("127.0.0.1:1", Some("code"));
        let t = a.csrf_for("tok");
        assert_eq!(t.len(), 64);
        assert_ne!(t, a.csrf_for("tok2"));
        let req = |h: Option<&str>| match h {
            Some(v) => Incoming::new("POST", "/").with_header("X-CSRF-Token", v),
            None => Incoming::new("POST", "/"),
        };
        assert!(a.check_csrf(&req(Some(&t)), "tok").is_ok());
        assert!(a.check_csrf(&req(Some(&t)), "other").is_err());
        assert!(a
            .check_csrf(&req(None), "tok")
            .unwrap_err()
            .message
            .contains("missing"));
        assert!(a.check_invite(Some(" code ")).is_ok());
        assert!(a
            .check_invite(Some("nope"))
            .unwrap_err()
            .message
            .contains("not right"));
        assert!(a
            .check_invite(None)
            .unwrap_err()
            .message
            .contains("needs the invite"));
        assert!(access("127.0.0.1:1", None).check_invite(None).is_ok());
        assert_eq!(make_invite().len(), 12);
        assert!(check_invite_strength(&make_invite()).is_ok());
    }

    #[test]
    fn weak_invites_are_refused() {
        for weak in ["1", "123456789", "aaaaaaaaaaaaaaaa", "ababababcc"] {
            assert!(check_invite_strength(weak).is_err(), "{weak}");
        }
        let e = check_invite_strength("7").unwrap_err();
        assert!(e.contains("too weak (1 characters"), "{e}");
        assert!(check_invite_strength("open-sesame").is_ok());
    }

    #[test]
    fn secret_is_made_once_and_kept() {
        let dir = std::env::temp_dir().join(format!("mlrl-web-secret-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let s1 = load_or_make_secret(&dir).unwrap();
        assert_eq!(load_or_make_secret(&dir).unwrap(), s1);
        std::fs::write(dir.join(SECRET_FILE), "zz").unwrap();
        assert!(load_or_make_secret(&dir).is_err());
    }

    #[cfg(unix)]
    #[test]
    fn a_secret_made_readable_by_others_is_private_again_at_start() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("mlrl-web-secret-mode-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let s1 = load_or_make_secret(&dir).unwrap();
        let path = dir.join(SECRET_FILE);
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&path), 0o600);
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert_eq!(load_or_make_secret(&dir).unwrap(), s1);
        assert_eq!(mode(&path), 0o600);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
