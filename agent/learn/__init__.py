"""The learner: D3QN, replay, exploration, trainer (docs/learning.md)."""
