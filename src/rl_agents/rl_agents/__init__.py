"""Robot-agnostic RL algorithms (REDQ, TD3, SAC), replay buffer and the learner node."""
