"""Load what an mlrl run keeps, in Python: its policy and its reward model.

A run directory holds ``policy.json`` (the last evaluation's policy),
``policy_best.json`` (the policy of its best evaluation) and, for RbRL and
RbRL-KL, ``reward.pt`` (the reward ensemble). This module reads them into
plain numpy (the policy) and torch (the reward model) forward passes that
compute what mlrl computes::

    import sys; sys.path.insert(0, "python")       # from the checkout
    import mlrl_load

    policy = mlrl_load.load_policy("runs/cartpole-balance-rbrl-kl-seed0")
    action = policy.act(obs)                   # obs: [obs_dim] or [n, obs_dim]
    value = policy.value(obs)
    reward = mlrl_load.load_reward_model("runs/cartpole-balance-rbrl-kl-seed0")
    r_hat = reward(obs, action)                # the ensemble mean, in [-1, 1]

The formats (``mlrl_actors::policy``'s module doc has the policy's):

* ``policy.json``: JSON with ``task``, ``obs_dim``, ``action_dim``,
  ``policy_hidden``, ``value_hidden``, ``activation`` (``tanh``, ``relu`` or
  ``leaky_relu``, slope 0.01), ``gsde_sample_freq`` (absent without gSDE) and
  the flat vectors ``policy`` = the mean MLP's ``nn.Linear`` layers (each
  weight ``[out, in]`` row-major, then its bias), the log-std (``[A]``, or
  ``[H, A]`` over the last hidden layer with gSDE), the observation mean and
  variance; ``value`` = the value MLP's layers. Observations are normalised
  as SB3's ``VecNormalize``: ``clip((obs - mean) / sqrt(var + 1e-8), -10, 10)``.
  The deterministic action is the mean, clipped to the action bounds
  (``[-1, 1]`` for every task of the paper).
* ``reward.pt``: a TorchScript archive of named tensors (``torch.jit.load``):
  member ``i``'s layers ``m{i}|l{k}|weight`` and ``|bias`` (LeakyReLU 0.01
  between layers, tanh on the output), the observation statistics it
  standardises with (``input|obs_mean``, ``input|obs_std``: the observation
  is ``clip((obs - mean) / std, -10, 10)``) and ``input|learned``; Adam's
  moments under ``adam*``. The input is the standardised observation,
  followed by the action clipped to the task's bounds unless the model is
  one of the observation only (``reward.inputs = "obs"``; read off the first
  layer's width). PPO trained on this r̂ standardised with the rated steps'
  mean and standard deviation (``reward.normalize``), which the run's
  ``rating_metrics.csv`` does not hold; the ranking of steps is the same.

Tested by ``tests/python_load.rs`` against the Rust code on a trained run.
"""

import json
import pathlib

import numpy as np

OBS_EPS = 1e-8
OBS_CLIP = 10.0
LEAKY_SLOPE = 0.01


def _activation(name):
    if name == "tanh":
        return np.tanh
    if name == "relu":
        return lambda x: np.maximum(x, 0.0)
    if name == "leaky_relu":
        return lambda x: np.where(x > 0.0, x, LEAKY_SLOPE * x)
    raise ValueError(f"activation {name!r}: expected tanh, relu or leaky_relu")


def _layers(flat, sizes):
    """Splits a flat vector into (weight [out, in], bias [out]) per layer."""
    layers, at = [], 0
    for n_in, n_out in zip(sizes[:-1], sizes[1:]):
        w = flat[at:at + n_out * n_in].reshape(n_out, n_in)
        at += n_out * n_in
        b = flat[at:at + n_out]
        at += n_out
        layers.append((w, b))
    return layers, at


def _forward(layers, act, x):
    for k, (w, b) in enumerate(layers):
        x = x @ w.T + b
        if k < len(layers) - 1:
            x = act(x)
    return x


