"""Peer benchmark: stable-baselines3 PPO on a dm_control task (issue 3).

What it is for: measuring how fast a mature Python PPO (SB3 + PyTorch on CPU)
runs the prior RbRL implementation's PPO settings (shared/paper/NOTES.md §2,
walker-walk: 32 envs, 500 steps per env per rollout, minibatch 64, GAE 0.92,
3x256 separate policy/value MLPs, observations normalised, rewards not), so
that mlrl's own PPO can later be quoted as a ratio of its steps per second.

By default it runs a handful of PPO iterations on the true DMC reward and
times them, without evaluating. With `--total-steps N` it is the learning
check instead: SB3 PPO trains for N steps (the schedules decaying over N, as
`mlrl train` with `run.total_steps = N` does) and the final policy is
evaluated deterministically for `--eval-episodes` episodes — the peer of
`mlrl train` at equal settings (`--settings paper` is configs/base.toml's:
minibatch 128, 20 epochs, GAE 0.95; `walker` the prior's walker values).

Figures, measured over `--iterations` PPO iterations after one warm-up one:
  * steps_per_s          env steps / wall time, end to end (rollout + update)
  * rollout_steps_per_s  env steps / time inside collect_rollouts
  * ms_per_minibatch     time inside train / number of minibatch gradient steps

Run through bench/peer/run.sh, which installs the pinned packages into
bench/peer/.venv first. The last line printed is one JSON object.
"""

import argparse
import json
import math
import os
import time
from collections import OrderedDict

# No rendering here: keep dm_control from probing for an OpenGL display.
os.environ.setdefault("MUJOCO_GL", "disable")

import gymnasium as gym
import numpy as np
import torch
from dm_control import suite
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor, VecNormalize


class DmcEnv(gym.Env):
    """Minimal gymnasium view of one dm_control suite task.

    Observation: the task's observation dict flattened in dm_control's key
    order, float32, shape (obs_dim,). Action: Box from action_spec, shape
    (act_dim,). An episode ends at dm_control's last step: `terminated` when
    the last step has discount 0, otherwise `truncated` (the time limit; the
    suite's locomotion tasks never terminate).
    """

    metadata = {"render_modes": []}

    def __init__(self, domain, task, seed):
        self._domain, self._task = domain, task
        self._env = suite.load(domain, task, task_kwargs={"random": seed})
        spec = self._env.action_spec()
        self.action_space = gym.spaces.Box(
            low=spec.minimum.astype(np.float32),
            high=spec.maximum.astype(np.float32),
            dtype=np.float32,
        )
        obs_dim = sum(int(np.prod(s.shape)) for s in self._env.observation_spec().values())
        self.observation_space = gym.spaces.Box(
            low=-np.inf, high=np.inf, shape=(obs_dim,), dtype=np.float32
        )

    @staticmethod
    def _flat(observation: "OrderedDict[str, np.ndarray]") -> np.ndarray:
        return np.concatenate(
            [np.asarray(v, dtype=np.float32).ravel() for v in observation.values()]
        )

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            # A new seed means a new task random state, as suite.load would give.
            self._env = suite.load(self._domain, self._task, task_kwargs={"random": seed})
        ts = self._env.reset()
        return self._flat(ts.observation), {}

    def step(self, action):
        ts = self._env.step(action)
        last = ts.last()
        terminated = bool(last and ts.discount == 0.0)
        truncated = bool(last and not terminated)
        return self._flat(ts.observation), float(ts.reward or 0.0), terminated, truncated, {}


