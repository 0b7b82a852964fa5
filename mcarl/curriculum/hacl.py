"""History-Aware Curriculum Learning (HACL), paper section "History-Aware Curriculum Learning".

Paper (eqs. one-hot, predictions, hidden state, weight update; Table "HACL Parameters")
------------------------------------------------------------------------------------
* input ``x_t = one-hot(BinID_t)`` in R^4000, concatenated with the observed rewards
  ``r_t(b_t) = (r_lin, r_ang)``;
* ``H_t = LSTM(H_{t-1}, [x_t, r_t(b_t)])``: one layer, hidden 128;
* ``mu_hat(b) = f_RNN(H_{t-1}, x_t) = (r_lin_hat(b), r_ang_hat(b))``: 8000 outputs = two predicted
  rewards for each of the 4000 bins; MSE loss, Adam, lr 1e-3, "batch size variable (e.g. 10,000)";
* ``w_{t+1}(b) = w_t(b) + 0.2 * (r_lin_hat(b) + r_ang_hat(b)) / 2`` (the table's form; the text's
  equation omits the /2).

Our reading (the paper does not say how events become a sequence)
-----------------------------------------------------------------
* **One LSTM time step per training iteration** (one ``update`` call); ``H`` is carried across
  updates. The episode-end events of an iteration happen at the same time, so they are a *set*:
  each event ``i`` advances the LSTM from the shared ``H_{t-1}`` with its own input
  ``[one-hot(b_i), r_lin_i, r_ang_i]``, and ``H_t`` is the mean of the per-event new states
  ``(c, h)`` (permutation invariant). To make the cost independent of the event count, events of
  one bin in one iteration are first summarised by their count ``n_b`` and mean reward ``r_b``:
  ``H_t = sum_b n_b LSTM(H_{t-1}, [one-hot(b), r_b]) / sum_b n_b`` (exact when a bin's events
  share a reward; otherwise it replaces the mean of the cell over a bin's rewards by the cell at
  their mean). An iteration without events leaves ``H`` unchanged.
* **Cost cap on the LSTM input.** Only the ``input_bins`` (256) most-visited bins of an iteration
  enter that pooled step (``lax.top_k`` on the counts; exact whenever at most 256 bins were
  visited, which covers every iteration with <= 256 episode ends). Running the cell on all 4000
  bins is ~20x dearer on CPU (~0.35 s per update) for a change in a 128-d context vector only;
  the loss below always uses every event. ``input_bins = 4000`` gives the exact form.
* **Predict, then observe.** The prediction for iteration t's bins is made from the history
  before it: ``mu_hat_t = head(h_{t-1})`` in R^{4000 x 2} (the 8000 outputs; the bin's one-hot
  selects its two outputs). The loss is the MSE between the prediction for each observed bin and
  its observed rewards, averaged over events and the two outputs. From the bin summaries it is
  ``(sum_b n_b |mu_hat(b) - r_b|^2 + SSE) / (2 sum_b n_b)`` with SSE the within-bin sum of squared
  deviations (kept per iteration, a constant for the gradient): exactly the per-event MSE, for any
  number of events per update (the paper's variable batch).
* **Truncated BPTT over a replay of recent iterations.** The carry keeps the bin-averaged
  observations of the last ``replay_len`` (K) iterations and the hidden state from before them
  (the "anchor"). Each update unrolls the LSTM from the anchor through the replay with the current
  parameters, predicting each replayed iteration and the new one from the state before it
  (K + 1 terms), takes ``train_steps`` Adam steps on that loss (gradients reach the LSTM through
  K cell steps), then advances the anchor by one iteration and pushes the new observations.
  ``h_t`` (the state after the new observations) gives the predictions used for the weights.
* **The one-hot product is a row gather.** ``W_x @ [one-hot(b), r] = W_x[:, b] + W_r @ r``, so
  the input kernel's 4000 one-hot columns are stored as a ``[4000, 4 * hidden]`` table ``bin_embed``
  and the gate input of bin b is row b (+ the two reward columns). This is the same function as
  ``flax.linen.LSTMCell`` applied to the 4002-vector (tests/test_curriculum.py checks it against
  LSTMCell with the same weights) at a fraction of its cost. Gate order and maths follow
  LSTMCell: ``i, f, g, o``; ``c' = f c + i g``; ``h' = o tanh(c')``.
* **Initialisation.** Input columns (bins and rewards) ~ U(+-1/sqrt(hidden)) as in PyTorch's
  ``nn.LSTM`` (a fan-in scaling over 4002 inputs would shrink a one-hot input's effect by
  sqrt(4002)); recurrent kernels orthogonal per gate and bias 0 (flax LSTMCell defaults). The head
  kernel starts at 0 and its bias at ``pred_init`` (0.5): a never-observed bin is predicted at this
  neutral prior until it is observed (rows of the head for unobserved bins receive no gradient).

Weights and frontier (the paper gives the additive rule only; the rest is ours)
-------------------------------------------------------------------------------
With ``s(b) = (r_lin_hat(b) + r_ang_hat(b)) / 2`` (predictions clipped to [0, 1], the reward range):

1. the *raw* score ``W(b) <- W(b) + alpha * s(b)`` on open bins (alpha 0.2), kept in the carry
   (``HACLModel.score``) and never renormalised: after k updates ``W(b) = W_0(b) + alpha *
   sum_{t<=k} s_t(b)``, the history of every prediction, which is what makes the curriculum
   history-aware (``W_0`` = 1 on the initially open bins);
2. frontier: an open bin with ``visits >= min_visits``, ``r_lin_hat >= lin_threshold`` (0.8) and
   ``r_ang_hat >= ang_threshold`` (0.7) -- and, with ``frontier_observed`` (default on), whose
   last observed bin-mean rewards pass the same thresholds -- opens the closed bins within
   ``radius`` cells of it along every axis (3x3x3 neighbourhood); a newly opened bin starts with
   the mean raw score of the bins open before (an equal share, like walk-these-ways' +0.2 to
   neighbours). Opening is irreversible, so any transient over-prediction would ratchet the
   frontier outwards; requiring the prediction and the latest observation to agree cuts that
   (with ~100 events per update, Adam's momentum on rarely observed bins' head rows makes their
   predictions overshoot: on the synthetic landscape, after 400 updates of ~100 events, the vx
   range ends at [-4.2, 4.8] with the prediction alone and [-3.6, 4.2] with both; with 4096
   events per update it ends at [-2.4, 3.6], the cells next to those whose true rewards pass);
3. the sampling weights are the raw scores normalised over the open bins only:
   ``p(b) = W(b) / sum_open W`` (``state.weights``), optionally mixed with the uniform
   distribution over the open bins, ``p = (1 - m) W / sum_open W + m / n_open`` with
   ``uniform_mix`` m (default 0, the paper's rule). The raw scores favour the bins that have
   been tracked well longest, the slow ones: at the end of a quickstart run (vx open on
   [0, 1.5] throughout; runs/mix05, its score shares recovered from the mixed weights of its
   last checkpoint) the [0, 0.3] m/s vx cells held 0.28-0.30 of the score mass and the
   [1.2, 1.5] m/s ones 0.09-0.10, against 0.2 each for uniform, so the fastest commands the
   evaluation uses were practised least. m = 1 samples uniformly over what the frontier
   opened, as walk-these-ways' grid curriculum does once its weights saturate at 1; the
   scores and the frontier are the same for every m.

An earlier version added ``alpha * s`` to the already normalised weights and normalised again:
with ~160 open bins that is ``w' = lambda w + (1 - lambda) s / sum(s)`` with lambda ~ 0.06, so
the weights followed the latest prediction only. With the raw sums a bin that has been tracked
well for many iterations keeps its share while a newly opened one earns its own. Because the
episode rewards are fall-aware (envs/joystick.py: normalised by the full episode length), a
command whose episodes fall scores low in both the prediction and the frontier test.

Note: every bin's prediction reads the same context ``h``, so when the sampling distribution moves
(new bins open), ``h`` moves and the predictions of bins not re-observed since drift until they are
sampled again (visible as a transient dip of the old bins' weights after an opening in
``launch/plot_curriculum.py``).
"""
from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from mcarl.curriculum import base
from mcarl.curriculum.config import Resolved


