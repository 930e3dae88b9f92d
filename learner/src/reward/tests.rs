//! The reward model end to end: determinism, learning a known reward,
//! selection, save/load; and the timing the report quotes (ignored).

use super::select::{self, disagreement_scores, entropy_scores, top};
use super::*;
use mlrl_shared::config::{RewardConfig, RewardInputs, StopMetric};
use mlrl_shared::seeding::{rng, Purpose, Rng};
use rand::Rng as _;

const OBS: usize = 3;
const ACT: usize = 2;
const STEPS: usize = 50;

fn small_cfg() -> RewardConfig {
    RewardConfig {
        ensemble: 2,
        hidden: vec![32, 32],
        learning_rate: 3e-3,
        batch: 64,
        max_epochs: 40,
        ..RewardConfig::default()
    }
}

/// `count` segments whose true per-step reward is the first observation
/// coordinate; each segment has its own level of it. Returns the rows and
/// the true returns.
fn synthetic(count: usize, r: &mut Rng) -> (SegmentRows, Vec<f64>) {
    let mut rows = SegmentRows::new(OBS, ACT, STEPS);
    let mut returns = Vec::new();
    for _ in 0..count {
        let level: f32 = r.gen_range(-1.0..1.0);
        let obs: Vec<f32> = (0..STEPS * OBS)
            .map(|i| {
                let noise = r.gen_range(-1.0f32..1.0);
                if i % OBS == 0 {
                    level + 0.3 * noise
                } else {
                    noise
                }
            })
            .collect();
        let actions: Vec<f32> = (0..STEPS * ACT).map(|_| r.gen_range(-1.0..1.0)).collect();
        returns.push(obs.iter().step_by(OBS).map(|&v| v as f64).sum());
        rows.push(&obs, &actions).unwrap();
    }
    (rows, returns)
}

/// Rated by equal-width bins of the true return over [lo, hi] into n classes.
fn rate(rows: &SegmentRows, returns: &[f64], n: usize, lo: f64, hi: f64) -> RatedSet {
    let mut set = RatedSet::new(OBS, ACT, STEPS, n);
    for (j, &g) in returns.iter().enumerate() {
        let c = (((g - lo) / (hi - lo) * n as f64).floor() as i64).clamp(0, n as i64 - 1);
        set.push(rows.segment_obs(j), rows.segment_actions(j), c as u32)
            .unwrap();
    }
    set
}

fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

/// The model's reward of the first `count` rows of `rows`.
fn head(m: &RewardModel, rows: &SegmentRows, count: usize) -> Vec<f32> {
    m.predict(
        &rows.obs()[..count * OBS],
        &rows.actions()[..count * ACT],
        count,
    )
}

fn model(cfg: &RewardConfig, seed: u64) -> RewardModel {
    RewardModel::new(cfg, 4, OBS, ACT, &mut rng(seed, Purpose::Torch)).unwrap()
}

fn train_set(seed: u64) -> (RatedSet, SegmentRows) {
    let mut r = rng(seed, Purpose::Rater(0));
    let (rows, returns) = synthetic(300, &mut r);
    let (lo, hi) = (-50.0, 50.0);
    let set = rate(&rows, &returns, 4, lo, hi);
    (set, rows)
}

#[test]
fn learns_a_known_reward_from_binned_ratings() {
    let (set, _) = train_set(1);
    assert!(
        set.class_counts().iter().all(|&c| c > 20),
        "{:?}",
        set.class_counts()
    );
    let cfg = small_cfg();
    let one = model(
        &RewardConfig {
            max_epochs: 1,
            ..cfg.clone()
        },
        5,
    )
    .fit(&set, &mut rng(1, Purpose::RewardModel(0)));
    let mut m = model(&cfg, 5);
    let stats = m.fit(&set, &mut rng(1, Purpose::RewardModel(0)));
    for (first, last) in one.members.iter().zip(&stats.members) {
        assert_eq!(first.epochs, 1);
        assert!(last.accuracy > first.accuracy + 0.2, "{one:?} → {stats:?}");
        assert!(last.loss < first.loss);
    }
    let (fresh, truth) = synthetic(200, &mut rng(2, Purpose::Rater(1)));
    let (mean, std) = m.segment_returns(&fresh);
    let mean: Vec<f64> = mean.iter().map(|&v| v as f64).collect();
    let rho = pearson(&mean, &truth);
    assert!(rho > 0.9, "Pearson {rho}, fit {stats:?}");
    assert!(std.iter().all(|s| s.is_finite() && *s >= 0.0));
    // predict is the per-row ensemble mean whose segment sums these are.
    let rewards = m.predict(fresh.obs(), fresh.actions(), fresh.len() * STEPS);
    assert!(rewards.iter().all(|r| r.abs() <= 1.0));
    let first: f64 = rewards[..STEPS].iter().map(|&v| v as f64).sum();
    assert!(
        (first - mean[0]).abs() < 1e-4 * (1.0 + first.abs()),
        "{first} vs {}",
        mean[0]
    );
}