class Policy:
    """A trained policy as mlrl's actors run it (numpy, float64)."""

    def __init__(self, spec):
        self.task = spec["task"]
        self.obs_dim, self.action_dim = spec["obs_dim"], spec["action_dim"]
        self.gsde_sample_freq = spec.get("gsde_sample_freq")
        self.env_steps = spec["env_steps"]
        self._act = _activation(spec["activation"])
        d, a = self.obs_dim, self.action_dim
        hidden = list(spec["policy_hidden"])
        flat = np.asarray(spec["policy"], dtype=np.float64)
        self.mean_layers, at = _layers(flat, [d] + hidden + [a])
        std_len = hidden[-1] * a if self.gsde_sample_freq is not None else a
        if self.gsde_sample_freq is not None and not hidden:
            raise ValueError("a gSDE policy needs a hidden layer")
        self.log_std = flat[at:at + std_len]
        at += std_len
        obs_mean = flat[at:at + d].astype(np.float32).astype(np.float64)
        obs_var = flat[at + d:at + 2 * d].astype(np.float32).astype(np.float64)
        if at + 2 * d != flat.size:
            raise ValueError(f"policy: {flat.size} values, expected {at + 2 * d}")
        self.obs_mean, self.obs_std = obs_mean, np.sqrt(obs_var + OBS_EPS)
        value = np.asarray(spec["value"], dtype=np.float64)
        self.value_layers, used = _layers(value, [d] + list(spec["value_hidden"]) + [1])
        if used != value.size:
            raise ValueError(f"value: {value.size} values, expected {used}")

    def normalise(self, obs):
        """Observations as the policy sees them."""
        obs = np.asarray(obs, dtype=np.float64)
        return np.clip((obs - self.obs_mean) / self.obs_std, -OBS_CLIP, OBS_CLIP)

    def mean(self, obs):
        """The Gaussian's mean (the unclipped deterministic action)."""
        return _forward(self.mean_layers, self._act, self.normalise(obs))

    def act(self, obs, deterministic=True, rng=None, low=-1.0, high=1.0):
        """The action the actors would step with: the mean (or a sample of
        the Gaussian; with gSDE, of a fresh exploration matrix), clipped to
        ``[low, high]``."""
        mean = self.mean(obs)
        if not deterministic:
            rng = rng or np.random.default_rng()
            if self.gsde_sample_freq is None:
                mean = mean + np.exp(self.log_std) * rng.standard_normal(mean.shape)
            else:
                h = np.asarray(self.normalise(obs))
                for w, b in self.mean_layers[:-1]:
                    h = self._act(h @ w.T + b)
                std = np.exp(self.log_std.reshape(h.shape[-1], self.action_dim))
                noise = std * rng.standard_normal(std.shape)
                mean = mean + h @ noise
        return np.clip(mean, low, high)

    def value(self, obs):
        """The value network's estimate."""
        return _forward(self.value_layers, self._act, self.normalise(obs))[..., 0]


def load_policy(path):
    """Reads ``policy.json`` (or a run directory's)."""
    path = pathlib.Path(path)
    if path.is_dir():
        path = path / "policy.json"
    with open(path) as f:
        return Policy(json.load(f))


class RewardModel:
    """A run's reward ensemble (torch, float32 as mlrl computes it)."""

    def __init__(self, tensors, low=-1.0, high=1.0):
        import torch

        self._torch = torch
        members = sorted({k.split("|")[0] for k in tensors if k.startswith("m")})
        self.members = []
        for m in members:
            depth = len({k.split("|")[1] for k in tensors if k.startswith(m + "|")})
            self.members.append(
                [(tensors[f"{m}|l{k}|weight"], tensors[f"{m}|l{k}|bias"]) for k in range(depth)]
            )
        self.obs_mean = tensors["input|obs_mean"]
        self.obs_std = tensors["input|obs_std"]
        self.learned = bool(tensors["input|learned"].item())
        self.obs_dim = self.obs_mean.numel()
        width = self.members[0][0][0].shape[1]
        self.uses_actions = width > self.obs_dim
        self.low, self.high = low, high

    def __call__(self, obs, actions=None):
        """r̂ of each (observation, action) row: the ensemble mean, in [-1, 1]."""
        torch = self._torch
        with torch.no_grad():
            o = torch.as_tensor(np.asarray(obs, dtype=np.float32))
            x = ((o - self.obs_mean) / self.obs_std).clamp(-OBS_CLIP, OBS_CLIP)
            if self.uses_actions:
                a = torch.as_tensor(np.asarray(actions, dtype=np.float32))
                x = torch.cat([x, a.clamp(self.low, self.high)], dim=-1)
            total = 0.0
            for layers in self.members:
                h = x
                for k, (w, b) in enumerate(layers):
                    h = torch.nn.functional.linear(h, w, b)
                    if k < len(layers) - 1:
                        h = torch.nn.functional.leaky_relu(h, LEAKY_SLOPE)
                total = total + torch.tanh(h)[..., 0]
            return (total / len(self.members)).numpy()


def load_reward_model(path, low=-1.0, high=1.0):
    """Reads ``reward.pt`` (or a run directory's); ``low``/``high``: the
    task's action bounds, which the actions are clipped to."""
    import torch

    path = pathlib.Path(path)
    if path.is_dir():
        path = path / "reward.pt"
    module = torch.jit.load(str(path), map_location="cpu")
    tensors = {k: v.detach() for k, v in module.named_parameters()}
    return RewardModel(tensors, low, high)
