use super::divergence::{self, TorchGaussian};
use super::*;
use crate::stats::{self, testdata, Gaussian, Moments};
use mlrl_shared::seeding::{rng, Purpose};
use rand::Rng as _;
use tch::{Device, Kind, Tensor};

/// A random SPD covariance `G Gᵀ/k + s·I` and a random mean, as an f64 Gaussian.
fn random_gaussian(k: usize, seed: u64, s: f64) -> Gaussian {
    let mut r = testdata::gen(seed);
    let g: Vec<f64> = (0..k * k).map(|_| testdata::normal(&mut r)).collect();
    let mut cov = vec![0.0; k * k];
    for i in 0..k {
        for j in 0..k {
            cov[i * k + j] = (0..k).map(|p| g[i * k + p] * g[j * k + p]).sum::<f64>() / k as f64;
        }
        cov[i * k + i] += s;
    }
    let mean = (0..k).map(|_| testdata::normal(&mut r)).collect();
    Gaussian::new(mean, cov).unwrap()
}

/// The same Gaussian in libtorch, factored by libtorch (not by faer).
fn torch(g: &Gaussian) -> TorchGaussian {
    let k = g.dim() as i64;
    let cov = Tensor::from_slice(g.cov()).reshape([k, k]);
    TorchGaussian::from_cov(Tensor::from_slice(g.mean()), &cov)
}

#[test]
fn torch_kl_matches_the_f64_reference_in_both_directions() {
    for (k, seed) in [(2, 1), (10, 2), (30, 3)] {
        let p = random_gaussian(k, seed, 0.5);
        let q = random_gaussian(k, seed + 100, 0.1);
        for (a, b) in [(&p, &q), (&q, &p)] {
            let want = stats::kl(a, b).unwrap();
            let got = divergence::kl(&torch(a), &torch(b)).double_value(&[]);
            assert!(want > 0.1, "k {k}: too small to test: {want}");
            assert!(
                (got - want).abs() <= 1e-8 * want.max(1.0),
                "k {k}: torch {got}, f64 {want}"
            );
        }
    }
}

#[test]
fn batched_classes_broadcast_against_one_policy_gaussian() {
    let k = 6;
    let classes: Vec<Gaussian> = (0..3).map(|i| random_gaussian(k, 10 + i, 0.3)).collect();
    let pi = random_gaussian(k, 20, 0.2);
    let stacked = TorchGaussian {
        mean: Tensor::stack(
            &classes.iter().map(|g| torch(g).mean).collect::<Vec<_>>(),
            0,
        ),
        chol: Tensor::stack(
            &classes.iter().map(|g| torch(g).chol).collect::<Vec<_>>(),
            0,
        ),
        log_det: Tensor::stack(
            &classes.iter().map(|g| torch(g).log_det).collect::<Vec<_>>(),
            0,
        ),
    };
    let kl: Vec<f64> = Vec::try_from(divergence::kl(&stacked, &torch(&pi))).unwrap();
    for (g, v) in classes.iter().zip(&kl) {
        let want = stats::kl(g, &pi).unwrap();
        assert!((v - want).abs() <= 1e-9 * want.max(1.0), "{v} vs {want}");
    }
}

/// Rows of a tiny world: obs O = 3 standard normal, actions A = 2 from the
/// linear policy `W s + b + shift` with noise `sd`.
fn world_rows(seed: u64, n: usize, w: &[f64; 6], shift: [f64; 2], sd: f64) -> Vec<f64> {
    let mut r = testdata::gen(seed);
    let mut out = Vec::with_capacity(n * 5);
    for _ in 0..n {
        let s: Vec<f64> = (0..3).map(|_| testdata::normal(&mut r)).collect();
        out.extend(&s);
        for (j, sh) in shift.iter().enumerate() {
            let mu: f64 = (0..3).map(|p| w[j * 3 + p] * s[p]).sum::<f64>() + sh;
            out.push(mu + sd * testdata::normal(&mut r));
        }
    }
    out
}

const W0: [f64; 6] = [0.5, -0.2, 0.1, 0.0, 0.3, -0.4];

