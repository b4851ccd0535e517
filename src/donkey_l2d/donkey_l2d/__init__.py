"""Donkey car (L2D) nodes: PWM driver, teleop, drive mux, reward monitor (skeleton)."""
