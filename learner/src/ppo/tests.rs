use super::*;
use crate::TORCH_RNG;
use mlrl_actors::policy::{log_prob as actor_log_prob, Activation, GaussianPolicy, Mlp};
use mlrl_shared::seeding::{rng, Purpose};
use rand::Rng as _;

/// `tch::manual_seed` and `Ppo::new` draw on libtorch's global generator
/// ([`TORCH_RNG`]); tests run in parallel threads, so construction is serialised.
fn new_ppo(seed: i64, obs_dim: usize, action_dim: usize, cfg: &PpoConfig) -> Ppo {
    let _guard = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(seed);
    Ppo::new(obs_dim, action_dim, cfg, Device::Cpu)
}

fn small_cfg(activation: Activation) -> PpoConfig {
    PpoConfig {
        epochs: 2,
        minibatch: 64,
        clip_range: 0.2,
        clip_schedule: Schedule::Constant,
        learning_rate: 1e-3,
        lr_schedule: Schedule::Constant,
        entropy_coef: 0.0,
        value_coef: 0.5,
        max_grad_norm: 0.5,
        policy_hidden: vec![16, 16],
        value_hidden: vec![16, 16],
        activation,
        log_std_init: -0.5,
        ..PpoConfig::default()
    }
}

/// A batch of `rows` with random observations, actions, values, advantages
/// and returns, and log-probabilities from `ppo` itself (every ratio 1).
fn random_batch(ppo: &Ppo, rows: usize, seed: u64) -> Batch {
    let (d, a) = (ppo.obs_dim(), ppo.action_dim());
    let mut r = rng(seed, Purpose::EnvInit(0));
    let mut draw =
        |n: usize, lo: f32, hi: f32| -> Vec<f32> { (0..n).map(|_| r.gen_range(lo..hi)).collect() };
    let obs = draw(rows * d, -2.0, 2.0);
    let actions = draw(rows * a, -1.5, 1.5);
    let values = draw(rows, -1.0, 1.0);
    let advantages = draw(rows, -1.0, 1.0);
    let returns: Vec<f32> = values.iter().zip(&advantages).map(|(v, x)| v + x).collect();
    Batch {
        rows,
        obs_dim: d,
        action_dim: a,
        log_probs: ppo.log_prob(&obs, &actions, rows),
        obs,
        actions,
        values,
        advantages,
        returns: returns.clone(),
        rewards: returns,
        ..Default::default()
    }
}

fn bits(xs: &[f32]) -> Vec<u32> {
    xs.iter().map(|x| x.to_bits()).collect()
}

/// Replaces every parameter with random values (so that exports are compared
/// on weights of size ~1, not the 0.01-gain output layer).
fn randomise(ppo: &Ppo, seed: u64) {
    let mut r = rng(seed, Purpose::Actions(9));
    tch::no_grad(|| {
        for (_, mut p) in ppo.named_params() {
            let v: Vec<f32> = (0..p.numel()).map(|_| r.gen_range(-0.6..0.6)).collect();
            p.copy_(&Tensor::from_slice(&v).view(p.size().as_slice()));
        }
    });
}

#[test]
fn initialisation_is_sb3s_orthogonal_with_gains_and_zero_biases() {
    let cfg = small_cfg(Activation::Tanh);
    let ppo = new_ppo(1, 5, 3, &cfg);
    // W Wᵀ = gain² I for a wide-or-square weight, Wᵀ W = gain² I for a tall one.
    let gram = |w: &Tensor| {
        let (o, i) = (w.size()[0], w.size()[1]);
        if o <= i {
            w.matmul(&w.tr())
        } else {
            w.tr().matmul(w)
        }
    };
    let check = |net: &MlpVars, gains: &[f64]| {
        for ((w, b), &g) in net.layers.iter().zip(gains) {
            let m = gram(&w.detach());
            let k = m.size()[0];
            let eye = Tensor::eye(k, (Kind::Float, Device::Cpu)) * (g * g);
            let err = f64::try_from((m - eye).abs().max()).unwrap();
            assert!(err < 1e-5 * (1.0 + g * g), "gain {g}: {err}");
            assert!(to_vec(b).iter().all(|&x| x == 0.0));
        }
    };
    let s2 = 2f64.sqrt();
    check(&ppo.pi, &[s2, s2, 0.01]);
    check(&ppo.vf, &[s2, s2, 1.0]);
    assert_eq!(ppo.log_std(), vec![-0.5f32; 3]);
    assert_eq!(ppo.pi.sizes, vec![5, 16, 16, 3]);
    assert_eq!(ppo.vf.sizes, vec![5, 16, 16, 1]);
}