def _uniform(scale: float):
    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -scale, scale)
    return init


def _orthogonal_per_gate(key, shape, dtype=jnp.float32):
    hidden = shape[0]
    keys = jax.random.split(key, 4)
    ortho = nn.initializers.orthogonal()
    return jnp.concatenate([ortho(k, (hidden, hidden), dtype) for k in keys], axis=1)


class BinLSTM(nn.Module):
    """One LSTM layer over ``[one-hot(bin), r_lin, r_ang]`` plus the per-bin reward head.

    Parameters (gate blocks ordered i, f, g, o along the last axis):
      bin_embed [B, 4H]   the one-hot input columns (row b = W_x @ one-hot(b));
      reward_kernel [2, 4H], recurrent_kernel [H, 4H], bias [4H];
      head_kernel [H, 2B], head_bias [2B]: h -> (r_lin_hat, r_ang_hat) for every bin.
    """

    n_bins: int
    hidden: int
    pred_init: float
    input_bins: int

    def setup(self):
        g = 4 * self.hidden
        scale = 1.0 / math.sqrt(self.hidden)
        self.bin_embed = self.param("bin_embed", _uniform(scale), (self.n_bins, g))
        self.reward_kernel = self.param("reward_kernel", _uniform(scale), (2, g))
        self.recurrent_kernel = self.param("recurrent_kernel", _orthogonal_per_gate,
                                           (self.hidden, g))
        self.bias = self.param("bias", nn.initializers.zeros_init(), (g,))
        self.head_kernel = self.param("head_kernel", nn.initializers.zeros_init(),
                                      (self.hidden, 2 * self.n_bins))
        self.head_bias = self.param("head_bias", nn.initializers.constant(self.pred_init),
                                    (2 * self.n_bins,))

    def cell(self, c, h, bins, rewards):
        """LSTMCell step from (c, h) [H] for inputs [one-hot(bins), rewards] -> (c', h') [n, H]."""
        gates = self.bin_embed[bins] + rewards @ self.reward_kernel + (
            h @ self.recurrent_kernel + self.bias)
        i, f, g, o = jnp.split(gates, 4, axis=-1)
        c_new = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
        h_new = jax.nn.sigmoid(o) * jnp.tanh(c_new)
        return c_new, h_new

    def observe(self, c, h, count, mean_r):
        """Set-pooled step: count-weighted mean over bins of the per-bin new states (over the
        ``input_bins`` most-visited bins of the iteration when fewer than all bins are kept)."""
        if self.input_bins >= self.n_bins:
            bins, n = jnp.arange(self.n_bins), count
        else:
            n, bins = jax.lax.top_k(count, self.input_bins)
        c_b, h_b = self.cell(c, h, bins, mean_r[bins])
        total = jnp.sum(n)
        wts = n / jnp.maximum(total, 1.0)
        c_new, h_new = wts @ c_b, wts @ h_b
        seen = total > 0
        return jnp.where(seen, c_new, c), jnp.where(seen, h_new, h)

    def predict(self, h):
        """[B, 2] predicted (r_lin, r_ang) for every bin from the hidden output h [H]."""
        return (h @ self.head_kernel + self.head_bias).reshape(self.n_bins, 2)

    def __call__(self, c, h, count, mean_r):
        c, h = self.observe(c, h, count, mean_r)
        return c, h, self.predict(h)


