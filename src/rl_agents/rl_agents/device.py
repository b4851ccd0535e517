"""Where the networks live: a CUDA GPU when PyTorch finds one, else the CPU.

Everything in rl_agents works on the CPU; a GPU only makes the updates
faster. The learner asks once, at start, and hands the answer to the agent
and to `ReplayBuffer.sample`, so tensors never wander between devices.
"""
import torch


def pick_device(preference: str = 'auto') -> torch.device:
    """Return the torch device for `preference`: 'auto', 'cpu', 'cuda' or 'cuda:N'.

    'auto' takes the first CUDA device when `torch.cuda.is_available()`, else
    the CPU. Asking for CUDA on a machine without it is an error, not a silent
    fall-back, so a misconfigured learner says so at start.
    """
    if preference == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    device = torch.device(preference)
    if device.type == 'cuda' and not torch.cuda.is_available():
        raise ValueError(f"device '{preference}' was asked for, but PyTorch finds no CUDA device")
    if device.type not in ('cpu', 'cuda'):
        raise ValueError(f"device '{preference}' is not supported: use 'auto', 'cpu', 'cuda' or 'cuda:N'")
    return device