#[test]
fn gsde_actions_and_log_probs_agree_between_actor_and_learner() {
    // Odd (1) and even (2) numbers of hidden layers: the actor's latent
    // features come from either of its two activation buffers.
    let (d, a, n) = (7, 3, 40);
    for hidden in [vec![12], vec![16, 12]] {
        let cfg = PpoConfig {
            gsde: true,
            policy_hidden: hidden.clone(),
            ..small_cfg(Activation::Tanh)
        };
        let ppo = new_ppo(3, d, a, &cfg);
        randomise(&ppo, 8);
        assert_eq!(ppo.log_std_tensor().size(), vec![12, a as i64]);
        let mut r = rng(5, Purpose::EnvInit(2));
        let obs_mean: Vec<f32> = (0..d).map(|_| r.gen_range(-1.0..1.0)).collect();
        let obs_var: Vec<f32> = (0..d).map(|_| r.gen_range(0.2..3.0)).collect();
        let raw_obs: Vec<f64> = (0..n * d).map(|_| r.gen_range(-3.0..3.0)).collect();
        let mut actor =
            GaussianPolicy::new(d, &hidden, Activation::Tanh, &[-1e9; 3], &[1e9; 3], 16)
                .with_gsde();
        actor
            .load_flat(&ppo.policy_flat(&obs_mean, &obs_var))
            .unwrap();
        let mut norm = vec![0.0f32; n * d];
        actor.normalize(&raw_obs, &mut norm);
        let mut ar = rng(6, Purpose::Actions(0));
        actor.resample_noise(n, &mut ar);
        let (mut clipped, mut raw, mut lp) =
            (vec![0.0; n * a], vec![0.0f32; n * a], vec![0.0f32; n]);
        actor.act(&raw_obs, &mut ar, false, &mut clipped, &mut raw, &mut lp);
        // The learner's log-density of the actor's actions, under its own
        // state-dependent std.
        let lp_tch = ppo.log_prob(&norm, &raw, n);
        for k in 0..n {
            assert!(
                (lp_tch[k] - lp[k]).abs() < 1e-3 * (1.0 + lp[k].abs()),
                "{hidden:?} row {k}: learner {} vs actor {}",
                lp_tch[k],
                lp[k]
            );
        }
        // Between two draws of the exploration matrices the same observation
        // gets the same action (gSDE's point), and a new draw changes it.
        let (mut again, mut lp2) = (vec![0.0f32; n * a], vec![0.0f32; n]);
        actor.act(&raw_obs, &mut ar, false, &mut clipped, &mut again, &mut lp2);
        assert_eq!(raw, again);
        actor.resample_noise(n, &mut ar);
        actor.act(&raw_obs, &mut ar, false, &mut clipped, &mut again, &mut lp2);
        assert!(raw.iter().zip(&again).all(|(x, y)| x != y));
    }
}

#[test]
fn gsde_noise_has_the_state_dependent_variance() {
    // Var(a_j | s) = Σ_i h_i(s)² exp(σ_ij)² (+ 1e-6): Monte Carlo over 20000
    // draws of the exploration matrix at one observation, against the
    // learner's variance for that observation.
    let (d, a) = (5, 2);
    let cfg = PpoConfig {
        gsde: true,
        policy_hidden: vec![8],
        ..small_cfg(Activation::Tanh)
    };
    let ppo = new_ppo(4, d, a, &cfg);
    randomise(&ppo, 9);
    let mut actor =
        GaussianPolicy::new(d, &[8], Activation::Tanh, &[-1e9; 2], &[1e9; 2], 1).with_gsde();
    actor
        .load_flat(&ppo.policy_flat(&[0.0; 5], &[1.0; 5]))
        .unwrap();
    let obs = [0.3, -1.2, 0.8, 2.0, -0.4];
    let mut norm = vec![0.0f32; d];
    actor.normalize(&obs, &mut norm);
    let x = Tensor::from_slice(&norm).view([1, d as i64]);
    let (mean, log_std) = tch::no_grad(|| ppo.distribution(&x));
    let (mean, std) = (to_vec(&mean), to_vec(&log_std.exp()));
    let mut r = rng(10, Purpose::Actions(1));
    let draws = 20_000;
    let (mut sum, mut sq) = ([0.0f64; 2], [0.0f64; 2]);
    let (mut clipped, mut raw, mut lp) = (vec![0.0; a], vec![0.0f32; a], vec![0.0f32; 1]);
    for _ in 0..draws {
        actor.resample_noise(1, &mut r);
        actor.act(&obs, &mut r, false, &mut clipped, &mut raw, &mut lp);
        for j in 0..a {
            let dev = raw[j] as f64 - mean[j] as f64;
            sum[j] += dev;
            sq[j] += dev * dev;
        }
    }
    for j in 0..a {
        let var = sq[j] / draws as f64;
        let want = (std[j] as f64).powi(2);
        assert!(want > 0.05, "std {} too small to test", std[j]);
        assert!((sum[j] / draws as f64).abs() < 4.0 * (want / draws as f64).sqrt());
        // The sample variance's relative SE is √(2/N) ≈ 1%.
        assert!(
            (var / want - 1.0).abs() < 0.05,
            "action {j}: {var} vs {want}"
        );
    }
}

#[test]
fn exported_policy_and_value_match_the_actors_forward() {
    let (d, a, n) = (7, 3, 50);
    for activation in [Activation::Tanh, Activation::Relu, Activation::LeakyRelu] {
        let cfg = small_cfg(activation);
        let ppo = new_ppo(3, d, a, &cfg);
        randomise(&ppo, 4);
        let mut r = rng(5, Purpose::EnvInit(1));
        let obs_mean: Vec<f32> = (0..d).map(|_| r.gen_range(-1.0..1.0)).collect();
        let obs_var: Vec<f32> = (0..d).map(|_| r.gen_range(0.2..3.0)).collect();
        let raw_obs: Vec<f64> = (0..n * d).map(|_| r.gen_range(-3.0..3.0)).collect();

        let mut actor = GaussianPolicy::new(d, &[16, 16], activation, &[-1e9; 3], &[1e9; 3], 16);
        actor
            .load_flat(&ppo.policy_flat(&obs_mean, &obs_var))
            .unwrap();
        assert_eq!(actor.log_std(), &ppo.log_std()[..]);
        let mut norm = vec![0.0f32; n * d];
        actor.normalize(&raw_obs, &mut norm);

        // The mean: the actor's deterministic raw action.
        let (mut clipped, mut mean_actor, mut lp_actor) =
            (vec![0.0; n * a], vec![0.0f32; n * a], vec![0.0f32; n]);
        let mut ar = rng(6, Purpose::Actions(0));
        actor.act(
            &raw_obs,
            &mut ar,
            true,
            &mut clipped,
            &mut mean_actor,
            &mut lp_actor,
        );
        let mean_tch = ppo.forward_mean(&norm, n);
        let max_abs = mean_tch.iter().map(|x| x.abs()).fold(0.0, f32::max);
        assert!(
            max_abs > 0.3,
            "{activation:?}: means too small to test ({max_abs})"
        );
        for (x, y) in mean_tch.iter().zip(&mean_actor) {
            assert!((x - y).abs() < 1e-5, "{activation:?}: mean {x} vs {y}");
        }

        // log-probabilities of sampled actions.
        let (mut raw, mut lp) = (vec![0.0f32; n * a], vec![0.0f32; n]);
        actor.act(&raw_obs, &mut ar, false, &mut clipped, &mut raw, &mut lp);
        let lp_tch = ppo.log_prob(&norm, &raw, n);
        for k in 0..n {
            let by_hand = actor_log_prob(
                &mean_actor[k * a..(k + 1) * a],
                actor.log_std(),
                &raw[k * a..(k + 1) * a],
            );
            assert!(
                (lp_tch[k] - lp[k]).abs() < 1e-4,
                "{activation:?}: {} vs {}",
                lp_tch[k],
                lp[k]
            );
            assert!((lp_tch[k] as f64 - by_hand).abs() < 1e-4);
        }

        // The value MLP.
        let mut vf = Mlp::new(&[d, 16, 16, 1], activation);
        vf.load_flat(&ppo.value_flat()).unwrap();
        let mut v_actor = vec![0.0f32; n];
        vf.forward_batch(&norm, n, &mut v_actor, &mut vf.scratch(n));
        for (x, y) in ppo.value(&norm, n).iter().zip(&v_actor) {
            assert!((x - y).abs() < 1e-5, "{activation:?}: value {x} vs {y}");
        }
    }
}

