"""Behaviour cloning from the expert's demonstrations: a task-mode policy (an MLP from the observation to the 7
task-space commands) fitted by regression to a Minari dataset that ``scripts/collect_demos.py --action-mode task``
wrote, saved as one torch file, loaded and run by :mod:`g1_locomanip_env.policies` like any other policy.

    result = train_bc(BCConfig(dataset=Path("out/demos_task"), out=Path("out/bc"), time_limit_minutes=20))
    policy = BCPolicy.load("out/bc/bc_policy.pt"); action = policy.act_batch(obs[None])[0]

Data: the (observation, label) pairs of the dataset's successful episodes (``successful_only``; the episode metadata
says which). The label (``labels``) is ``"goal"`` by default: the info's ``expert_goal_action``, the expert's
command with the hand's target at the end of its present path segment. The command it sent (``"action"``) has the
hand's target at a timed sample along the segment, which depends on the time since the segment began as much as on
the state: the observation does not hold that, and a policy fitted to it stalls the hand wherever it is (0/50 before
DAgger, and DAgger's labels on the policy's own states contradict the demos' there). The task layer moves its
reference towards the commanded target at a bounded speed through its filter, so the goal is a command it can
follow; the expert itself commanding its goals succeeded in 45/50 held-out scenes against 46/50 with its timed
samples (README, benchmark section). Pairs are split by episode into training and validation sets (``val_fraction``
of the episodes, drawn from ``seed``). Observations are standardised by the training set's mean and standard
deviation (stored in the file); labels are the env's task actions in [-1, 1]: the first six (hand target, walking
velocity) fitted by mean squared error through a tanh, the last (``grasp``: > 0 on) by a logistic loss on its sign,
which is the command (the expert only ever sends +-1); with ``phase_balanced`` (off by default: its DAgger rounds
succeeded less often, README) each pair is weighted by the inverse frequency of its state-machine phase. Adam,
minibatches, one epoch at a time until ``epochs`` or the time limit; the weights kept are those of the epoch with
the lowest validation loss.

``bc_policy.pt`` holds ``format`` (:data:`BC_FORMAT`), ``state_dict``, ``obs_mean``, ``obs_std``, ``hidden``,
``obs_size``, ``action_size``, ``action_mode`` ("task"), ``env_id`` and ``dataset`` (where it was trained from);
it is loaded with ``weights_only=True`` (no pickled code). torch is imported only here.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from g1_locomanip_env.layers import TASK_ACTIONS
from g1_locomanip_env.observation import OBS_LAYOUT, OBS_SLICES

__all__ = ["BC_FILE", "BC_FORMAT", "LABELS", "BCConfig", "BCPolicy", "dagger_episode", "find_dataset", "load_demos",
           "phase_weights", "train_bc"]

BC_FILE = "bc_policy.pt"
BC_FORMAT = "g1-locomanip-bc-1"
_OBS_SIZE = sum(size for size, _ in OBS_LAYOUT.values())
_ACT_SIZE = len(TASK_ACTIONS)
_GRASP = TASK_ACTIONS.index("grasp")
#: BC's label choices -> the info key DAgger labels with ("action": what the expert sent)
LABELS = {"goal": "expert_goal_action", "action": "expert_action"}


@dataclass(frozen=True, kw_only=True)
class BCConfig:
    """A behaviour-cloning run: one field per flag of ``scripts/train_bc.py`` (its ``--help`` explains them).
    ``dataset``: a datasets root written by ``collect_demos.py --out`` (with one dataset, or ``dataset_id``) or a
    dataset's own directory; ``time_limit_minutes`` None: no wall-clock limit; ``max_episodes`` None: all."""

    dataset: Path
    out: Path
    dataset_id: str | None = None
    time_limit_minutes: float | None = 20.0
    epochs: int = 40
    hidden: tuple[int, ...] = (256, 256)
    batch_size: int = 1024
    learning_rate: float = 1e-3
    weight_decay: float = 1e-5
    val_fraction: float = 0.1
    successful_only: bool = True
    max_episodes: int | None = None
    seed: int = 0
    #: the task the dataset must have been collected on (None: any)
    env_id: str | None = None
    #: DAgger (Ross et al. 2011): after the fit on the demos, ``dagger_rounds`` times: run the policy for
    #: ``dagger_episodes`` episodes (scene seeds from ``dagger_seed``), label every state it visits with the
    #: expert's command there (the env's ``expert_action``), add them to the data and fit ``dagger_epochs`` more
    dagger_rounds: int = 8
    dagger_episodes: int = 20
    dagger_epochs: int = 15
    dagger_seed: int = 3_000_000
    workers: int = 2
    #: what the policy learns to output: "goal" (the info's ``expert_goal_action``) or "action" (the command sent)
    labels: str = "goal"
    #: weigh each pair by the inverse frequency of its state-machine phase (:func:`phase_weights`), validation too
    #: (off: measured, its first DAgger rounds succeeded in 0, 0, 1 of 20 against 0, 3, 11 without it)
    phase_balanced: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "dataset", Path(self.dataset))
        object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        for name, low in (("epochs", 1), ("batch_size", 1), ("seed", 0), ("dagger_rounds", 0), ("dagger_episodes", 1),
                          ("dagger_epochs", 1), ("dagger_seed", 0), ("workers", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"BCConfig.{name} (--{name.replace('_', '-')}) must be an integer >= {low}, "
                                 f"got {value!r}")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"BCConfig.hidden (--hidden) must be one or more positive sizes, got {self.hidden}")
        for name in ("learning_rate", "time_limit_minutes"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"BCConfig.{name} (--{name.replace('_', '-')}) must be > 0, got {value!r}")
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise ValueError(f"BCConfig.weight_decay (--weight-decay) must be >= 0, got {self.weight_decay!r}")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"BCConfig.val_fraction (--val-fraction) must be in [0, 1), got {self.val_fraction!r}")
        if self.labels not in LABELS:
            raise ValueError(f"BCConfig.labels (--labels) must be one of {list(LABELS)}, got {self.labels!r}")
        if self.max_episodes is not None and (not isinstance(self.max_episodes, int) or self.max_episodes < 1):
            raise ValueError(f"BCConfig.max_episodes (--max-episodes) must be an integer >= 1, "
                             f"got {self.max_episodes!r}")


