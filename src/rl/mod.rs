//! Reinforcement learning: PPO as raisimGymTorch does it.