#[test]
fn same_seeds_same_model_other_seeds_other_models() {
    let (set, rows) = train_set(3);
    let cfg = RewardConfig {
        max_epochs: 3,
        ..small_cfg()
    };
    let fitted = |init: u64, shuffle: u64| {
        let mut m = model(&cfg, init);
        let stats = m.fit(&set, &mut rng(shuffle, Purpose::RewardModel(0)));
        (head(&m, &rows, 40), stats)
    };
    let (a, sa) = fitted(7, 1);
    let (b, sb) = fitted(7, 1);
    assert_eq!(a, b);
    assert_eq!(sa, sb);
    assert_ne!(a, fitted(8, 1).0);
    assert_ne!(a, fitted(7, 2).0);
}

#[test]
fn save_then_load_gives_the_same_predictions() {
    let (set, rows) = train_set(4);
    let cfg = RewardConfig {
        max_epochs: 2,
        ..small_cfg()
    };
    let mut a = model(&cfg, 1);
    a.fit(&set, &mut rng(0, Purpose::RewardModel(0)));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("reward.ot");
    a.save(&path).unwrap();
    let mut b = model(&cfg, 2);
    let before = head(&b, &rows, 100);
    b.load(&path).unwrap();
    let want = head(&a, &rows, 100);
    assert_ne!(before, want);
    assert_eq!(head(&b, &rows, 100), want);
    let mut other = model(
        &RewardConfig {
            hidden: vec![16],
            ..cfg
        },
        1,
    );
    assert!(other.load(&path).is_err());
}

#[test]
fn an_empty_rated_set_fits_nothing() {
    let set = RatedSet::new(OBS, ACT, STEPS, 4);
    let stats = model(&small_cfg(), 0).fit(&set, &mut rng(0, Purpose::RewardModel(0)));
    assert!(stats.members.iter().all(|m| m.epochs == 0));
}

#[test]
fn a_rated_set_of_one_class_is_not_fitted_and_the_model_says_so() {
    let (set, rows) = train_set(7);
    let mut one = RatedSet::new(OBS, ACT, STEPS, 4);
    for j in 0..50 {
        one.push(rows.segment_obs(j), rows.segment_actions(j), 2)
            .unwrap();
    }
    let mut m = model(&small_cfg(), 0);
    let before = head(&m, &rows, 20);
    let stats = m.fit(&one, &mut rng(0, Purpose::RewardModel(0)));
    assert!(stats.members.iter().all(|f| f.epochs == 0), "{stats:?}");
    assert!(!m.learned());
    assert_eq!(
        head(&m, &rows, 20),
        before,
        "a one-class fit changed the model"
    );
    // Two classes: fitted, and learned from then on.
    m.fit(&set, &mut rng(0, Purpose::RewardModel(0)));
    assert!(m.learned());
    assert_ne!(head(&m, &rows, 20), before);
}

/// 97 % of the ratings class 0, 3 % class 1 (the top 3 % of true returns).
fn dominant_set() -> RatedSet {
    let mut r = rng(9, Purpose::Rater(0));
    let (rows, returns) = synthetic(400, &mut r);
    let mut sorted = returns.clone();
    sorted.sort_by(f64::total_cmp);
    let cut = sorted[388];
    let mut set = RatedSet::new(OBS, ACT, STEPS, 4);
    for (j, &g) in returns.iter().enumerate() {
        let c = u32::from(g > cut);
        set.push(rows.segment_obs(j), rows.segment_actions(j), c)
            .unwrap();
    }
    set
}

