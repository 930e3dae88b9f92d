//! The rollout chunk: what an actor publishes to the learner for each rollout.
//!
//! Plain data, fixed layout, so that it can live in shared memory as one
//! zero-copy message: a `#[repr(C)]` [`ChunkHeader`] and one `f64` payload
//! whose regions [`ChunkLayout`] computes from the header's sizes. Every region
//! is ordered environment-major, then step (`[env][step][...]`), so a learner
//! that concatenates chunks by actor index gets the batch in the fixed order
//! actor → environment → step, whatever order they arrived in.
//!
//! Regions (E environments, T steps, O observation, A action, S state sizes):
//!
//! | region | shape | meaning |
//! |---|---|---|
//! | `obs` | E×T×O | observation before step t (raw, not normalised) |
//! | `actions` | E×T×A | the sampled action (unclipped; the env got it clipped) |
//! | `log_probs` | E×T | log π(a_t \| s_t) under the chunk's policy version |
//! | `values` | E×T | V(s_t) |
//! | `rewards` | E×T | the task's true reward for step t |
//! | `ends` | E×T | 0 episode goes on, 1 time limit after step t, 2 terminal |
//! | `final_values` | E×T | V(final observation) where `ends` is 1, else 0 |
//! | `bootstrap_values` | E | V(s_T), the state after the chunk's last step |
//! | `states` | E×T×S | MuJoCo `mjSTATE_INTEGRATION` before step t (for raters) |
//!
//! [`ChunkView`] and [`ChunkViewMut`] name the regions (`obs(env, step)`,
//! `rewards_of(env)`, `end(env, step)` as an [`EpisodeEnd`], ...) over a
//! payload in place, so readers and writers need not do offset arithmetic.
//!
//! The learner's policy weights travel the other way as one `f32` slice (the
//! actor's policy layout followed by the value MLP's) under a
//! [`WeightsHeader`].
//!
//! Both headers implement iceoryx2's `ZeroCopySend` (the marker that lets a
//! type live in shared memory) through the small trait crate
//! `iceoryx2-bb-elementary-traits`, not all of iceoryx2: the impls below are
//! what `#[derive(ZeroCopySend)]` expands to (a `type_name` and a per-field
//! check), written by hand with a stable type name that carries the layout
//! version (iceoryx2 refuses to connect ends whose type names differ).

/// Layout version; bump when the header or the regions change (and with it
/// the type names given to `zero_copy_send!` below).
pub const CHUNK_VERSION: u32 = 1;

/// The fixed-size header of a chunk.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ChunkHeader {
    pub version: u32,
    /// Index of the publishing actor process (0..K).
    pub actor: u32,
    /// Chunks this actor has published before this one.
    pub sequence: u64,
    /// Version of the policy weights that produced the actions.
    pub policy_version: u64,
    pub envs: u32,
    pub steps: u32,
    pub obs_dim: u32,
    pub action_dim: u32,
    pub state_dim: u32,
    pub _pad: u32,
}

/// `ends` codes.
pub const END_CONTINUE: f64 = 0.0;
pub const END_TRUNCATED: f64 = 1.0;
pub const END_TERMINATED: f64 = 2.0;

/// The header of a policy-weights message (learner → actors). The payload is
/// `policy_len + value_len` `f32`s: the policy's flat parameters, then the
/// value MLP's. `stop == 1` asks the actors to exit (the payload may then be
/// empty).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WeightsHeader {
    /// Policy version; a chunk collected with these weights carries it as its
    /// `policy_version`.
    pub version: u64,
    pub policy_len: u32,
    pub value_len: u32,
    pub stop: u32,
    pub _pad: u32,
}

