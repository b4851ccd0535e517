"""Robot-agnostic RL algorithms (REDQ, TD3, SAC), replay buffer and the learner node.

The algorithms see observation vectors, actions in [-1, 1], rewards and
Gymnasium's `terminated` flags, never a robot. Pick one by name:

    agent = make_agent('redq', obs_dim=116, action_dim=8, config={'utd_ratio': 20})

Modules: replay_buffer (ring buffer, save/load), networks (actors, batched
critic ensemble), targets (Bellman target, Polyak averaging), base (the
common agent interface), td3, sac, redq, checkpoint (resume a run), device.
"""
from rl_agents.base import config_from_dict
from rl_agents.redq import REDQ, REDQConfig
from rl_agents.sac import SAC, SACConfig
from rl_agents.td3 import TD3, TD3Config

AGENTS = {
    'redq': (REDQ, REDQConfig),
    'td3': (TD3, TD3Config),
    'sac': (SAC, SACConfig),
}


def make_agent(name: str, obs_dim: int, action_dim: int, config_dict: dict | None = None, device=None):
    """Build the agent registered as `name` with hyperparameters from `config_dict` (defaults for the rest).

    device: 'auto' or None (CUDA when available, else CPU), 'cpu', 'cuda', 'cuda:N' or a torch.device.
    """
    if name not in AGENTS:
        raise ValueError(f"unknown algorithm '{name}'; choose one of {', '.join(sorted(AGENTS))}")
    agent_cls, config_cls = AGENTS[name]
    return agent_cls(obs_dim, action_dim, config_from_dict(config_cls, config_dict), device=device)


__all__ = ['AGENTS', 'make_agent', 'REDQ', 'REDQConfig', 'SAC', 'SACConfig', 'TD3', 'TD3Config']