#[test]
fn same_seeds_give_identical_bits_and_different_seeds_do_not() {
    let cfg = small_cfg(Activation::Tanh);
    let run = |torch_seed: i64, shuffle_seed: u64| {
        let mut ppo = new_ppo(torch_seed, 6, 2, &cfg);
        let batch = random_batch(&ppo, 200, 7);
        ppo.update(&batch, 1.0, &mut rng(shuffle_seed, Purpose::Minibatches));
        ppo.all_params_flat()
    };
    let a = run(11, 1);
    assert_eq!(bits(&a), bits(&run(11, 1)));
    assert_ne!(bits(&a), bits(&run(12, 1)), "another torch seed");
    assert_ne!(bits(&a), bits(&run(11, 2)), "another minibatch order");
    let init = |s| new_ppo(s, 6, 2, &cfg).all_params_flat();
    assert_eq!(bits(&init(11)), bits(&init(11)));
    assert_ne!(bits(&init(11)), bits(&init(12)));
}

#[test]
fn the_value_half_on_its_own_thread_gives_the_same_bits_as_one_thread() {
    // Each branch then runs on one libtorch thread, as the serial update here.
    tch::set_num_threads(1);
    for gsde in [false, true] {
        let mut cfg = small_cfg(Activation::Tanh);
        cfg.policy_hidden = vec![64, 64];
        cfg.value_hidden = vec![64, 64];
        cfg.gsde = gsde;
        cfg.entropy_coef = 0.01;
        for kernel in [Kernel::Faer, Kernel::Libtorch] {
            let run = |threads: usize| {
                let mut ppo = new_ppo(23, 5, 3, &cfg);
                ppo.set_kernel(kernel);
                ppo.set_threads(threads);
                let batch = random_batch(&ppo, 300, 4);
                let mut order = rng(3, Purpose::Minibatches);
                let mut stats = Vec::new();
                for _ in 0..2 {
                    // A hook on the policy's side, as RbRL-KL's push-away.
                    stats.push(ppo.update_with(&batch, 0.7, &mut order, &mut |ctx| {
                        let term = (ctx.mean.square().mean(Kind::Float)
                            + ctx.log_std.mean(Kind::Float))
                            * 0.1;
                        let v = f64::try_from(&term.detach()).unwrap();
                        Some((term, vec![("term".into(), v)]))
                    }));
                }
                (ppo.all_params_flat(), stats, ppo.optimizer_steps())
            };
            let (one, one_stats, one_steps) = run(1);
            let (two, two_stats, two_steps) = run(2);
            assert_eq!(bits(&one), bits(&two), "gsde {gsde}: parameters");
            assert_eq!(one_stats, two_stats, "gsde {gsde}: statistics");
            assert_eq!(
                (one_steps, two_steps),
                (20, 20),
                "2 updates × 2 epochs × 5 minibatches"
            );
            assert!(one_stats[1].value_loss > 0.0 && one_stats[1].loss.is_finite());
            assert_ne!(
                bits(&one),
                bits(&new_ppo(23, 5, 3, &cfg).all_params_flat()),
                "it trained"
            );
        }
    }
}

/// Actions 0.5 above the mean get advantage +1, 0.5 below get −1.
fn above_below_batch(ppo: &Ppo, rows: usize) -> Batch {
    let mut b = random_batch(ppo, rows, 8);
    let mean = ppo.forward_mean(&b.obs, rows);
    for (k, (&m, (action, adv))) in mean
        .iter()
        .zip(b.actions.iter_mut().zip(&mut b.advantages))
        .enumerate()
    {
        let up = k % 2 == 0;
        *action = m + if up { 0.5 } else { -0.5 };
        *adv = if up { 1.0 } else { -1.0 };
    }
    b.log_probs = ppo.log_prob(&b.obs, &b.actions, rows);
    b
}

