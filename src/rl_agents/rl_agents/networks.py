"""Neural network building blocks shared by TD3, SAC and REDQ.

- `mlp`: a plain multilayer perceptron (ReLU between layers).
- `DeterministicActor`: obs -> action in [-1, 1] through tanh (TD3, REDQ).
- `SquashedGaussianActor`: obs -> a ~ tanh(N(mu, sigma)) with its log-probability (SAC).
- `CriticEnsemble`: N Q-functions Q_i(obs, action) evaluated as ONE batched computation.
- `EntropyTemperature`: the learnable alpha of maximum-entropy RL (SAC).

Why a batched ensemble: REDQ keeps N=10 critics and updates all of them
20 times per environment step. Ten small networks called one after the
other spend most of their time in Python and in launching tiny kernels.
Stacking the members' weights into tensors of shape [N, in, out] turns the
ten matrix products of a layer into one batched product (`torch.baddbmm`),
and one optimizer step updates all members at once. Each member still has
its own weights and its own initialisation; because Adam works element by
element and the ensemble loss is the *sum* of the members' losses, the
result is the same as N separate critics with N separate optimizers.
TD3 and SAC's twin critics are the same class with N=2.
"""
import math

import torch
import torch.nn.functional as F
from torch import nn

# SAC's log standard deviation is clamped to this range (as in Spinning Up and
# the REDQ reference code) so that exp() neither vanishes nor explodes.
LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0


def mlp(in_dim: int, hidden_sizes, out_dim: int) -> nn.Sequential:
    """Linear layers of `hidden_sizes` with ReLU between them and a linear output."""
    layers = []
    sizes = [in_dim, *hidden_sizes]
    for n_in, n_out in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(n_in, n_out), nn.ReLU()]
    layers.append(nn.Linear(sizes[-1], out_dim))
    return nn.Sequential(*layers)


class DeterministicActor(nn.Module):
    """mu(obs) = tanh(u(obs)), u = MLP(obs): one action in [-1, 1]^action_dim per observation."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes=(256, 256)):
        super().__init__()
        self.net = mlp(obs_dim, hidden_sizes, action_dim)

    def preactivation(self, obs: torch.Tensor) -> torch.Tensor:
        """u(obs), the action before tanh (TD3's actor loss penalises its size)."""
        return self.net(obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.preactivation(obs))


class SquashedGaussianActor(nn.Module):
    """pi(a|obs): a = tanh(u), u ~ N(mu(obs), sigma(obs)), with log pi(a|obs) for the entropy terms."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes=(256, 256)):
        super().__init__()
        self.trunk = mlp(obs_dim, hidden_sizes[:-1], hidden_sizes[-1])
        self.mean_head = nn.Linear(hidden_sizes[-1], action_dim)
        self.log_std_head = nn.Linear(hidden_sizes[-1], action_dim)

    def forward(self, obs: torch.Tensor, deterministic: bool = False):
        """Return (action, log_prob): action [B, A] in [-1, 1], log_prob [B].

        Sampling uses the reparameterisation u = mu + sigma * eps, eps ~ N(0, I),
        so gradients flow from the critic through the action into the actor.
        deterministic=True returns tanh(mu) (used for evaluation).
        """
        features = F.relu(self.trunk(obs))
        mean = self.mean_head(features)
        log_std = self.log_std_head(features).clamp(LOG_STD_MIN, LOG_STD_MAX)
        std = log_std.exp()
        u = mean if deterministic else mean + std * torch.randn_like(mean)
        # log N(u; mu, sigma), summed over action dimensions
        gaussian_log_prob = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # change of variables through tanh: log pi(a) = log N(u) - sum log(1 - tanh(u)^2),
        # with log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)) for numerical stability
        log_prob = gaussian_log_prob - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
        return torch.tanh(u), log_prob


class EnsembleLinear(nn.Module):
    """N independent linear layers applied at once: y_i = x_i W_i + b_i for i = 1..N.

    weight: [N, in, out], bias: [N, 1, out]. Input [N, B, in] (each member its
    own input) or [B, in] (one input shared by all members); output [N, B, out].
    `members` (a LongTensor of indices) evaluates only those members.
    """

    def __init__(self, num_members: int, in_features: int, out_features: int):
        super().__init__()
        self.num_members = num_members
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(torch.empty(num_members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(num_members, 1, out_features))
        # The same distribution as nn.Linear's default, drawn independently per member:
        # U(-1/sqrt(in), 1/sqrt(in)) for weights and biases.
        bound = 1.0 / math.sqrt(in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
        weight, bias = (self.weight, self.bias) if members is None else (self.weight[members], self.bias[members])
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(weight.shape[0], -1, -1)
        return torch.baddbmm(bias, x, weight)

    def extra_repr(self) -> str:
        return f'num_members={self.num_members}, in_features={self.in_features}, out_features={self.out_features}'


class CriticEnsemble(nn.Module):
    """N critics Q_i(obs, action) = MLP_i([obs, action]); forward returns all of them, shape [N, B]."""

    def __init__(self, num_critics: int, obs_dim: int, action_dim: int, hidden_sizes=(256, 256)):
        super().__init__()
        self.num_critics = num_critics
        sizes = [obs_dim + action_dim, *hidden_sizes, 1]
        self.layers = nn.ModuleList(
            EnsembleLinear(num_critics, n_in, n_out) for n_in, n_out in zip(sizes[:-1], sizes[1:]))

    def forward(self, obs: torch.Tensor, action: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
        """Q values [len(members) or N, B] for a batch obs [B, obs_dim], action [B, action_dim]."""
        x = torch.cat([obs, action], dim=-1)
        for layer in self.layers[:-1]:
            x = F.relu(layer(x, members), inplace=True)   # in place: baddbmm does not keep its output
        return self.layers[-1](x, members).squeeze(-1)

    def member(self, i: int) -> nn.Sequential:
        """A standalone nn.Sequential copy of critic i (same weights), for inspection and export."""
        sizes = [self.layers[0].in_features] + [layer.out_features for layer in self.layers]
        net = mlp(sizes[0], sizes[1:-1], sizes[-1])
        linears = [m for m in net if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for linear, layer in zip(linears, self.layers):
                linear.weight.copy_(layer.weight[i].T)   # nn.Linear stores [out, in]
                linear.bias.copy_(layer.bias[i, 0])
        return net.to(self.layers[0].weight.device)


class EntropyTemperature(nn.Module):
    """alpha = exp(log_alpha), learned so that the policy's entropy stays near a target.

    Learning log alpha keeps alpha positive and makes its steps scale-free.
    """

    def __init__(self, initial_alpha: float = 1.0):
        super().__init__()
        self.log_alpha = nn.Parameter(torch.tensor(math.log(initial_alpha), dtype=torch.float32))

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()
