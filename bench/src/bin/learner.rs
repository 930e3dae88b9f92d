//! The learner's PPO update alone: minibatch updates/s, samples/s and the
//! GFLOP/s they imply, for 3×256 tanh policy and value networks at
//! walker-walk's sizes (obs 24 → action 6), at minibatch 64 and 128 and on 1
//! and 2 libtorch threads.
//!
//!     cargo run --release -p mlrl-bench --bin learner [-- --rows 16000 --repeats 3 --threads 1,2 --minibatches 64,128 --cpu-time]
//!
//! Per setting, three timings, each the median of R runs:
//! - `update`: `Ppo::update` on libtorch over one epoch of a random batch of `--rows`
//!   rows — minibatch gather, Gaussian log-probabilities, clipped surrogate,
//!   value loss, backward, global gradient-norm clipping, Adam: what the
//!   learner runs per minibatch;
//! - `fwd+bwd`: the same two MLPs' forward and backward in plain tch
//!   (`nn::Linear` layers, a squared loss, no optimiser): the floor that the
//!   update's networks impose, so `update − fwd+bwd` is what the loss and the
//!   optimiser add;
//! - `gemm`: one `[minibatch, 256] × [256, 256]` matrix product, the
//!   hidden layers' shape: the rate libtorch's GEMM reaches at this size
//!   (`faer GF/s`: faer's, on one thread, as the faer path calls it);
//! - `split` (from 2 threads): `update` with the value network's half of each
//!   minibatch on a thread of its own (`Ppo::set_threads`, what the learner
//!   does with `learner.threads` ≥ 2), against `update`'s libtorch intra-op
//!   threads;
//! - `faer`, `faer split`: `update` and `split` on the hand-written path
//!   (`learner.update = "faer"`, `mlrl_learner::ppo`'s `native` module),
//!   where `update` and `split` are libtorch's (`learner.update = "libtorch"`).
//!
//! GFLOP/s counts 6 FLOPs per weight and sample for the two networks (2 for
//! the forward, 4 for the backward's input and weight gradients), biases and
//! element-wise work left out — the convention of the end-to-end bench's
//! "265 GFLOP per walker iteration". Prints a table, then one JSON line.

use mlrl_bench::{arg, list_arg, median};
use mlrl_learner::batch::Batch;
use mlrl_learner::ppo::{Kernel, Ppo};
use mlrl_shared::config::{Activation, PpoConfig};
use mlrl_shared::seeding::{rng, Purpose};
use rand::Rng as _;
use std::time::Instant;
use tch::{nn, nn::Module, nn::OptimizerConfig as _, Device, Kind, Tensor};

const OBS: usize = 24;
const ACT: usize = 6;
const HIDDEN: [usize; 3] = [256, 256, 256];

/// Weights (not biases) of an MLP `[n_in, HIDDEN..., n_out]`.
fn weights(n_in: usize, n_out: usize) -> usize {
    let sizes: Vec<usize> = std::iter::once(n_in)
        .chain(HIDDEN)
        .chain(std::iter::once(n_out))
        .collect();
    sizes.windows(2).map(|s| s[0] * s[1]).sum()
}

fn cfg(minibatch: usize) -> PpoConfig {
    PpoConfig {
        epochs: 1,
        minibatch,
        policy_hidden: HIDDEN.to_vec(),
        value_hidden: HIDDEN.to_vec(),
        activation: Activation::Tanh,
        ..PpoConfig::default()
    }
}

/// A batch of `rows` random rows, log-probabilities from `ppo` (ratios 1).
fn random_batch(ppo: &Ppo, rows: usize) -> Batch {
    let mut r = rng(0, Purpose::EnvInit(0));
    let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| r.gen_range(-1.5..1.5)).collect() };
    let obs = draw(rows * OBS);
    let actions = draw(rows * ACT);
    let values = draw(rows);
    let advantages = draw(rows);
    let returns: Vec<f32> = values.iter().zip(&advantages).map(|(v, a)| v + a).collect();
    Batch {
        rows,
        obs_dim: OBS,
        action_dim: ACT,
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

/// The process's CPU time in seconds (all its threads).
fn cpu_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec for clock_gettime to write.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID)");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Seconds per call of `f`, the median of `repeats` calls after one warm-up:
/// wall-clock seconds, or with `--cpu-time` the process's CPU seconds (for
/// comparisons on a busy machine at 1 thread: time spent descheduled is not
/// counted, though a neighbour's share of the caches still is).
fn seconds(repeats: usize, mut f: impl FnMut()) -> f64 {
    let cpu = std::env::args().any(|a| a == "--cpu-time");
    let now = || {
        if cpu {
            cpu_seconds()
        } else {
            START.with(|s| s.elapsed().as_secs_f64())
        }
    };
    f();
    median(
        (0..repeats)
            .map(|_| {
                let start = now();
                f();
                now() - start
            })
            .collect(),
    )
}

thread_local! {
    static START: Instant = Instant::now();
}

fn to_f32(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(&t.contiguous().view([-1])).expect("a float tensor")
}

fn mlp(path: nn::Path, n_out: usize) -> nn::Sequential {
    let mut seq = nn::seq();
    let mut n_in = OBS as i64;
    for (l, &h) in HIDDEN.iter().enumerate() {
        seq = seq
            .add(nn::linear(&path / l, n_in, h as i64, Default::default()))
            .add_fn(Tensor::tanh);
        n_in = h as i64;
    }
    seq.add(nn::linear(
        &path / "out",
        n_in,
        n_out as i64,
        Default::default(),
    ))
}

