//! Segments recorded without a learner: episodes of a fixed policy cut into
//! consecutive windows, with the physics state before each step, as a rater
//! needs them (`mlrl segments record`; the web rater's offline mode and tests).

use crate::tasks::{Env, EnvError};
use mlrl_shared::seeding::{rng, Purpose};
use mlrl_shared::segments_file::SegmentRecord;

/// The policy that acts while recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordPolicy {
    /// Actions uniform in the task's bounds.
    Random,
    /// All-zero actions.
    Zero,
}

/// `count` segments of `steps` steps of `task`: episodes seeded from `seed`
/// (initial states `Purpose::EnvInit(0)`, actions `Purpose::Actions(0)`), each
/// cut into the windows starting at steps 0, `steps`, 2·`steps`, ... that fit
/// in it. Ids are `<task>-s<seed>-e<episode>-t<first step>`.
pub fn record_segments(
    task: &str,
    policy: RecordPolicy,
    count: usize,
    steps: usize,
    seed: u64,
) -> Result<Vec<SegmentRecord>, EnvError> {
    assert!(steps >= 1, "segments need at least one step");
    let mut env = Env::new(task)?;
    let mut init_rng = rng(seed, Purpose::EnvInit(0));
    let mut action_rng = rng(seed, Purpose::Actions(0));
    let mut obs = vec![0.0; env.obs_dim()];
    let mut action = vec![0.0; env.action_dim()];
    let state_size = env.physics().state_size();
    let mut out = Vec::with_capacity(count);
    let mut episode = 0;
    while out.len() < count {
        env.reset(&mut init_rng, &mut obs);
        let mut t = 0;
        let mut current: Option<SegmentRecord> = None;
        loop {
            let seg = current.get_or_insert_with(|| SegmentRecord {
                id: format!("{task}-s{seed}-e{episode}-t{t}"),
                task: task.to_string(),
                state_size,
                states: Vec::with_capacity(steps * state_size),
                rewards: Vec::with_capacity(steps),
            });
            seg.states.extend(env.physics().state());
            if policy == RecordPolicy::Random {
                env.random_action(&mut action_rng, &mut action);
            }
            let step = env.step(&action, &mut obs);
            seg.rewards.push(step.reward);
            t += 1;
            if seg.rewards.len() == steps {
                out.push(current.take().expect("a segment is being filled"));
                if out.len() == count {
                    break;
                }
            }
            if step.last {
                break;
            }
        }
        episode += 1;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_tile_episodes_with_states_before_each_step() {
        let segs = record_segments("cartpole-balance", RecordPolicy::Random, 3, 400, 7).unwrap();
        assert_eq!(segs.len(), 3);
        // 1000-step episodes hold two 400-step windows; the third starts episode 1.
        let ids: Vec<&str> = segs.iter().map(|s| s.id.as_str()).collect();
        assert_eq!(
            ids,
            [
                "cartpole-balance-s7-e0-t0",
                "cartpole-balance-s7-e0-t400",
                "cartpole-balance-s7-e1-t0"
            ]
        );
        for s in &segs {
            s.validate().unwrap();
            assert_eq!(s.len(), 400);
        }
        // Same seed, same segments; another seed, others.
        let again = record_segments("cartpole-balance", RecordPolicy::Random, 3, 400, 7).unwrap();
        assert_eq!(segs, again);
        let other = record_segments("cartpole-balance", RecordPolicy::Random, 1, 400, 8).unwrap();
        assert_ne!(segs[0].states, other[0].states);
        // Consecutive windows start from different states (the cart moved).
        assert_ne!(segs[0].states[..5], segs[1].states[..5]);
    }
}
