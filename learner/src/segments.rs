//! Cutting the actors' rollouts into the fixed-length segments that raters
//! rate (RbRL: 50 steps), and the bounded pool of unrated candidates that
//! query selection draws from.
//!
//! For: turning a stream of rollout chunks into [`Segment`]s with stable ids.
//! Not for: choosing which segments to query (uniform or ensemble
//! disagreement), rating them or storing rated ones — those take segments out
//! of the pool with [`Segmenter::take`].
//!
//! Each environment's steps are cut into windows of `length` steps that start
//! at episode steps 0, `stride`, 2·`stride`, ... (so `stride == length` tiles
//! the episode; a larger stride keeps one window in every `stride` steps) and
//! are kept only if they fit inside one episode: an end code other than
//! [`END_CONTINUE`] may only be at a window's last step. A window may span
//! chunks: each (actor, env) carries its partial window over to the actor's
//! next chunk. A gap in an actor's chunk sequence (a chunk never seen) drops
//! the partial windows of that actor's environments and restarts their
//! alignment at the new chunk's first step, since a segment must be
//! contiguous.
//!
//! The pool holds at most `capacity` segments. When full, either the oldest
//! (first pushed) is evicted, so the candidates are always the most recent
//! behaviour — what the current policy does — or, with a reservoir
//! ([`Segmenter::with_reservoir`]), the k-th segment ever finished replaces a
//! uniformly drawn pool entry with probability capacity / k (Vitter's
//! Algorithm R, less what was taken out to be rated), so the pool is a
//! uniform sample of the run's whole history. Within one chunk, segments are
//! pushed in (env, start step) order. A segment holds `length × (O + A + 1 +
//! S)` f64s (quadruped-walk, length 50: about 60 kB), which is what sizes the
//! capacity.

use mlrl_shared::seeding::Rng;
use mlrl_shared::wire::{
    ChunkHeader, ChunkLayout, CHUNK_VERSION, END_CONTINUE, END_TERMINATED, END_TRUNCATED,
};
use mlrl_shared::{input_error, InputError};
use rand::Rng as _;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};

/// Which steps a segment is: actor, environment of that actor, and the
/// environment's global step (steps since the run began, `sequence × steps +
/// t` of the chunk where the segment starts) of its first step. Stable across
/// runs with the same seed and unique within a run.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize,
)]
pub struct SegmentId {
    pub actor: u32,
    pub env: u32,
    pub start_step: u64,
}

impl std::fmt::Display for SegmentId {
    /// `a0-e3-s12050`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "a{}-e{}-s{}", self.actor, self.env, self.start_step)
    }
}

/// L consecutive steps of one environment, row-major: `obs` L×O, `actions`
/// L×A, `rewards` L (the task's true reward), `states` L×S (MuJoCo state
/// before each step, for raters that render or replay).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub id: SegmentId,
    pub obs: Vec<f64>,
    pub actions: Vec<f64>,
    pub rewards: Vec<f64>,
    pub states: Vec<f64>,
}

impl Segment {
    /// Number of steps L.
    pub fn steps(&self) -> usize {
        self.rewards.len()
    }
    /// Sum of the true per-step rewards (what a simulated rater bins).
    pub fn true_return(&self) -> f64 {
        self.rewards.iter().sum()
    }
}

/// Per (actor, env): the window being filled and the steps to skip before the
/// next window starts.
#[derive(Debug, Default, Serialize, Deserialize)]
struct Carry {
    partial: Option<Segment>,
    skip: usize,
}

/// Cuts chunks into segments and keeps the newest `capacity` of them.
/// Serialisable whole: a checkpoint holds the partial windows and the pool.
#[derive(Debug, Serialize, Deserialize)]
pub struct Segmenter {
    length: usize,
    stride: usize,
    capacity: usize,
    layout: Option<ChunkLayout>,
    last_sequence: BTreeMap<u32, u64>,
    carry: BTreeMap<(u32, u32), Carry>,
    pool: VecDeque<Segment>,
    evicted: u64,
    /// The reservoir's generator, and how many segments were finished.
    #[serde(default)]
    reservoir: Option<Rng>,
    #[serde(default)]
    finished: u64,
}