fn main() {
    let rows: usize = arg("--rows").map_or(16_000, |s| s.parse().expect("--rows N"));
    let repeats: usize = arg("--repeats").map_or(3, |s| s.parse().expect("--repeats N"));
    let threads: Vec<i32> = list_arg("--threads", "1,2")
        .iter()
        .map(|s| s.parse().expect("--threads 1,2"))
        .collect();
    let minibatches: Vec<usize> = list_arg("--minibatches", "64,128")
        .iter()
        .map(|s| s.parse().expect("--minibatches 64,128"))
        .collect();
    let flop_per_sample = 6.0 * (weights(OBS, ACT) + weights(OBS, 1)) as f64;

    println!(
        "{:>7} {:>9} {:>10} {:>11} {:>8} {:>11} {:>8} {:>10} {:>9} {:>8} {:>10} {:>10}",
        "threads",
        "minibatch",
        "updates/s",
        "samples/s",
        "GFLOP/s",
        "fwd+bwd ms",
        "update ms",
        "gemm GF/s",
        "split ms",
        "faer ms",
        "faer split",
        "faer GF/s"
    );
    let mut json = Vec::new();
    for &t in &threads {
        tch::set_num_threads(t);
        for &mb in &minibatches {
            tch::manual_seed(0);
            let mut ppo = Ppo::new(OBS, ACT, &cfg(mb), Device::Cpu);
            ppo.set_kernel(Kernel::Libtorch);
            let batch = random_batch(&ppo, rows);
            let mut order = rng(0, Purpose::Minibatches);
            let n_mb = rows.div_ceil(mb) as f64;
            let update = seconds(repeats, || {
                ppo.update(&batch, 1.0, &mut order);
            }) / n_mb;
            // From 2 threads: the value half of each minibatch on its own thread.
            let split = (t >= 2).then(|| {
                ppo.set_threads(t as usize);
                let s = seconds(repeats, || {
                    ppo.update(&batch, 1.0, &mut order);
                }) / n_mb;
                ppo.set_threads(1);
                s
            });
            // The same on the hand-written path (ppo::native), serial and split.
            ppo.set_kernel(Kernel::Faer);
            let faer = seconds(repeats, || {
                ppo.update(&batch, 1.0, &mut order);
            }) / n_mb;
            let faer_split = (t >= 2).then(|| {
                ppo.set_threads(t as usize);
                let s = seconds(repeats, || {
                    ppo.update(&batch, 1.0, &mut order);
                }) / n_mb;
                ppo.set_threads(1);
                s
            });

            let vs = nn::VarStore::new(Device::Cpu);
            let pi = mlp(&vs.root() / "pi", ACT);
            let vf = mlp(&vs.root() / "vf", 1);
            let x = Tensor::randn([mb as i64, OBS as i64], (Kind::Float, Device::Cpu));
            let mut sgd = nn::Sgd::default().build(&vs, 0.0).expect("an optimiser");
            let fwd_bwd = seconds(repeats, || {
                for _ in 0..n_mb as usize {
                    sgd.zero_grad();
                    let loss = pi.forward(&x).square().mean(Kind::Float)
                        + vf.forward(&x).square().mean(Kind::Float);
                    loss.backward();
                }
            }) / n_mb;

            let a = Tensor::randn([mb as i64, 256], (Kind::Float, Device::Cpu));
            let b = Tensor::randn([256, 256], (Kind::Float, Device::Cpu));
            let gemm_n = 2000;
            let gemm = seconds(repeats, || {
                for _ in 0..gemm_n {
                    let _ = a.mm(&b);
                }
            }) / gemm_n as f64;
            let gemm_gflops = 2.0 * (mb * 256 * 256) as f64 / gemm / 1e9;
            // The same product in faer (the faer path's GEMM), one thread.
            let (fa, fb) = (to_f32(&a), to_f32(&b));
            let mut fc = vec![0f32; mb * 256];
            let faer_gemm = seconds(repeats, || {
                for _ in 0..gemm_n {
                    faer::linalg::matmul::matmul(
                        faer::MatMut::from_row_major_slice_mut(&mut fc, mb, 256),
                        faer::Accum::Replace,
                        faer::MatRef::from_row_major_slice(&fa, mb, 256),
                        faer::MatRef::from_row_major_slice(&fb, 256, 256),
                        1.0f32,
                        faer::Par::Seq,
                    );
                }
            }) / gemm_n as f64;
            let faer_gemm_gflops = 2.0 * (mb * 256 * 256) as f64 / faer_gemm / 1e9;

            let gflops = flop_per_sample * mb as f64 / update / 1e9;
            println!(
                "{:>7} {:>9} {:>10.0} {:>11.0} {:>8.1} {:>11.3} {:>8.3} {:>10.1} {:>9} {:>8.3} {:>10} {:>10.1}",
                t,
                mb,
                1.0 / update,
                mb as f64 / update,
                gflops,
                fwd_bwd * 1e3,
                update * 1e3,
                gemm_gflops,
                split.map_or("-".into(), |s| format!("{:.3}", s * 1e3)),
                faer * 1e3,
                faer_split.map_or("-".into(), |s| format!("{:.3}", s * 1e3)),
                faer_gemm_gflops
            );
            json.push(serde_json::json!({
                "threads": t,
                "minibatch": mb,
                "updates_per_s": 1.0 / update,
                "samples_per_s": mb as f64 / update,
                "gflops": gflops,
                "update_ms": update * 1e3,
                "fwd_bwd_ms": fwd_bwd * 1e3,
                "gemm_gflops": gemm_gflops,
                "split_update_ms": split.map(|s| s * 1e3),
                "faer_update_ms": faer * 1e3,
                "faer_split_update_ms": faer_split.map(|s| s * 1e3),
                "faer_gemm_gflops": faer_gemm_gflops,
            }));
        }
    }
    println!(
        "{}",
        serde_json::json!({ "bench": "learner", "rows": rows, "results": json })
    );
}
