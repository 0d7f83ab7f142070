"""Unit tests of arl_planner.rl.td3: networks, config, and one TD3 update checked against an
independent computation written out with plain torch ops."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from arl_planner.rl.networks import Actor, Critic
from arl_planner.rl.td3 import TD3, TD3Config, _relu_, _relu_grad, resolve_precision

STATE_DIM, ACTION_DIM, MAX_ACTION, BATCH = 4, 2, 1.5, 6


class FixedBatch:
    """A stand-in replay buffer whose sample() always returns the same mini-batch."""

    def __init__(self, seed: int = 0, batch: tuple[torch.Tensor, ...] | None = None) -> None:
        g = torch.Generator().manual_seed(seed)
        self.batch = batch or (
            torch.rand(BATCH, STATE_DIM, generator=g),
            (torch.rand(BATCH, ACTION_DIM, generator=g) * 2 - 1) * MAX_ACTION,
            torch.rand(BATCH, STATE_DIM, generator=g),
            torch.randn(BATCH, 1, generator=g),
            torch.tensor([[1.0], [1.0], [0.0], [1.0], [1.0], [0.0]]),
        )

    def sample(self, batch_size: int) -> tuple[torch.Tensor, ...]:
        assert batch_size == len(self.batch[0])
        return tuple(t.clone() for t in self.batch)


def small_agent(**overrides: object) -> TD3:
    torch.manual_seed(0)
    values = {"hidden": (8, 6), "lr": 1e-2, "tau": 0.1, "batch_size": BATCH, **overrides}
    return TD3(STATE_DIM, ACTION_DIM, MAX_ACTION, TD3Config(**values))


# ------------------------------------------------------- the independent reference computation


def actor_ref(params: list[torch.Tensor], state: torch.Tensor) -> torch.Tensor:
    """Actor forward from its nn.Linear (weight, bias) pairs: ReLU MLP, scaled tanh."""
    h = state
    pairs = list(zip(params[0::2], params[1::2], strict=True))
    for i, (w, b) in enumerate(pairs):
        h = h @ w.T + b
        if i < len(pairs) - 1:
            h = torch.relu(h)
    return MAX_ACTION * torch.tanh(h)


def q_ref(params: list[torch.Tensor], head: int, state: torch.Tensor,
          action: torch.Tensor) -> torch.Tensor:
    """One critic head from the fused critic's stacked (weight, bias) pairs."""
    h = torch.cat([state, action], dim=1)
    pairs = list(zip(params[0::2], params[1::2], strict=True))
    for i, (w, b) in enumerate(pairs):
        h = h @ w[head] + b[head]
        if i < len(pairs) - 1:
            h = torch.relu(h)
    return h


def critic_params(critic: Critic) -> list[torch.Tensor]:
    """Interleave the fused critic's parameters as (w0, b0, w1, b1, ...)."""
    out = []
    for w, b in zip(critic.weights, critic.biases, strict=True):
        out += [w.detach().clone(), b.detach().clone()]
    return out


def actor_params(actor: Actor) -> list[torch.Tensor]:
    return [p.detach().clone() for p in actor.parameters()]


def adam_step(params, grads, m, v, step, lr, beta1=0.9, beta2=0.999, eps=1e-8):
    """Textbook Adam (Kingma & Ba), torch's default betas and eps; returns new p, m, v."""
    new_p, new_m, new_v = [], [], []
    for p, g, mi, vi in zip(params, grads, m, v, strict=True):
        mi = beta1 * mi + (1 - beta1) * g
        vi = beta2 * vi + (1 - beta2) * g * g
        m_hat = mi / (1 - beta1**step)
        v_hat = vi / (1 - beta2**step)
        new_p.append(p - lr * m_hat / (v_hat.sqrt() + eps))
        new_m.append(mi)
        new_v.append(vi)
    return new_p, new_m, new_v