#[test]
fn the_fit_stops_on_the_balanced_accuracy_after_min_epochs() {
    let set = dominant_set();
    assert_eq!(set.class_counts()[1], 11);
    let fit = |stop_metric, min_epochs| {
        let cfg = RewardConfig {
            stop_accuracy: 0.9,
            stop_metric,
            min_epochs,
            max_epochs: 30,
            ..small_cfg()
        };
        model(&cfg, 1).fit(&set, &mut rng(0, Purpose::RewardModel(0)))
    };
    // The dominant class passes the plain stop in the first epoch.
    let plain = fit(StopMetric::Plain, 1);
    assert!(plain.members.iter().all(|f| f.epochs == 1), "{plain:?}");
    assert!(plain.members.iter().all(|f| f.accuracy >= 0.9));
    // The balanced accuracy counts the minority class as much: more epochs,
    // and the stop, when reached, is reached on it.
    let balanced = fit(StopMetric::Balanced, 1);
    for f in &balanced.members {
        assert!(f.epochs > 1, "{balanced:?}");
        assert!(f.balanced_accuracy >= 0.9 || f.epochs == 30, "{f:?}");
    }
    // min_epochs holds whatever the accuracy.
    let at_least = fit(StopMetric::Plain, 7);
    assert!(
        at_least.members.iter().all(|f| f.epochs == 7),
        "{at_least:?}"
    );
}

#[test]
fn inputs_are_clipped_standardised_or_left_out_as_configured() {
    let (_, rows) = train_set(8);
    let count = 60;
    let obs = &rows.obs()[..count * OBS];
    let act = &rows.actions()[..count * ACT];
    // Actions beyond the bounds.
    let far: Vec<f32> = act.iter().map(|&a| 3.0 * a.signum() + a).collect();
    let at_bound: Vec<f32> = act.iter().map(|&a| a.signum()).collect();
    let clip = |clip_actions| {
        let mut m = model(
            &RewardConfig {
                clip_actions,
                ..small_cfg()
            },
            3,
        );
        m.set_action_bounds(&[-1.0; ACT], &[1.0; ACT]);
        m
    };
    let clipped = clip(true);
    assert_eq!(
        clipped.predict(obs, &far, count),
        clipped.predict(obs, &at_bound, count)
    );
    let raw = clip(false);
    assert_ne!(
        raw.predict(obs, &far, count),
        raw.predict(obs, &at_bound, count)
    );
    // r̂(s): the action does not matter at all.
    let state_only = model(
        &RewardConfig {
            inputs: RewardInputs::Obs,
            ..small_cfg()
        },
        3,
    );
    assert!(!state_only.uses_actions());
    assert_eq!(
        state_only.predict(obs, act, count),
        state_only.predict(obs, &far, count)
    );
    // Standardised: observations and statistics moved and scaled together
    // give the same r̂ (to f32 rounding); the statistics survive save/load.
    let standardised = |shift: f64, scale: f64| {
        let mut m = model(
            &RewardConfig {
                standardize_obs: true,
                ..small_cfg()
            },
            3,
        );
        m.set_obs_stats(&[shift; OBS], &[scale * scale; OBS]);
        m
    };
    let moved: Vec<f32> = obs.iter().map(|&o| 5.0 * o + 2.0).collect();
    let a = standardised(0.0, 1.0).predict(obs, act, count);
    let m = standardised(2.0, 5.0);
    let b = m.predict(&moved, act, count);
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-4, "{x} vs {y}");
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("reward.ot");
    m.save(&path).unwrap();
    let mut back = standardised(0.0, 1.0);
    back.load(&path).unwrap();
    assert_eq!(back.predict(&moved, act, count), b);
    // Without the option the statistics are ignored.
    let mut plain = model(&small_cfg(), 3);
    plain.set_obs_stats(&[2.0; OBS], &[25.0; OBS]);
    assert_eq!(
        plain.predict(obs, act, count),
        model(&small_cfg(), 3).predict(obs, act, count)
    );
}

#[test]
fn uniform_is_reproducible_per_seed_and_distinct() {
    let draw = |seed| select::uniform(100, 10, &mut rng(seed, Purpose::Queries)).indices;
    let a = draw(1);
    assert_eq!(a, draw(1));
    assert_ne!(a, draw(2));
    let mut sorted = a.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), 10);
    assert!(a.iter().all(|&i| i < 100));
    assert_eq!(
        select::uniform(3, 10, &mut rng(1, Purpose::Queries))
            .indices
            .len(),
        3
    );
}

#[test]
fn disagreement_keeps_the_largest_ensemble_std() {
    // Two members: stds 0, 1.5, 0, 2, 1.5.
    let returns = vec![vec![1.0, 2.0, 3.0, 4.0, 0.0], vec![1.0, 5.0, 3.0, 0.0, 3.0]];
    let scores = disagreement_scores(&returns);
    assert_eq!(scores, [0.0, 1.5, 0.0, 2.0, 1.5]);
    let s = top(&scores, 3);
    assert_eq!(s.indices, [3, 1, 4]); // the tie goes to the lower index
    assert_eq!(s.scores, [2.0, 1.5, 1.5]);
    // With a model: the scores are segment_returns' std.
    let (_, rows) = train_set(5);
    let m = model(&small_cfg(), 3);
    let picked = select::disagreement(&m, &rows, 5);
    let (_, std) = m.segment_returns(&rows);
    let best = std.iter().cloned().fold(f32::MIN, f32::max);
    assert!((picked.scores[0] as f32 - best).abs() < 1e-5);
    assert!(picked.scores.windows(2).all(|w| w[0] >= w[1]));
}