#[test]
fn an_update_moves_the_mean_towards_positive_advantages_and_lr_0_moves_nothing() {
    let mut cfg = small_cfg(Activation::Tanh);
    cfg.epochs = 1;
    cfg.minibatch = 256;
    let mut ppo = new_ppo(21, 4, 1, &cfg);
    let b = above_below_batch(&ppo, 256);
    let before = ppo.forward_mean(&b.obs, b.rows);
    let stats = ppo.update(&b, 1.0, &mut rng(1, Purpose::Minibatches));
    let after = ppo.forward_mean(&b.obs, b.rows);
    let shift: f64 = after
        .iter()
        .zip(&before)
        .map(|(x, y)| (x - y) as f64)
        .sum::<f64>()
        / b.rows as f64;
    assert!(shift > 1e-4, "mean moved by {shift}");
    // One minibatch at ratio 1: the surrogate is −mean(Â) = 0, no clipping.
    assert!(stats.policy_loss.abs() < 1e-6, "{stats:?}");
    assert_eq!(stats.clip_fraction, 0.0);
    assert!(stats.approx_kl.abs() < 1e-7);
    assert_eq!(stats.minibatches, 1);

    // The same with a negated advantage moves it down.
    let mut ppo = new_ppo(21, 4, 1, &cfg);
    let mut neg = b.clone();
    neg.advantages.iter_mut().for_each(|x| *x = -*x);
    ppo.update(&neg, 1.0, &mut rng(1, Purpose::Minibatches));
    let down: f64 = ppo
        .forward_mean(&b.obs, b.rows)
        .iter()
        .zip(&before)
        .map(|(x, y)| (x - y) as f64)
        .sum();
    assert!(down < 0.0);

    // Learning rate 0, constant or linear at progress 0: nothing changes.
    for (lr, schedule, progress) in [
        (0.0, Schedule::Constant, 1.0),
        (1e-3, Schedule::Linear, 0.0),
    ] {
        let mut cfg = cfg.clone();
        cfg.learning_rate = lr;
        cfg.lr_schedule = schedule;
        let mut ppo = new_ppo(21, 4, 1, &cfg);
        let p0 = ppo.all_params_flat();
        let stats = ppo.update(&b, progress, &mut rng(1, Purpose::Minibatches));
        assert_eq!(stats.learning_rate, 0.0);
        assert_eq!(bits(&p0), bits(&ppo.all_params_flat()));
    }
}

/// The minibatch-normalised advantages, as the update computes them (f64).
fn normalised(adv: &[f32]) -> Vec<f64> {
    let n = adv.len() as f64;
    let m = adv.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = adv.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / (n - 1.0);
    adv.iter()
        .map(|&x| (x as f64 - m) / (var.sqrt() + 1e-8))
        .collect()
}

#[test]
fn clipped_ratios_give_no_policy_gradient_on_the_clipped_side() {
    let mut cfg = small_cfg(Activation::Tanh);
    cfg.epochs = 1;
    cfg.minibatch = 64;
    let clip = cfg.clip_range;
    let policy_part = |p: &Ppo| {
        let mut v = p.pi.flat();
        v.extend(p.log_std());
        v
    };
    // `pushed_out`: Â > 0 rows have r = e⁵ (above 1 + clip), Â < 0 rows r = e⁻⁵
    // (below 1 − clip): both are on the flat side of the min, no gradient.
    // Otherwise the opposite: both on the r·Â side.
    for pushed_out in [true, false] {
        let mut ppo = new_ppo(31, 3, 2, &cfg);
        let mut b = random_batch(&ppo, 64, 9);
        let adv = normalised(&b.advantages);
        let lp = b.log_probs.clone();
        for k in 0..64 {
            let up = (adv[k] > 0.0) == pushed_out;
            b.log_probs[k] = lp[k] + if up { -5.0 } else { 5.0 };
        }
        let (pi0, vf0) = (policy_part(&ppo), ppo.value_flat());
        let stats = ppo.update(&b, 1.0, &mut rng(1, Purpose::Minibatches));
        assert_eq!(stats.clip_fraction, 1.0);
        let (mut loss, mut kl) = (0.0, 0.0);
        for k in 0..64 {
            let log_r = (lp[k] - b.log_probs[k]) as f64;
            let r = log_r.exp();
            loss -= (r * adv[k]).min(r.clamp(1.0 - clip, 1.0 + clip) * adv[k]) / 64.0;
            kl += ((r - 1.0) - log_r) / 64.0;
        }
        assert!(
            (stats.policy_loss - loss).abs() < 1e-4 * (1.0 + loss.abs()),
            "{} vs {loss}",
            stats.policy_loss
        );
        assert!(
            (stats.approx_kl - kl).abs() < 1e-4 * kl,
            "{} vs {kl}",
            stats.approx_kl
        );
        let pi1 = policy_part(&ppo);
        if pushed_out {
            assert_eq!(bits(&pi0), bits(&pi1), "a clipped policy moved");
            // ((1 + c)·mean(Â⁺) + (1 − c)·mean(Â⁻)) with mean(Â) = 0: −c·mean|Â|.
            let abs_mean = adv.iter().map(|x| x.abs()).sum::<f64>() / 64.0;
            assert!((stats.policy_loss + clip * abs_mean).abs() < 1e-4);
        } else {
            assert_ne!(bits(&pi0), bits(&pi1));
        }
        assert_ne!(
            bits(&vf0),
            bits(&ppo.value_flat()),
            "the value net trains regardless"
        );
    }
}

#[test]
fn schedules_give_lr_and_clip_at_progress() {
    assert_eq!(scheduled(3e-4, Schedule::Linear, 1.0), 3e-4);
    assert_eq!(scheduled(3e-4, Schedule::Linear, 0.5), 1.5e-4);
    assert_eq!(scheduled(3e-4, Schedule::Constant, 0.5), 3e-4);
    assert_eq!(scheduled(0.4, Schedule::Linear, 0.25), 0.1);
    for (lr_s, clip_s, progress, lr, clip) in [
        (Schedule::Linear, Schedule::Linear, 1.0, 2e-3, 0.4),
        (Schedule::Linear, Schedule::Linear, 0.5, 1e-3, 0.2),
        (Schedule::Constant, Schedule::Linear, 0.5, 2e-3, 0.2),
        (Schedule::Linear, Schedule::Constant, 0.5, 1e-3, 0.4),
        (Schedule::Constant, Schedule::Constant, 0.5, 2e-3, 0.4),
    ] {
        let mut cfg = small_cfg(Activation::Relu);
        cfg.learning_rate = 2e-3;
        cfg.clip_range = 0.4;
        cfg.lr_schedule = lr_s;
        cfg.clip_schedule = clip_s;
        cfg.epochs = 1;
        let mut ppo = new_ppo(41, 2, 1, &cfg);
        let b = random_batch(&ppo, 64, 3);
        let s = ppo.update(&b, progress, &mut rng(1, Purpose::Minibatches));
        assert!((s.learning_rate - lr).abs() < 1e-15, "{s:?}");
        assert!((s.clip_range - clip).abs() < 1e-15, "{s:?}");
    }
}