class TimedPPO(PPO):
    """SB3 PPO that records the wall time of each rollout and each update."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.rollout_s = []  # one entry per collect_rollouts call
        self.train_s = []  # one entry per train call
        self.train_end = []  # perf_counter() at the end of each train call

    def collect_rollouts(self, *args, **kwargs):
        t0 = time.perf_counter()
        out = super().collect_rollouts(*args, **kwargs)
        self.rollout_s.append(time.perf_counter() - t0)
        return out

    def train(self):
        t0 = time.perf_counter()
        super().train()
        t1 = time.perf_counter()
        self.train_s.append(t1 - t0)
        self.train_end.append(t1)


def linear(start):
    """SB3 schedule: `start` decayed linearly to 0 (as in the RbRL scripts)."""
    return lambda progress_remaining: start * progress_remaining


def make_env(domain, task, seed):
    return lambda: DmcEnv(domain, task, seed)


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="walker-walk", help="domain-task, e.g. walker-walk")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--iterations", type=int, default=2, help="timed PPO iterations")
    p.add_argument("--epochs", type=int, default=10, help="PPO epochs per iteration")
    p.add_argument("--envs", type=int, default=32)
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    p.add_argument("--vec-env", choices=["dummy", "subproc"], default="dummy")
    p.add_argument("--use-sde", action="store_true", help="gSDE, resampled every 4 steps")
    p.add_argument(
        "--settings",
        choices=["walker", "paper"],
        default="walker",
        help="walker: minibatch 64, GAE 0.92 (the prior's walker); paper: configs/base.toml's"
        " minibatch 128, GAE 0.95 (pass --epochs 20 for its 20 epochs)",
    )
    p.add_argument("--total-steps", type=int, default=0, help="learn this many steps, then evaluate")
    p.add_argument("--eval-episodes", type=int, default=10)
    a = p.parse_args()
    if "-" not in a.task:
        p.error(f"--task {a.task!r}: expected domain-task, e.g. walker-walk")
    for name in ("iterations", "epochs", "envs", "threads"):
        if getattr(a, name) < 1:
            p.error(f"--{name} {getattr(a, name)}: expected an integer >= 1")
    return a


def learn_and_evaluate(model, venv, a, domain, task):
    """The learning check: train for --total-steps, then evaluate the final
    policy (its mean action, observations normalised by the frozen training
    statistics) for --eval-episodes episodes of a task seeded apart from the
    training environments."""
    t0 = time.perf_counter()
    model.learn(total_timesteps=a.total_steps, progress_bar=False)
    wall = time.perf_counter() - t0
    venv.training = False
    env = DmcEnv(domain, task, a.seed + 10_000)
    returns = []
    for _ in range(a.eval_episodes):
        obs, _ = env.reset()
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(venv.normalize_obs(obs[None, :]), deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action[0])
            total += reward
            done = terminated or truncated
        returns.append(total)
    train_returns = [e["r"] for e in model.ep_info_buffer]
    res = OrderedDict(
        bench="peer-sb3-learn",
        task=a.task,
        settings=a.settings,
        epochs=a.epochs,
        total_steps=model.num_timesteps,
        seed=a.seed,
        eval_return=round(float(np.mean(returns)), 1),
        eval_se=round(float(np.std(returns, ddof=1) / math.sqrt(len(returns))), 1)
        if len(returns) > 1
        else 0.0,
        train_return=round(float(np.mean(train_returns)), 1) if train_returns else None,
        wall_s=round(wall, 1),
        torch_threads=a.threads,
    )
    print(json.dumps(res))


def main():
    a = parse_args()
    domain, task = a.task.split("-", 1)
    torch.set_num_threads(a.threads)
    n_steps = 500
    batch_size, gae_lambda = (64, 0.92) if a.settings == "walker" else (128, 0.95)

    fns = [make_env(domain, task, a.seed + i) for i in range(a.envs)]
    venv = SubprocVecEnv(fns) if a.vec_env == "subproc" else DummyVecEnv(fns)
    if a.total_steps > 0:
        venv = VecMonitor(venv)  # training episode returns for the learning check
    venv = VecNormalize(venv, norm_obs=True, norm_reward=False, gamma=0.99)

    model = TimedPPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=a.epochs,
        gamma=0.99,
        gae_lambda=gae_lambda,
        clip_range=linear(0.4),
        learning_rate=linear(5e-5),
        ent_coef=0.0,
        use_sde=a.use_sde,
        sde_sample_freq=4,
        policy_kwargs=dict(net_arch=dict(pi=[256, 256, 256], vf=[256, 256, 256])),
        device="cpu",
        seed=a.seed,
        verbose=0,
    )
    steps_per_iter = n_steps * a.envs
    if a.total_steps > 0:
        learn_and_evaluate(model, venv, a, domain, task)
        return
    iters = a.iterations + 1  # the first one is warm-up, not timed
    t0 = time.perf_counter()
    model.learn(total_timesteps=iters * steps_per_iter, progress_bar=False)
    wall = time.perf_counter() - t0
    venv.close()
    assert len(model.train_s) == iters, (len(model.train_s), iters)

    # Timed window: from the end of the warm-up update to the end of the last one.
    timed_steps = a.iterations * steps_per_iter
    end_to_end = model.train_end[-1] - model.train_end[0]
    rollout = sum(model.rollout_s[1:])
    train = sum(model.train_s[1:])
    minibatches = a.iterations * a.epochs * math.ceil(steps_per_iter / batch_size)

    res = OrderedDict(
        bench="peer-sb3",
        task=a.task,
        envs=a.envs,
        steps_per_s=round(timed_steps / end_to_end, 1),
        rollout_steps_per_s=round(timed_steps / rollout, 1),
        ms_per_minibatch=round(1000.0 * train / minibatches, 3),
        epochs=a.epochs,
        torch_threads=a.threads,
        vec_env=a.vec_env,
        use_sde=a.use_sde,
        iterations=a.iterations,
        seed=a.seed,
        torch=torch.__version__,
    )
    print(f"task {a.task}  envs {a.envs} ({a.vec_env})  n_steps {n_steps}  batch {batch_size}")
    print(f"epochs {a.epochs}  torch threads {a.threads}  gSDE {'on' if a.use_sde else 'off'}")
    print(f"cpus {os.cpu_count()}  total wall incl. warm-up {wall:.1f} s")
    print(f"{'iteration':>9} {'rollout s':>10} {'train s':>9}")
    for i, (r, t) in enumerate(zip(model.rollout_s, model.train_s)):
        print(f"{'warm-up' if i == 0 else i:>9} {r:10.2f} {t:9.2f}")
    print(f"{'steps/s end to end':>24} {res['steps_per_s']:>10}")
    print(f"{'rollout steps/s':>24} {res['rollout_steps_per_s']:>10}")
    print(f"{'ms per minibatch':>24} {res['ms_per_minibatch']:>10}  ({minibatches} minibatches)")
    print(json.dumps(res))


if __name__ == "__main__":
    main()