/// The tiny setup: class statistics (0: near the policy, 1: shifted, 2: far,
/// 3: top, no term) and the policy's parameters and batch observations.
struct Setup {
    /// Held for the test's life: the tests seed and draw from libtorch's
    /// one global generator (`tch::manual_seed(7)`), so they run one at a time.
    _torch: std::sync::MutexGuard<'static, ()>,
    stats: ClassStats,
    obs: Tensor,
    w: Tensor,
    b: Tensor,
    log_std: Tensor,
}

fn setup() -> Setup {
    let torch = crate::TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let mut stats = ClassStats::new(4, 3, 2);
    let segs = [
        (0, [0.0, 0.0], 0.8),
        (1, [0.8, -0.5], 1.0),
        (2, [9.0, 9.0], 0.2),
        (3, [0.0, 0.0], 1.0),
    ];
    for (c, shift, sd) in segs {
        for s in 0..4 {
            let rows = world_rows(100 * c as u64 + s, 50, &W0, shift, sd);
            stats.add_segment(c, &rows, 5).unwrap();
        }
    }
    let mut r = testdata::gen(999);
    let obs: Vec<f32> = (0..128 * 3)
        .map(|_| testdata::normal(&mut r) as f32)
        .collect();
    let w: Vec<f32> = W0.iter().map(|&v| v as f32).collect();
    Setup {
        _torch: torch,
        stats,
        obs: Tensor::from_slice(&obs).reshape([128, 3]),
        w: Tensor::from_slice(&w)
            .reshape([2, 3])
            .set_requires_grad(true),
        b: Tensor::zeros([2], (Kind::Float, Device::Cpu)).set_requires_grad(true),
        log_std: Tensor::zeros([2], (Kind::Float, Device::Cpu)).set_requires_grad(true),
    }
}

fn push(bound: KlBound, direction: KlDirection) -> KlPush {
    KlPush {
        weights: vec![1.0, 0.5, 0.25],
        coef: 1.0,
        bound,
        target: 10.0,
        direction,
        ridge: 1e-3,
    }
}

impl Setup {
    /// The term with ε from seed 7 (the same draw every time).
    fn terms(&mut self, p: &KlPush) -> KlTerms {
        let g = self
            .stats
            .gaussians(&[0.0; 3], &[1.0; 3], p.ridge, p.weights.len())
            .unwrap();
        tch::manual_seed(7);
        let mean = self.obs.matmul(&self.w.tr()) + &self.b;
        let batch = PolicyBatch {
            obs: &self.obs,
            mean: &mean,
            log_std: &self.log_std,
        };
        p.terms(&g, &batch).unwrap()
    }

    /// `Dπ` with ε from seed 7, as in [`Setup::terms`].
    fn policy_gaussian(&self, ridge: f64) -> TorchGaussian {
        tch::manual_seed(7);
        let mean = self.obs.matmul(&self.w.tr()) + &self.b;
        let x = policy::policy_rows(&PolicyBatch {
            obs: &self.obs,
            mean: &mean,
            log_std: &self.log_std,
        });
        policy::rows_gaussian(&x, ridge)
    }

    fn params(&self) -> [&Tensor; 3] {
        [&self.w, &self.b, &self.log_std]
    }

    fn zero_grads(&mut self) {
        for t in [&mut self.w, &mut self.b, &mut self.log_std] {
            t.zero_grad();
        }
    }

    /// One plain SGD step on `loss`.
    fn sgd(&mut self, loss: &Tensor, lr: f64) {
        self.zero_grads();
        loss.backward();
        tch::no_grad(|| {
            for t in [&mut self.w, &mut self.b, &mut self.log_std] {
                let g = t.grad();
                let _ = t.f_sub_(&(g * lr)).unwrap();
            }
        });
    }
}

