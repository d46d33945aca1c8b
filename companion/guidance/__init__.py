"""Guidance cores: online obstacle avoidance (eq. 61-62) and the null-space
hierarchical subtask fusion N-HSF (eq. 63). Pure numpy."""