def critic_loss_ref(cp, atp, ctp, batch, noise, cfg):
    state, action, next_state, reward, not_done = batch
    clip = cfg.noise_clip * MAX_ACTION
    smoothed = (noise * cfg.policy_noise * MAX_ACTION).clamp(-clip, clip)
    next_action = (actor_ref(atp, next_state) + smoothed).clamp(-MAX_ACTION, MAX_ACTION)
    target_q = torch.minimum(q_ref(ctp, 0, next_state, next_action),
                             q_ref(ctp, 1, next_state, next_action))
    target_q = reward + not_done * cfg.discount * target_q
    q1, q2 = q_ref(cp, 0, state, action), q_ref(cp, 1, state, action)
    return ((q1 - target_q) ** 2).mean() + ((q2 - target_q) ** 2).mean()


def test_two_fp32_iterations_match_independent_computation() -> None:
    agent = small_agent(precision="fp32")
    cfg = agent.config
    batch = FixedBatch().batch
    cp, ap = critic_params(agent.critic), actor_params(agent.actor)
    ctp, atp = critic_params(agent.critic_target), actor_params(agent.actor_target)

    # train() draws one randn_like(action) per iteration from the global generator.
    torch.manual_seed(123)
    noise = [torch.randn(BATCH, ACTION_DIM), torch.randn(BATCH, ACTION_DIM)]
    torch.manual_seed(123)
    stats = agent.train(FixedBatch(), iterations=2)

    zeros = [torch.zeros_like(p) for p in cp]
    losses = []
    m, v = zeros, [z.clone() for z in zeros]
    for it in range(2):
        leaves = [p.clone().requires_grad_(True) for p in cp]
        loss = critic_loss_ref(leaves, atp, ctp, batch, noise[it], cfg)
        grads = torch.autograd.grad(loss, leaves)
        cp, m, v = adam_step(cp, grads, m, v, step=it + 1, lr=cfg.lr)
        losses.append(loss.item())

    # The delayed actor step happens on the 2nd iteration only, against the updated critic.
    state = batch[0]
    leaves = [p.clone().requires_grad_(True) for p in ap]
    actor_loss = -q_ref(cp, 0, state, actor_ref(leaves, state)).mean()
    grads = torch.autograd.grad(actor_loss, leaves)
    ap, _, _ = adam_step(ap, grads, [torch.zeros_like(p) for p in ap],
                         [torch.zeros_like(p) for p in ap], step=1, lr=cfg.lr)
    ctp = [(1 - cfg.tau) * t + cfg.tau * p for t, p in zip(ctp, cp, strict=True)]
    atp = [(1 - cfg.tau) * t + cfg.tau * p for t, p in zip(atp, ap, strict=True)]

    close = {"rtol": 1e-5, "atol": 1e-6}
    for got, want in zip(critic_params(agent.critic), cp, strict=True):
        torch.testing.assert_close(got, want, **close)
    for got, want in zip(actor_params(agent.actor), ap, strict=True):
        torch.testing.assert_close(got, want, **close)
    for got, want in zip(critic_params(agent.critic_target), ctp, strict=True):
        torch.testing.assert_close(got, want, **close)
    for got, want in zip(actor_params(agent.actor_target), atp, strict=True):
        torch.testing.assert_close(got, want, **close)
    assert stats["updates"] == 2 and stats["actor_updates"] == 1
    assert stats["critic_loss"] == pytest.approx(np.mean(losses), rel=1e-5)
    assert stats["actor_loss"] == pytest.approx(actor_loss.item(), rel=1e-5)
    assert agent.total_it == 2


def test_first_iteration_leaves_actor_and_targets_alone() -> None:
    agent = small_agent()
    before = copy.deepcopy([agent.actor, agent.actor_target, agent.critic_target])
    stats = agent.train(FixedBatch(), iterations=1)
    assert stats["actor_updates"] == 0 and "actor_loss" not in stats
    for old, new in zip(before, [agent.actor, agent.actor_target, agent.critic_target],
                        strict=True):
        for p, q in zip(old.parameters(), new.parameters(), strict=True):
            assert torch.equal(p, q)
    # The delay counts over the agent's lifetime, so the next single update steps the actor.
    assert agent.train(FixedBatch(), iterations=1)["actor_updates"] == 1