#[test]
fn a_push_step_raises_the_kls_below_the_bound_and_leaves_saturated_ones() {
    let mut s = setup();
    let p = push(KlBound::Hinge, KlDirection::Push);
    let before = s.terms(&p);
    let kl0: Vec<f64> = before.per_class.iter().map(|v| v.unwrap()).collect();
    assert_eq!(kl0.len(), 3, "the top class has no term");
    assert!(
        kl0[0] < kl0[1] && kl0[1] < p.target && kl0[2] > p.target,
        "{kl0:?}"
    );
    assert!((before.active_fraction - 2.0 / 3.0).abs() < 1e-15);
    // The saturated class alone gives no gradient at all under the hinge.
    {
        let g = s.stats.gaussians(&[0.0; 3], &[1.0; 3], p.ridge, 3).unwrap();
        let pi = s.policy_gaussian(p.ridge);
        let only2 = TorchGaussian {
            mean: g.mean.get(2),
            chol: g.chol.get(2),
            log_det: g.log_det.get(2),
        };
        s.zero_grads();
        divergence::bound(&divergence::kl(&only2, &pi), KlBound::Hinge, p.target).backward();
        for t in s.params() {
            assert_eq!(t.grad().abs().max().double_value(&[]), 0.0);
        }
        // ... while an unsaturated one does.
        let only0 = TorchGaussian {
            mean: g.mean.get(0),
            chol: g.chol.get(0),
            log_det: g.log_det.get(0),
        };
        let pi = s.policy_gaussian(p.ridge);
        s.zero_grads();
        divergence::bound(&divergence::kl(&only0, &pi), KlBound::Hinge, p.target).backward();
        assert!(s.w.grad().abs().max().double_value(&[]) > 1e-3);
    }
    s.sgd(&before.loss, 0.05);
    let after = s.terms(&p);
    let kl1: Vec<f64> = after.per_class.iter().map(|v| v.unwrap()).collect();
    for i in 0..2 {
        assert!(
            kl1[i] > kl0[i] + 1e-3,
            "class {i}: {} -> {}",
            kl0[i],
            kl1[i]
        );
    }
    assert!(kl1[2] > p.target, "class 2 stays saturated: {}", kl1[2]);
    // The loss moved by the unsaturated classes only: class 2's term is −0.25·target both times.
    let unsat = |k: &[f64]| -(k[0] + 0.5 * k[1]);
    assert!((before.term - (unsat(&kl0) - 0.25 * p.target)).abs() < 1e-9);
    assert!((after.term - (unsat(&kl1) - 0.25 * p.target)).abs() < 1e-9);
    assert!(after.term < before.term);
}

#[test]
fn the_pull_direction_lowers_the_kl() {
    let mut s = setup();
    let p = push(KlBound::Hinge, KlDirection::Pull);
    let before = s.terms(&p);
    s.sgd(&before.loss, 0.05);
    let after = s.terms(&p);
    for i in 0..2 {
        let (a, b) = (before.per_class[i].unwrap(), after.per_class[i].unwrap());
        assert!(b < a - 1e-3, "class {i}: {a} -> {b}");
    }
    assert!(before.term > 0.0 && after.term < before.term);
}

