import pytest
import torch

from magicgnn.nn.gumbel import gumbel_edge, sample_gumbel


def test_hard_is_exactly_binary_with_soft_gradient():
    logits = torch.randn(200, 2, requires_grad=True)
    noise = sample_gumbel(logits.shape, logits)
    hard = gumbel_edge(logits, tau=0.5, noise=noise)
    assert torch.all((hard == 0) | (hard == 1))
    soft = gumbel_edge(logits, tau=0.5, hard=False, noise=noise)
    assert torch.equal(hard, (soft > 0.5).float())
    assert torch.allclose(soft, torch.softmax((logits + noise) / 0.5, -1)[:, 1])
    g_hard, = torch.autograd.grad(hard.sum(), logits)
    g_soft, = torch.autograd.grad(soft.sum(), logits)
    assert torch.equal(g_hard, g_soft) and g_hard.abs().sum() > 0


def test_deterministic_is_argmax():
    logits = torch.tensor([[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]])
    assert torch.equal(gumbel_edge(logits, deterministic=True), torch.tensor([1.0, 0.0, 0.0]))


def test_noise_is_gumbel():
    torch.manual_seed(0)
    g = sample_gumbel((200_000,), torch.empty(0))
    assert torch.isfinite(g).all()
    assert abs(g.mean().item() - 0.5772) < 0.02  # Euler-Mascheroni constant
    assert abs(g.var().item() - torch.pi ** 2 / 6) < 0.05


def test_edge_log_prob_is_the_bernoulli_log_likelihood_and_its_gradient():
    from magicgnn.nn.gumbel import edge_entropy, edge_log_prob
    probs = torch.tensor([0.2, 0.7, 1.0, 0.0], requires_grad=True)
    adj = torch.tensor([1.0, 0.0, 1.0, 0.0])
    lp = edge_log_prob(adj, probs)
    torch.testing.assert_close(lp[:2], torch.tensor([0.2, 0.3]).log())
    assert torch.allclose(lp[2:], torch.zeros(2), atol=1e-5)  # forced entries add (about) 0
    lp[:2].sum().backward()
    torch.testing.assert_close(probs.grad[:2], torch.tensor([1 / 0.2, -1 / 0.3]))
    torch.testing.assert_close(edge_entropy(torch.tensor([0.5])), torch.tensor([0.6931472]))
    with pytest.raises(ValueError, match="same shape"):
        edge_log_prob(adj[:2], probs)
