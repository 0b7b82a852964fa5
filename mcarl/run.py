"""The training run: config -> compiled trainer -> iterations with logging and checkpoints.

``launch/train.py`` is a thin absl front end over :func:`train`; tests call :func:`train` directly.

Per iteration the host only (a) calls the one jitted ``train_iteration`` (the whole rollout +
update + curriculum update is one XLA program, optionally ``run.iterations_per_call`` of them
scanned), (b) every ``run.log_every`` iterations pulls the small metrics dict to the host, writes
a CSV row and TensorBoard scalars per seed and refreshes the progress bar, and (c) every
``run.checkpoint_every`` iterations saves the WHOLE TrainState (params, optimiser states, adaptive
lr, normaliser, env state, curriculum carry, rng, counters) with :mod:`mcarl.checkpoint`
(atomic, last K kept). ``resume=True`` restores the newest checkpoint of ``workdir`` and carries
on; because the TrainState holds every bit of state (including the rng), a resumed run computes
exactly what the uninterrupted run would have (tests/test_run.py checks this).

Seeds: ``num_seeds = S > 1`` vmaps ``init`` and ``iteration`` over S keys: S seeds in one compiled
program, every TrainState leaf with a leading seed axis; metrics are logged per seed.
"""
from __future__ import annotations

import collections
import csv
import json
import os
import time
from typing import Any, Dict, List, Optional

import jax
import jax.numpy as jnp
import numpy as np

from mcarl import checkpoint as ckpt
from mcarl import config as mcfg


def _scalars(m: Dict[str, Any]) -> Dict[str, np.ndarray]:
    """Host copies of the metrics that are scalars (per seed)."""
    m = jax.device_get(m)
    return {k: np.asarray(v) for k, v in m.items() if np.ndim(v) <= 1}


class _Logger:
    """CSV (one row per seed and logged iteration) + TensorBoard event files (one dir per seed).

    Not a carry: host-side I/O only, outside every jitted function.
    """

    def __init__(self, workdir: str, num_seeds: int, resume: bool):
        self.path = os.path.join(workdir, "metrics.csv")
        self.num_seeds = num_seeds
        self.fields: Optional[List[str]] = None
        if resume and os.path.exists(self.path):
            with open(self.path) as f:
                self.fields = next(csv.reader(f), None)
        elif os.path.exists(self.path):
            os.remove(self.path)
        try:
            from tensorboardX import SummaryWriter

            self.tb = [SummaryWriter(os.path.join(workdir, "tb", f"seed{s}"))
                       for s in range(num_seeds)]
        except ImportError:  # pragma: no cover - tensorboardX is a core dependency
            self.tb = []

    def write(self, iteration: int, env_steps: float, wall: float, m: Dict[str, np.ndarray]):
        rows = []
        for s in range(self.num_seeds):
            row = {"iteration": iteration, "seed": s, "env_steps": env_steps, "wall_s": wall}
            for k, v in m.items():
                row[k] = float(v[s] if np.ndim(v) == 1 else v)
            rows.append(row)
        if self.fields is None:
            self.fields = list(rows[0])
            with open(self.path, "w", newline="") as f:
                csv.DictWriter(f, self.fields).writeheader()
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, self.fields, extrasaction="ignore")
            for r in rows:
                w.writerow(r)
        for s, tb in enumerate(self.tb):
            for k, v in rows[s].items():
                if k not in ("iteration", "seed"):
                    tb.add_scalar(k, v, int(env_steps))
            tb.flush()

    def close(self):
        for tb in self.tb:
            tb.close()


# Memo of compiled trainers keyed by the config's JSON (at most _MEMO_SIZE entries): a process
# that trains, resumes or evaluates the same config reuses the compiled functions.
_MEMO_SIZE = 4
_TRAINERS: "collections.OrderedDict[str, tuple]" = collections.OrderedDict()


def make_trainer(config):
    """(trainer, env, curriculum, hparams, init(key) -> TrainState, step(TrainState) -> ...)."""
    key = json.dumps(ckpt.to_jsonable(config.to_dict()), sort_keys=True)
    if key not in _TRAINERS:
        _TRAINERS[key] = _build_trainer(config)
        while len(_TRAINERS) > _MEMO_SIZE:
            _TRAINERS.popitem(last=False)
    return _TRAINERS[key]