# ---------------------------------------------------------------------------------------------------- data
def find_dataset(path: Path, dataset_id: str | None = None):
    """The Minari dataset at ``path``: a datasets root (``collect_demos.py --out``) holding one dataset, or the one
    named ``dataset_id``; a dataset's directory; or its ``data`` directory. ``ValueError`` naming what is there."""
    import minari

    path = Path(path)
    if dataset_id is not None:
        path = path / dataset_id
    candidates = [path / "data", path] if (path / "data" / "metadata.json").is_file() or (
        path / "metadata.json").is_file() else sorted(p.parent for p in path.glob("**/data/metadata.json")
                                                      if ".build-" not in str(p) and ".old-" not in str(p))
    candidates = [c for c in candidates if (c / "metadata.json").is_file()]
    if not candidates:
        raise ValueError(f"{path}: no Minari dataset here (expected the --out directory of collect_demos.py)")
    if len(candidates) > 1:
        ids = [str(c.parent.relative_to(path)) for c in candidates]
        raise ValueError(f"{path} holds {len(candidates)} datasets ({', '.join(ids)}): name one with --dataset-id")
    return minari.MinariDataset(candidates[0])


def load_demos(dataset, *, successful_only: bool = True, max_episodes: int | None = None, labels: str = "action"
               ) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int64], dict[str, Any]]:
    """The (observation, label) pairs of a task-mode dataset's episodes: ``obs`` (N, 88), ``actions`` (N, 7) (the
    actions sent, or with ``labels="goal"`` the infos' ``expert_goal_action`` at the same states), ``episode`` (N,)
    the episode index of each pair, and ``info`` (episodes used, skipped, env id). Raises ``ValueError`` for a
    dataset of another action mode, without the goal labels asked for, or with no usable episode."""
    meta = dataset.storage.metadata
    mode = meta.get("action_mode")
    if mode != "task":
        raise ValueError(f"behaviour cloning needs a task-mode dataset (collect_demos.py --action-mode task); this "
                         f"one is {mode!r}")
    n = dataset.total_episodes
    episode_meta = list(dataset.storage.get_episode_metadata(range(n)))
    keep = [i for i in range(n) if episode_meta[i].get("success", False) or not successful_only]
    if max_episodes is not None:
        keep = keep[:max_episodes]
    if not keep:
        raise ValueError(f"the dataset has no {'successful ' if successful_only else ''}episode out of {n}")
    obs, act, ep = [], [], []
    for k, episode in enumerate(dataset.iterate_episodes(keep)):
        o = np.asarray(episode.observations, dtype=np.float32)[:-1]
        if labels == "goal":
            if LABELS["goal"] not in episode.infos:
                raise ValueError(f"episode {keep[k]} has no {LABELS['goal']!r} info (a dataset collected before it "
                                 f"existed): collect it again, or train on the actions sent with --labels action")
            a = np.asarray(episode.infos[LABELS["goal"]], dtype=np.float32)[:-1]  # entry t: the state before step t
        else:
            a = np.asarray(episode.actions, dtype=np.float32)
        if o.shape[1:] != (_OBS_SIZE,) or a.shape[1:] != (_ACT_SIZE,):
            raise ValueError(f"episode {keep[k]}: observations {o.shape}, actions {a.shape}; expected (T, "
                             f"{_OBS_SIZE}) and (T, {_ACT_SIZE})")
        obs.append(o)
        act.append(a)
        ep.append(np.full(len(a), k))
    env_config = meta.get("env_config") or {}
    if isinstance(env_config, str):
        env_config = json.loads(env_config)
    info = {"episodes": len(keep), "skipped": n - len(keep), "total_episodes": n,
            "env_id": env_config.get("env_id"), "env_config": env_config}
    return np.concatenate(obs), np.concatenate(act), np.concatenate(ep), info