@struct.dataclass
class HACLModel:
    """HACL's part of the carry."""

    params: dict
    opt_state: optax.OptState
    anchor_c: jax.Array      # [H] LSTM state before the oldest replayed iteration
    anchor_h: jax.Array
    c: jax.Array             # [H] LSTM state after the newest iteration (H_t)
    h: jax.Array
    replay_count: jax.Array  # [K, B] events per bin of the last K iterations (oldest first)
    replay_r: jax.Array      # [K, B, 2] their mean (r_lin, r_ang)
    replay_sse: jax.Array    # [K] their within-bin sum of squared deviations (loss constant)
    pred: jax.Array          # [B, 2] predictions from h, clipped to [0, 1]
    score: jax.Array         # [B] raw additive scores W (0 on closed bins); weights = W / sum W
    loss: jax.Array          # last training loss (before the step), for logging


def make_hacl(cfg: Resolved) -> base.Curriculum:
    """The HACL curriculum for a resolved config (see the module docstring for the maths)."""
    grid = base.BinGrid.from_config(cfg)
    n_b, hidden, k_len = grid.size, cfg.p("hidden"), cfg.p("replay_len")
    alpha, radius = cfg.p("alpha"), cfg.p("radius")
    lin_thr, ang_thr = cfg.p("lin_threshold"), cfg.p("ang_threshold")
    min_visits = cfg.p("min_visits")
    train_steps = cfg.p("train_steps")
    frontier_observed = bool(cfg.p("frontier_observed"))
    mix = cfg.p("uniform_mix")
    net = BinLSTM(n_bins=n_b, hidden=hidden, pred_init=cfg.p("pred_init"),
                  input_bins=cfg.p("input_bins"))
    opt = optax.adam(cfg.p("lr"))
    init_open = grid.box_mask(cfg.init_low, cfg.init_high)
    if not init_open.any():
        raise ValueError("curriculum config fields '*_init' contain no bin centre; widen the box")

    def observe(params, c, h, count, mean_r):
        return net.apply({"params": params}, c, h, count, mean_r, method=BinLSTM.observe)

    def predict(params, h):
        return net.apply({"params": params}, h, method=BinLSTM.predict)

    def unroll(params, c, h, counts, rs):
        def body(carry, x):
            return observe(params, *carry, *x), None
        (c, h), _ = jax.lax.scan(body, (c, h), (counts, rs))
        return c, h

    def window_loss(params, model: HACLModel, count, mean_r, sse):
        """Per-event MSE of predict-then-observe over the replay window plus the new iteration
        (the within-bin terms ``sse`` do not depend on the parameters; they make the value the
        exact per-event MSE)."""
        def sq_err(h, n, r):
            d = predict(params, h) - r
            return jnp.sum(n[:, None] * d * d)

        def body(carry, x):
            c, h = carry
            n, r = x
            err = sq_err(h, n, r)
            return observe(params, c, h, n, r), err

        (_, h_last), errs = jax.lax.scan(
            body, (model.anchor_c, model.anchor_h), (model.replay_count, model.replay_r))
        total = jnp.sum(errs) + sq_err(h_last, count, mean_r) + jnp.sum(model.replay_sse) + sse
        n_events = jnp.sum(model.replay_count) + jnp.sum(count)
        return total / (2.0 * jnp.maximum(n_events, 1.0))

    def init(key) -> base.CurriculumState:
        zeros_h = jnp.zeros((hidden,), jnp.float32)
        params = net.init(key, zeros_h, zeros_h, jnp.zeros((n_b,), jnp.float32),
                          jnp.zeros((n_b, 2), jnp.float32))["params"]
        model = HACLModel(
            params=params, opt_state=opt.init(params), anchor_c=zeros_h, anchor_h=zeros_h,
            c=zeros_h, h=zeros_h, replay_count=jnp.zeros((k_len, n_b), jnp.float32),
            replay_r=jnp.zeros((k_len, n_b, 2), jnp.float32),
            replay_sse=jnp.zeros((k_len,), jnp.float32),
            pred=jnp.clip(predict(params, zeros_h), 0.0, 1.0),
            score=jnp.asarray(init_open, jnp.float32),
            loss=jnp.zeros((), jnp.float32))
        w = init_open / init_open.sum()
        low, high = base.open_box(grid, jnp.asarray(init_open))
        return base.empty_state(grid, w, init_open, low, high, model)

    def sample(state: base.CurriculumState, key, n: int):
        return base.sample_in_bins(grid, state.weights, key, n)

    def update(state: base.CurriculumState, bin_ids, r_lin, r_ang, mask) -> base.CurriculumState:
        model: HACLModel = state.model
        count, m_lin, m_ang = base.bin_stats(grid, bin_ids, r_lin, r_ang, mask)
        mean_r = jnp.stack([m_lin, m_ang], axis=-1)
        ids = jnp.clip(bin_ids.astype(jnp.int32), 0, n_b - 1)
        dev = jnp.stack([r_lin, r_ang], axis=-1) - mean_r[ids]
        sse = jnp.sum(mask.astype(jnp.float32)[:, None] * dev * dev)

        # 1. learn: train_steps Adam steps on the replay-window MSE.
        def train(carry, _):
            params, opt_state = carry
            loss, grads = jax.value_and_grad(window_loss)(params, model, count, mean_r, sse)
            updates, opt_state = opt.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        (params, opt_state), losses = jax.lax.scan(
            train, (model.params, model.opt_state), None, length=train_steps)

        # 2. advance the history: anchor moves past the oldest iteration, the new one is pushed.
        anchor_c, anchor_h = observe(params, model.anchor_c, model.anchor_h,
                                     model.replay_count[0], model.replay_r[0])
        replay_count = jnp.concatenate([model.replay_count[1:], count[None]], axis=0)
        replay_r = jnp.concatenate([model.replay_r[1:], mean_r[None]], axis=0)
        replay_sse = jnp.concatenate([model.replay_sse[1:], sse[None]], axis=0)
        c, h = unroll(params, anchor_c, anchor_h, replay_count, replay_r)
        pred = jnp.clip(predict(params, h), 0.0, 1.0)

        new = base.record_observations(state, count, m_lin, m_ang)

        # 3. raw scores, frontier, sampling weights.
        score = 0.5 * (pred[:, 0] + pred[:, 1])
        open_ = state.open
        raw = jnp.where(open_, model.score + alpha * score, 0.0)
        mastered = (open_ & (new.visits >= min_visits)
                    & (pred[:, 0] >= lin_thr) & (pred[:, 1] >= ang_thr))
        if frontier_observed:
            mastered &= (new.obs_lin >= lin_thr) & (new.obs_ang >= ang_thr)
        new_open = open_ | base.dilate(grid, mastered, radius)
        share = jnp.sum(raw) / jnp.maximum(jnp.sum(open_), 1)
        raw = jnp.where(new_open & ~open_, share, raw)
        raw = jnp.where(new_open, jnp.maximum(raw, 0.0), 0.0)
        w = base.normalised(raw)
        if mix > 0.0:
            w = (1.0 - mix) * w + mix * base.normalised(new_open.astype(jnp.float32))
        low, high = base.open_box(grid, new_open)

        model = model.replace(
            params=params, opt_state=opt_state, anchor_c=anchor_c, anchor_h=anchor_h, c=c, h=h,
            replay_count=replay_count, replay_r=replay_r, replay_sse=replay_sse, pred=pred,
            score=raw, loss=losses[0])
        return new.replace(weights=w, open=new_open, low=low, high=high, model=model)

    return base.Curriculum(
        kind="hacl", config=cfg, grid=grid, init=init, sample=sample, update=update,
        weights=lambda s: s.weights, command_range=base.command_range)


def predictions(state: base.CurriculumState) -> jax.Array:
    """[B, 2] HACL's current predicted (r_lin, r_ang) per bin (clipped to [0, 1])."""
    return state.model.pred


def as_lstm_cell_params(params: dict) -> dict:
    """Map BinLSTM's LSTM parameters onto ``flax.linen.LSTMCell``'s for the 4002-input
    ``[one-hot(bin), r_lin, r_ang]`` (used to check the gather form against LSTMCell)."""
    kx = jnp.concatenate([params["bin_embed"], params["reward_kernel"]], axis=0)
    kh, b = params["recurrent_kernel"], params["bias"]
    out = {}
    for j, gate in enumerate("ifgo"):
        sl = slice(j * kh.shape[0], (j + 1) * kh.shape[0])
        out[f"i{gate}"] = {"kernel": kx[:, sl]}
        out[f"h{gate}"] = {"kernel": kh[:, sl], "bias": b[sl]}
    return out


__all__ = ["BinLSTM", "HACLModel", "make_hacl", "predictions", "as_lstm_cell_params"]