def test_zero_iterations_do_nothing() -> None:
    agent = small_agent()
    assert agent.train(FixedBatch(), iterations=0) == {"updates": 0, "actor_updates": 0}
    with pytest.raises(ValueError, match="iterations must be >= 0, got -1"):
        agent.train(FixedBatch(), iterations=-1)


def test_train_refuses_badly_shaped_batches() -> None:
    sampler = FixedBatch()
    sampler.batch = (*sampler.batch[:3], sampler.batch[3].squeeze(1), sampler.batch[4])
    with pytest.raises(ValueError, match=r"sampled reward is torch.float32 \(6,\), expected "
                                         r"torch.float32 \(6, 1\)"):
        small_agent().train(sampler, iterations=1)


def test_train_arguments_override_config() -> None:
    agent = small_agent()
    stats = agent.train(FixedBatch(), iterations=3, policy_freq=1, tau=1.0)
    assert stats["actor_updates"] == 3
    # tau=1 copies the online networks into the targets.
    for p, q in zip(agent.actor.parameters(), agent.actor_target.parameters(), strict=True):
        assert torch.equal(p, q)


def test_bf16_update_matches_the_fp32_update_within_bf16_rounding() -> None:
    # One critic and one actor step on a fixed batch, from the same weights and noise: the
    # gradients the two precisions hand Adam differ by bf16 rounding only.
    g = torch.Generator().manual_seed(0)
    batch = (torch.rand(64, STATE_DIM, generator=g), torch.rand(64, ACTION_DIM, generator=g),
             torch.rand(64, STATE_DIM, generator=g), torch.randn(64, 1, generator=g),
             torch.ones(64, 1))
    runs = {}
    for precision in ("fp32", "bf16"):
        agent = small_agent(precision=precision, hidden=(64, 48), batch_size=64, policy_freq=1)
        torch.manual_seed(1)
        stats = agent.train(FixedBatch(batch=batch), iterations=1)
        grads = {name: p.grad.clone() for module in (agent.actor, agent.critic)
                 for name, p in module.named_parameters()}
        runs[precision] = stats, grads, agent
    (stats32, grads32, _), (stats16, grads16, agent16) = runs["fp32"], runs["bf16"]
    assert stats16["critic_loss"] == pytest.approx(stats32["critic_loss"], rel=1e-2)
    assert stats16["actor_loss"] == pytest.approx(stats32["actor_loss"], rel=3e-2)
    for name, want in grads32.items():
        error = (grads16[name] - want).norm() / want.norm()
        # 8 mantissa bits, and sums over the batch that partly cancel: a few % at most.
        assert error < 0.1, f"{name}: bf16 gradient off by {error:.3f} of its norm"
    # Weights, gradients and Adam state stay float32.
    state = agent16.critic_optimizer.state[agent16.critic.weights[0]]
    assert all(t.dtype == torch.float32 for t in (*grads16.values(), state["exp_avg"],
                                                   state["exp_avg_sq"]))
    assert all(p.dtype == torch.float32 for p in agent16.actor_target.parameters())
    assert agent16.select_action(np.zeros(STATE_DIM)).dtype == np.float32