#[test]
fn adam_steps_like_torch_on_a_hand_computed_case() {
    // One parameter, gradient g each step: torch's Adam gives, after step 1,
    // p − lr·g/(|g| + eps) and after step 2 with g₂:
    // m = 0.9·0.1·g₁ + 0.1·g₂, v = 0.999·0.001·g₁² + 0.001·g₂²,
    // p −= lr/(1 − 0.9²) · m / (√v/√(1 − 0.999²) + eps).
    let mut p = Tensor::from_slice(&[1.0f32]).set_requires_grad(true);
    let mut adam = Adam::new(&[p.shallow_clone()], 0.9, 0.999, 1e-5);
    let (lr, g1, g2) = (0.1f64, 0.3f64, -0.2f64);
    let mut expect = 1.0 - lr * g1 / (g1.abs() + 1e-5);
    for (k, g) in [g1, g2].into_iter().enumerate() {
        adam.zero_grad();
        (&p * g).sum(Kind::Float).backward();
        adam.step(lr);
        if k == 1 {
            let m = 0.9 * 0.1 * g1 + 0.1 * g2;
            let v = 0.999 * 0.001 * g1 * g1 + 0.001 * g2 * g2;
            expect -= lr / (1.0 - 0.81) * m / (v.sqrt() / (1.0 - 0.999f64.powi(2)).sqrt() + 1e-5);
        }
        let got = f64::try_from(&p.detach().view([])).unwrap();
        assert!(
            (got - expect).abs() < 1e-6,
            "step {}: {got} vs {expect}",
            k + 1
        );
    }
    p.zero_grad();
}

#[test]
fn grad_norm_clipping_scales_all_gradients_to_the_bound() {
    let mut cfg = small_cfg(Activation::Tanh);
    cfg.policy_hidden = vec![4];
    cfg.value_hidden = vec![4];
    let mut ppo = new_ppo(51, 2, 1, &cfg);
    let mut b = random_batch(&ppo, 32, 5);
    b.returns.iter_mut().for_each(|r| *r *= 50.0); // a large value gradient
    let data = BatchTensors::new(&b, Device::Cpu);
    let rows: Vec<i64> = (0..32).collect();
    let grads = |ppo: &Ppo| -> Vec<f64> {
        ppo.named_params()
            .iter()
            .flat_map(|(_, p)| to_vec(&p.grad()))
            .map(|x| x as f64)
            .collect()
    };
    let norm = |g: &[f64]| g.iter().map(|x| x * x).sum::<f64>().sqrt();
    for max in [0.01, 1e6] {
        ppo.cfg.max_grad_norm = max;
        let (loss, _, _) = ppo.policy_loss(&data, 0.2, &rows, 0, 0, &mut |_| None);
        ppo.adam.zero_grad();
        loss.backward();
        let mut value_half = ValueHalf::inline(&ppo.vf, ppo.cfg.value_coef);
        value_half.start(&data.obs, &data.returns);
        let _ = value_half.finish();
        let g0 = grads(&ppo);
        let reported = f64::try_from(&ppo.clip_grad_norm()).unwrap();
        let g1 = grads(&ppo);
        let n0 = norm(&g0);
        assert!(n0 > 1.0, "the test needs a large gradient: {n0}");
        assert!((reported - n0).abs() < 1e-4 * n0, "{reported} vs {n0}");
        if max < n0 {
            assert!(
                (norm(&g1) - max).abs() < 1e-5 * max,
                "{} vs {max}",
                norm(&g1)
            );
            let scale = max / (n0 + 1e-6);
            for (a, b) in g0.iter().zip(&g1) {
                assert!((a * scale - b).abs() < 1e-6 * (1.0 + a.abs()));
            }
        } else {
            assert_eq!(g0, g1);
        }
    }
}

#[test]
fn the_extra_hook_sees_each_minibatch_and_its_term_is_trained() {
    let mut cfg = small_cfg(Activation::Tanh);
    cfg.epochs = 2;
    cfg.minibatch = 64;
    let make = || new_ppo(61, 3, 2, &cfg);
    let mut seen = Vec::new();
    let mut ppo = make();
    let b = random_batch(&ppo, 256, 2);
    let s = ppo.update_with(&b, 1.0, &mut rng(1, Purpose::Minibatches), &mut |ctx| {
        assert_eq!(ctx.obs.size(), vec![64, 3]);
        assert_eq!(ctx.mean.size(), vec![64, 2]);
        assert_eq!(ctx.log_std.size(), vec![2]);
        assert!(ctx.mean.requires_grad() && ctx.log_std.requires_grad());
        // The obs tensor holds the batch's rows named by ctx.rows.
        let r0 = ctx.rows[0] as usize;
        assert_eq!(to_vec(&ctx.obs.get(0)), b.obs[r0 * 3..r0 * 3 + 3].to_vec());
        seen.push((ctx.epoch, ctx.minibatch, ctx.rows.to_vec()));
        let zero = Tensor::zeros([], (Kind::Float, Device::Cpu));
        Some((
            zero,
            vec![("index".into(), ctx.minibatch as f64), ("one".into(), 1.0)],
        ))
    });
    assert_eq!(
        s.extra,
        vec![("index".to_string(), 1.5), ("one".to_string(), 1.0)]
    );
    assert_eq!(seen.len(), 8);
    for epoch in 0..2 {
        let mut rows: Vec<i64> = seen
            .iter()
            .filter(|(e, _, _)| *e == epoch)
            .flat_map(|(_, _, r)| r.clone())
            .collect();
        rows.sort();
        assert_eq!(rows, (0..256).collect::<Vec<i64>>());
    }
    assert_ne!(seen[0].2, seen[4].2, "each epoch reshuffles");

    // A zero term changes nothing against `update`; −mean(μ) pushes means up.
    let mut plain = make();
    plain.update(&b, 1.0, &mut rng(1, Purpose::Minibatches));
    assert_eq!(bits(&plain.all_params_flat()), bits(&ppo.all_params_flat()));
    let mut pushed = make();
    let before = pushed.forward_mean(&b.obs, b.rows);
    pushed.update_with(&b, 1.0, &mut rng(1, Purpose::Minibatches), &mut |ctx| {
        Some((ctx.mean.mean(Kind::Float) * -100.0, vec![]))
    });
    let rise: f32 = pushed
        .forward_mean(&b.obs, b.rows)
        .iter()
        .zip(&before)
        .map(|(x, y)| x - y)
        .sum::<f32>()
        / b.rows as f32;
    let plain_rise: f32 = plain
        .forward_mean(&b.obs, b.rows)
        .iter()
        .zip(&before)
        .map(|(x, y)| x - y)
        .sum::<f32>()
        / b.rows as f32;
    assert!(rise > plain_rise + 1e-3, "{rise} vs {plain_rise}");
}