impl Segmenter {
    /// `length` ≥ 1 steps per segment, a pool of `capacity` ≥ 1 segments,
    /// windows starting every `stride` ≥ `length` steps of an episode.
    pub fn new(length: usize, capacity: usize, stride: usize) -> Result<Segmenter, InputError> {
        if length == 0 {
            return Err(input_error!("segment length: got 0, expected at least 1"));
        }
        if capacity == 0 {
            return Err(input_error!(
                "segment pool capacity: got 0, expected at least 1"
            ));
        }
        if stride < length {
            return Err(input_error!(
                "segment stride: got {stride}, expected at least the segment length {length} \
                 (segments do not overlap)"
            ));
        }
        Ok(Segmenter {
            length,
            stride,
            capacity,
            layout: None,
            last_sequence: BTreeMap::new(),
            carry: BTreeMap::new(),
            pool: VecDeque::new(),
            evicted: 0,
            reservoir: None,
            finished: 0,
        })
    }

    /// The pool as a uniform sample of every segment so far (module doc),
    /// drawn with `rng`.
    pub fn with_reservoir(mut self, rng: Rng) -> Segmenter {
        self.reservoir = Some(rng);
        self
    }

    /// Cuts one chunk; returns how many segments it finished. Chunks of one
    /// actor must come in increasing `sequence` and all chunks must share the
    /// first chunk's layout; a chunk that breaks this, or has an unknown end
    /// code, is refused and changes nothing.
    pub fn push(&mut self, header: &ChunkHeader, payload: &[f64]) -> Result<usize, String> {
        let (actor, seq) = (header.actor, header.sequence);
        let layout = ChunkLayout::from_header(header);
        if header.version != CHUNK_VERSION {
            return Err(format!(
                "chunk of actor {actor} has layout version {}, expected {CHUNK_VERSION}",
                header.version
            ));
        }
        if let Some(first) = self.layout.filter(|l| *l != layout) {
            return Err(format!(
                "chunk of actor {actor} has layout {layout:?}, expected {first:?}"
            ));
        }
        if payload.len() != layout.len() {
            return Err(format!(
                "chunk of actor {actor} has {} values, its layout needs {}",
                payload.len(),
                layout.len()
            ));
        }
        let ends = &payload[layout.ends()];
        let known = [END_CONTINUE, END_TRUNCATED, END_TERMINATED];
        if let Some(i) = ends.iter().position(|c| !known.contains(c)) {
            return Err(format!(
                "actor {actor} env {} step {}: unknown end code {}",
                i / layout.steps,
                i % layout.steps,
                ends[i]
            ));
        }
        let gap = match self.last_sequence.get(&actor) {
            Some(&last) if seq <= last => {
                return Err(format!(
                    "actor {actor}: chunk sequence {seq} after {last}; chunks must come in order"
                ))
            }
            Some(&last) => seq != last + 1,
            None => false,
        };
        self.layout = Some(layout);
        self.last_sequence.insert(actor, seq);

        let t_len = layout.steps;
        let mut finished = Vec::new();
        for env in 0..layout.envs {
            let c = self.carry.entry((actor, env as u32)).or_default();
            if gap {
                *c = Carry::default();
            }
            for t in 0..t_len {
                let at = layout.at(env, t);
                let episode_ends = payload[layout.ends().start + at] != END_CONTINUE;
                if c.skip > 0 {
                    c.skip = if episode_ends { 0 } else { c.skip - 1 };
                    continue;
                }
                let w = c.partial.get_or_insert_with(|| Segment {
                    id: SegmentId {
                        actor,
                        env: env as u32,
                        start_step: seq * t_len as u64 + t as u64,
                    },
                    ..Segment::default()
                });
                let rows = |region: std::ops::Range<usize>, width: usize| {
                    &payload[region.start + at * width..region.start + (at + 1) * width]
                };
                w.obs.extend_from_slice(rows(layout.obs(), layout.obs_dim));
                w.actions
                    .extend_from_slice(rows(layout.actions(), layout.action_dim));
                w.rewards.push(payload[layout.rewards().start + at]);
                w.states
                    .extend_from_slice(rows(layout.states(), layout.state_dim));
                if w.steps() == self.length {
                    finished.extend(c.partial.take());
                    c.skip = if episode_ends {
                        0
                    } else {
                        self.stride - self.length
                    };
                } else if episode_ends {
                    // The window would cross into the next episode.
                    c.partial = None;
                    c.skip = 0;
                }
            }
        }
        let count = finished.len();
        for segment in finished {
            self.finished += 1;
            if self.pool.len() < self.capacity {
                self.pool.push_back(segment);
                continue;
            }
            self.evicted += 1;
            match self.reservoir.as_mut() {
                None => {
                    self.pool.pop_front();
                    self.pool.push_back(segment);
                }
                Some(rng) => {
                    let j = rng.gen_range(0..self.finished);
                    if (j as usize) < self.capacity {
                        self.pool[j as usize] = segment;
                    }
                }
            }
        }
        Ok(count)
    }