def _build_trainer(config):
    from mcarl.ppo import make_train

    env, curriculum, ppo_cfg, hparams = mcfg.build(config)
    trainer = make_train(ppo_cfg, env, curriculum)
    k = config.run.iterations_per_call

    def multi(ts):
        def body(t, _):
            t, m = trainer.iteration(t)
            return t, m

        ts, ms = jax.lax.scan(body, ts, None, length=k)
        return ts, jax.tree.map(lambda x: x[-1], ms)

    one = trainer.iteration if k == 1 else multi
    if config.num_seeds == 1:
        init = lambda key: trainer.init(key, hparams)  # noqa: E731
        step = trainer.train_iteration if k == 1 else jax.jit(multi)
    else:
        vinit = jax.jit(jax.vmap(trainer.init_fn, in_axes=(0, None)))
        init = lambda keys: vinit(keys, hparams)  # noqa: E731
        step = jax.jit(jax.vmap(one))
    return trainer, env, curriculum, hparams, init, step


def _keys(config):
    key = jax.random.PRNGKey(config.seed)
    return key if config.num_seeds == 1 else jax.random.split(key, config.num_seeds)


def train(config, workdir: Optional[str] = None, *, resume: bool = False,
          max_iterations: Optional[int] = None, progress: bool = True) -> Dict[str, Any]:
    """Train per ``config``; returns {"state", "history", "workdir", "iterations", "wall_s"}.

    ``max_iterations`` stops early (after that many iterations in total, counting the ones a
    resumed run had already done) -- used to simulate an interrupted run in tests.
    """
    mcfg.validate(config)
    workdir = os.path.abspath(workdir or config.run.workdir)
    os.makedirs(workdir, exist_ok=True)
    with open(os.path.join(workdir, "config.json"), "w") as f:
        json.dump(ckpt.to_jsonable(config.to_dict()), f, indent=1)

    total = mcfg.num_iterations(config)
    k = config.run.iterations_per_call
    stop = total if max_iterations is None else min(total, max_iterations)
    trainer, env, curriculum, hparams, init, step = make_trainer(config)

    t0 = time.time()
    ts = init(_keys(config))
    manager = ckpt.make_manager(os.path.join(workdir, "checkpoints"),
                                keep=config.run.keep_checkpoints)
    done = 0
    if resume and ckpt.latest_step(manager) is not None:
        ts, meta = ckpt.restore(manager, like=ts)
        done = int(meta["step"])
    logger = _Logger(workdir, config.num_seeds, resume=resume and done > 0)
    history: List[Dict[str, Any]] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=stop, initial=done, unit="it", dynamic_ncols=True,
                   desc=f"{config.variant}/{config.scale}")
    steps_per_iter = config.ppo.num_envs * config.ppo.rollout_length * config.num_seeds
    last_t, last_done = time.time(), done
    try:
        while done < stop:
            ts, m = step(ts)
            done += k
            if done % config.run.log_every == 0 or done >= stop:
                sc = _scalars(m)
                now = time.time()
                sps = (done - last_done) * steps_per_iter / max(now - last_t, 1e-9)
                last_t, last_done = now, done
                env_steps = float(np.max(np.asarray(jax.device_get(ts.env_steps))))
                sc["env_steps_per_s"] = np.asarray(sps)
                logger.write(done, env_steps, now - t0, sc)
                history.append({"iteration": done, "env_steps": env_steps, **{
                    kk: np.asarray(v) for kk, v in sc.items()}})
                if bar is not None:
                    bar.set_postfix(_postfix(sc), refresh=False)
            if bar is not None:
                bar.update(k)
            if done % config.run.checkpoint_every == 0 or done >= stop:
                ckpt.save(manager, done, ts, {"config": config.to_dict(), "iteration": done},
                          force=True)
    finally:
        if bar is not None:
            bar.close()
        logger.close()
        ckpt.wait(manager)
        ckpt.close(manager)
    return {"state": ts, "history": history, "workdir": workdir, "iterations": done,
            "wall_s": time.time() - t0, "trainer": trainer, "env": env}


def _postfix(sc: Dict[str, np.ndarray]) -> Dict[str, str]:
    keys = [("episode_return", "ret"), ("r_lin", "lin"), ("r_ang", "ang"),
            ("env/forward_speed", "vx"), ("curriculum/vx_max", "vx_max"), ("env_steps_per_s", "sps")]
    out = {}
    for k, short in keys:
        if k in sc:
            out[short] = f"{float(np.mean(sc[k])):.3g}"
    return out
