"""Reference trajectories from dm_control for the Rust re-implementation.

For each task and seed this loads the dm_control suite environment with
task_kwargs={'random': seed}, resets it, records the MuJoCo INTEGRATION state
(mj_getState, mjSTATE_INTEGRATION) right after reset, then steps it with
uniform random actions drawn from np.random.RandomState(1000 + seed) and
records every observation (flattened, dm_control key order) and reward.

Output: DIR/{task}_seed{seed}.json with keys task, seed, state, actions,
initial_observation, observations, rewards; plus DIR/manifest.json.
Output is deterministic (byte-identical on rerun).

Run (from the repository root):
    .deps/venv/bin/python tests/reference/make_traces.py --out tests/reference/traces
Options: --tasks cartpole-balance,walker-walk  --seeds 0,1  --steps 300
"""
import argparse
import json
import os
import time
from importlib import metadata

import mujoco
import numpy as np
from dm_control import suite

TASKS = ('cartpole-balance', 'ball_in_cup-catch', 'finger-spin',
         'cheetah-run', 'walker-walk', 'quadruped-walk')


def flat_obs(observation):
  """OrderedDict of arrays -> dict of plain float lists, key order kept."""
  return {k: [float(x) for x in np.asarray(v, dtype=np.float64).ravel()]
          for k, v in observation.items()}


def trace(task, seed, steps):
  domain, task_name = task.split('-')
  env = suite.load(domain, task_name, task_kwargs={'random': seed})
  ts = env.reset()
  state = env.physics.get_state(sig=mujoco.mjtState.mjSTATE_INTEGRATION)
  spec = env.action_spec()
  rng = np.random.RandomState(1000 + seed)
  actions, observations, rewards = [], [], []
  initial_observation = flat_obs(ts.observation)
  for _ in range(steps):
    action = rng.uniform(spec.minimum, spec.maximum)
    ts = env.step(action)
    actions.append([float(a) for a in action])
    observations.append(flat_obs(ts.observation))
    rewards.append(float(ts.reward))
    if ts.last():
      break
  return {
      'task': task,
      'seed': seed,
      'state': [float(x) for x in state],
      'actions': actions,
      'initial_observation': initial_observation,
      'observations': observations,
      'rewards': rewards,
  }


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--out', required=True)
  parser.add_argument('--tasks', default=','.join(TASKS))
  parser.add_argument('--seeds', default='0,1')
  parser.add_argument('--steps', type=int, default=300)
  args = parser.parse_args()
  tasks = args.tasks.split(',')
  seeds = [int(s) for s in args.seeds.split(',')]
  os.makedirs(args.out, exist_ok=True)

  start = time.time()
  files = []
  for task in tasks:
    for seed in seeds:
      name = f'{task}_seed{seed}.json'
      data = trace(task, seed, args.steps)
      with open(os.path.join(args.out, name), 'w') as f:
        json.dump(data, f, allow_nan=False)
        f.write('\n')
      files.append(name)
      print(f'wrote {os.path.join(args.out, name)} '
            f'({len(data["rewards"])} steps)', flush=True)

  manifest = {
      'files': files,
      'tasks': tasks,
      'seeds': seeds,
      'steps': args.steps,
      'mujoco': mujoco.__version__,
      'dm_control': metadata.version('dm_control'),
  }
  with open(os.path.join(args.out, 'manifest.json'), 'w') as f:
    json.dump(manifest, f, indent=1)
    f.write('\n')
  print(f'wrote {os.path.join(args.out, "manifest.json")}; '
        f'total {time.time() - start:.1f}s')


if __name__ == '__main__':
  main()