impl WeightsHeader {
    /// Length of the payload these weights need.
    pub fn len(&self) -> usize {
        self.policy_len as usize + self.value_len as usize
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn is_stop(&self) -> bool {
        self.stop != 0
    }
}

/// `unsafe impl ZeroCopySend` as `#[derive(ZeroCopySend)]` writes it: a type
/// name, and a call per field that compiles only if every field is
/// `ZeroCopySend` (the pattern is exhaustive: a new field must be listed).
macro_rules! zero_copy_send {
    ($t:ident, $name:literal, $($field:ident),+) => {
        // SAFETY: `#[repr(C)]`, `Copy`, integers only (no pointers, no
        // references, no heap), so every process that maps the memory reads
        // the same values.
        unsafe impl iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend for $t {
            unsafe fn type_name() -> &'static str {
                $name
            }
            fn __is_zero_copy_send(&self) {
                use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend as Z;
                let $t { $($field),+ } = self;
                $(Z::__is_zero_copy_send($field);)+
            }
        }
    };
}

zero_copy_send!(
    ChunkHeader,
    "mlrl::wire::ChunkHeader/1",
    version,
    actor,
    sequence,
    policy_version,
    envs,
    steps,
    obs_dim,
    action_dim,
    state_dim,
    _pad
);
zero_copy_send!(
    WeightsHeader,
    "mlrl::wire::WeightsHeader/1",
    version,
    policy_len,
    value_len,
    stop,
    _pad
);

/// How step t of an environment ended: the `ends` code with, for a time
/// limit, the `final_values` entry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EpisodeEnd {
    /// The episode goes on.
    Continue,
    /// The time limit after this step; `final_value` is V(final observation),
    /// which bootstraps the return.
    Truncated { final_value: f64 },
    /// A terminal state (no bootstrap).
    Terminated,
}

/// An `ends` value that is none of the codes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UnknownEndCode(pub f64);

impl std::fmt::Display for UnknownEndCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "unknown end code {}", self.0)
    }
}

impl std::error::Error for UnknownEndCode {}

impl EpisodeEnd {
    /// Decodes an `ends` code and its `final_values` entry.
    pub fn decode(code: f64, final_value: f64) -> Result<EpisodeEnd, UnknownEndCode> {
        if code == END_CONTINUE {
            Ok(EpisodeEnd::Continue)
        } else if code == END_TRUNCATED {
            Ok(EpisodeEnd::Truncated { final_value })
        } else if code == END_TERMINATED {
            Ok(EpisodeEnd::Terminated)
        } else {
            Err(UnknownEndCode(code))
        }
    }
    /// The `ends` code.
    pub fn code(&self) -> f64 {
        match self {
            EpisodeEnd::Continue => END_CONTINUE,
            EpisodeEnd::Truncated { .. } => END_TRUNCATED,
            EpisodeEnd::Terminated => END_TERMINATED,
        }
    }
    /// The `final_values` entry: V(final observation) when truncated, else 0.
    pub fn final_value(&self) -> f64 {
        match self {
            EpisodeEnd::Truncated { final_value } => *final_value,
            _ => 0.0,
        }
    }
    /// Whether the episode ends after this step.
    pub fn ends_episode(&self) -> bool {
        *self != EpisodeEnd::Continue
    }
}

/// Offsets of the regions in a chunk's `f64` payload.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ChunkLayout {
    pub envs: usize,
    pub steps: usize,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub state_dim: usize,
}

/// A region's place in the payload.
pub type Span = std::ops::Range<usize>;

impl ChunkLayout {
    pub fn from_header(h: &ChunkHeader) -> ChunkLayout {
        ChunkLayout {
            envs: h.envs as usize,
            steps: h.steps as usize,
            obs_dim: h.obs_dim as usize,
            action_dim: h.action_dim as usize,
            state_dim: h.state_dim as usize,
        }
    }

    /// Region lengths in payload order.
    fn lengths(&self) -> [usize; 9] {
        let et = self.envs * self.steps;
        [
            et * self.obs_dim,
            et * self.action_dim,
            et,
            et,
            et,
            et,
            et,
            self.envs,
            et * self.state_dim,
        ]
    }

    fn span(&self, index: usize) -> Span {
        let lengths = self.lengths();
        let start: usize = lengths[..index].iter().sum();
        start..start + lengths[index]
    }