    /// The unrated candidates (oldest first without a reservoir).
    pub fn pool(&self) -> &VecDeque<Segment> {
        &self.pool
    }

    /// Removes the segment `id` from the pool (to be rated), if it is there.
    pub fn take(&mut self, id: SegmentId) -> Option<Segment> {
        let i = self.pool.iter().position(|s| s.id == id)?;
        self.pool.remove(i)
    }

    /// Segments in the pool.
    pub fn len(&self) -> usize {
        self.pool.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pool.is_empty()
    }

    /// Segments evicted unrated since the start (for logging).
    pub fn evicted(&self) -> u64 {
        self.evicted
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    const O: usize = 2;
    const A: usize = 1;
    const S: usize = 3;

    /// A value that names its region (0 obs, 1 actions, 2 rewards, 3 states),
    /// actor, env, global step and column, so a segment's content can be
    /// checked exactly.
    fn tag(region: u64, actor: u32, env: u32, step: u64, col: usize) -> f64 {
        ((((region * 10 + actor as u64) * 10 + env as u64) * 1_000_000 + step) * 10 + col as u64)
            as f64
    }

    /// Chunk `seq` of `actor`; `end(env, global_step)` gives the end codes.
    fn chunk(
        actor: u32,
        seq: u64,
        envs: usize,
        steps: usize,
        end: impl Fn(u32, u64) -> f64,
    ) -> (ChunkHeader, Vec<f64>) {
        let h = ChunkHeader {
            version: CHUNK_VERSION,
            actor,
            sequence: seq,
            envs: envs as u32,
            steps: steps as u32,
            obs_dim: O as u32,
            action_dim: A as u32,
            state_dim: S as u32,
            ..Default::default()
        };
        let l = ChunkLayout::from_header(&h);
        let mut p = vec![0.0; l.len()];
        for e in 0..envs {
            for t in 0..steps {
                let (at, g, ea) = (l.at(e, t), seq * steps as u64 + t as u64, e as u32);
                for (region, span, width) in [(0, l.obs(), O), (1, l.actions(), A)]
                    .into_iter()
                    .chain([(2, l.rewards(), 1), (3, l.states(), S)])
                {
                    for c in 0..width {
                        p[span.start + at * width + c] = tag(region, actor, ea, g, c);
                    }
                }
                p[l.ends().start + at] = end(ea, g);
            }
        }
        (h, p)
    }

    fn no_ends(_: u32, _: u64) -> f64 {
        END_CONTINUE
    }

    fn id(actor: u32, env: u32, start_step: u64) -> SegmentId {
        SegmentId {
            actor,
            env,
            start_step,
        }
    }

    /// The segment the chunks above hold at (actor, env, start .. start + len).
    fn expected(actor: u32, env: u32, start: u64, len: usize) -> Segment {
        let steps = start..start + len as u64;
        let cols = |region, width| {
            steps
                .clone()
                .flat_map(|g| (0..width).map(move |c| tag(region, actor, env, g, c)))
                .collect::<Vec<f64>>()
        };
        Segment {
            id: id(actor, env, start),
            obs: cols(0, O),
            actions: cols(1, A),
            rewards: cols(2, 1),
            states: cols(3, S),
        }
    }

    fn feed(s: &mut Segmenter, chunks: &[(ChunkHeader, Vec<f64>)]) -> Vec<usize> {
        chunks.iter().map(|(h, p)| s.push(h, p).unwrap()).collect()
    }

    fn starts(s: &Segmenter, env: u32) -> Vec<u64> {
        let of_env = s.pool().iter().filter(|x| x.id.env == env);
        of_env.map(|x| x.id.start_step).collect()
    }

    #[test]
    fn windows_tile_each_env_and_span_chunk_boundaries_with_the_chunks_values() {
        let mut s = Segmenter::new(4, 100, 4).unwrap();
        let chunks: Vec<_> = (0..3).map(|q| chunk(0, q, 2, 10, no_ends)).collect();
        // Windows end at steps 3, 7 | 11, 15, 19 | 23, 27; 28 and 29 carry over.
        assert_eq!(feed(&mut s, &chunks), [4, 6, 4]);
        let order: Vec<_> = s
            .pool()
            .iter()
            .map(|x| (x.id.env, x.id.start_step))
            .collect();
        let mut want = vec![(0, 0), (0, 4), (1, 0), (1, 4)];
        want.extend([(0, 8), (0, 12), (0, 16), (1, 8), (1, 12), (1, 16)]);
        want.extend([(0, 20), (0, 24), (1, 20), (1, 24)]);
        assert_eq!(order, want);
        // Every value, including the windows at 8 and 16 that span two chunks.
        for x in s.pool() {
            assert_eq!(*x, expected(0, x.id.env, x.id.start_step, 4));
            assert_eq!(x.steps(), 4);
        }
        assert_eq!(s.len(), 14);
    }

    #[test]
    fn no_window_crosses_an_episode_end() {
        let end = |_: u32, g: u64| match g {
            5 => END_TERMINATED,
            13 => END_TRUNCATED,
            _ => END_CONTINUE,
        };
        let mut s = Segmenter::new(4, 100, 4).unwrap();
        feed(&mut s, &[chunk(0, 0, 1, 10, end), chunk(0, 1, 1, 10, end)]);
        // [4, 8) holds the end at 5 and is dropped; the next episode starts
        // at 6; [10, 14) may end at its last step 13.
        assert_eq!(starts(&s, 0), [0, 6, 10, 14]);
        for x in s.pool() {
            let g0 = x.id.start_step;
            assert!((g0..g0 + 3).all(|g| end(0, g) == END_CONTINUE), "{}", x.id);
            assert_eq!(*x, expected(0, 0, g0, 4));
        }
    }

    #[test]
    fn a_stride_above_the_length_skips_steps_and_restarts_at_each_episode() {
        let end = |e: u32, g: u64| match (e, g) {
            (0, 8) | (1, 4) => END_TRUNCATED,
            _ => END_CONTINUE,
        };
        let mut s = Segmenter::new(4, 100, 6).unwrap();
        feed(&mut s, &[chunk(0, 0, 2, 20, end)]);
        // env 0: [0, 4), skip 4 5, [6, 10) crosses the end at 8, the episode
        // from 9: [9, 13), skip 13 14, [15, 19).
        assert_eq!(starts(&s, 0), [0, 9, 15]);
        // env 1: [0, 4) ends with the episode, so no skip: [5, 9), skip 9 10,
        // [11, 15), skip 15 16, then 17..19 is not a full window.
        assert_eq!(starts(&s, 1), [0, 5, 11]);
    }

    #[test]
    fn ids_are_stable_unique_and_name_actor_env_and_global_step() {
        assert_eq!(id(0, 3, 12050).to_string(), "a0-e3-s12050");
        let mut s = Segmenter::new(50, 100, 50).unwrap();
        let (h, p) = chunk(0, 241, 4, 50, no_ends);
        s.push(&h, &p).unwrap();
        assert_eq!(s.pool()[3].id, id(0, 3, 12050));

        let chunks: Vec<_> = (0..2)
            .flat_map(|k| (0..3).map(move |q| chunk(k, q, 2, 10, no_ends)))
            .collect();
        let run = || {
            let mut s = Segmenter::new(3, 1000, 3).unwrap();
            feed(&mut s, &chunks);
            s.pool().iter().map(|x| x.id).collect::<Vec<_>>()
        };
        let ids = run();
        assert_eq!(ids.len(), 2 * 2 * 10); // 30 steps per env: 10 windows of 3
        assert_eq!(ids.iter().collect::<BTreeSet<_>>().len(), ids.len());
        assert_eq!(run(), ids);
    }

    #[test]
    fn a_full_pool_evicts_the_oldest_first_and_take_removes() {
        let mut s = Segmenter::new(2, 3, 2).unwrap();
        feed(&mut s, &[chunk(0, 0, 1, 10, no_ends)]);
        assert_eq!(starts(&s, 0), [4, 6, 8]);
        assert_eq!(s.evicted(), 2);
        feed(&mut s, &[chunk(0, 1, 1, 10, no_ends)]);
        assert_eq!(starts(&s, 0), [14, 16, 18]);
        assert_eq!(s.evicted(), 7);
        assert_eq!(s.take(id(0, 0, 16)), Some(expected(0, 0, 16, 2)));
        let again = (s.take(id(0, 0, 16)), s.take(id(0, 0, 8)));
        assert_eq!((s.len(), again), (2, (None, None)));
        assert_eq!(starts(&s, 0), [14, 18]);
    }

    #[test]
    fn a_gap_in_an_actors_sequence_drops_its_partial_windows() {
        let mut s = Segmenter::new(4, 100, 4).unwrap();
        // Chunk 0 holds steps 0..6, chunk 2 steps 12..18: steps 4, 5 must not
        // join 12, 13 in one window.
        let chunks = [chunk(0, 0, 1, 6, no_ends), chunk(0, 2, 1, 6, no_ends)];
        feed(&mut s, &chunks);
        assert_eq!(starts(&s, 0), [0, 12]);
    }

    #[test]
    fn bad_chunks_and_settings_are_refused_and_change_nothing() {
        let mut s = Segmenter::new(4, 100, 4).unwrap();
        let c0 = chunk(0, 0, 1, 6, no_ends);
        s.push(&c0.0, &c0.1).unwrap();
        let err = |s: &mut Segmenter, (h, p): (ChunkHeader, Vec<f64>)| s.push(&h, &p).unwrap_err();
        assert!(err(&mut s, chunk(0, 0, 1, 6, no_ends)).contains("sequence 0 after 0"));
        assert!(err(&mut s, chunk(0, 1, 2, 6, no_ends)).contains("layout"));
        let bad_end = |_: u32, g: u64| if g == 9 { 7.0 } else { END_CONTINUE };
        assert!(err(&mut s, chunk(0, 1, 1, 6, bad_end)).contains("step 3: unknown end code 7"));
        let (h, mut p) = chunk(0, 1, 1, 6, no_ends);
        p.pop();
        assert!(err(&mut s, (h, p)).contains("values"));
        let (mut h, p) = chunk(0, 1, 1, 6, no_ends);
        h.version += 1;
        assert!(err(&mut s, (h, p)).contains("version"));
        // Chunk 1 still continues chunk 0's partial window [4, 8).
        let c1 = chunk(0, 1, 1, 6, no_ends);
        assert_eq!(s.push(&c1.0, &c1.1), Ok(2));
        assert_eq!(starts(&s, 0), [0, 4, 8]);

        assert!(Segmenter::new(0, 1, 1).is_err());
        assert!(Segmenter::new(4, 0, 4).unwrap_err().0.contains("capacity"));
        let stride = Segmenter::new(4, 10, 3).unwrap_err().0;
        assert!(stride.contains("stride: got 3"), "{stride}");
    }
}
