import torch

from magicgnn.rl import losses as L


def test_discounted_returns_stop_at_episode_end_and_bootstrap():
    # one env, one agent, 4 steps; the episode ends after step 1
    r = torch.tensor([1.0, 2.0, 3.0, 4.0]).view(4, 1, 1)
    d = torch.tensor([False, True, False, False]).view(4, 1)
    R = L.discounted_returns(r, d, next_value=torch.tensor([[10.0]]), gamma=0.5)
    # step 3: 4 + 0.5*10 = 9; step 2: 3 + 0.5*9 = 7.5; step 1 (done): 2; step 0: 1 + 0.5*2 = 2
    assert torch.allclose(R.view(-1), torch.tensor([2.0, 2.0, 7.5, 9.0]))


def test_gamma_one_returns_are_reward_to_go_per_agent():
    torch.manual_seed(0)
    r = torch.randn(6, 2, 3)
    d = torch.zeros(6, 2, dtype=torch.bool)
    R = L.discounted_returns(r, d, torch.zeros(2, 3), 1.0)
    assert torch.allclose(R, r.flip(0).cumsum(0).flip(0), atol=1e-6)


def test_gae_lambda_one_equals_monte_carlo_minus_value():
    torch.manual_seed(1)
    T, B, N = 7, 3, 2
    r, v = torch.randn(T, B, N), torch.randn(T, B, N)
    d = torch.rand(T, B) < 0.3
    alive = torch.ones(T, B, N, dtype=torch.bool)
    nv = torch.randn(B, N)
    A = L.gae_advantages(r, v, d, alive, nv, torch.ones(B, N, dtype=torch.bool), 0.9, 1.0)
    R = L.discounted_returns(r, d, nv, 0.9)
    assert torch.allclose(A, R - v, atol=1e-5)


def test_gae_chain_stops_where_the_agent_slot_is_empty_next_step():
    r = torch.tensor([1.0, 5.0]).view(2, 1, 1)
    v = torch.zeros(2, 1, 1)
    alive = torch.tensor([True, False]).view(2, 1, 1)
    A = L.gae_advantages(r, v, torch.zeros(2, 1, dtype=torch.bool), alive, torch.zeros(1, 1),
                         torch.zeros(1, 1, dtype=torch.bool), 1.0, 1.0)
    assert A[0].item() == 1.0  # the next car's reward in that slot does not leak back


def test_team_mean_and_masked_normalize_ignore_dead_agents():
    x = torch.tensor([[[1.0, 3.0, 100.0]]])
    m = torch.tensor([[[True, True, False]]])
    assert torch.allclose(L.team_mean(x, m), torch.full((1, 1, 3), 2.0))
    z = L.masked_normalize(x, m)
    assert torch.allclose(z[m], torch.tensor([-1.0, 1.0]), atol=1e-4)


def test_paper_loss_is_the_masked_sum_divided_by_env_steps():
    torch.manual_seed(2)
    T, B, N = 3, 2, 2
    lp = torch.randn(T, B, N, requires_grad=True)
    v = torch.randn(T, B, N, requires_grad=True)
    ent = torch.rand(T, B, N)
    R = torch.randn(T, B, N)
    mask = torch.rand(T, B, N) > 0.3
    A = R - v.detach()
    terms = L.policy_gradient_loss(lp, v, ent, A, R, mask, normalizer=T * B, value_coef=0.015,
                                   entropy_coef=0.0)
    m = mask.float()
    expected = ((-A * lp + 0.015 * (v - R) ** 2) * m).sum() / (T * B)
    assert torch.allclose(terms.loss, expected)
    terms.loss.backward()
    assert torch.allclose(lp.grad, -A * m / (T * B))  # dead agents get no gradient
    assert torch.allclose(terms.value_loss, (((v - R) ** 2) * m).sum().detach() / m.sum())


def test_ppo_surrogate_at_ratio_one_has_the_policy_gradient_and_clips_beyond():
    torch.manual_seed(3)
    shape = (4, 2, 3)
    A, R = torch.randn(shape), torch.randn(shape)
    mask = torch.ones(shape, dtype=torch.bool)
    old = torch.randn(shape)
    lp = old.clone().requires_grad_(True)
    v = torch.zeros(shape, requires_grad=True)
    t = L.policy_gradient_loss(lp, v, torch.zeros(shape), A, R, mask, 1.0, 0.0, 0.0, old_log_prob=old)
    t.loss.backward()
    assert torch.allclose(lp.grad, -A, atol=1e-6)
    assert t.approx_kl.abs() < 1e-7 and t.clip_fraction == 0
    lp2 = (old + 1.0).requires_grad_(True)  # ratio e > 1 + clip: positive advantages are clipped
    t2 = L.policy_gradient_loss(lp2, v, torch.zeros(shape), A.abs(), R, mask, 1.0, 0.0, 0.0,
                                old_log_prob=old, clip=0.2)
    t2.loss.backward()
    assert torch.count_nonzero(lp2.grad) == 0 and t2.clip_fraction == 1
