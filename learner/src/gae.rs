//! Generalised advantage estimation (Schulman et al. 2016) for one
//! environment's rollout of T steps, as a pure function.
//!
//! DeepMind Control episodes end by their time limit, which is a truncation,
//! not a terminal state: the return after it is not zero but unknown, so the
//! TD error bootstraps from the value of the final observation (what SB3 does
//! with `TimeLimit.truncated`). A terminal state (none of the six tasks has
//! one) bootstraps nothing. Either way the advantage recursion stops there.

/// How step `t` of a rollout ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StepEnd {
    /// The episode goes on: bootstrap from the next step's value.
    Continue,
    /// The episode hit its time limit after this step; the value of the final
    /// observation `V(s_{t+1})` is given.
    Truncated { final_value: f32 },
    /// The episode reached a terminal state: no bootstrap.
    Terminated,
}

/// Discount and GAE λ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Discount {
    pub gamma: f32,
    pub lambda: f32,
}

/// Advantages and returns (`advantage + value`, the value target) of one rollout.
///
/// - `rewards[t]`, `values[t] = V(s_t)`, `ends[t]`: length T each.
/// - `bootstrap_value = V(s_T)`: the state after the last step, used when the
///   last step is `Continue`.
///
/// `delta_t = r_t + γ·V_next − V(s_t)` and `A_t = delta_t + γλ·A_{t+1}`, with
/// the recursion cut where an episode ends.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    ends: &[StepEnd],
    bootstrap_value: f32,
    Discount { gamma, lambda }: Discount,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let t_len = rewards.len();
    assert!(
        values.len() == t_len
            && ends.len() == t_len
            && advantages.len() == t_len
            && returns.len() == t_len,
        "gae: every slice must have the rollout's length {t_len}"
    );
    let mut next_advantage = 0.0f32;
    for t in (0..t_len).rev() {
        let next_value = if t + 1 < t_len {
            values[t + 1]
        } else {
            bootstrap_value
        };
        let (bootstrap, carry) = match ends[t] {
            StepEnd::Continue => (next_value, 1.0),
            StepEnd::Truncated { final_value } => (final_value, 0.0),
            StepEnd::Terminated => (0.0, 0.0),
        };
        let delta = rewards[t] + gamma * bootstrap - values[t];
        let advantage = delta + gamma * lambda * carry * next_advantage;
        advantages[t] = advantage;
        returns[t] = advantage + values[t];
        next_advantage = advantage;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use StepEnd::*;

    fn run(r: &[f32], v: &[f32], e: &[StepEnd], boot: f32, g: f32, l: f32) -> (Vec<f32>, Vec<f32>) {
        let (mut a, mut ret) = (vec![0.0; r.len()], vec![0.0; r.len()]);
        gae(
            r,
            v,
            e,
            boot,
            Discount {
                gamma: g,
                lambda: l,
            },
            &mut a,
            &mut ret,
        );
        (a, ret)
    }

    fn close(a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn hand_computed_without_episode_ends() {
        // γ = 0.5, λ = 0.5, r = [1, 2, 3], V = [0.5, 1, 1.5], V(s_3) = 2.
        // δ2 = 3 + 0.5·2 − 1.5 = 2.5;   A2 = 2.5
        // δ1 = 2 + 0.5·1.5 − 1 = 1.75;  A1 = 1.75 + 0.25·2.5 = 2.375
        // δ0 = 1 + 0.5·1 − 0.5 = 1;     A0 = 1 + 0.25·2.375 = 1.59375
        let (a, ret) = run(
            &[1., 2., 3.],
            &[0.5, 1., 1.5],
            &[Continue; 3],
            2.0,
            0.5,
            0.5,
        );
        close(&a, &[1.59375, 2.375, 2.5]);
        close(&ret, &[2.09375, 3.375, 4.0]);
    }

    #[test]
    fn truncation_bootstraps_from_the_final_observation_and_cuts_the_recursion() {
        // Step 1 hits the time limit with V(final) = 4; step 2 starts a new episode.
        // δ2 = 3 + 0.5·2 − 1.5 = 2.5;              A2 = 2.5
        // δ1 = 2 + 0.5·4 − 1 = 3;                  A1 = 3 (cut)
        // δ0 = 1 + 0.5·1 − 0.5 = 1;                A0 = 1 + 0.25·3 = 1.75
        let ends = [Continue, Truncated { final_value: 4.0 }, Continue];
        let (a, _) = run(&[1., 2., 3.], &[0.5, 1., 1.5], &ends, 2.0, 0.5, 0.5);
        close(&a, &[1.75, 3.0, 2.5]);
    }

    #[test]
    fn termination_bootstraps_nothing() {
        // δ1 = 2 + 0 − 1 = 1; A1 = 1; δ0 = 1 + 0.5·1 − 0.5 = 1; A0 = 1 + 0.25·1.
        let ends = [Continue, Terminated, Continue];
        let (a, _) = run(&[1., 2., 3.], &[0.5, 1., 1.5], &ends, 2.0, 0.5, 0.5);
        close(&a[..2], &[1.25, 1.0]);
    }

    #[test]
    fn lambda_one_gives_discounted_returns_and_lambda_zero_td_errors() {
        let (r, v) = ([1.0f32, 0.0, 2.0, 1.0], [0.3f32, -0.2, 0.7, 0.1]);
        let (g, boot) = (0.9f32, 0.5f32);
        let (_, ret) = run(&r, &v, &[Continue; 4], boot, g, 1.0);
        let mut expected = vec![0.0; 4];
        let mut acc = boot;
        for t in (0..4).rev() {
            acc = r[t] + g * acc;
            expected[t] = acc;
        }
        close(&ret, &expected);
        let (a, _) = run(&r, &v, &[Continue; 4], boot, g, 0.0);
        let next = [v[1], v[2], v[3], boot];
        let td: Vec<f32> = (0..4).map(|t| r[t] + g * next[t] - v[t]).collect();
        close(&a, &td);
    }
}