@pytest.mark.parametrize("precision", ["bf16", "fp32"])
def test_actor_and_targets_update_every_policy_freq_steps(precision: str) -> None:
    agent = small_agent(precision=precision, policy_freq=3, tau=0.1)
    networks = (agent.actor, agent.critic, agent.actor_target, agent.critic_target)
    for it in range(1, 7):
        actor, critic, actor_target, critic_target = (
            [p.detach().clone() for p in m.parameters()] for m in networks)
        stats = agent.train(FixedBatch(), iterations=1)
        assert stats["actor_updates"] == (it % 3 == 0)
        assert not any(torch.equal(p, q)
                       for p, q in zip(critic, agent.critic.parameters(), strict=True))
        moved = [not torch.equal(p, q)
                 for p, q in zip(actor, agent.actor.parameters(), strict=True)]
        assert all(moved) if it % 3 == 0 else not any(moved)
        for before, target, online in ((actor_target, agent.actor_target, agent.actor),
                                       (critic_target, agent.critic_target, agent.critic)):
            for old, new, source in zip(before, target.parameters(), online.parameters(),
                                        strict=True):
                want = torch.lerp(old, source.detach(), 0.1) if it % 3 == 0 else old
                torch.testing.assert_close(new, want, rtol=0, atol=0)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float32])
def test_relu_on_the_bit_pattern_is_exact(dtype: torch.dtype) -> None:
    x = torch.tensor([-3.0, -1e-30, -0.0, 0.0, 1e-30, 2.5, -1e38, 1e38]).to(dtype)
    grad = torch.arange(1.0, 9.0).to(dtype)
    out = _relu_(x.clone())
    assert torch.equal(out, torch.relu(x)) and not out.signbit().any()  # -0.0 becomes +0.0
    assert torch.equal(_relu_grad(grad, torch.relu(x)), torch.where(x > 0, grad, 0))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("precision", ["bf16", "fp32"])
def test_trains_on_cuda(precision: str) -> None:
    agent = small_agent(precision=precision, device="cuda")
    stats = agent.train(FixedBatch(), iterations=4)
    assert np.isfinite(stats["critic_loss"]) and np.isfinite(stats["actor_loss"])
    assert agent.select_action(np.zeros(STATE_DIM)).shape == (ACTION_DIM,)


