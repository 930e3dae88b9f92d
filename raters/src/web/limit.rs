//! Rate limits of the web rater that a client cannot turn against others:
//! [`Backoff`] for failed attempts (wrong codes), [`Bucket`] for things
//! that are fine in moderation (claiming new names), [`LogLimit`] for the
//! log. Each counts per key (a client address, a claimed name) in memory;
//! a restart forgets them.
//!
//! Not here: which requests count (the sign-in route decides, see
//! [`super::access`]'s module doc).

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Keys kept at most; past this, the ones with nothing left to remember go.
const MAX_KEYS: usize = 10_000;

/// Failed attempts per key, answered with a growing wait rather than a
/// wall: the first `free` failures cost nothing; after them, each failure
/// makes the key wait `base`, doubling with every further one up to `max`,
/// before its next attempt counts. A key's failures are forgotten once it
/// has failed nothing for `forget`.
pub struct Backoff {
    free: u32,
    base: Duration,
    max: Duration,
    forget: Duration,
    keys: Mutex<HashMap<String, (u32, Instant)>>,
}

impl Backoff {
    pub fn new(free: u32, base: Duration, max: Duration, forget: Duration) -> Backoff {
        Backoff {
            free,
            base,
            max,
            forget,
            keys: Mutex::new(HashMap::new()),
        }
    }

    /// The wait after `failures` failures.
    fn wait_after(&self, failures: u32) -> Duration {
        match failures.checked_sub(self.free) {
            None | Some(0) => Duration::ZERO,
            Some(n) => self
                .base
                .saturating_mul(1u32 << (n - 1).min(20))
                .min(self.max),
        }
    }

    /// `Err(wait)` while `key` must wait before its next attempt counts.
    pub fn check(&self, key: &str) -> Result<(), Duration> {
        let now = Instant::now();
        let map = self.keys.lock().unwrap_or_else(|e| e.into_inner());
        let Some(&(failures, last)) = map.get(key) else {
            return Ok(());
        };
        let since = now.duration_since(last);
        if since >= self.forget {
            return Ok(());
        }
        match self.wait_after(failures).checked_sub(since) {
            Some(left) if !left.is_zero() => Err(left),
            _ => Ok(()),
        }
    }

    /// Records a failed attempt of `key`.
    pub fn fail(&self, key: &str) {
        let now = Instant::now();
        let mut map = self.keys.lock().unwrap_or_else(|e| e.into_inner());
        if map.len() >= MAX_KEYS {
            let forget = self.forget;
            map.retain(|_, (_, last)| now.duration_since(*last) < forget);
        }
        let e = map.entry(key.to_string()).or_insert((0, now));
        if now.duration_since(e.1) >= self.forget {
            e.0 = 0;
        }
        *e = (e.0.saturating_add(1), now);
    }
}

/// A token bucket per key: `burst` at once, then one more every `every`.
pub struct Bucket {
    burst: u32,
    every: Duration,
    keys: Mutex<HashMap<String, (f64, Instant)>>,
}

impl Bucket {
    pub fn new(burst: u32, every: Duration) -> Bucket {
        Bucket {
            burst: burst.max(1),
            every,
            keys: Mutex::new(HashMap::new()),
        }
    }

    /// Takes one token of `key`: `Err(wait)` (how long until there is one)
    /// if it has none.
    pub fn take(&self, key: &str) -> Result<(), Duration> {
        let now = Instant::now();
        let full = f64::from(self.burst);
        let rate = 1.0 / self.every.as_secs_f64().max(1e-9);
        let mut map = self.keys.lock().unwrap_or_else(|e| e.into_inner());
        if map.len() >= MAX_KEYS {
            let refill = self.every.saturating_mul(self.burst);
            map.retain(|_, (_, t)| now.duration_since(*t) < refill);
        }
        let (tokens, last) = map.entry(key.to_string()).or_insert((full, now));
        *tokens = (*tokens + now.duration_since(*last).as_secs_f64() * rate).min(full);
        *last = now;
        if *tokens >= 1.0 {
            *tokens -= 1.0;
            Ok(())
        } else {
            Err(Duration::from_secs_f64((1.0 - *tokens) / rate))
        }
    }
}

/// At most `max` log lines per `window`; what it held back is counted and
/// said with the first line of a later window.
pub struct LogLimit {
    max: u32,
    window: Duration,
    state: Mutex<(Instant, u32, u64)>,
}

impl LogLimit {
    pub fn new(max: u32, window: Duration) -> LogLimit {
        LogLimit {
            max,
            window,
            state: Mutex::new((Instant::now(), 0, 0)),
        }
    }

    /// `Some(held)` if a line may be written now (`held`: how many were held
    /// back since the last one written); `None` if it is held back.
    pub fn allow(&self) -> Option<u64> {
        let now = Instant::now();
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let (start, written, held) = &mut *s;
        if now.duration_since(*start) >= self.window {
            *start = now;
            *written = 0;
        }
        if *written < self.max {
            *written += 1;
            Some(std::mem::take(held))
        } else {
            *held += 1;
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_is_free_at_first_then_doubles_up_to_its_cap() {
        let b = Backoff::new(
            2,
            Duration::from_secs(1),
            Duration::from_secs(4),
            Duration::from_secs(60),
        );
        let waits: Vec<Duration> = (0..7).map(|n| b.wait_after(n)).collect();
        let s = Duration::from_secs;
        assert_eq!(waits, [s(0), s(0), s(0), s(1), s(2), s(4), s(4)]);
        for _ in 0..2 {
            b.fail("k");
            assert!(b.check("k").is_ok());
        }
        b.fail("k");
        let wait = b.check("k").unwrap_err();
        assert!(
            wait > Duration::from_millis(900) && wait <= s(1),
            "{wait:?}"
        );
        assert!(b.check("other").is_ok(), "other keys are not affected");
    }

    #[test]
    fn backoff_waits_pass_and_failures_are_forgotten() {
        let ms = Duration::from_millis;
        let b = Backoff::new(0, ms(50), ms(50), ms(200));
        b.fail("k");
        assert!(b.check("k").is_err());
        std::thread::sleep(ms(70));
        assert!(b.check("k").is_ok(), "a back-off is a wait, not a wall");
        std::thread::sleep(ms(200));
        b.fail("k");
        assert_eq!(b.keys.lock().unwrap()["k"].0, 1, "old failures forgotten");
    }

    #[test]
    fn buckets_allow_a_burst_then_refill() {
        let b = Bucket::new(3, Duration::from_millis(100));
        for _ in 0..3 {
            assert!(b.take("ip").is_ok());
        }
        let wait = b.take("ip").unwrap_err();
        assert!(wait <= Duration::from_millis(100), "{wait:?}");
        assert!(b.take("other").is_ok());
        std::thread::sleep(Duration::from_millis(120));
        assert!(b.take("ip").is_ok());
        assert!(b.take("ip").is_err());
    }

    #[test]
    fn the_log_limit_holds_lines_back_and_counts_them() {
        let l = LogLimit::new(2, Duration::from_millis(100));
        assert_eq!(l.allow(), Some(0));
        assert_eq!(l.allow(), Some(0));
        assert_eq!(l.allow(), None);
        assert_eq!(l.allow(), None);
        std::thread::sleep(Duration::from_millis(120));
        assert_eq!(l.allow(), Some(2));
    }
}