    /// Total payload length in `f64`s.
    pub fn len(&self) -> usize {
        self.lengths().iter().sum()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn obs(&self) -> Span {
        self.span(0)
    }
    pub fn actions(&self) -> Span {
        self.span(1)
    }
    pub fn log_probs(&self) -> Span {
        self.span(2)
    }
    pub fn values(&self) -> Span {
        self.span(3)
    }
    pub fn rewards(&self) -> Span {
        self.span(4)
    }
    pub fn ends(&self) -> Span {
        self.span(5)
    }
    pub fn final_values(&self) -> Span {
        self.span(6)
    }
    pub fn bootstrap_values(&self) -> Span {
        self.span(7)
    }
    pub fn states(&self) -> Span {
        self.span(8)
    }
    /// Index of (env, step) in the E×T regions.
    pub fn at(&self, env: usize, step: usize) -> usize {
        debug_assert!(env < self.envs && step < self.steps);
        env * self.steps + step
    }
    /// The `width` values of (env, step) in an E×T×width region.
    fn row(&self, region: Span, width: usize, env: usize, step: usize) -> Span {
        assert!(
            env < self.envs && step < self.steps,
            "({env}, {step}) out of range"
        );
        let start = region.start + self.at(env, step) * width;
        start..start + width
    }
    /// The T×width values of one environment in an E×T×width region.
    fn rows_of(&self, region: Span, width: usize, env: usize) -> Span {
        assert!(env < self.envs, "env {env} out of range");
        let start = region.start + env * self.steps * width;
        start..start + self.steps * width
    }
}

/// A payload's length differs from what its layout needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WrongLength {
    pub expected: usize,
    pub got: usize,
}

impl std::fmt::Display for WrongLength {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "payload has {} values, its layout needs {}",
            self.got, self.expected
        )
    }
}

impl std::error::Error for WrongLength {}

/// Read access to a chunk's payload by region name. Indices out of range
/// panic, as slice indexing does.
#[derive(Clone, Copy, Debug)]
pub struct ChunkView<'a> {
    layout: ChunkLayout,
    payload: &'a [f64],
}

/// Write access to a chunk's payload by region name.
#[derive(Debug)]
pub struct ChunkViewMut<'a> {
    layout: ChunkLayout,
    payload: &'a mut [f64],
}

