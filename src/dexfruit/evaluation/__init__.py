"""Evaluation: rollouts of controllers and policies in the simulated world, and reports."""