def test_select_action_single_and_batch() -> None:
    agent = small_agent()
    states = np.random.default_rng(0).random((5, STATE_DIM))
    threads = torch.get_num_threads()
    single = agent.select_action(states[0])  # on one thread, then back to the caller's count
    assert torch.get_num_threads() == threads
    batch = agent.select_action(states)
    assert single.shape == (ACTION_DIM,) and single.dtype == np.float32
    assert batch.shape == (5, ACTION_DIM)
    np.testing.assert_allclose(batch[0], single, rtol=1e-6)
    with torch.no_grad():
        want = agent.actor(torch.as_tensor(states, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(batch, want, rtol=1e-6)
    assert np.all(np.abs(batch) <= MAX_ACTION)
    with pytest.raises(ValueError, match=r"state must have shape \(4,\) or \(n, 4\), got \(3,\)"):
        agent.select_action(np.zeros(3))
    with pytest.raises(ValueError, match="state holds non-finite values"):
        agent.select_action(np.array([0.0, np.nan, 0.0, 0.0]))


def test_actor_bounds_and_critic_heads() -> None:
    torch.manual_seed(0)
    actor = Actor(STATE_DIM, ACTION_DIM, MAX_ACTION, (16, 16))
    out = actor(torch.randn(100, STATE_DIM) * 100)
    assert out.shape == (100, ACTION_DIM) and out.abs().max() <= MAX_ACTION
    critic = Critic(STATE_DIM, ACTION_DIM, (16, 16))
    s, a = torch.randn(7, STATE_DIM), torch.randn(7, ACTION_DIM)
    q = critic(s, a)
    assert q.shape == (2, 7, 1)
    torch.testing.assert_close(critic.q1(s, a), q[0])
    assert not torch.allclose(q[0], q[1])  # independently initialised twin heads


def test_forward_follows_copied_and_loaded_parameters() -> None:
    # Both networks cache their parameters in tuples; copies and loads must stay consistent.
    torch.manual_seed(0)
    s, a = torch.randn(3, STATE_DIM), torch.randn(3, ACTION_DIM)
    critic = Critic(STATE_DIM, ACTION_DIM, (8,))
    clone = copy.deepcopy(critic).to("cpu")
    with torch.no_grad():
        for p in clone.parameters():
            p.zero_()
    assert torch.count_nonzero(clone(s, a)) == 0 and torch.count_nonzero(clone.q1(s, a)) == 0
    assert torch.count_nonzero(critic(s, a)) > 0
    actor = Actor(STATE_DIM, ACTION_DIM, MAX_ACTION, (8,))
    actor.load_state_dict({k: torch.zeros_like(v) for k, v in actor.state_dict().items()})
    assert not np.any(actor.act(np.ones(STATE_DIM)))


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"hidden": ()}, r"TD3Config.hidden: got \(\), expected a non-empty list"),
        ({"hidden": [64, 0]}, r"TD3Config.hidden\[1\]: got 0, expected >= 1"),
        ({"tau": 0.0}, r"TD3Config.tau: got 0.0, expected > 0"),
        ({"discount": 1.5}, r"TD3Config.discount: got 1.5, expected <= 1"),
        ({"policy_freq": 0}, "TD3Config.policy_freq: got 0, expected >= 1"),
        ({"batch_size": True}, "TD3Config.batch_size: got True, expected an integer"),
        ({"lr": float("nan")}, "TD3Config.lr: got nan, expected a finite number"),
        ({"lr": "1e-3"}, "TD3Config.lr: got '1e-3', expected a number"),
        ({"precision": "fp16"}, r"TD3Config.precision: got 'fp16', expected one of "
                                r"\['auto', 'bf16', 'fp32'\]"),
        ({"precision": ["bf16"]}, r"TD3Config.precision: got \['bf16'\], expected one of "
                                  r"\['auto', 'bf16', 'fp32'\]"),
    ],
)
def test_config_validation(overrides: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        TD3Config(**overrides)


def test_auto_precision_is_bf16_only_where_it_is_native(monkeypatch) -> None:
    cpu = torch.device("cpu")
    assert [resolve_precision(p, cpu) for p in ("bf16", "fp32")] == ["bf16", "fp32"]
    for amx, avx512_bf16, want in ((False, False, "fp32"), (True, False, "bf16"),
                                   (False, True, "bf16")):
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda amx=amx: amx)
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported",
                            lambda v=avx512_bf16: v)
        assert resolve_precision("auto", cpu) == want
        assert small_agent().precision == want  # what the agent runs
    assert small_agent(precision="bf16").precision == "bf16"  # asked for, emulated or not


def test_config_defaults_and_from_dict() -> None:
    cfg = TD3Config()
    assert (cfg.hidden, cfg.lr, cfg.discount, cfg.tau) == ((400, 300), 1e-3, 0.99, 0.005)
    assert (cfg.policy_noise, cfg.noise_clip, cfg.policy_freq) == (0.5, 0.2, 2)
    assert (cfg.batch_size, cfg.expl_noise, cfg.precision) == (500, 0.1, "auto")
    assert TD3Config.from_dict({"hidden": [64, 64]}).hidden == (64, 64)
    with pytest.raises(ValueError, match=r"TD3Config: unknown field\(s\) \['hiden'\]"):
        TD3Config.from_dict({"hiden": [64]})


def test_config_reads_the_older_bf16_autocast_key() -> None:
    # Checkpoints written before `precision` existed store bf16_autocast instead.
    assert TD3Config.from_dict({"bf16_autocast": False}).precision == "fp32"
    assert TD3Config.from_dict({"bf16_autocast": True}).precision == "bf16"
    for bad in ({"bf16_autocast": 1}, {"bf16_autocast": False, "precision": "bf16"}):
        with pytest.raises(ValueError, match=r"bf16_autocast .* must be a bool given without"):
            TD3Config.from_dict(bad)