impl<'a> ChunkView<'a> {
    pub fn new(layout: ChunkLayout, payload: &'a [f64]) -> Result<ChunkView<'a>, WrongLength> {
        check_length(layout, payload.len())?;
        Ok(ChunkView { layout, payload })
    }
    pub fn layout(&self) -> ChunkLayout {
        self.layout
    }
    pub fn payload(&self) -> &'a [f64] {
        self.payload
    }
    /// Observation before step `step` (O values).
    pub fn obs(&self, env: usize, step: usize) -> &'a [f64] {
        let l = self.layout;
        &self.payload[l.row(l.obs(), l.obs_dim, env, step)]
    }
    /// The sampled (unclipped) action (A values).
    pub fn action(&self, env: usize, step: usize) -> &'a [f64] {
        let l = self.layout;
        &self.payload[l.row(l.actions(), l.action_dim, env, step)]
    }
    pub fn log_prob(&self, env: usize, step: usize) -> f64 {
        let l = self.layout;
        self.payload[l.row(l.log_probs(), 1, env, step).start]
    }
    pub fn value(&self, env: usize, step: usize) -> f64 {
        let l = self.layout;
        self.payload[l.row(l.values(), 1, env, step).start]
    }
    pub fn reward(&self, env: usize, step: usize) -> f64 {
        let l = self.layout;
        self.payload[l.row(l.rewards(), 1, env, step).start]
    }
    /// How step `step` ended, from its `ends` code and `final_values` entry.
    pub fn end(&self, env: usize, step: usize) -> Result<EpisodeEnd, UnknownEndCode> {
        let l = self.layout;
        let at = l.row(l.ends(), 1, env, step).start;
        let fv = self.payload[l.final_values().start + l.at(env, step)];
        EpisodeEnd::decode(self.payload[at], fv)
    }
    /// MuJoCo state before step `step` (S values).
    pub fn state(&self, env: usize, step: usize) -> &'a [f64] {
        let l = self.layout;
        &self.payload[l.row(l.states(), l.state_dim, env, step)]
    }
    /// V(s_T) of environment `env`.
    pub fn bootstrap_value(&self, env: usize) -> f64 {
        assert!(env < self.layout.envs, "env {env} out of range");
        self.payload[self.layout.bootstrap_values().start + env]
    }
    /// All T observations of `env` (T×O).
    pub fn obs_of(&self, env: usize) -> &'a [f64] {
        let l = self.layout;
        &self.payload[l.rows_of(l.obs(), l.obs_dim, env)]
    }
    /// All T actions of `env` (T×A).
    pub fn actions_of(&self, env: usize) -> &'a [f64] {
        let l = self.layout;
        &self.payload[l.rows_of(l.actions(), l.action_dim, env)]
    }
    pub fn log_probs_of(&self, env: usize) -> &'a [f64] {
        let l = self.layout;
        &self.payload[l.rows_of(l.log_probs(), 1, env)]
    }
    pub fn values_of(&self, env: usize) -> &'a [f64] {
        let l = self.layout;
        &self.payload[l.rows_of(l.values(), 1, env)]
    }
    pub fn rewards_of(&self, env: usize) -> &'a [f64] {
        let l = self.layout;
        &self.payload[l.rows_of(l.rewards(), 1, env)]
    }
    /// The raw `ends` codes of `env` (decode with [`EpisodeEnd::decode`] or
    /// use [`ChunkView::end`]).
    pub fn end_codes_of(&self, env: usize) -> &'a [f64] {
        let l = self.layout;
        &self.payload[l.rows_of(l.ends(), 1, env)]
    }
    pub fn final_values_of(&self, env: usize) -> &'a [f64] {
        let l = self.layout;
        &self.payload[l.rows_of(l.final_values(), 1, env)]
    }
    /// All T states of `env` (T×S).
    pub fn states_of(&self, env: usize) -> &'a [f64] {
        let l = self.layout;
        &self.payload[l.rows_of(l.states(), l.state_dim, env)]
    }
}

impl<'a> ChunkViewMut<'a> {
    pub fn new(
        layout: ChunkLayout,
        payload: &'a mut [f64],
    ) -> Result<ChunkViewMut<'a>, WrongLength> {
        check_length(layout, payload.len())?;
        Ok(ChunkViewMut { layout, payload })
    }
    pub fn layout(&self) -> ChunkLayout {
        self.layout
    }
    /// A read view of the same payload.
    pub fn view(&self) -> ChunkView<'_> {
        ChunkView {
            layout: self.layout,
            payload: self.payload,
        }
    }
    pub fn obs_mut(&mut self, env: usize, step: usize) -> &mut [f64] {
        let l = self.layout;
        &mut self.payload[l.row(l.obs(), l.obs_dim, env, step)]
    }
    pub fn action_mut(&mut self, env: usize, step: usize) -> &mut [f64] {
        let l = self.layout;
        &mut self.payload[l.row(l.actions(), l.action_dim, env, step)]
    }
    pub fn set_log_prob(&mut self, env: usize, step: usize, x: f64) {
        let l = self.layout;
        self.payload[l.row(l.log_probs(), 1, env, step).start] = x;
    }
    pub fn set_value(&mut self, env: usize, step: usize, x: f64) {
        let l = self.layout;
        self.payload[l.row(l.values(), 1, env, step).start] = x;
    }
    pub fn set_reward(&mut self, env: usize, step: usize, x: f64) {
        let l = self.layout;
        self.payload[l.row(l.rewards(), 1, env, step).start] = x;
    }
    /// Writes the `ends` code and the `final_values` entry of the step.
    pub fn set_end(&mut self, env: usize, step: usize, end: EpisodeEnd) {
        let l = self.layout;
        self.payload[l.row(l.ends(), 1, env, step).start] = end.code();
        self.payload[l.final_values().start + l.at(env, step)] = end.final_value();
    }
    pub fn state_mut(&mut self, env: usize, step: usize) -> &mut [f64] {
        let l = self.layout;
        &mut self.payload[l.row(l.states(), l.state_dim, env, step)]
    }
    pub fn set_bootstrap_value(&mut self, env: usize, x: f64) {
        assert!(env < self.layout.envs, "env {env} out of range");
        self.payload[self.layout.bootstrap_values().start + env] = x;
    }
}