#[test]
fn explained_variance_is_sb3s() {
    let r = [1.0, 2.0, 3.0, 4.0];
    assert_eq!(explained_variance(&r, &r), 1.0);
    assert_eq!(explained_variance(&[0.0; 4], &r), 0.0);
    // Var(R) = 1.25, R − V = (1, 1, 1, 5): mean 2, Var = 3 → 1 − 3/1.25.
    assert!((explained_variance(&[0.0, 1.0, 2.0, -1.0], &r) - (1.0 - 3.0 / 1.25)).abs() < 1e-12);
    assert!(explained_variance(&r, &[2.0; 4]).is_nan());
}

#[test]
fn save_and_load_restore_weights_and_adam_state() {
    let cfg = small_cfg(Activation::LeakyRelu);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ppo.ot");
    let mut a = new_ppo(71, 4, 2, &cfg);
    let b1 = random_batch(&a, 128, 1);
    a.update(&b1, 1.0, &mut rng(1, Purpose::Minibatches));
    a.save(&path).unwrap();
    let mut b = new_ppo(72, 4, 2, &cfg);
    assert_ne!(bits(&a.all_params_flat()), bits(&b.all_params_flat()));
    b.load(&path).unwrap();
    assert_eq!(bits(&a.all_params_flat()), bits(&b.all_params_flat()));
    assert_eq!(b.optimizer_steps(), a.optimizer_steps());
    assert_eq!(a.optimizer_steps(), 4);
    // The next update is bit for bit the same: moments and step restored.
    let b2 = random_batch(&a, 128, 2);
    a.update(&b2, 0.9, &mut rng(2, Purpose::Minibatches));
    b.update(&b2, 0.9, &mut rng(2, Purpose::Minibatches));
    assert_eq!(bits(&a.all_params_flat()), bits(&b.all_params_flat()));
    // A learner with fresh Adam state and the same weights steps differently.
    let mut c = new_ppo(72, 4, 2, &cfg);
    c.load(&path).unwrap();
    c.adam = Adam::new(
        &c.named_params()
            .into_iter()
            .map(|(_, t)| t)
            .collect::<Vec<_>>(),
        0.9,
        0.999,
        ADAM_EPS,
    );
    c.update(&b2, 0.9, &mut rng(2, Purpose::Minibatches));
    assert_ne!(bits(&a.all_params_flat()), bits(&c.all_params_flat()));

    // Other sizes are refused, and nothing changes.
    let mut other = new_ppo(73, 4, 3, &cfg);
    let p0 = other.all_params_flat();
    let err = other.load(&path).unwrap_err().to_string();
    assert!(err.contains("shape"), "{err}");
    assert_eq!(bits(&p0), bits(&other.all_params_flat()));
    assert!(other.load(dir.path().join("missing.ot")).is_err());
}

#[test]
fn ppo_learns_a_one_step_bandit() {
    // One step, reward −(a − 0.7)², obs irrelevant; actions sampled by the
    // actors' policy loaded from the exported weights, as in training.
    let (d, rows) = (2, 256);
    let mut cfg = small_cfg(Activation::Tanh);
    cfg.epochs = 4;
    cfg.minibatch = 64;
    cfg.learning_rate = 3e-3;
    cfg.log_std_init = 0.0;
    let mut ppo = new_ppo(81, d, 1, &cfg);
    let mut actor = GaussianPolicy::new(d, &[16, 16], Activation::Tanh, &[-5.0], &[5.0], 64);
    let (mut env_rng, mut act_rng) = (rng(1, Purpose::EnvInit(0)), rng(1, Purpose::Actions(0)));
    let mut shuffle = rng(1, Purpose::Minibatches);
    let mean_action = |ppo: &Ppo, obs: &[f32]| {
        ppo.forward_mean(obs, obs.len() / d).iter().sum::<f32>() / (obs.len() / d) as f32
    };
    let test_obs: Vec<f32> = (0..64 * d).map(|_| env_rng.gen_range(-1.0..1.0)).collect();
    let start = mean_action(&ppo, &test_obs);
    assert!(start.abs() < 0.1, "{start}");
    for _ in 0..50 {
        actor
            .load_flat(&ppo.policy_flat(&[0.0; 2], &[1.0; 2]))
            .unwrap();
        let raw_obs: Vec<f64> = (0..rows * d)
            .map(|_| env_rng.gen_range(-1.0..1.0))
            .collect();
        let mut obs = vec![0.0f32; rows * d];
        actor.normalize(&raw_obs, &mut obs);
        let (mut clipped, mut actions, mut log_probs) =
            (vec![0.0; rows], vec![0.0f32; rows], vec![0.0f32; rows]);
        actor.act(
            &raw_obs,
            &mut act_rng,
            false,
            &mut clipped,
            &mut actions,
            &mut log_probs,
        );
        let rewards: Vec<f32> = actions.iter().map(|a| -(a - 0.7) * (a - 0.7)).collect();
        let baseline = rewards.iter().sum::<f32>() / rows as f32;
        let batch = Batch {
            rows,
            obs_dim: d,
            action_dim: 1,
            values: ppo.value(&obs, rows),
            obs,
            actions,
            log_probs,
            advantages: rewards.iter().map(|r| r - baseline).collect(),
            returns: rewards.clone(),
            rewards,
            ..Default::default()
        };
        ppo.update(&batch, 1.0, &mut shuffle);
    }
    let end = mean_action(&ppo, &test_obs);
    assert!(
        (end - 0.7).abs() < 0.1,
        "mean action {end} after 50 iterations"
    );
}

