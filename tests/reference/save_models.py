"""The compiled models of dm_control's suite tasks, in MuJoCo's binary format.

For each task this loads the dm_control suite environment (the model with the
Python task's edits, e.g. quadruped's make_model), resets it (finger's
initialize_episode edits the model too) and saves its MjModel with
mj_saveModel.

Output: DIR/{task}.mjb.

Run (from the repository root):
    .deps/venv/bin/python tests/reference/save_models.py --out /tmp/models
Options: --tasks cartpole-balance,quadruped-walk
"""
import argparse
import os

import mujoco
from dm_control import suite

TASKS = ('cartpole-balance', 'ball_in_cup-catch', 'finger-spin',
         'cheetah-run', 'walker-walk', 'quadruped-walk')


def main():
  parser = argparse.ArgumentParser()
  parser.add_argument('--out', required=True)
  parser.add_argument('--tasks', default=','.join(TASKS))
  args = parser.parse_args()
  os.makedirs(args.out, exist_ok=True)
  for task in args.tasks.split(','):
    domain, task_name = task.split('-')
    env = suite.load(domain, task_name, task_kwargs={'random': 0})
    env.reset()
    mujoco.mj_saveModel(env.physics.model.ptr,
                        os.path.join(args.out, f'{task}.mjb'), None)


if __name__ == '__main__':
  main()