fn check_length(layout: ChunkLayout, got: usize) -> Result<(), WrongLength> {
    match layout.len() {
        expected if expected == got => Ok(()),
        expected => Err(WrongLength { expected, got }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_tile_the_payload_in_order() {
        let l = ChunkLayout {
            envs: 3,
            steps: 5,
            obs_dim: 4,
            action_dim: 2,
            state_dim: 7,
        };
        let spans = [
            l.obs(),
            l.actions(),
            l.log_probs(),
            l.values(),
            l.rewards(),
            l.ends(),
            l.final_values(),
            l.bootstrap_values(),
            l.states(),
        ];
        assert_eq!(spans[0].start, 0);
        for w in spans.windows(2) {
            assert_eq!(w[0].end, w[1].start);
        }
        assert_eq!(spans[8].end, l.len());
        assert_eq!(l.obs().len(), 3 * 5 * 4);
        assert_eq!(l.states().len(), 3 * 5 * 7);
        assert_eq!(l.bootstrap_values().len(), 3);
        assert_eq!(l.at(2, 4), 14);
    }

    #[test]
    fn header_is_plain_fixed_size_data() {
        assert_eq!(std::mem::size_of::<ChunkHeader>(), 48);
        let h = ChunkHeader {
            envs: 2,
            steps: 3,
            obs_dim: 1,
            action_dim: 1,
            state_dim: 1,
            ..Default::default()
        };
        assert_eq!(ChunkLayout::from_header(&h).len(), 2 * 3 * 8 + 2);
        assert_eq!(std::mem::size_of::<WeightsHeader>(), 24);
    }

    /// iceoryx2 connects only ends whose type names agree: the names carry
    /// the layout version.
    #[test]
    fn zero_copy_type_names_carry_the_layout_version() {
        use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
        let (chunk, weights) = unsafe {
            (
                <ChunkHeader as ZeroCopySend>::type_name(),
                <WeightsHeader as ZeroCopySend>::type_name(),
            )
        };
        assert_eq!(chunk, format!("mlrl::wire::ChunkHeader/{CHUNK_VERSION}"));
        assert_eq!(
            weights,
            format!("mlrl::wire::WeightsHeader/{CHUNK_VERSION}")
        );
    }

    fn small() -> ChunkLayout {
        ChunkLayout {
            envs: 2,
            steps: 3,
            obs_dim: 2,
            action_dim: 1,
            state_dim: 3,
        }
    }

    /// The views address the same payload places as the layout's spans.
    #[test]
    fn views_name_the_layout_places() {
        let l = small();
        let mut p = vec![0.0; l.len()];
        {
            let mut w = ChunkViewMut::new(l, &mut p).unwrap();
            w.obs_mut(1, 2).copy_from_slice(&[5.0, 6.0]);
            w.action_mut(1, 0)[0] = 7.0;
            w.set_log_prob(0, 1, -1.5);
            w.set_value(1, 1, 0.25);
            w.set_reward(1, 2, 3.0);
            w.set_end(0, 2, EpisodeEnd::Truncated { final_value: 4.5 });
            w.set_end(1, 1, EpisodeEnd::Terminated);
            w.state_mut(0, 1).copy_from_slice(&[8.0, 9.0, 10.0]);
            w.set_bootstrap_value(1, 11.0);
        }
        let at = |e, t| l.at(e, t);
        assert_eq!(&p[l.obs().start + 2 * at(1, 2)..][..2], &[5.0, 6.0]);
        assert_eq!(p[l.actions().start + at(1, 0)], 7.0);
        assert_eq!(p[l.log_probs().start + at(0, 1)], -1.5);
        assert_eq!(p[l.values().start + at(1, 1)], 0.25);
        assert_eq!(p[l.rewards().start + at(1, 2)], 3.0);
        assert_eq!(p[l.ends().start + at(0, 2)], END_TRUNCATED);
        assert_eq!(p[l.final_values().start + at(0, 2)], 4.5);
        assert_eq!(p[l.ends().start + at(1, 1)], END_TERMINATED);
        assert_eq!(
            &p[l.states().start + 3 * at(0, 1)..][..3],
            &[8.0, 9.0, 10.0]
        );
        assert_eq!(p[l.bootstrap_values().start + 1], 11.0);

        let v = ChunkView::new(l, &p).unwrap();
        assert_eq!(v.obs(1, 2), &[5.0, 6.0]);
        assert_eq!(v.obs_of(1), &[0.0, 0.0, 0.0, 0.0, 5.0, 6.0]);
        assert_eq!(v.actions_of(1), &[7.0, 0.0, 0.0]);
        assert_eq!(v.rewards_of(1), &[0.0, 0.0, 3.0]);
        assert_eq!(v.values_of(1), &[0.0, 0.25, 0.0]);
        assert_eq!(v.log_probs_of(0), &[0.0, -1.5, 0.0]);
        assert_eq!(v.end_codes_of(0), &[0.0, 0.0, 1.0]);
        assert_eq!(v.final_values_of(0), &[0.0, 0.0, 4.5]);
        assert_eq!(v.states_of(0)[3..6], [8.0, 9.0, 10.0]);
        assert_eq!(v.state(0, 1), &[8.0, 9.0, 10.0]);
        assert_eq!(v.end(0, 2), Ok(EpisodeEnd::Truncated { final_value: 4.5 }));
        assert_eq!(v.end(1, 1), Ok(EpisodeEnd::Terminated));
        assert_eq!(v.end(0, 0), Ok(EpisodeEnd::Continue));
        assert_eq!(v.bootstrap_value(1), 11.0);
        assert_eq!(
            (v.log_prob(0, 1), v.value(1, 1), v.reward(1, 2)),
            (-1.5, 0.25, 3.0)
        );
    }

    #[test]
    fn end_codes_decode_or_are_refused() {
        for end in [
            EpisodeEnd::Continue,
            EpisodeEnd::Truncated { final_value: -2.0 },
            EpisodeEnd::Terminated,
        ] {
            assert_eq!(EpisodeEnd::decode(end.code(), end.final_value()), Ok(end));
        }
        assert_eq!(EpisodeEnd::decode(0.0, 9.0), Ok(EpisodeEnd::Continue));
        let err = EpisodeEnd::decode(7.0, 0.0).unwrap_err();
        assert_eq!(err.to_string(), "unknown end code 7");
        assert!(EpisodeEnd::decode(f64::NAN, 0.0).is_err());
    }

    #[test]
    fn views_refuse_a_payload_of_the_wrong_length() {
        let l = small();
        let p = vec![0.0; l.len() - 1];
        let err = ChunkView::new(l, &p).unwrap_err();
        assert_eq!(
            err,
            WrongLength {
                expected: l.len(),
                got: l.len() - 1
            }
        );
        let mut q = vec![0.0; l.len() + 1];
        assert!(ChunkViewMut::new(l, &mut q).is_err());
    }

    #[test]
    #[should_panic(expected = "out of range")]
    fn views_refuse_a_step_out_of_range() {
        let l = small();
        let p = vec![0.0; l.len()];
        ChunkView::new(l, &p).unwrap().obs(0, 3);
    }
}