/// `cargo test --release -p mlrl-learner --lib ppo::tests::timing -- --ignored --nocapture`
#[test]
#[ignore]
fn timing_minibatch_updates_per_second() {
    let cfg = PpoConfig {
        epochs: 1,
        policy_hidden: vec![256; 3],
        value_hidden: vec![256; 3],
        activation: Activation::Tanh,
        ..PpoConfig::default()
    };
    let rows = 1024;
    for threads in [1, 2] {
        tch::set_num_threads(threads);
        for minibatch in [64, 128] {
            let cfg = PpoConfig {
                minibatch,
                ..cfg.clone()
            };
            let mut ppo = new_ppo(1, 24, 6, &cfg);
            let b = random_batch(&ppo, rows, 1);
            let mut r = rng(1, Purpose::Minibatches);
            ppo.update(&b, 1.0, &mut r); // warm-up
            let t = std::time::Instant::now();
            let mut steps = 0;
            while t.elapsed().as_secs_f64() < 3.0 {
                steps += ppo.update(&b, 1.0, &mut r).minibatches;
            }
            let per_s = steps as f64 / t.elapsed().as_secs_f64();
            println!("threads {threads} minibatch {minibatch}: {per_s:.0} minibatch updates/s");
        }
    }
}

/// The gradients of the last minibatch (after clipping), flat.
fn last_grads(ppo: &mut Ppo) -> Vec<f32> {
    to_vec(ppo.adam.flat_grads())
}

/// `|a − b| ≤ tol · max|b|` element by element; returns the largest
/// difference over that scale.
fn assert_close(a: &[f32], b: &[f32], tol: f64, what: &str) -> f64 {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = b
        .iter()
        .fold(0f64, |m, &x| m.max(x.abs() as f64))
        .max(1e-12);
    let worst = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).abs() / scale)
        .fold(0.0, f64::max);
    assert!(
        worst <= tol,
        "{what}: largest difference {worst:.2e} of the scale {scale:.3e}"
    );
    worst
}

#[test]
fn faer_tanh_is_within_a_few_ulp_of_libm() {
    let mut worst = 0f32;
    for i in -200_000..=200_000 {
        let x = i as f32 * 5e-5; // [−10, 10]
        let (got, want) = (native::tanh(x), x.tanh());
        worst = worst.max((got - want).abs());
        assert!(got.abs() <= 1.0);
        assert_eq!(native::tanh(-x), -got, "odd at {x}");
    }
    assert!(worst < 5e-7, "largest error {worst:e}");
    assert_eq!(native::tanh(0.0), 0.0);
    assert_eq!((native::tanh(50.0), native::tanh(-50.0)), (1.0, -1.0));
}

/// A batch whose stored log-probabilities are off by up to ±0.4 (ratios
/// 0.67–1.5, so clipping acts on both sides).
fn off_policy_batch(ppo: &Ppo, rows: usize, seed: u64) -> Batch {
    let mut b = random_batch(ppo, rows, seed);
    let mut r = rng(seed, Purpose::Actions(3));
    b.log_probs
        .iter_mut()
        .for_each(|l| *l += r.gen_range(-0.4..0.4));
    b
}