#[test]
fn the_term_is_bounded_however_small_the_policy_variance() {
    let mut s = setup();
    s.log_std = Tensor::full([2], -20.0, (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let floor = -(1.0 + 0.5 + 0.25) * 10.0;
    for bound in [KlBound::Hinge, KlBound::Clip, KlBound::Tanh] {
        let t = s.terms(&push(bound, KlDirection::Push));
        assert!(
            t.term.is_finite() && t.term >= floor - 1e-9,
            "{bound:?}: {}",
            t.term
        );
        let v = t.loss.double_value(&[]);
        assert!(v.is_finite() && v >= floor - 1e-4, "{bound:?}: {v}");
        // The KLs themselves are large (finite thanks to the ridge).
        assert!(t.per_class.iter().all(|v| v.unwrap().is_finite()));
        assert!(t.per_class[0].unwrap() > 10.0, "{:?}", t.per_class);
        s.zero_grads();
        t.loss.backward();
        assert!(s.log_std.grad().isfinite().all().int64_value(&[]) == 1);
    }
    // Unbounded, the same policy's term is far below the floor.
    let none = s.terms(&push(KlBound::None, KlDirection::Push));
    assert!(none.term < floor, "{}", none.term);
    assert_eq!(none.active_fraction, 1.0);
}

#[test]
fn absent_classes_contribute_nothing() {
    let mut stats = ClassStats::new(4, 3, 2);
    // Class 1: 5 rows (< k + 1 = 6), absent; class 0: 6 rows, present.
    stats
        .add_segment(1, &world_rows(1, 5, &W0, [0.0, 0.0], 1.0), 5)
        .unwrap();
    stats
        .add_segment(0, &world_rows(2, 6, &W0, [0.0, 0.0], 1.0), 5)
        .unwrap();
    let g = stats.gaussians(&[0.0; 3], &[1.0; 3], 1e-3, 3).unwrap();
    assert_eq!(g.present, vec![0]);
    let pi = torch(&random_gaussian(5, 4, 1.0));
    let t = push(KlBound::Hinge, KlDirection::Push).terms_against(&g, &pi, Kind::Float);
    assert!(t.per_class[0].is_some() && t.per_class[1].is_none() && t.per_class[2].is_none());
    let want = -divergence::bound(&Tensor::from(t.per_class[0].unwrap()), KlBound::Hinge, 10.0)
        .double_value(&[]);
    assert!((t.term - want).abs() < 1e-12);
    assert_eq!(t.loss.kind(), Kind::Float);
    let names: Vec<String> = t.scalars().into_iter().map(|(n, _)| n).collect();
    assert_eq!(
        names,
        [
            "kl_class_0",
            "kl_class_1",
            "kl_class_2",
            "kl_term",
            "kl_active"
        ]
    );
    // Nothing present: a zero loss, nothing active.
    let empty = ClassStats::new(4, 3, 2)
        .gaussians(&[0.0; 3], &[1.0; 3], 1e-3, 3)
        .unwrap();
    let t = push(KlBound::Hinge, KlDirection::Push).terms_against(&empty, &pi, Kind::Float);
    assert_eq!((t.term, t.active_fraction), (0.0, 0.0));
}

#[test]
fn class_gaussians_are_the_standardised_moments_plus_the_ridge() {
    // Against a direct computation from standardised rows, with a non-trivial normaliser.
    let (m, v) = ([0.5, -1.0, 2.0], [4.0, 0.25, 1.0]);
    let rows = world_rows(5, 80, &W0, [0.3, 0.1], 0.7);
    let mut stats = ClassStats::new(2, 3, 2);
    stats.add_segment(0, &rows[..200], 5).unwrap();
    stats.add_segment(0, &rows[200..], 5).unwrap();
    let g = stats.gaussians(&m, &v, 0.01, 1).unwrap();
    let z: Vec<f64> = rows
        .chunks(5)
        .flat_map(|r| {
            let mut out: Vec<f64> = (0..3)
                .map(|j| (r[j] - m[j]) / (v[j] + 1e-8f64).sqrt())
                .collect();
            out.extend(&r[3..]);
            out
        })
        .collect();
    let direct = Moments::from_rows(&z, 5).unwrap();
    let mut cov = direct.covariance(1).unwrap();
    (0..5).for_each(|i| cov[i * 5 + i] += 0.01);
    let want = Gaussian::new(direct.mean().to_vec(), cov).unwrap();
    let got = &g.gaussians[0];
    for (a, b) in got
        .mean()
        .iter()
        .zip(want.mean())
        .chain(got.cov().iter().zip(want.cov()))
    {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    // A new segment in class 0 changes its Gaussian; a new normaliser too.
    stats
        .add_segment(0, &world_rows(6, 10, &W0, [3.0, 3.0], 0.1), 5)
        .unwrap();
    let g2 = stats.gaussians(&m, &v, 0.01, 1).unwrap();
    assert!(g2.gaussians[0].mean() != got.mean());
    let g3 = stats.gaussians(&[0.0; 3], &v, 0.01, 1).unwrap();
    assert!(g3.gaussians[0].mean() != g2.gaussians[0].mean());
}

#[test]
fn incremental_class_moments_equal_a_batch_recomputation() {
    let (classes, dim) = (4, 10);
    let mut stats = ClassStats::new(classes, 6, 4);
    let mut all: Vec<Vec<f64>> = vec![Vec::new(); classes];
    let mut r = rng(11, Purpose::Queries);
    let mut data = testdata::gen(12);
    for s in 0..3000 {
        let c = r.gen_range(0..classes);
        let rows = testdata::rows(&mut data, 50, dim, 0.3 * c as f64);
        // Offsets far from zero make the merges work (catastrophic
        // cancellation would show in a naive Σx² formula).
        let rows: Vec<f64> = rows.iter().map(|v| v + 100.0).collect();
        if s % 2 == 0 {
            stats.add_segment(c, &rows, dim).unwrap();
        } else {
            let f: Vec<f32> = rows.iter().map(|&v| v as f32).collect();
            stats.add_segment(c, &f, dim).unwrap();
            all[c].extend(f.iter().map(|&v| v as f64));
            continue;
        }
        all[c].extend(&rows);
    }
    for (c, rows) in all.iter().enumerate() {
        let want = Moments::from_rows(rows, dim).unwrap();
        let got = stats.moments(c);
        assert_eq!(got.count(), want.count());
        assert!(got.count() > 30_000);
        let rel = |a: &[f64], b: &[f64]| {
            let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            a.iter()
                .zip(b)
                .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
                / scale
        };
        assert!(rel(got.mean(), want.mean()) < 1e-9, "class {c} mean");
        assert!(rel(got.m2(), want.m2()) < 1e-9, "class {c} m2");
    }
}

#[test]
fn class_stats_round_trip_through_json_and_bytes() {
    let mut s = setup();
    let before = s.stats.gaussians(&[0.1; 3], &[2.0; 3], 1e-3, 3).unwrap();
    let json = s.stats.to_json().unwrap();
    let mut back = ClassStats::from_json(&json).unwrap();
    assert_eq!(back, s.stats);
    assert_eq!(
        ClassStats::from_bytes(&s.stats.to_bytes().unwrap()).unwrap(),
        s.stats
    );
    let after = back.gaussians(&[0.1; 3], &[2.0; 3], 1e-3, 3).unwrap();
    assert_eq!(before.gaussians, after.gaussians);
    // A saved file whose class dimension disagrees is refused.
    let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
    v["obs_dim"] = 4.into();
    assert!(ClassStats::from_json(&v.to_string()).is_err());
    assert!(s.stats.add_segment(4, &[0.0; 5], 5).is_err());
    assert!(s.stats.add_segment(0, &[0.0; 6], 6).is_err());
    assert!(s.stats.add_segment(0, &[f64::NAN; 5], 5).is_err());
}

#[test]
fn config_weights_reach_the_term() {
    let cfg = KlConfig::default();
    let p = KlPush::new(&cfg, 4, 30);
    assert_eq!(p.weights, vec![1.0, 0.5, 0.25]);
    assert_eq!((p.bound, p.direction), (KlBound::Hinge, KlDirection::Push));
    assert_eq!(
        p.target, 60.0,
        "the default: 2 nats per dimension, 30 of them"
    );
    let nats = KlConfig {
        target: 10.0,
        target_unit: mlrl_shared::config::KlTargetUnit::Nats,
        ..KlConfig::default()
    };
    assert_eq!(
        KlPush::new(&nats, 4, 30).target,
        10.0,
        "nats: whatever the dimension"
    );
    let per_dim = KlConfig {
        target: 1.5,
        target_unit: mlrl_shared::config::KlTargetUnit::NatsPerDim,
        ..KlConfig::default()
    };
    assert_eq!(KlPush::new(&per_dim, 4, 30).target, 45.0);
    assert_eq!(KlPush::new(&per_dim, 4, 6).target, 9.0);
}

/// Timing, not a check: `cargo test -p mlrl-learner --lib kl::tests::time_ -- --ignored --nocapture`.
/// The term (forward + backward) for B = 128, O = 24, A = 6, 3 present
/// classes, one torch thread; and a PPO-like minibatch update of 3×256 tanh
/// policy and value nets with Adam for comparison.
#[test]
#[ignore]
fn time_the_term_against_a_ppo_minibatch() {
    use std::time::Instant;
    use tch::nn::{self, Module, OptimizerConfig};
    tch::set_num_threads(1);
    let (o, a, b) = (24usize, 6usize, 128i64);
    let mut stats = ClassStats::new(4, o, a);
    let mut r = testdata::gen(3);
    for c in 0..4 {
        for _ in 0..10 {
            let rows = testdata::rows(&mut r, 50, o + a, 0.2 * c as f64);
            stats.add_segment(c, &rows, o + a).unwrap();
        }
    }
    let p = push(KlBound::Hinge, KlDirection::Push);
    let (mean0, var0) = (vec![0.0; o], vec![1.0; o]);
    let vs = nn::VarStore::new(Device::Cpu);
    let mlp = |path: nn::Path, out: i64| {
        nn::seq()
            .add(nn::linear(&path / "l0", o as i64, 256, Default::default()))
            .add_fn(|x| x.tanh())
            .add(nn::linear(&path / "l1", 256, 256, Default::default()))
            .add_fn(|x| x.tanh())
            .add(nn::linear(&path / "l2", 256, 256, Default::default()))
            .add_fn(|x| x.tanh())
            .add(nn::linear(&path / "out", 256, out, Default::default()))
    };
    let pi = mlp(vs.root() / "pi", a as i64);
    let vf = mlp(vs.root() / "vf", 1);
    let log_std = vs.root().zeros("log_std", &[a as i64]);
    let mut opt = nn::Adam::default().build(&vs, 5e-5).unwrap();
    let obs = Tensor::randn([b, o as i64], (Kind::Float, Device::Cpu));
    let act = Tensor::randn([b, a as i64], (Kind::Float, Device::Cpu));
    let adv = Tensor::randn([b], (Kind::Float, Device::Cpu));
    let ret = Tensor::randn([b], (Kind::Float, Device::Cpu));
    let ppo_loss = |with_kl: bool, stats: &mut ClassStats| {
        let mean = pi.forward(&obs);
        let std = log_std.exp();
        let logp = (-((&act - &mean) / &std).square() * 0.5 - &log_std).sum_dim_intlist(
            -1,
            false,
            None::<Kind>,
        );
        let ratio = logp.exp();
        let surr = -(ratio.clamp(0.6, 1.4) * &adv).mean(Kind::Float);
        let v = vf.forward(&obs).squeeze_dim(-1);
        let mut loss = surr + (v - &ret).square().mean(Kind::Float) * 0.5;
        if with_kl {
            let g = stats.gaussians(&mean0, &var0, p.ridge, 3).unwrap();
            let t = p
                .terms(
                    &g,
                    &PolicyBatch {
                        obs: &obs,
                        mean: &mean,
                        log_std: &log_std,
                    },
                )
                .unwrap();
            loss += t.loss;
        }
        loss
    };
    let time = |f: &mut dyn FnMut()| {
        for _ in 0..20 {
            f();
        }
        let mut v: Vec<f64> = (0..7)
            .map(|_| {
                let t = Instant::now();
                for _ in 0..50 {
                    f();
                }
                t.elapsed().as_secs_f64() / 50.0 * 1e6
            })
            .collect();
        v.sort_by(f64::total_cmp);
        v[3]
    };
    // The term alone: forward on a detached mean with grad, and backward.
    let mean_leaf = pi.forward(&obs).detach().set_requires_grad(true);
    let log_std_leaf =
        Tensor::zeros([a as i64], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let term_fwd = time(&mut || {
        let g = stats.gaussians(&mean0, &var0, p.ridge, 3).unwrap();
        let t = p
            .terms(
                &g,
                &PolicyBatch {
                    obs: &obs,
                    mean: &mean_leaf,
                    log_std: &log_std_leaf,
                },
            )
            .unwrap();
        std::hint::black_box(t.term);
    });
    let term_fwd_bwd = time(&mut || {
        let g = stats.gaussians(&mean0, &var0, p.ridge, 3).unwrap();
        let t = p
            .terms(
                &g,
                &PolicyBatch {
                    obs: &obs,
                    mean: &mean_leaf,
                    log_std: &log_std_leaf,
                },
            )
            .unwrap();
        t.loss.backward();
    });
    let ppo = time(&mut || {
        opt.zero_grad();
        ppo_loss(false, &mut stats).backward();
        opt.step();
    });
    let ppo_kl = time(&mut || {
        opt.zero_grad();
        ppo_loss(true, &mut stats).backward();
        opt.step();
    });
    println!(
        "kl term fwd {term_fwd:.0} µs, fwd+bwd {term_fwd_bwd:.0} µs; PPO minibatch update {ppo:.0} µs, with the term {ppo_kl:.0} µs ({:.0}% more)",
        100.0 * (ppo_kl / ppo - 1.0)
    );
}

#[test]
fn the_term_by_hand_equals_autograds_value_and_gradient() {
    let mut s = setup();
    let mean = tch::no_grad(|| s.obs.matmul(&s.w.tr()) + &s.b);
    let mean_v: Vec<f32> = Vec::try_from(&mean.view([-1])).unwrap();
    let obs_v: Vec<f32> = Vec::try_from(&s.obs.view([-1])).unwrap();
    // Per-row log σ, varied, so that the rows' σ differ.
    let log_std_v: Vec<f32> = (0..128 * 2)
        .map(|i| -0.6 + 0.004 * (i % 97) as f32)
        .collect();
    for bound in [KlBound::Hinge, KlBound::Clip, KlBound::Tanh, KlBound::None] {
        for direction in [KlDirection::Push, KlDirection::Pull] {
            let p = push(bound, direction);
            let g = s.stats.gaussians(&[0.0; 3], &[1.0; 3], p.ridge, 3).unwrap();
            let mean_t = Tensor::from_slice(&mean_v)
                .view([128, 2])
                .set_requires_grad(true);
            let ls_t = Tensor::from_slice(&log_std_v)
                .view([128, 2])
                .set_requires_grad(true);
            tch::manual_seed(7);
            let auto = p
                .terms(
                    &g,
                    &PolicyBatch {
                        obs: &s.obs,
                        mean: &mean_t,
                        log_std: &ls_t,
                    },
                )
                .unwrap();
            auto.loss.backward();
            let grad = |t: &Tensor| -> Vec<f32> { Vec::try_from(&t.grad().view([-1])).unwrap() };
            let (want_mean, want_ls) = (grad(&mean_t), grad(&ls_t));

            let (mut d_mean, mut d_ls) = (vec![0f32; 256], vec![0f32; 256]);
            tch::manual_seed(7);
            let hand = p
                .terms_by_hand(
                    &g,
                    &grad::PolicyRows {
                        obs: &obs_v,
                        mean: &mean_v,
                        log_std: &log_std_v,
                        obs_dim: 3,
                        action_dim: 2,
                    },
                    &mut d_mean,
                    &mut d_ls,
                )
                .unwrap();
            let what = format!("{bound:?} {direction:?}");
            assert!(
                (hand.term - auto.term).abs() < 1e-9 * (1.0 + auto.term.abs()),
                "{what}: term"
            );
            assert_eq!(hand.active_fraction, auto.active_fraction, "{what}");
            for (h, a) in hand.per_class.iter().zip(&auto.per_class) {
                let (h, a) = (h.unwrap(), a.unwrap());
                assert!(
                    (h - a).abs() < 1e-9 * (1.0 + a.abs()),
                    "{what}: KL {h} vs {a}"
                );
            }
            for (name, got, want) in [("mean", &d_mean, &want_mean), ("log σ", &d_ls, &want_ls)] {
                let scale = want.iter().fold(0f32, |m, x| m.max(x.abs()));
                let worst = got
                    .iter()
                    .zip(want.iter())
                    .fold(0f32, |m, (g, w)| m.max((g - w).abs()));
                assert!(
                    worst <= 1e-5 * scale.max(1e-12),
                    "{what}: ∂/∂{name} {worst:e} of {scale:e}"
                );
            }
            if bound == KlBound::Hinge {
                // Class 2 sits past the bound: no force; the others push.
                assert!(auto.per_class[2].unwrap() > p.target);
                assert!(d_mean.iter().any(|&x| x != 0.0));
            }
        }
    }
}

#[test]
fn a_ppo_update_with_the_term_by_hand_equals_the_one_through_autograd() {
    use crate::batch::Batch;
    use crate::ppo::{Kernel, Ppo};
    use mlrl_shared::config::{Activation, PpoConfig, Schedule};
    let mut s = setup(); // holds the generator's lock for the whole test
    for gsde in [false, true] {
        let p = KlPush {
            coef: 0.5,
            ..push(KlBound::Hinge, KlDirection::Push)
        };
        let g = s.stats.gaussians(&[0.0; 3], &[1.0; 3], p.ridge, 3).unwrap();
        let cfg = PpoConfig {
            epochs: 2,
            minibatch: 64,
            learning_rate: 1e-3,
            lr_schedule: Schedule::Constant,
            clip_schedule: Schedule::Constant,
            policy_hidden: vec![16, 16],
            value_hidden: vec![16, 16],
            activation: Activation::Tanh,
            gsde,
            ..PpoConfig::default()
        };
        let make = |kernel: Kernel| {
            tch::manual_seed(3);
            let mut ppo = Ppo::new(3, 2, &cfg, Device::Cpu);
            ppo.set_kernel(kernel);
            ppo
        };
        let (mut hand, mut torch) = (make(Kernel::Faer), make(Kernel::Libtorch));
        let init = torch.all_params_flat();
        let mut r = testdata::gen(11);
        let mut draw =
            |n: usize| -> Vec<f32> { (0..n).map(|_| testdata::normal(&mut r) as f32).collect() };
        let rows = 192;
        let obs = draw(rows * 3);
        let actions = draw(rows * 2);
        let values = draw(rows);
        let advantages = draw(rows);
        let batch = Batch {
            rows,
            obs_dim: 3,
            action_dim: 2,
            log_probs: torch.log_prob(&obs, &actions, rows),
            returns: values.iter().zip(&advantages).map(|(v, a)| v + a).collect(),
            obs,
            actions,
            values,
            advantages,
            ..Default::default()
        };
        tch::manual_seed(9);
        let hs = hand.update_by_hand(
            &batch,
            1.0,
            &mut mlrl_shared::seeding::rng(1, mlrl_shared::seeding::Purpose::Minibatches),
            &mut |ctx, d_mean, d_log_std| {
                let rows = grad::PolicyRows {
                    obs: ctx.obs,
                    mean: ctx.mean,
                    log_std: ctx.log_std,
                    obs_dim: ctx.obs_dim,
                    action_dim: ctx.action_dim,
                };
                let t = p.terms_by_hand(&g, &rows, d_mean, d_log_std).ok()?;
                Some((t.term, t.scalars()))
            },
        );
        tch::manual_seed(9);
        let ts = torch.update_with(
            &batch,
            1.0,
            &mut mlrl_shared::seeding::rng(1, mlrl_shared::seeding::Purpose::Minibatches),
            &mut |ctx| {
                let t = p
                    .terms(
                        &g,
                        &PolicyBatch {
                            obs: ctx.obs,
                            mean: ctx.mean,
                            log_std: ctx.log_std,
                        },
                    )
                    .ok()?;
                let scalars = t.scalars();
                Some((t.loss, scalars))
            },
        );
        let (a, b) = (hand.all_params_flat(), torch.all_params_flat());
        let moved = b
            .iter()
            .zip(&init)
            .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        let apart = a
            .iter()
            .zip(&b)
            .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(moved > 1e-3, "gsde {gsde}: it trained ({moved})");
        assert!(
            apart <= 1e-4 * moved,
            "gsde {gsde}: {apart:e} apart, moved {moved:e}"
        );
        for ((n1, v1), (n2, v2)) in hs.extra.iter().zip(&ts.extra) {
            assert_eq!(n1, n2);
            assert!(
                (v1 - v2).abs() <= 1e-4 * (1.0 + v2.abs()) || (v1.is_nan() && v2.is_nan()),
                "gsde {gsde}: {n1} {v1} vs {v2}"
            );
        }
        assert!(
            hs.extra.iter().any(|(n, v)| n == "kl_active" && *v > 0.0),
            "gsde {gsde}: the term acts: {:?}",
            hs.extra
        );
    }
}