# ---------------------------------------------------------------------------------------------------- model
def _network(hidden: tuple[int, ...]):
    import torch

    layers: list[Any] = []
    size = _OBS_SIZE
    for h in hidden:
        layers += [torch.nn.Linear(size, h), torch.nn.ELU()]
        size = h
    layers.append(torch.nn.Linear(size, _ACT_SIZE))
    return torch.nn.Sequential(*layers)


class BCPolicy:
    """A trained BC network with its observation statistics; :meth:`act_batch` maps observations to actions."""

    def __init__(self, net, obs_mean: NDArray[np.float32], obs_std: NDArray[np.float32], meta: dict[str, Any]):
        import torch

        self.net, self.obs_mean, self.obs_std, self.meta = net, obs_mean, obs_std, meta
        self._mean, self._std = torch.as_tensor(obs_mean), torch.as_tensor(obs_std)

    def raw(self, obs):
        """The network's output (torch) on raw observations (torch or numpy, (N, 88))."""
        import torch

        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        return self.net((x - self._mean) / self._std)

    def act_batch(self, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        """Actions (N, 7) in [-1, 1]: tanh of the first six outputs, the grasp output's sign as +-1."""
        import torch

        with torch.no_grad():
            y = self.raw(obs).numpy()
        a = np.tanh(y)
        a[:, _GRASP] = np.where(y[:, _GRASP] > 0, 1.0, -1.0)
        return a.astype(np.float32)

    def save(self, path: Path) -> None:
        import torch

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save({"format": BC_FORMAT, "state_dict": self.net.state_dict(),
                    "obs_mean": torch.as_tensor(self.obs_mean), "obs_std": torch.as_tensor(self.obs_std),
                    "obs_size": _OBS_SIZE, "action_size": _ACT_SIZE, **self.meta}, tmp)
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> BCPolicy:
        """The policy saved at ``path``; ``ValueError`` if it is not a BC policy file of this format."""
        import torch

        torch.set_num_threads(1)
        try:
            d = torch.load(Path(path), map_location="cpu", weights_only=True)
        except Exception as exc:  # torch's own errors on a foreign or damaged file
            raise ValueError(f"{path}: not a BC policy file ({exc})") from exc
        if not isinstance(d, dict) or d.get("format") != BC_FORMAT:
            raise ValueError(f"{path}: not a BC policy file of format {BC_FORMAT!r}")
        if (d["obs_size"], d["action_size"]) != (_OBS_SIZE, _ACT_SIZE):
            raise ValueError(f"{path}: acts in ({d['action_size']},) from ({d['obs_size']},); the env's task mode "
                             f"needs ({_ACT_SIZE},) from ({_OBS_SIZE},)")
        net = _network(tuple(d["hidden"]))
        net.load_state_dict(d["state_dict"])
        net.eval()
        meta = {k: d[k] for k in ("hidden", "action_mode", "env_id", "dataset")}
        return cls(net, d["obs_mean"].numpy(), d["obs_std"].numpy(), meta)


def _loss(net_out, target, weight=None):
    """(loss, continuous channels' mean squared error, grasp logistic loss), each pair weighted by ``weight``
    (None: equally)."""
    import torch

    y = net_out
    cont = torch.mean((torch.tanh(y[:, :_GRASP]) - target[:, :_GRASP]) ** 2, dim=1)
    grasp = torch.nn.functional.binary_cross_entropy_with_logits(y[:, _GRASP], (target[:, _GRASP] > 0).float(),
                                                                 reduction="none")
    if weight is None:
        cont, grasp = cont.mean(), grasp.mean()
    else:
        cont, grasp = (weight * cont).sum() / weight.sum(), (weight * grasp).sum() / weight.sum()
    return cont + 0.1 * grasp, cont, grasp


def phase_weights(obs: NDArray[np.float32], reference: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
    """Per pair, the inverse of how often its state-machine phase (the observation's one-hot) occurs in
    ``reference`` (default ``obs``), scaled to mean 1 over the reference: every phase weighs the same in the loss
    however long it lasts (a 2 s reach against a 10 s walk)."""
    ref = obs if reference is None else reference
    phase_of = OBS_SLICES["phase"]
    counts = np.bincount(ref[:, phase_of].argmax(axis=1), minlength=phase_of.stop - phase_of.start).astype(float)
    present = counts > 0
    w_phase = np.zeros_like(counts)
    w_phase[present] = len(ref) / (present.sum() * counts[present])
    w = w_phase[obs[:, phase_of].argmax(axis=1)]
    return np.where(w > 0, w, 1.0).astype(np.float32)  # a phase absent from the reference: weight 1


def _fit(policy: BCPolicy, opt, data: tuple, epochs: int, config: BCConfig, g, t0: float, deadline: float | None,
         log, round_: int) -> tuple[list[dict[str, float]], float, bool]:
    """Up to ``epochs`` epochs of minibatch Adam on ``data`` (x, y, x_val, y_val); leaves the weights of the epoch
    with the lowest validation loss (training loss without validation data) in ``policy.net``. Returns the rows of
    the loss curve, the best loss and whether the deadline (``time.perf_counter()`` value) stopped it: an epoch does
    not start when the last one's duration would take it past the deadline."""
    import torch

    net = policy.net
    x, y, xv, yv, w, wv = data
    rows: list[dict[str, float]] = []
    best, best_state, stopped, last_s = math.inf, None, False, 0.0
    for epoch in range(1, epochs + 1):
        t_epoch = time.perf_counter()
        if deadline is not None and t_epoch + last_s > deadline:
            stopped = True
            break
        net.train()
        order = torch.randperm(len(x), generator=g)
        total = 0.0
        for start in range(0, len(x), config.batch_size):
            idx = order[start:start + config.batch_size]
            loss, _, _ = _loss(policy.raw(x[idx]), y[idx], None if w is None else w[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        net.eval()
        with torch.no_grad():
            val = _loss(policy.raw(xv), yv, wv) if len(xv) else None
        last_s = time.perf_counter() - t_epoch
        row = {"round": round_, "epoch": epoch, "train_loss": total / len(x), "wall_time_s": time.perf_counter() - t0,
               "epoch_s": last_s}
        if val is not None:
            row.update(val_loss=float(val[0]), val_mse=float(val[1]), val_grasp_bce=float(val[2]))
        rows.append(row)
        score = row.get("val_loss", row["train_loss"])
        if score < best:
            best, best_state = score, {k: v.clone() for k, v in net.state_dict().items()}
        log(f"round {round_} epoch {epoch:3d}  train {row['train_loss']:.5f}" +
            (f"  val {row['val_loss']:.5f} (mse {row['val_mse']:.5f})" if val is not None else "") +
            f"  {row['wall_time_s']:.0f} s")
    if best_state is not None:
        net.load_state_dict(best_state)
    net.eval()
    return rows, best, stopped


# ---------------------------------------------------------------------------------------------------- DAgger
_WORKER: dict[str, Any] = {}  # a rollout worker's policy and env, kept across its jobs


def dagger_episode(job: dict[str, Any], report) -> dict[str, Any]:
    """One DAgger episode (a :func:`g1_locomanip_env.parallel.run_parallel` job: ``policy`` file, ``env`` config
    of the dataset, scene ``seed``, ``labels`` as :attr:`BCConfig.labels`): the policy acts; every state it visits
    is labelled with the expert's command there (its goal, or what it would send). Stops where the episode ends or
    the expert's state machine (the task-mode monitor) gives up: past FAILED its command is not a demonstration."""
    import gymnasium as gym

    key = json.dumps(job["env"], sort_keys=True)
    if _WORKER.get("env_key") != key:
        if "env" in _WORKER:
            _WORKER["env"].close()
        c = job["env"]
        _WORKER.update(env_key=key, env=gym.make(c["env_id"], max_episode_steps=c["max_episode_steps"],
                                                  **c["env_kwargs"]))
    if _WORKER.get("policy_path") != job["policy"]:
        _WORKER.update(policy_path=job["policy"], policy=BCPolicy.load(job["policy"]))
    env, policy = _WORKER["env"], _WORKER["policy"]
    obs, info = env.reset(seed=job["seed"])
    key = LABELS[job.get("labels", BCConfig.labels)]
    label = info[key]
    observations, labels, done_steps = [], [], 0
    while info.get("phase") != "FAILED":
        observations.append(obs)
        labels.append(label)
        obs, _, terminated, truncated, info = env.step(policy.act_batch(obs[None])[0])
        label = info[key]
        done_steps += 1
        if done_steps % 100 == 0:
            report(100)
        if terminated or truncated:
            break
    report(done_steps % 100)
    return {"seed": job["seed"], "obs": np.asarray(observations, dtype=np.float32),
            "labels": np.asarray(labels, dtype=np.float32), "success": bool(info.get("success", False)),
            "length": done_steps, "final_phase": info.get("phase")}


def train_bc(config: BCConfig, *, log=print) -> dict[str, Any]:
    """Fit on the demos, then the DAgger rounds; write ``out/bc_policy.pt`` and ``out/summary.json``; returns the
    summary (data, rounds, losses per epoch, wall time). The time limit counts everything (the DAgger rollouts
    too): no epoch and no round starts that would, at the pace of the last one, end past it."""
    import torch

    from g1_locomanip_env.parallel import echo, run_parallel

    t0 = time.perf_counter()
    deadline = None if config.time_limit_minutes is None else t0 + 60.0 * config.time_limit_minutes
    torch.manual_seed(config.seed)
    torch.set_num_threads(1)
    dataset = find_dataset(config.dataset, config.dataset_id)
    obs, act, ep, info = load_demos(dataset, successful_only=config.successful_only,
                                    max_episodes=config.max_episodes, labels=config.labels)
    if config.env_id is not None and info["env_id"] != config.env_id:
        raise ValueError(f"--env {config.env_id}: the dataset was collected on {info['env_id']}")
    env_config = info.pop("env_config")
    if config.dagger_rounds and not env_config:
        raise ValueError("DAgger needs the dataset's env config (its metadata has none): pass --dagger-rounds 0")
    rng = np.random.default_rng(config.seed)
    n_ep = int(ep.max()) + 1
    n_val = int(round(config.val_fraction * n_ep)) if n_ep > 1 else 0
    val_eps = set(rng.permutation(n_ep)[:n_val].tolist())
    is_val = np.isin(ep, list(val_eps))
    train_obs, train_act = obs[~is_val], act[~is_val]
    mean = train_obs.mean(axis=0)
    std = np.maximum(train_obs.std(axis=0), 1e-3).astype(np.float32)  # constant features (e.g. a phase never seen)
    net = _network(config.hidden)
    policy = BCPolicy(net, mean.astype(np.float32), std,
                      {"hidden": list(config.hidden), "action_mode": "task", "env_id": info["env_id"],
                       "dataset": str(config.dataset)})
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    parts = {"x": [train_obs], "y": [train_act], "xv": [obs[is_val]], "yv": [act[is_val]]}

    def data():
        x, y, xv, yv = (np.concatenate(parts[k]) for k in ("x", "y", "xv", "yv"))
        w = wv = None
        if config.phase_balanced:
            w, wv = phase_weights(x), phase_weights(xv, reference=x)
        return tuple(None if a is None else torch.as_tensor(a) for a in (x, y, xv, yv, w, wv))

    g = torch.Generator().manual_seed(config.seed)
    curve, best, stopped = _fit(policy, opt, data(), config.epochs, config, g, t0, deadline, log, 0)
    rounds: list[dict[str, Any]] = []
    for r in range(1, config.dagger_rounds + 1):
        # a round (its rollouts, then at least an epoch) starts only if, at the last round's pace, it ends in time
        need = (rounds[-1]["rollout_wall_time_s"] if rounds else 0.0) + (curve[-1]["epoch_s"] if curve else 0.0)
        if stopped or (deadline is not None and time.perf_counter() + need > deadline):
            stopped = True
            break
        path = config.out / "dagger" / f"policy_round{r - 1}.pt"
        policy.save(path)
        seeds = [config.dagger_seed + (r - 1) * config.dagger_episodes + k for k in range(config.dagger_episodes)]
        jobs = [{"policy": str(path), "env": env_config, "seed": s, "labels": config.labels} for s in seeds]

        def done(job, result, n, r=r, total=config.dagger_episodes):
            echo(f"  DAgger round {r} [{n:2d}/{total}] seed {result['seed']} "
                 f"{'ok  ' if result['success'] else 'fail'} {result['length']:5d} steps, {result['final_phase']}")

        t_roll = time.perf_counter()
        results = run_parallel(dagger_episode, jobs, workers=config.workers, on_result=done, desc=f"DAgger {r}",
                               unit="ep")
        held_out = set(rng.permutation(len(results))[:int(round(config.val_fraction * len(results)))].tolist())
        for k, res in enumerate(results):
            if len(res["obs"]):
                parts["xv" if k in held_out else "x"].append(res["obs"])
                parts["yv" if k in held_out else "y"].append(res["labels"])
        row = {"round": r, "episodes": len(results), "successes": sum(res["success"] for res in results),
               "pairs": int(sum(len(res["obs"]) for res in results)), "seeds": seeds,
               "final_phases": {p: sum(res["final_phase"] == p for res in results)
                                for p in sorted({res["final_phase"] for res in results})},
               "rollout_wall_time_s": time.perf_counter() - t_roll}
        log(f"DAgger round {r}: the policy of round {r - 1} succeeded in {row['successes']}/{row['episodes']}; "
            f"{row['pairs']} labelled states added ({sum(map(len, parts['x'])) + sum(map(len, parts['xv']))} in all)")
        rows, best, stopped = _fit(policy, opt, data(), config.dagger_epochs, config, g, t0, deadline, log, r)
        curve += rows
        rounds.append(row)
    if stopped:
        log(f"time limit of {config.time_limit_minutes:g} min reached")
    path = config.out / BC_FILE
    policy.save(path)
    x, _, xv, *_ = data()
    summary = {"policy": str(path), "config": {k: (str(v) if isinstance(v, Path) else v)
                                               for k, v in asdict(config).items()},
               "data": {**info, "pairs": len(obs), "train_pairs": int(len(x)), "val_pairs": int(len(xv)),
                        "val_episodes": n_val, "dagger_episodes": sum(row["episodes"] for row in rounds),
                        "expert_labelled_episodes": info["total_episodes"] + sum(row["episodes"] for row in rounds)},
               "dagger": rounds, "stopped_by_time_limit": stopped,
               "epochs": len(curve), "best_loss": best, "curve": curve, "wall_time_s": time.perf_counter() - t0}
    (config.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