#[test]
fn one_minibatchs_gradient_agrees_between_faer_and_libtorch() {
    tch::set_num_threads(1);
    for activation in [Activation::Tanh, Activation::Relu, Activation::LeakyRelu] {
        for gsde in [false, true] {
            for hook in [false, true] {
                let mut cfg = small_cfg(activation);
                cfg.epochs = 1;
                cfg.minibatch = 96;
                cfg.gsde = gsde;
                cfg.entropy_coef = 0.01;
                cfg.max_grad_norm = 1e9; // the raw gradient
                let what = format!("{activation:?} gsde {gsde} hook {hook}");
                let run = |kernel: Kernel| {
                    let mut ppo = new_ppo(31, 5, 3, &cfg);
                    randomise(&ppo, 4);
                    ppo.set_kernel(kernel);
                    let batch = off_policy_batch(&ppo, 96, 6);
                    let stats = ppo.update_with(
                        &batch,
                        1.0,
                        &mut rng(2, Purpose::Minibatches),
                        &mut |ctx| {
                            hook.then(|| {
                                let term = (ctx.mean.square().mean(Kind::Float)
                                    + ctx.log_std.exp().mean(Kind::Float))
                                    * 0.3;
                                let v = f64::try_from(&term.detach()).unwrap();
                                (term, vec![("term".into(), v)])
                            })
                        },
                    );
                    (last_grads(&mut ppo), stats)
                };
                let (faer, fs) = run(Kernel::Faer);
                let (torch, ts) = run(Kernel::Libtorch);
                assert_close(&faer, &torch, 1e-4, &what);
                assert!(torch.iter().any(|&g| g != 0.0), "{what}: a gradient");
                for (name, a, b) in [
                    ("policy_loss", fs.policy_loss, ts.policy_loss),
                    ("value_loss", fs.value_loss, ts.value_loss),
                    ("entropy", fs.entropy, ts.entropy),
                    ("approx_kl", fs.approx_kl, ts.approx_kl),
                    ("clip_fraction", fs.clip_fraction, ts.clip_fraction),
                    ("grad_norm", fs.grad_norm, ts.grad_norm),
                    ("loss", fs.loss, ts.loss),
                    ("std", fs.std, ts.std),
                ] {
                    assert!(
                        (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                        "{what}: {name} {a} vs {b}"
                    );
                }
                assert!(ts.clip_fraction > 0.1, "{what}: clipping acts");
                assert_eq!(fs.extra.len(), ts.extra.len(), "{what}: the hook's scalars");
                assert_eq!(fs.minibatches, 1);
            }
        }
    }
}

#[test]
fn whole_updates_agree_between_faer_and_libtorch() {
    tch::set_num_threads(1);
    for gsde in [false, true] {
        let mut cfg = small_cfg(Activation::Tanh);
        cfg.policy_hidden = vec![32, 32];
        cfg.value_hidden = vec![32, 32];
        cfg.gsde = gsde;
        cfg.entropy_coef = 0.01;
        let init = new_ppo(41, 6, 2, &cfg).all_params_flat();
        let run = |kernel: Kernel| {
            let mut ppo = new_ppo(41, 6, 2, &cfg);
            ppo.set_kernel(kernel);
            let batch = off_policy_batch(&ppo, 320, 9);
            let mut order = rng(5, Purpose::Minibatches);
            for _ in 0..3 {
                ppo.update(&batch, 0.8, &mut order);
            }
            (ppo.all_params_flat(), ppo.optimizer_steps())
        };
        let (faer, faer_steps) = run(Kernel::Faer);
        let (torch, torch_steps) = run(Kernel::Libtorch);
        assert_eq!(
            (faer_steps, torch_steps),
            (30, 30),
            "3 updates × 2 epochs × 5 minibatches"
        );
        // What the updates moved, against where the two paths differ.
        let moved: Vec<f32> = torch.iter().zip(&init).map(|(a, b)| a - b).collect();
        let scale = moved.iter().fold(0f32, |m, d| m.max(d.abs()));
        let apart = faer
            .iter()
            .zip(&torch)
            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        eprintln!("gsde {gsde}: paths {apart:.2e} apart, moved up to {scale:.2e}");
        assert!(
            apart <= 1e-4 * scale,
            "gsde {gsde}: the paths {apart:e} apart, moved up to {scale:e}"
        );
        assert!(
            moved.iter().any(|&d| d.abs() > 1e-3),
            "gsde {gsde}: it trained"
        );
    }
}

#[test]
fn faer_updates_repeat_bit_for_bit_and_its_value_thread_changes_nothing() {
    tch::set_num_threads(1);
    for gsde in [false, true] {
        let mut cfg = small_cfg(Activation::Tanh);
        cfg.gsde = gsde;
        cfg.entropy_coef = 0.01;
        let run = |threads: usize| {
            let mut ppo = new_ppo(43, 5, 3, &cfg);
            ppo.set_threads(threads);
            assert_eq!(ppo.kernel(), Kernel::Faer, "the CPU's default");
            let batch = off_policy_batch(&ppo, 200, 2);
            let s = ppo.update(&batch, 1.0, &mut rng(8, Purpose::Minibatches));
            (bits(&ppo.all_params_flat()), s)
        };
        let (a, sa) = run(1);
        assert_eq!((&a, &sa), (&run(1).0, &run(1).1), "gsde {gsde}: again");
        let (b, sb) = run(2);
        assert_eq!(
            (a, sa),
            (b, sb),
            "gsde {gsde}: value half on its own thread"
        );
    }
}

#[test]
fn a_term_by_hand_trains_as_the_same_term_through_autograd() {
    tch::set_num_threads(1);
    for gsde in [false, true] {
        let mut cfg = small_cfg(Activation::Tanh);
        cfg.epochs = 1;
        cfg.minibatch = 80;
        cfg.gsde = gsde;
        cfg.max_grad_norm = 1e9;
        let new = || {
            let ppo = new_ppo(37, 4, 3, &cfg);
            randomise(&ppo, 5);
            ppo
        };
        // 0.3 · (mean(μ²) + mean(σ)) over the minibatch's rows and actions.
        let mut torch = new();
        torch.set_kernel(Kernel::Libtorch);
        let batch = off_policy_batch(&torch, 80, 3);
        let ts = torch.update_with(&batch, 1.0, &mut rng(4, Purpose::Minibatches), &mut |ctx| {
            let t =
                (ctx.mean.square().mean(Kind::Float) + ctx.log_std.exp().mean(Kind::Float)) * 0.3;
            let v = f64::try_from(&t.detach()).unwrap();
            Some((t, vec![("term".into(), v)]))
        });
        let mut hand = new();
        let hs = hand.update_by_hand(
            &batch,
            1.0,
            &mut rng(4, Purpose::Minibatches),
            &mut |ctx, d_mean, d_log_std| {
                let len = ctx.mean.len() as f64;
                let mut v = 0.0;
                for (i, (&m, &l)) in ctx.mean.iter().zip(ctx.log_std).enumerate() {
                    v += (m as f64).powi(2) + (l as f64).exp();
                    d_mean[i] += (0.6 * m as f64 / len) as f32;
                    d_log_std[i] += (0.3 * (l as f64).exp() / len) as f32;
                }
                let v = 0.3 * v / len;
                Some((v, vec![("term".into(), v)]))
            },
        );
        assert_close(
            &last_grads(&mut hand),
            &last_grads(&mut torch),
            1e-4,
            &format!("gsde {gsde}"),
        );
        assert!((hs.loss - ts.loss).abs() < 1e-5 * (1.0 + ts.loss.abs()));
        let (h, t) = (hs.extra[0].1, ts.extra[0].1);
        assert!((h - t).abs() < 1e-6, "the term's value: {h} vs {t}");
    }
}

#[cfg(target_arch = "x86_64")]
#[test]
fn flushing_denormals_zeroes_them_while_it_lasts_and_restores_the_mode() {
    // 1e-30 · 1e-10 = 1e-40, below f32's smallest normal (1.2e-38).
    let product = || std::hint::black_box(1e-30f32) * std::hint::black_box(1e-10f32);
    assert!(product() > 0.0, "a denormal before");
    {
        let _flush = native::FlushDenormals::new();
        assert_eq!(product(), 0.0, "flushed to zero");
    }
    assert!(product() > 0.0, "the mode restored");
}
