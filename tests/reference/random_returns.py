"""Episode returns of a uniform-random policy in dm_control, per task.

For each task this loads the dm_control suite environment with
task_kwargs={'random': S}, runs N full episodes (until ts.last(), 1000 agent
steps) with actions drawn uniformly in the action bounds from
np.random.RandomState(S + 7) (one generator shared by all episodes of a task,
one draw of the action vector per step), and records each episode's return
and length. The Rust implementation's random-policy returns are compared
against these statistics.

Output JSON: {"seed": S, "episodes": N, "tasks": {task: {"returns": [...],
"lengths": [...], "mean": m, "std": sample std (ddof=1), "se": std/sqrt(N)}}}

Run (from the repository root):
    .deps/venv/bin/python tests/reference/random_returns.py --out tests/reference/random_returns.json
Options: --tasks cartpole-balance,walker-walk  --episodes 30  --seed 0
"""
import argparse
import json
import time

import numpy as np
from dm_control import suite

TASKS = ('cartpole-balance', 'ball_in_cup-catch', 'finger-spin',
         'cheetah-run', 'walker-walk', 'quadruped-walk')


def random_returns(task, episodes, seed):
  domain, task_name = task.split('-')
  env = suite.load(domain, task_name, task_kwargs={'random': seed})
  spec = env.action_spec()
  rng = np.random.RandomState(seed + 7)
  returns, lengths = [], []
  for _ in range(episodes):
    ts = env.reset()
    total, length = 0.0, 0
    while not ts.last():
      ts = env.step(rng.uniform(spec.minimum, spec.maximum))
      total += float(ts.reward)
      length += 1
    returns.append(total)
    lengths.append(length)
  std = float(np.std(returns, ddof=1)) if episodes > 1 else 0.0
  return {
      'returns': returns,
      'lengths': lengths,
      'mean': float(np.mean(returns)),
      'std': std,
      'se': std / float(np.sqrt(episodes)),
  }


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--out', required=True)
  parser.add_argument('--tasks', default=','.join(TASKS))
  parser.add_argument('--episodes', type=int, default=30)
  parser.add_argument('--seed', type=int, default=0)
  args = parser.parse_args()

  result = {'seed': args.seed, 'episodes': args.episodes, 'tasks': {}}
  start = time.time()
  print(f'{"task":<20} {"mean":>10} {"se":>8} {"seconds":>8}', flush=True)
  for task in args.tasks.split(','):
    t0 = time.time()
    stats = random_returns(task, args.episodes, args.seed)
    result['tasks'][task] = stats
    print(f'{task:<20} {stats["mean"]:>10.3f} {stats["se"]:>8.3f} '
          f'{time.time() - t0:>8.1f}', flush=True)
  with open(args.out, 'w') as f:
    json.dump(result, f, indent=1, allow_nan=False)
    f.write('\n')
  print(f'wrote {args.out}; total {time.time() - start:.1f}s')


if __name__ == '__main__':
  main()