#[test]
fn entropy_prefers_segments_near_a_class_bound() {
    // One member; rated returns 0..9, the lower five rated 0, the rest 1:
    // x = j/9, and class 0 ends at the fifth sorted value, 4/9.
    let rated = vec![(0..10).map(f64::from).collect::<Vec<_>>()];
    let labels = [0, 0, 0, 0, 0, 1, 1, 1, 1, 1];
    // Candidates at the bound, at 0, mid class 0, mid class 1, beyond the top.
    let cand = vec![vec![4.0, 0.0, 2.0, 7.0, 20.0]];
    let h = entropy_scores(&cand, &rated, &labels, 2, 30.0);
    assert!((h[0] - 2f64.ln()).abs() < 1e-12, "{h:?}"); // equal logits on the bound
    assert!(h[1..].iter().all(|&v| v < 0.5 * h[0]), "{h:?}");
    assert_eq!(top(&h, 1).indices, [0]);
    // Two members that disagree about a candidate make it uncertain.
    let rated2 = vec![rated[0].clone(), rated[0].clone()];
    let split = vec![vec![0.0, 2.0], vec![9.0, 2.0]];
    let h2 = entropy_scores(&split, &rated2, &labels, 2, 30.0);
    assert!(h2[0] > 0.6 && h2[1] < 0.1, "{h2:?}");
    // With the model, on trained data: entropies lie in [0, ln n].
    let (set, rows) = train_set(6);
    let mut m = model(
        &RewardConfig {
            max_epochs: 2,
            ..small_cfg()
        },
        1,
    );
    m.fit(&set, &mut rng(0, Purpose::RewardModel(0)));
    let s = select::entropy(&m, &set, &rows, 7);
    assert_eq!(s.indices.len(), 7);
    assert!(s
        .scores
        .iter()
        .all(|&v| (0.0..=4f64.ln() + 1e-9).contains(&v)));
    let empty = RatedSet::new(OBS, ACT, STEPS, 4);
    assert_eq!(select::entropy(&m, &empty, &rows, 7).indices.len(), 7);
}

/// The timings of the report, at the prior's size on one libtorch thread:
/// `cargo test -p mlrl-learner --lib reward::tests::timing -- --ignored --nocapture`.
#[test]
#[ignore]
fn timing() {
    use std::time::Instant;
    tch::set_num_threads(1);
    let (obs, act, n) = (24, 6, 1000);
    let mut r = rng(0, Purpose::Rater(0));
    let mut set = RatedSet::new(obs, act, STEPS, 4);
    for _ in 0..n {
        let o: Vec<f32> = (0..STEPS * obs).map(|_| r.gen_range(-1.0..1.0)).collect();
        let a: Vec<f32> = (0..STEPS * act).map(|_| r.gen_range(-1.0..1.0)).collect();
        set.push(&o, &a, r.gen_range(0..4)).unwrap();
    }
    let cfg = RewardConfig {
        max_epochs: 2,
        stop_accuracy: 2.0,
        ..RewardConfig::default()
    };
    let mut m = RewardModel::new(&cfg, 4, obs, act, &mut rng(0, Purpose::Torch)).unwrap();
    let t = Instant::now();
    m.fit(&set, &mut rng(0, Purpose::RewardModel(0)));
    let per_epoch = t.elapsed().as_secs_f64() / 2.0;
    let rows = 16_000;
    let (o, a) = (
        &set.rows().obs()[..rows * obs],
        &set.rows().actions()[..rows * act],
    );
    m.predict(o, a, rows);
    let t = Instant::now();
    for _ in 0..3 {
        m.predict(o, a, rows);
    }
    let predict = t.elapsed().as_secs_f64() / 3.0;
    let t = Instant::now();
    pretrain::knn_distances(o, rows, obs, 5);
    let knn = t.elapsed().as_secs_f64();
    println!(
        "fit: {per_epoch:.2} s per epoch (ensemble of 3, 1000 segments x 50, 24+6 -> 3x256); \
         predict 16000 rows: {:.1} ms; kNN 16000x24: {:.1} ms",
        predict * 1e3,
        knn * 1e3
    );
}
