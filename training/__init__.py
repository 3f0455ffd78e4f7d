"""DDPG-MP training for hybridmp (run from a checkout: ``python -m training.ddpgmp``).

Holds its own kinematic environment on hybridmp's collision world, the DDPG-MP trainer and the
reward-model pretraining. hybridmp never imports this package.
"""
