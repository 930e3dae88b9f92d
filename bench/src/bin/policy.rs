//! Forward time of the actor-side policy: a 3×256 tanh Gaussian policy, batched
//! over E environments, at walker-walk's sizes (obs 24 → action 6) and
//! quadruped-walk's (obs 78 → action 12).
//!
//!     cargo run --release -p mlrl-bench --bin policy [-- --seconds S --repeats R] [--min]
//!
//! Per task and E ∈ {1, 4, 8, 16, 32, 64}, with random weights (PyTorch's default
//! initialisation), a random normaliser and random observations:
//! - `act`: `GaussianPolicy::act`, stochastic — normalise, MLP, sample, log-prob,
//!   clip: what an actor runs per step; GFLOP/s counts 2 · MLP params · E per batch;
//! - `mlp`: `Mlp::forward_batch` alone;
//! - `reference`: `Mlp::forward_reference`, the textbook loop (one f64 dot
//!   product per output) — the speed before the batched kernel.
//!
//! Each figure is the median of R runs of S seconds (with `--min`, the fastest
//! run), the three taking turns run by run. Prints a table, then one JSON line.

use mlrl_actors::policy::{Activation, GaussianPolicy};
use mlrl_actors::Env;
use mlrl_bench::num_arg;
use mlrl_shared::seeding::{rng, Purpose};
use rand::Rng;
use std::hint::black_box;
use std::time::{Duration, Instant};

const HIDDEN: [usize; 3] = [256, 256, 256];
const BATCHES: [usize; 6] = [1, 4, 8, 16, 32, 64];

/// The median of `xs`, or with `--min` the minimum.
fn summary(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    if std::env::args().any(|a| a == "--min") {
        xs[0]
    } else {
        xs[xs.len() / 2]
    }
}

/// µs per call of each of `fs`, the median (or minimum) over `repeats` runs
/// of `budget` each; the functions take turns run by run, so that the VM's slow
/// spells fall on all of them alike.
fn time_us(budget: Duration, repeats: usize, fs: &mut [&mut dyn FnMut()]) -> Vec<f64> {
    let mut runs = vec![Vec::new(); fs.len()];
    for f in fs.iter_mut() {
        f(); // warm the caches and the branch predictors
    }
    for _ in 0..repeats {
        for (f, runs) in fs.iter_mut().zip(&mut runs) {
            let start = Instant::now();
            let mut n = 0u64;
            while start.elapsed() < budget {
                for _ in 0..8 {
                    f();
                }
                n += 8;
            }
            runs.push(start.elapsed().as_secs_f64() * 1e6 / n as f64);
        }
    }
    runs.into_iter().map(summary).collect()
}

fn main() {
    let budget = Duration::from_secs_f64(num_arg("--seconds", 0.2));
    let repeats = num_arg("--repeats", 5.0) as usize;
    let max_e = BATCHES[BATCHES.len() - 1];
    println!(
        "{:<15} {:>3} {:>12} {:>10} {:>8} {:>11} {:>14} {:>8}",
        "task", "E", "act us/batch", "us/obs", "GFLOP/s", "mlp us", "reference us", "speedup"
    );
    let mut figures = serde_json::Map::new();
    for task in ["walker-walk", "quadruped-walk"] {
        let env = Env::new(task).expect("task builds");
        let mut policy = GaussianPolicy::for_env(&env, &HIDDEN, Activation::Tanh, max_e);
        let (d, a) = (policy.obs_dim(), policy.action_dim());
        let mut init = rng(0, Purpose::Actions(0));
        let mut mlp = policy.mlp().clone();
        mlp.init_uniform(&mut init);
        let mut flat = mlp.params().to_vec();
        flat.extend((0..a).map(|_| init.gen_range(-1.0..0.0f32)));
        flat.extend((0..d).map(|_| init.gen_range(-1.0..1.0f32)));
        flat.extend((0..d).map(|_| init.gen_range(0.5..4.0f32)));
        policy.load_flat(&flat).expect("valid parameters");
        let obs: Vec<f64> = (0..max_e * d).map(|_| init.gen_range(-3.0..3.0)).collect();
        let mut norm = vec![0.0f32; max_e * d];
        policy.normalize(&obs, &mut norm);
        let flops_per_obs = 2.0 * mlp.num_params() as f64;
        let mut rows = Vec::new();
        for e in BATCHES {
            let (obs, norm) = (&obs[..e * d], &norm[..e * d]);
            let (mut act, mut raw, mut logp) =
                (vec![0.0; e * a], vec![0.0f32; e * a], vec![0.0f32; e]);
            let mut sample = rng(0, Purpose::Actions(1));
            let (mut out, mut scratch) = (vec![0.0f32; e * a], mlp.scratch(e));
            let times = time_us(
                budget,
                repeats,
                &mut [
                    &mut || {
                        let o = black_box(obs);
                        policy.act(o, &mut sample, false, &mut act, &mut raw, &mut logp);
                        black_box(&logp);
                    },
                    &mut || {
                        mlp.forward_batch(black_box(norm), e, &mut out, &mut scratch);
                        black_box(&out);
                    },
                    &mut || {
                        black_box(mlp.forward_reference(black_box(norm), e));
                    },
                ],
            );
            let (act_us, mlp_us, ref_us) = (times[0], times[1], times[2]);
            let gflops = flops_per_obs * e as f64 / act_us * 1e-3;
            println!(
                "{task:<15} {e:>3} {act_us:>12.1} {:>10.2} {gflops:>8.2} {mlp_us:>11.1} {ref_us:>14.1} {:>7.1}x",
                act_us / e as f64,
                ref_us / mlp_us
            );
            rows.push(serde_json::json!({
                "E": e,
                "act_us_per_batch": (act_us * 100.0).round() / 100.0,
                "act_us_per_obs": (act_us / e as f64 * 1000.0).round() / 1000.0,
                "act_gflop_per_s": (gflops * 100.0).round() / 100.0,
                "mlp_us_per_batch": (mlp_us * 100.0).round() / 100.0,
                "reference_us_per_batch": (ref_us * 100.0).round() / 100.0,
            }));
        }
        figures.insert(
            task.to_string(),
            serde_json::json!({"obs_dim": d, "action_dim": a, "mlp_params": mlp.num_params(), "batches": rows}),
        );
    }
    let summary = serde_json::json!({
        "bench": "policy",
        "hidden": HIDDEN,
        "activation": "tanh",
        "cores_used": 1,
        "seconds_per_run": budget.as_secs_f64(),
        "repeats": repeats,
        "statistic": if std::env::args().any(|a| a == "--min") { "min" } else { "median" },
        "tasks": figures,
    });
    println!("{summary}");
}
